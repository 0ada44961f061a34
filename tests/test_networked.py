"""The networked farm end to end: the same trace as in process, value for value, in lockstep;
a missing participant named within the timeout; real time at wall speed, misses counted."""

from __future__ import annotations

import math
import time

import pytest
from conftest import assert_same_trace

from windfarm_apc.base import runtime
from windfarm_apc.base.factories import ticks_per_flow_step, ticks_per_meter_sample
from windfarm_apc.base.scenario import Scenario, load_scenario
from windfarm_apc.base.trace import sort_trace
from windfarm_apc.tools import networked
from windfarm_apc.tools.launcher import LaunchPlan
from windfarm_apc.tools.networked import run_networked
from windfarm_apc.tools.simulator import run_in_process

pytestmark = pytest.mark.usefixtures("no_leftover_children")

TURBINES = ("T1", "T2", "T3")


def test_lockstep_through_zenoh_gives_the_in_process_trace_value_for_value() -> None:
    # Case 3 at TI 5 %: turbulence, saturation changes and the integrator all take part.
    scenario = load_scenario("paper-case3-ti5").with_overrides(duration_s=25.0, seed=3)
    local = run_in_process(scenario)
    remote = run_networked(scenario)
    assert_same_trace(local, remote, scenario)
    # Not a trivially constant trace: the controllers act on a turbulent plant.
    p_gen = [v for v in sort_trace(local.trace)["p_gen_w"].to_pylist() if v is not None]
    assert max(p_gen) - min(p_gen) > 1e5
    for key in ("mean_power_mw", "rms_error_mw", "turbines"):
        assert remote.summary[key] == local.summary[key]
    run = remote.summary["run"]
    assert run["mode"] == "networked-lockstep"
    assert run["wall_time_s"] > 0 and run["real_time_factor"] > 1.0
    # per agent per tick its status (the closing tick's too), once per meter period its
    # samples (and the closing ones); the plant's truth of every tick and of the closing tick,
    # a farm state per tick
    n, n_ticks = scenario.n_turbines, scenario.n_ticks
    k_flow = ticks_per_flow_step(scenario)
    assert run["flow_steps"] == math.ceil(n_ticks / k_flow) - 2  # two computed at the start
    every = ticks_per_meter_sample(scenario)
    batches = len({*range(every, n_ticks + 1, every), n_ticks})
    assert run["recorder"]["decoder"]["accepted"] == (
        (n_ticks + 1) * (n + 1) + n * batches + n_ticks
    )


def test_lockstep_of_a_3_by_3_grid_through_zenoh_is_the_in_process_trace() -> None:
    """Nine agents, each with its turbine, and the flow between them: value for value."""
    base = load_scenario("paper-case3-ti5").model_dump(mode="json")
    base.pop("turbines")
    base.update(layout={"spec": "grid:3x3"}, duration_s=12.0, warmup_s=2.0, seed=5)
    base["farm_controller"].pop("alpha", None)
    scenario = Scenario.model_validate(base)
    assert scenario.n_turbines == 9
    assert_same_trace(run_in_process(scenario), run_networked(scenario), scenario)


def _farm(
    make_farm, endpoint: str, farm_id: str, clock: str, turbines, *extra: str, plant_args=(), **plan
):
    """The launcher's plant, agents of ``turbines`` and farm controller of the default scenario
    (started, not waited for)."""
    plan = LaunchPlan(
        scenario=runtime.DEFAULT_SCENARIO,
        clock=clock,
        connect=endpoint,
        turbine_ids=tuple(turbines),
        farm_id=farm_id,
        extra_args=("--zenoh-connect-timeout-ms", "5000", *extra),
        **plan,
    )
    farm = make_farm(plan, extra_args={"plant": plant_args})
    for name in farm.specs:
        farm.start(name, wait_ready=False)
    return farm


def test_lockstep_with_an_agent_missing_fails_within_the_timeout_naming_it(
    make_farm, router_endpoint, farm_id
) -> None:
    timeout_s = 1.5
    farm = _farm(
        make_farm, router_endpoint, farm_id, "lockstep", ("T1", "T2"), lockstep_timeout_s=timeout_s
    )
    for name in farm.specs:
        farm.reader(name).wait_for_event("ready", 15.0)
    ready_s = time.monotonic()
    plant_code = farm.process("plant").wait(timeout_s + 5.0)
    plant_exit_s = time.monotonic() - ready_s
    assert plant_code == 1
    assert plant_exit_s < timeout_s + 3.0
    failed = farm.reader("plant").wait_for_event("failed", 1.0)
    assert failed["missing"] == ["turbine T3"]
    assert "T3" in failed["reason"] and "1.5 s" in failed["reason"]
    assert "turbine T3" in farm.stderr("plant")
    controller_code = farm.process("farm-controller").wait(2 * timeout_s + 5.0)
    assert controller_code == 1
    # (by then T1 and T2 have left too: the controller names whoever is not live)
    assert "turbine T3" in farm.reader("farm-controller").wait_for_event("failed", 1.0)["missing"]
    # The agents that were there notice the plant leave and fail too: nothing hangs.
    for turbine_id in ("T1", "T2"):
        assert farm.process(f"turbine-{turbine_id}").wait(2 * timeout_s + 5.0) == 1
        assert farm.reader(f"turbine-{turbine_id}").wait_for_event("failed", 1.0)["missing"] == [
            "plant"
        ]


def test_run_networked_fails_naming_the_turbine_that_never_answered() -> None:
    from dataclasses import replace

    from windfarm_apc.tools import launcher

    def two_of_three_agents(plan):
        return launcher.turbine_agent_specs(replace(plan, turbine_ids=plan.turbine_ids[:2]))

    services = launcher.FARM_SERVICES  # what run_networked starts (edited in place, restored)
    index = services.index(launcher.turbine_agent_specs)
    services[index] = two_of_three_agents
    scenario = load_scenario("paper-case3-ti5").with_overrides(duration_s=5.0)
    started_s = time.monotonic()
    try:
        with pytest.raises(networked.NetworkedRunError) as raised:
            run_networked(scenario, lockstep_timeout_s=1.0)
    finally:
        services[index] = launcher.turbine_agent_specs
    message = str(raised.value)
    assert "plant exited with 1" in message and "turbine T3" in message
    assert time.monotonic() - started_s < 20.0  # 1 s timeouts, a few process starts


def test_realtime_runs_at_wall_speed_and_counts_deadline_misses(
    make_farm, router_endpoint, farm_id
) -> None:
    dt_s, ticks = 0.05, 40
    # The plant waits (up to --startup-wait-s) for everyone to be live, then keeps time.
    farm = _farm(
        make_farm,
        router_endpoint,
        farm_id,
        "realtime",
        TURBINES,
        "--dt-s",
        str(dt_s),
        plant_args=("--stop-after-ticks", str(ticks)),
    )
    assert farm.process("plant").wait(30.0) == 0
    finished = farm.reader("plant").wait_for_event("finished", 1.0)
    assert finished["ticks"] == ticks
    # Wall speed: 40 ticks of 50 ms take 2 s (loose bounds: the machine is shared).
    assert finished["wall_time_s"] == pytest.approx(ticks * dt_s, rel=0.15)
    assert finished["tick_rate_hz"] == pytest.approx(1.0 / dt_s, rel=0.15)
    assert finished["overruns"] >= 0
    assert finished["flow_steps"] >= 1
    # each agent steps its own turbine on the farm's schedule and counts its own misses
    farm.stop()
    for t in TURBINES:
        agent = farm.reader(f"turbine-{t}").wait_for_event("finished", 1.0)
        assert agent["ticks"] >= ticks // 2
        assert 0 <= agent["deadline_misses"] <= agent["ticks"]
        assert agent["deadline_misses"] < agent["ticks"] // 2  # the loop closes within a tick


def test_latency_summary_uses_nearest_rank_in_ms() -> None:
    values_s = [i / 1000 for i in range(1, 101)]  # 1 .. 100 ms
    summary = runtime.latency_summary_ms(values_s)
    assert summary["count"] == 100
    assert math.isclose(summary["p50"], 50.0)
    assert math.isclose(summary["p99"], 99.0)
    assert math.isclose(summary["max"], 100.0)
    assert runtime.latency_summary_ms([])["p50"] is None


def test_overrides_reach_the_scenario_and_survive_the_yaml_round_trip(tmp_path) -> None:
    base = load_scenario("study-realtime")
    changed = runtime.apply_overrides(base, duration_s=12.0, seed=7, dt_s=0.02)
    assert (changed.duration_s, changed.seed, changed.plant.dt_s) == (12.0, 7, 0.02)
    assert changed.n_ticks == 600
    path = tmp_path / "s.yaml"
    path.write_text(runtime.scenario_yaml(changed))
    assert load_scenario(path) == changed
    with pytest.raises(ValueError, match="dt_s"):
        runtime.apply_overrides(base, dt_s=2.0)
