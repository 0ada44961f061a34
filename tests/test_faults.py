"""Faults (a lost agent, link, TSO or reading; a restarted service) and what the farm does.

Two layers:

- the pieces, fast and deterministic: the bumpless switch of alpha (``core.bumpless_alpha``,
  ``AlphaBlend``), the frozen integrator, the farm controller node's live set, stale data and
  restart on a fake bus, the agent's hold and fallback, the plant's lost-agent policy, the
  state file;
- the faults produced for real on the real processes (router, plant, three agents, farm
  controller) in real time: an agent SIGKILLed and started again, an agent frozen (SIGSTOP:
  stale, then late data), the farm controller SIGKILLed and started again, the Zenoh router
  killed and a new one started on its port, the TSO silent and the farm controller restarted
  with its state file (and with a corrupt one).

The system tests share one farm (module fixture) and run in any order: each starts from the
whole farm in the loop and settled (``whole_and_settled``), and the one that restarts the farm
controller with other options starts it again with its own at the end.
Run with ``-s`` to see the measured detection and recovery times (``FAULT FIGURE`` lines).
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from pathlib import Path

import pytest

from tests.support import BusWatcher, Farm, router_spec
from tests.support.messages import example_messages
from windfarm_apc.base import dtu10mw, persistence
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.grid_code import AbsoluteConstraint, GradientConstraint
from windfarm_apc.base.protocol import (
    ClockTick,
    Decoder,
    FarmState,
    RotorWind,
    SensorReading,
    SetpointCommand,
    TsoHeartbeat,
    TurbineDemand,
    TurbineSamples,
    TurbineStatus,
)
from windfarm_apc.base.runtime import scenario_yaml
from windfarm_apc.base.scenario import Scenario, load_scenario
from windfarm_apc.base.zenoh_config import free_tcp_port, zenoh_config
from windfarm_apc.tools.launcher import LaunchPlan
from windfarm_apc_services.farm_controller import core
from windfarm_apc_services.farm_controller.core import (
    AlphaBlend,
    FarmController,
    FarmControllerParams,
)
from windfarm_apc_services.farm_controller.node import (
    FarmControllerNode,
    FarmControllerNodeSettings,
)
from windfarm_apc_services.farm_controller.tso_link import TsoLink

MW = 1e6
TURBINES = ("T1", "T2", "T3")
REFERENCE_W = 4.5 * MW  # every turbine's share (0.75 / 1.5 / 2.25 MW) is within its reach
# The grid code's setpoint accuracy: 0.5 % of the installed 30 MW (docs/grid-code.md,
# "Setpoint accuracy").
TRACKING_BOUND_W = 0.005 * 3 * dtu10mw.RATED_POWER_W
LEASE_MS = 1500
STATUS_MAX_AGE_S = 1.0
DEMAND_HOLD_S = 2.0
SETTLED_FOR_S = 3.0  # "back within the bound": and staying there this long (farm time)


def faults_scenario(reference_w: float = REFERENCE_W, law: str | None = None) -> Scenario:
    """The study farm (case 3 alpha, 9 m/s, TI 5 %) at a reference it can make, with the
    study's fixed shares (``up``'s default follows the available power): a share that moves is
    then the fault's doing, not the wind's, and each test starts from the nominal shares."""
    data = load_scenario("study-realtime").model_dump(mode="json")
    data["name"] = "faults"
    data["farm_controller"]["alpha_mode"] = "fixed"
    if law is not None:
        data["farm_controller"]["law"] = law
    data["reference"] = {"kind": "constant", "power_mw": reference_w / MW}
    return Scenario.model_validate(data)


def figure(name: str, **values: float) -> None:
    """One measured figure for the README (visible with pytest -s)."""
    print(
        "FAULT FIGURE " + json.dumps({"fault": name, **{k: round(v, 3) for k, v in values.items()}})
    )


# ============================================================================ the pieces


def test_bumpless_alpha_keeps_every_demand_in_force() -> None:
    # T1 tracking, T2 and T3 saturated; r shared by the controlled turbines
    demands = [1.4e6, 2.07e6, 3.0e6]
    solved = core.bumpless_alpha(demands, [False, True, True], [True] * 3, 6e6, 0.4e6)
    assert solved is not None
    alpha, u = solved
    assert math.fsum(alpha) == pytest.approx(1.0)
    assert alpha[0] * 6e6 + u == pytest.approx(demands[0])  # unsaturated: alpha r + u
    assert alpha[1] * 6e6 == pytest.approx(demands[1])  # saturated: alpha r
    assert alpha[2] * 6e6 == pytest.approx(demands[2])
    # the law itself, one step with no error, gives the same demands
    farm = FarmController(
        FarmControllerParams(n_turbines=3, dt_s=0.1, alpha=alpha, law="closed_loop")
    )
    farm.reset(u)
    out = farm.step(6e6, [6e6 - 5.07e6, 2.07e6, 3.0e6], [False, True, True])
    assert out.p_dem_w == pytest.approx(tuple(demands))

    # a turbine out of control: alpha 0, the others keep theirs
    alpha, u = core.bumpless_alpha(
        [0.8e6, 1.4e6, 2.3e6], [False, False, False], [True, False, True], 3.1e6, 0.0
    )
    assert alpha[1] == 0.0
    assert alpha[0] * 3.1e6 + u == pytest.approx(0.8e6)
    assert alpha[2] * 3.1e6 + u == pytest.approx(2.3e6)
    # every turbine controlled, none saturated: the law resets u, so u = 0 and alpha = shares
    alpha, u = core.bumpless_alpha([1e6, 1e6, 2e6], [False] * 3, [True] * 3, 4e6, 5e5)
    assert u == 0.0 and alpha == pytest.approx((0.25, 0.25, 0.5))
    assert core.bumpless_alpha([1e6] * 3, [False] * 3, [False] * 3, 3e6, 0.0) is None
    assert core.bumpless_alpha([1e6] * 3, [False] * 3, [True] * 3, 0.0, 0.0) is None


def test_target_alpha_and_the_blend_from_start_to_target() -> None:
    nominal = (1 / 6, 1 / 3, 1 / 2)
    assert core.target_alpha(nominal, [True, False, True]) == pytest.approx((0.25, 0.0, 0.75))
    assert core.target_alpha(nominal, [False] * 3) == pytest.approx(nominal)
    assert core.target_alpha((0.0, 0.0, 1.0), [True, True, False]) == pytest.approx((0.5, 0.5, 0.0))
    blend = AlphaBlend(nominal)
    blend.start((0.2, 0.3, 0.5), (0.25, 0.0, 0.75), ramp_s=1.0)
    values = [blend.advance(0.1) for _ in range(12)]
    assert values[0] == pytest.approx((0.2, 0.3, 0.5))
    assert values[5] == pytest.approx((0.225, 0.15, 0.625))
    assert values[-1] == pytest.approx((0.25, 0.0, 0.75)) and not blend.active
    assert all(math.fsum(v) == pytest.approx(1.0) for v in values)
    with pytest.raises(ValueError, match="ramp_s"):
        blend.start(nominal, nominal, -1.0)


def test_a_frozen_integrator_keeps_u_and_still_corrects() -> None:
    farm = FarmController(FarmControllerParams(n_turbines=3, dt_s=0.1, law="closed_loop"))
    farm.reset(3e5)
    out = farm.step(9e6, [2e6, 2e6, 2e6], [False, True, True], freeze_integrator=True)
    assert out.integrator_mode == "frozen" and out.integrator_w == 3e5
    assert out.p_dem_w[0] == pytest.approx(3e6 + 3e5)  # the correction still applies
    out = farm.step(9e6, [2e6, 2e6, 2e6], [False, True, True])
    assert out.integrator_mode == "integrating" and out.integrator_w > 3e5


# ---------------------------------------------------------------------------- the node


class FakeBus:
    """Records what the node publishes (no Zenoh)."""

    def __init__(self) -> None:
        self.published: list = []
        self.decoder = Decoder("farm1")  # the node reports what it refuses through it

    def publish(self, message):
        self.published.append(message)
        return message

    def of(self, cls, tick=None) -> list:
        return [
            m for m in self.published if isinstance(m, cls) and (tick is None or m.tick == tick)
        ]


class FakeLive:
    def __init__(self, ids) -> None:
        self.ids = set(ids)

    def turbine_ids(self) -> frozenset[str]:
        return frozenset(self.ids)


def make_node(
    tmp_path: Path | None = None, law: str | None = None, **settings
) -> tuple[FarmControllerNode, FakeBus, FakeLive]:
    scenario = faults_scenario(law=law)
    bus, live = FakeBus(), FakeLive(TURBINES)
    options = FarmControllerNodeSettings(
        clock="realtime", status_max_age_s=STATUS_MAX_AGE_S, alpha_ramp_s=2.0, **settings
    )
    return FarmControllerNode(scenario, scenario.farm_id, bus, live, options), bus, live


def status(
    tick: int, turbine_id: str, p_gen_w: float, p_dem_w: float, saturated: bool = False
) -> TurbineStatus:
    return TurbineStatus(
        farm_id="farm1",
        tick=tick,
        time_s=tick * 0.1,
        turbine_id=turbine_id,
        p_gen_w=p_gen_w,
        saturated=saturated,
        mode="tracking",
        p_dem_w=max(p_dem_w, 0.0),
        pitch_deg=2.0,
        rotor_speed_rad_s=0.8,
        rotor_speed_reference_rad_s=0.8,
        demand_source="farm",
    )


def reading(tick: int, turbine_id: str, p_w: float) -> SensorReading:
    return SensorReading(
        farm_id="farm1",
        tick=tick,
        time_s=tick * 0.1,
        turbine_id=turbine_id,
        rotor_speed_rad_s=0.8,
        generator_speed_rad_s=40.0,
        pitch_deg=2.0,
        generator_torque_n_m=5e4,
        generator_power_w=p_w,
        thrust_n=5e5,
        online=False,
    )


class IdealFarm:
    """Turbines that make last tick's demand (P_gen[k] = P_dem[k-1]), each up to its cap."""

    def __init__(self, node: FarmControllerNode, bus: FakeBus, caps_w=(5e6, 2e6, 2.5e6)) -> None:
        self.node, self.bus, self.caps = node, bus, dict(zip(TURBINES, caps_w))
        self.p_dem = dict(zip(TURBINES, (0.75e6, 1.5e6, 2.25e6)))  # the feed-forward shares
        self.tick = 0

    def run(self, ticks: int, *, reporting=TURBINES, plant_power=None) -> list[FarmState]:
        states = []
        for _ in range(ticks):
            k = self.tick
            got = {}
            for t in reporting:
                p = min(self.p_dem[t], self.caps[t])
                got[t] = status(k, t, p, self.p_dem[t], saturated=self.p_dem[t] > self.caps[t])
            for t, p in (plant_power or {}).items():
                self.node.core.take_reading(reading(k, t, p))
            self.node.publish(self.node.core.step(k, got, self.node.live()))
            for d in self.bus.of(TurbineDemand, k):  # the demands of tick k, made at k+1
                self.p_dem[d.turbine_id] = d.p_dem_w
            states.append(self.bus.of(FarmState, k)[-1])
            self.tick += 1
        return states


def test_an_agent_lost_goes_offline_its_share_moves_bumplessly_and_it_rejoins(tmp_path) -> None:
    node, bus, live = make_node()
    farm = IdealFarm(node, bus)
    settled = farm.run(30)[-1]
    assert settled.total_power_w == pytest.approx(REFERENCE_W, abs=1e3)
    assert settled.alpha == pytest.approx((1 / 6, 1 / 3, 1 / 2))
    before = dict(farm.p_dem)

    live.ids.discard("T2")  # its token is gone; the plant still measures it (held at 1.5 MW)
    held = {"T2": 1.5e6}
    first = farm.run(1, reporting=("T1", "T3"), plant_power=held)[0]
    assert first.offline_turbines == ("T2",)
    assert [t.online for t in first.turbines] == [True, False, True]
    assert first.measurement_complete and first.total_power_w == pytest.approx(REFERENCE_W, abs=1e3)
    # nothing jumps: the demands in force are kept (the switch is bumpless)
    for t in ("T1", "T3"):
        assert farm.p_dem[t] == pytest.approx(before[t], abs=1e3)
    assert farm.p_dem["T2"] == pytest.approx(1.5e6)  # asked to hold where it is
    # then alpha moves to the nominal shares over the live turbines, the farm on its reference
    states = farm.run(30, reporting=("T1", "T3"), plant_power=held)
    assert states[-1].alpha == pytest.approx((0.25, 0.0, 0.75))
    assert max(abs(s.error_w) for s in states) < 1e4

    # T2's turbine stops (the plant's --lost-agent stop): the others make up its 1.5 MW
    states = farm.run(60, reporting=("T1", "T3"), plant_power={"T2": 0.0})
    assert states[-1].total_power_w == pytest.approx(REFERENCE_W, abs=1e4)
    assert farm.p_dem["T3"] > 2.5e6  # T3 gives what it can (saturated at its 2.5 MW) ...
    assert farm.p_dem["T1"] == pytest.approx(REFERENCE_W - 2.5e6, abs=2e4)  # ... T1 the rest

    # the agent is back: it reports at its present power (0 W, "initial"), joins bumplessly
    live.ids.add("T2")
    farm.p_dem["T2"] = 0.0
    before = dict(farm.p_dem)
    first = farm.run(1)[0]
    assert first.offline_turbines == ()
    for t in TURBINES:
        assert farm.p_dem[t] == pytest.approx(before[t], abs=2e4)
    states = farm.run(40)
    assert states[-1].alpha == pytest.approx((1 / 6, 1 / 3, 1 / 2))
    assert states[-1].total_power_w == pytest.approx(REFERENCE_W, abs=1e4)


def test_a_stale_status_is_not_used_and_a_missing_power_freezes_the_integrator() -> None:
    node, bus, live = make_node()
    farm = IdealFarm(node, bus, caps_w=(5e6, 1.2e6, 2.5e6))  # T2 saturated: u integrates
    farm.run(30)
    # T2's agent alive but silent: its last status is used while at most 1 s old ...
    states = farm.run(10, reporting=("T1", "T3"))
    assert all(s.offline_turbines == () for s in states)
    # ... then it is out of the loop; without a plant reading its power is unknown:
    # the measurement is incomplete and the integrator frozen
    states = farm.run(5, reporting=("T1", "T3"))
    assert all(s.offline_turbines == ("T2",) for s in states)
    assert all(not s.measurement_complete and s.integrator_mode == "frozen" for s in states)
    assert len({s.integrator_w for s in states}) == 1
    # a plant reading of T2 completes the measurement: the integrator acts again
    states = farm.run(3, reporting=("T1", "T3"), plant_power={"T2": 1.2e6})
    assert states[-1].measurement_complete and states[-1].integrator_mode == "integrating"
    # a status older than the age that arrives late is not used either
    late = status(farm.tick - 20, "T2", 9e6, 9e6)
    node.core.latest_status["T2"] = late
    state = farm.run(1, reporting=("T1", "T3"), plant_power={"T2": 1.2e6})[0]
    assert state.offline_turbines == ("T2",)
    assert state.total_power_w < 5 * MW  # T2's 9 MW claim is not in the farm's power


def test_a_restarted_farm_controller_starts_from_the_demands_the_agents_use() -> None:
    # The agents hold what the previous controller asked: T1 tracking with u = 1.2 MW,
    # T2 and T3 saturated. A new node running the study's law must ask the same, not alpha r
    # (closed_loop_aw's resume: tests/test_farm_law_aw.py).
    node, bus, _ = make_node(law="closed_loop")
    caps = {"T1": 5e6, "T2": 1.6e6, "T3": 2.2e6}
    in_force = {"T1": 0.75e6 + 0.7e6, "T2": 1.5e6 + 0.7e6, "T3": 2.25e6}
    got = {
        t: status(500, t, min(in_force[t], caps[t]), in_force[t], saturated=in_force[t] > caps[t])
        for t in TURBINES
    }
    node.publish(node.core.step(500, got, node.live()))
    demands = {d.turbine_id: d.p_dem_w for d in bus.of(TurbineDemand, 500)}
    error_w = REFERENCE_W - sum(s.p_gen_w for s in got.values())
    for t in TURBINES:  # the same demands, plus only this tick's integral action on T1
        expected = in_force[t] + (error_w * 0.1 / (3 * 0.1) if not got[t].saturated else 0.0)
        assert demands[t] == pytest.approx(expected, abs=1e3), t


def test_the_reference_in_force_survives_a_restart_and_a_corrupt_file_is_refused(tmp_path) -> None:
    state_file = tmp_path / "fc.json"
    node, bus, _ = make_node(state_file=state_file)
    farm = IdealFarm(node, bus)
    farm.run(5)
    node.tso.manager.apply(GradientConstraint(ramp_up_w_per_s=1e5))
    node.tso.manager.apply(AbsoluteConstraint(power_w=2e6))
    node.tso.functions_changed = True
    states = farm.run(20)  # ramping down from 4.5 MW at 0.1 MW/s
    assert states[-1].reference_source == "gradient"
    ramp_w = states[-1].reference_w
    assert ramp_w == pytest.approx(4.5e6 - 20 * 1e4)
    node.persist(force=True)
    assert not list(tmp_path.glob(".*tmp"))  # written atomically: no temporary left over

    restarted, bus2, _ = make_node(state_file=state_file)
    restarted.restore_state()
    farm2 = IdealFarm(restarted, bus2)
    farm2.tick = farm.tick
    first = farm2.run(1)[0]
    assert first.reference_w == pytest.approx(ramp_w - 1e4)  # the ramp goes on from there
    assert first.reference_source == "gradient"
    node.close_state()  # the state is written on a thread: let both nodes finish first
    restarted.close_state()

    state_file.write_text('{"kind": "farm_controller", "version": 1, "data": {"farm_id": ')
    with pytest.raises(persistence.StateFileError, match="not a JSON"):
        persistence.read_json_state(state_file, "farm_controller")
    fresh, bus3, _ = make_node(state_file=state_file)
    fresh.restore_state()  # reported, not raised; not trusted: from zero at the release rate
    first = IdealFarm(fresh, bus3).run(1)[0]
    assert (first.reference_w, first.reference_source) == (pytest.approx(5e3), "release")
    fresh.close_state()
    persistence.write_json_atomic(
        state_file,
        "farm_controller",
        {
            "farm_id": "farm1",
            "tso": {"functions": {"absolute": {"type": "AbsoluteConstraint", "power_w": -5}}},
        },
        key=fresh.state_writer.key,  # a genuine file, its content invalid
    )
    other, bus4, _ = make_node(state_file=state_file)
    other.restore_state()  # a negative power: refused by the function itself, not trusted
    assert IdealFarm(other, bus4).run(1)[0].reference_w == pytest.approx(5e3)
    other.close_state()


def test_a_state_older_than_its_maximum_age_keeps_its_limits_loudly(tmp_path, capsys) -> None:
    """A farm controller restarted hours later cannot prove the curtailment of then ended: it
    keeps it, and says so (tests/test_state_restore.py: a stop too)."""
    state_file = tmp_path / "fc.json"
    node, bus, _ = make_node(state_file=state_file, state_max_age_s=600.0)
    farm = IdealFarm(node, bus)
    farm.run(2)
    node.tso.manager.apply(AbsoluteConstraint(power_w=2e6))
    node.tso.functions_changed = True
    farm.run(2)
    node.persist(force=True)

    def aged(seconds: float) -> None:  # saved that long ago, with the key: genuine, only old
        document = json.loads(state_file.read_text())
        persistence.write_json_atomic(
            state_file,
            document["kind"],
            document["data"],
            key=node.state_writer.key,
            now_s=time.time() - seconds,
        )

    aged(300.0)  # five minutes: still the operator's last word
    recent, bus2, _ = make_node(state_file=state_file, state_max_age_s=600.0)
    recent.restore_state()
    resumed = IdealFarm(recent, bus2)
    resumed.tick = farm.tick  # the plant kept running
    assert resumed.run(1)[0].reference_w == 2e6
    recent.close_state()  # its writes (on a thread) are done before the file is aged again
    aged(7200.0)  # two hours: stale, reported; its 2 MW limit kept, not the scenario's
    stale, bus3, _ = make_node(state_file=state_file, state_max_age_s=600.0)
    stale.restore_state()
    resumed = IdealFarm(stale, bus3)
    resumed.tick = farm.tick
    assert resumed.run(1)[0].reference_w == 2e6
    stale.close_state()
    events = [
        json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")
    ]
    reported = [e for e in events if e.get("event") == "state_file_stale"]
    assert reported and "more than the 600 s" in reported[-1]["reason"]


def test_tso_link_snapshot_round_trip() -> None:
    link = TsoLink(30e6)
    link.handle(
        SetpointCommand(
            farm_id="farm1",
            tick=0,
            time_s=0.0,
            command_id="abc1",
            function="absolute",
            power_w=7e6,
            ramp_w_per_s=1e5,
        )
    )
    for k in range(5):
        link.step(k * 0.1, 0.1, scenario_reference_w=9e6)
    copy = TsoLink(30e6)
    copy.restore(json.loads(json.dumps(link.snapshot())))
    assert copy.step(0.5, 0.1).reference_w == link.step(0.5, 0.1).reference_w
    assert list(copy.applied_command_ids) == ["abc1"]
    with pytest.raises(ValueError, match="absolute"):
        copy.restore({"functions": {"absolute": {"type": "StopCommand"}}})


# ---------------------------------------------------------------------------- agent, plant


T0_S = 1000.0  # a start on some monotonic clock: the cores take the time, they read no clock


@pytest.mark.parametrize(
    ("fallback", "after_w", "source"),
    [
        ("last", 2.0e6, "fallback-last"),
        ("cap", 1.5e6, "fallback-cap"),
        ("greedy", 2.4e6, "fallback-greedy"),  # up to the limit sent with the demand
    ],
)
def test_an_agent_holds_the_last_demand_then_applies_its_fallback(
    fallback, after_w, source
) -> None:
    from windfarm_apc_services.turbine_agent import node as agent_node

    settings = agent_node.TurbineAgentSettings(
        turbine_id="T2",
        clock="realtime",
        demand_hold_s=2.0,
        demand_fallback=fallback,
        demand_cap_w=1.5e6,
    )
    agent = agent_node.TurbineAgent(faults_scenario(), "farm1", "T2")
    demand = agent_node.demand_in_force(settings, agent, T0_S)

    def for_reading(r: SensorReading, now_s: float) -> tuple[float, str]:
        return demand.for_reading(r.tick, r.generator_power_w, now_s)

    now_s = T0_S
    first = reading(10, "T2", 1.3e6)
    assert for_reading(first, now_s) == (1.3e6, "initial")  # joining: its present power
    assert demand.take(11, 2e6, now_s, limit_w=2.4e6)
    assert for_reading(reading(11, "T2", 1.3e6), now_s) == (2e6, "farm")
    now_s += 1.9
    assert for_reading(reading(30, "T2", 1.9e6), now_s) == (2e6, "hold")
    now_s += 0.2
    assert for_reading(reading(32, "T2", 1.9e6), now_s) == (after_w, source)
    assert demand.fallbacks == 1
    demand.take(33, 1.8e6, now_s)
    assert for_reading(reading(33, "T2", 1.9e6), now_s) == (1.8e6, "farm")
    # a late demand (older than the one in force) never replaces it
    assert not demand.take(20, 0.1e6, now_s)
    assert demand.p_dem_w == 1.8e6 and demand.late == 1
    # a farm starting: its present power until the first demand, its share at tick 0 the limit
    starting = agent_node.demand_in_force(settings, agent, T0_S)
    assert starting.for_reading(0, 2.07e6, T0_S) == (2.07e6, "initial")
    assert starting.start_limit_w == pytest.approx(1.5e6)


@pytest.mark.parametrize("policy", ["hold", "stop"])
def test_a_turbine_that_lost_its_agent_goes_offline_and_applies_its_policy(policy) -> None:
    """The turbine's safety layer (``LostAgents``, beside each simulated turbine): offline at
    once when its agent's token goes, its commands held, then its policy."""
    import numpy as np

    from windfarm_apc.base.factories import turbine_controller_params
    from windfarm_apc.base.lost_agents import LostAgents
    from windfarm_apc_services.plant.factories import build_plant

    scenario = faults_scenario()
    plant = build_plant(scenario)
    now_s = T0_S
    lost = LostAgents(
        3,
        policy,
        timeout_s=1.0,
        hold_s=5.0,
        controller_params=turbine_controller_params(scenario),
        start_s=now_s,
    )
    alive, gone = [True] * 3, [True, False, True]
    sensors = plant.sensors()
    dt_s = scenario.plant.dt_s
    pitch = np.array(sensors.pitch_deg, dtype=float)
    torque = np.array(sensors.generator_torque_n_m, dtype=float)
    lost.step(now_s, dt_s, alive, sensors, pitch, torque)
    assert lost.online == [True] * 3
    lost.step(now_s, dt_s, gone, sensors, pitch, torque)  # the token is gone:
    assert lost.online == [True, False, True]  # offline at once, commands held
    held = (pitch[1], torque[1])
    p_before = float(sensors.generator_power_w[1])
    for _ in range(40):  # 4 s: still within the hold time
        now_s += 0.1
        lost.command_arrived(0, True, now_s), lost.command_arrived(2, True, now_s)
        lost.step(now_s, dt_s, gone, sensors, pitch, torque)
        sensors = plant.step(pitch, torque)
    assert (pitch[1], torque[1]) == held
    for _ in range(150):  # then the policy
        now_s += 0.1
        lost.command_arrived(0, True, now_s), lost.command_arrived(2, True, now_s)
        lost.step(now_s, dt_s, gone, sensors, pitch, torque)
        sensors = plant.step(pitch, torque)
    p_after = float(sensors.generator_power_w[1])
    assert lost.modes[1] == "local"  # closed loop again after the hold time, either way
    if policy == "hold":  # asks for the power it made when lost, and makes no more
        assert lost.power_when_lost_w[1] == pytest.approx(p_before)
        assert p_after <= p_before + 0.005 * dtu10mw.RATED_POWER_W
    else:
        assert p_after < 0.2 * p_before
    lost.command_arrived(1, True, now_s)  # the agent is back
    assert lost.online == [True] * 3 and lost.went_offline == [0, 1, 0]


# ============================================================================ the real farm


class Watcher(BusWatcher):
    """Everything the farm publishes that the fault tests look at, with the monotonic time it
    came, and the waits of these tests."""

    def __init__(self, endpoint: str, farm_id: str) -> None:
        super().__init__(
            endpoint,
            farm_id,
            (FarmState, SensorReading, TurbineSamples, TurbineStatus, TurbineDemand),
            lease_ms=LEASE_MS,
            reconnect_ms=250,
        )

    def offline_readings(self, turbine_id: str) -> list[float]:
        """Arrival times of the plant's readings of ``turbine_id`` that say it is offline."""
        return [t for t, r in self.readings if r.turbine_id == turbine_id and not r.online]

    def settled(
        self,
        t0: float,
        timeout_s: float,
        bound_w: float = TRACKING_BOUND_W,
        hold_s: float = SETTLED_FOR_S,
        what: str = "settled",
    ) -> float:
        """Arrival time of the first state after ``t0`` from which |error| <= bound held for
        ``hold_s`` of farm time (with every turbine reported)."""
        t, _ = self.settled_after(
            t0,
            lambda s: abs(s.error_w) <= bound_w and s.measurement_complete,
            hold_s,
            timeout_s,
            what,
        )
        return t

    def whole_and_settled(self, timeout_s: float = 60.0) -> float:
        """Wait for the whole farm: every turbine in the loop at its nominal share (a test's
        fault starts from there, whatever the test before left), then settled."""
        nominal = (1 / 6, 1 / 3, 1 / 2)
        t0, _ = self.state_after(
            time.monotonic(),
            lambda s: (
                not s.offline_turbines
                and len(s.alpha) == 3
                and max(abs(a - b) for a, b in zip(s.alpha, nominal)) < 1e-3
            ),
            timeout_s,
            "the whole farm in the loop at its nominal shares",
        )
        return self.settled(t0, timeout_s)


FC = "farm-controller"  # the launcher's names of the children
AGENT = {t: f"turbine-{t}" for t in TURBINES}


class RealFarm(Farm):
    """Router, plant, three agents and the farm controller as processes, in real time: the
    launcher's plan, with the fault tests' lease, hold and ages."""

    def __init__(self, workdir: Path) -> None:
        port = free_tcp_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        self.scenario = faults_scenario()  # the default law, closed_loop_aw
        scenario_path = workdir / "faults.yaml"
        scenario_path.write_text(scenario_yaml(self.scenario))
        self.state_file = workdir / "farm-controller-state.json"
        plan = LaunchPlan(
            scenario=str(scenario_path),
            clock="realtime",
            connect=endpoint,
            turbine_ids=TURBINES,
            farm_id="faults" + str(port),
            log_level="WARNING",
            extra_args=("--zenoh-connect-timeout-ms", "10000", "--lease-ms", str(LEASE_MS)),
            farm_controller_args=(
                "--state-file",
                str(self.state_file),
                "--status-max-age-s",
                str(STATUS_MAX_AGE_S),
            ),
        )
        super().__init__(
            plan,
            workdir / "logs",
            router=router_spec(endpoint, LEASE_MS),
            extra_args={"turbine-*": ("--demand-hold-s", str(DEMAND_HOLD_S))},
        )


@pytest.fixture(scope="module")
def farm(tmp_path_factory):
    real = RealFarm(tmp_path_factory.mktemp("faults"))
    try:
        real.start_all()
        with Watcher(real.endpoint, real.farm_id) as watcher:
            real.watcher = watcher
            watcher.settled(0.0, 60.0, what="the farm settling at start")
            yield real
        codes = real.stop()
        assert all(code == 0 for code in codes.values()), codes
    finally:
        real.stop()


def _max_abs_error_w(states) -> float:
    return max(abs(s.error_w) for s in states)


def test_agent_killed_is_dropped_its_share_moves_and_it_rejoins_bumplessly(farm) -> None:
    w = farm.watcher
    w.whole_and_settled()
    share_w = next(x for x in w.latest().turbines if x.turbine_id == "T2").p_gen_w
    t_kill = farm.kill(AGENT["T2"])
    t_detect, state = w.state_after(
        t_kill, lambda s: "T2" in s.offline_turbines, 10.0, "T2 offline"
    )
    t_plant = w.wait(
        lambda: next((t for t in w.offline_readings("T2") if t >= t_kill), None),
        10.0,
        "the plant reporting T2 offline",
    )
    detection_s = t_detect - t_kill
    assert detection_s < LEASE_MS / 1000 + 1.0, detection_s  # SIGKILL closes the link at once
    assert t_plant - t_kill < 2.5
    assert "T2" not in state.live_turbines
    # its agent's process was its turbine: the turbine trips (no power at once, its wake
    # decays as it travels); the others make its share up
    t_gone, _ = w.state_after(
        t_kill, lambda s: s.turbines[1].p_gen_w < 0.05 * MW, 30.0, "T2 tripped"
    )
    assert t_gone - t_kill < 2.5
    t_back = w.settled(t_gone, 60.0, what="the farm back within its bound")
    recovery_s = t_back - t_kill
    settled_state = w.wait(
        lambda: next((s for t, s in w.states if t >= t_kill + 12.0 and s.alpha[1] == 0.0), None),
        30.0,
        "alpha ramped",
    )
    assert settled_state.alpha == pytest.approx((0.25, 0.0, 0.75), abs=1e-3)
    t2 = next(x for x in w.latest().turbines if x.turbine_id == "T2")
    assert not t2.online and t2.p_gen_w < 0.05 * MW  # tripped, as the flow measures it
    loss = w.states_between(t_kill, t_back)
    # at most its whole share, at once, while the others ramp up (their up rate); never more
    assert _max_abs_error_w(loss) < share_w + TRACKING_BOUND_W, (_max_abs_error_w(loss), share_w)
    assert all(s.total_power_w <= s.reference_w + TRACKING_BOUND_W for s in loss)
    figure(
        "agent SIGKILL (its turbine trips)",
        detection_s=detection_s,
        plant_offline_s=t_plant - t_kill,
        turbine_stopped_s=t_gone - t_kill,
        back_within_bound_s=recovery_s,
        max_error_mw=_max_abs_error_w(loss) / MW,
    )

    t_start = time.monotonic()
    farm.start(AGENT["T2"])
    t_join, _ = w.state_after(t_start, lambda s: s.offline_turbines == (), 30.0, "T2 rejoined")
    first = w.wait(
        lambda: next((s for t, s in w.statuses if t >= t_start and s.turbine_id == "T2"), None),
        5.0,
        "T2's first status",
    )
    # Before any demand the new agent asks for its present power ("initial"); the farm
    # controller asks an offline turbine for its present power too, and that demand may reach
    # the agent before its first reading ("hold", or "farm" if it is of the reading's tick).
    # Either way: no jump.
    assert first.demand_source in ("initial", "hold", "farm")
    assert first.p_dem_w == pytest.approx(
        max(first.p_gen_w, 0.0), abs=0.2 * MW
    )  # its present power
    t_done = w.settled(t_join + 12.0, 60.0, what="the farm settled after the rejoin")
    rejoin = w.states_between(t_join, t_done)
    assert _max_abs_error_w(rejoin) < 2 * TRACKING_BOUND_W  # no power jump while it spins up
    assert w.latest().alpha == pytest.approx((1 / 6, 1 / 3, 1 / 2), abs=1e-3)
    figure(
        "agent restarted (from a stop)",
        rejoin_s=t_join - t_start,
        max_error_mw=_max_abs_error_w(rejoin) / MW,
    )


def test_agent_frozen_its_stale_status_is_dropped_and_it_comes_back(farm) -> None:
    w = farm.watcher
    w.whole_and_settled()
    share_w = next(x for x in w.latest().turbines if x.turbine_id == "T3").p_gen_w
    t_stop = farm.signal(AGENT["T3"], signal.SIGSTOP)  # frozen: no status, no keep-alive
    try:
        t_detect, state = w.state_after(
            t_stop, lambda s: "T3" in s.offline_turbines, 10.0, "T3 offline"
        )
        t_token, _ = w.state_after(
            t_stop, lambda s: "T3" not in s.live_turbines, 10.0, "T3's token dropped"
        )
        # its power: the flow's reading of it (its samples stopped: as last heard; its token
        # gone: tripped)
        _, measured = w.state_after(
            t_stop,
            lambda s: "T3" in s.offline_turbines and s.measurement_complete,
            10.0,
            "T3 offline and measured",
        )
        t3 = next(x for x in measured.turbines if x.turbine_id == "T3")
        assert not t3.online
        time.sleep(1.0)
    finally:
        t_cont = farm.signal(AGENT["T3"], signal.SIGCONT)
    assert t_detect - t_stop < STATUS_MAX_AGE_S + 1.0
    assert t_token - t_stop < LEASE_MS / 1000 + 1.5
    t_join, _ = w.state_after(t_cont, lambda s: s.offline_turbines == (), 20.0, "T3 back")
    t_done = w.settled(t_join, 40.0)
    # its process is its turbine: frozen, its token gone, the turbine trips (as a killed one)
    # and starts again on SIGCONT: at most its share is missing while the others ramp up
    during = w.states_between(t_stop, t_done)
    assert _max_abs_error_w(during) < share_w + TRACKING_BOUND_W, (
        _max_abs_error_w(during),
        share_w,
    )
    # the export at the PCC (the meter) stays within the operator's limit; the claims do not
    # quite: resumed, the agent claims its power of before the freeze until the flow's start
    # message (its turbine tripped) reaches it, and the PCC check alarms on that
    over = [(s.tick, s.pcc_power_w - s.reference_w) for s in during if s.pcc_power_w is not None]
    assert len(over) > 0.9 * len(during)
    # (within this test's tolerance of before, twice the tracking bound: the turbine that
    # comes back takes its share from the others at the law's redistribution rate)
    assert max(x for _, x in over) <= 2 * TRACKING_BOUND_W, max(over, key=lambda x: x[1])
    figure(
        "agent frozen (SIGSTOP, stale status)",
        offline_s=t_detect - t_stop,
        token_lost_s=t_token - t_stop,
        rejoin_after_sigcont_s=t_join - t_cont,
    )


def test_farm_controller_killed_agents_hold_and_it_resumes_without_a_jump(farm) -> None:
    w = farm.watcher
    w.whole_and_settled()
    last_state = w.latest()
    t_kill = farm.kill(FC)
    with w.lock:
        last = {d.turbine_id: d for _, d in w.demands}
    # every demand carries the turbine's limit, and the limits add up to the reference
    assert all(d.limit_w is not None for d in last.values())
    assert sum(d.limit_w for d in last.values()) == pytest.approx(REFERENCE_W, abs=1e3)
    # the agents hold the last demand, then (after 2 s) the fallback "last": the same demand,
    # never above the turbine's last limit
    t_fallback, held = w.wait(
        lambda: next(
            ((t, s) for t, s in w.statuses if t >= t_kill and s.demand_source == "fallback-last"),
            None,
        ),
        10.0,
        "fallback",
    )
    assert DEMAND_HOLD_S - 0.3 < t_fallback - t_kill < DEMAND_HOLD_S + 1.0
    limited = last[held.turbine_id]
    assert held.p_dem_w == pytest.approx(min(limited.p_dem_w, limited.limit_w))
    time.sleep(1.0)
    with w.lock:
        readings = w.readings_by_tick
        ticks = sorted(k for k in readings if len(readings[k]) == 3)[-20:]
        powers = [sum(r.generator_power_w for r in readings[k].values()) for k in ticks]
    # within the limit, and still delivering: a saturated turbine is held to its limit (about
    # what it made when the controller went), so a gust no longer lifts it to make up a lull
    # elsewhere
    assert max(powers) < REFERENCE_W + TRACKING_BOUND_W, powers
    assert min(powers) > REFERENCE_W - 2 * TRACKING_BOUND_W, powers

    # what each agent applies just before the restart: its fallback, min(p_dem, limit)
    with w.lock:
        applied = {
            s.turbine_id: s.p_dem_w for _, s in w.statuses if s.demand_source == "fallback-last"
        }
    assert set(applied) == set(TURBINES), applied
    t_start = time.monotonic()
    farm.start(FC)
    t_first, first = w.state_after(t_start, lambda s: True, 30.0, "the new controller's state")
    assert abs(first.total_power_w - last_state.total_power_w) < TRACKING_BOUND_W, (
        first.live_turbines,
        first.offline_turbines,
        first.measurement_complete,
        [(x.turbine_id, x.online, x.p_gen_w) for x in first.turbines],
    )

    def first_new_demands():
        found: dict[str, float] = {}
        for t, d in w.demands:
            if t >= t_start:
                found.setdefault(d.turbine_id, d.p_dem_w)
        return found if len(found) == 3 else None

    new_demands = w.wait(first_new_demands, 5.0, "new demands")
    for t in TURBINES:  # resumed from the demands the agents apply, not from the feed-forward
        assert new_demands[t] == pytest.approx(applied[t], abs=0.1 * MW), (t, new_demands, applied)
    t_done = w.settled(t_first, 30.0)
    assert _max_abs_error_w(w.states_between(t_first, t_done + 2.0)) < TRACKING_BOUND_W
    figure(
        "farm controller SIGKILL and restart",
        agents_fallback_after_s=t_fallback - t_kill,
        resumed_after_start_s=t_first - t_start,
        first_state_power_change_mw=abs(first.total_power_w - last_state.total_power_w) / MW,
    )


def test_one_message_with_a_huge_tick_latches_nothing(farm) -> None:
    """Well-formed messages of a tick far in the future on the control keys (a feathering
    command for T1, a zero demand for T2, a 9 MW status of T3, a clock tick): each service
    rejects them (its clock is the plant's) and the farm goes on tracking."""
    w = farm.watcher
    w.whole_and_settled()
    far = 10**9
    config = zenoh_config("client", [farm.endpoint], connect_timeout_ms=10_000, lease_ms=LEASE_MS)
    with Bus(config, farm.farm_id) as intruder:
        common = {"farm_id": farm.farm_id, "tick": far, "time_s": far * 0.1}
        forged = [
            RotorWind(  # a start for T1 feathered, with no torque, a billion ticks on
                **common,
                turbine_id="T1",
                rotor_wind_speed_m_s=(0.0,) * 21,
                rotor_speed_rad_s=0.0,
                pitch_deg=90.0,
                generator_torque_n_m=0.0,
            ),
            TurbineDemand(**common, turbine_id="T2", p_dem_w=0.0),
            next(
                m
                for m in example_messages(farm.farm_id, "T3", tick=far)
                if isinstance(m, TurbineStatus)
            ).model_copy(update={"p_gen_w": 9 * MW}),
            ClockTick(**common, dt_s=0.1, clock="realtime"),
        ]
        time.sleep(0.5)  # the publishers' declarations reach the router
        t_forged = time.monotonic()
        for message in forged:
            intruder.publish(message)
    time.sleep(5.0)
    after = w.states_between(t_forged, 1e12)
    assert after and max(s.tick for s in after) < 10**6  # farm time is the plant's
    assert _max_abs_error_w(after) < TRACKING_BOUND_W  # still tracking, T1 not feathered
    with w.lock:
        before = [s for t, s in w.statuses if t < t_forged and s.turbine_id == "T2"]
        t2 = [s for t, s in w.statuses if t >= t_forged + 1.0 and s.turbine_id == "T2"]
    # T2 is not latched to the forged zero: it keeps the farm's demand, at least half of what
    # it was asked before (its share may still be settling: a fixed 0.5 MW was a race with
    # the start-up's share convergence on a loaded machine)
    assert before and before[-1].p_dem_w > 0.1 * MW
    assert t2 and all(
        s.demand_source == "farm" and s.p_dem_w > 0.5 * before[-1].p_dem_w for s in t2
    )


def test_router_restart_every_service_reconnects_by_itself(farm) -> None:
    w = farm.watcher
    w.whole_and_settled()
    pids = {name: p.pid for name, p in farm.children.items()}
    t_kill = time.monotonic()
    farm.router.process.kill()
    farm.router.process.wait(5.0)
    farm.start_router()  # a new router process on the same port
    t_up = time.monotonic()
    t_first, _ = w.state_after(t_up, lambda s: True, 20.0, "a state through the new router")
    t_back = w.settled(t_first, 30.0, what="tracking again")
    assert t_back - t_kill < 15.0
    for name, process in farm.children.items():
        assert process.poll() is None, f"{name} exited with {process.poll()}"
        assert process.pid == pids[name]  # nobody was restarted
    assert w.latest().offline_turbines == ()
    figure(
        "router killed and restarted",
        router_down_s=t_up - t_kill,
        first_state_after_restart_s=t_first - t_up,
        back_within_bound_s=t_back - t_kill,
    )


def test_tso_silent_then_the_fallback_and_a_restart_keeps_the_last_reference(farm) -> None:
    w = farm.watcher
    w.whole_and_settled()
    # the farm controller with a 3 s silence and the default setpoint 4 MW (a bumpless restart)
    options = ("--tso-silence-s", "3", "--tso-fallback", "default", "--tso-default-power-w", "4e6")
    farm.kill(FC)
    farm.start(FC, *options)
    beating = threading.Event()
    beating.set()
    done = threading.Event()
    config = zenoh_config("client", [farm.endpoint], connect_timeout_ms=10_000, lease_ms=LEASE_MS)
    with Bus(config, farm.farm_id) as tso:

        def heartbeat() -> None:
            while not done.is_set():
                if beating.is_set():
                    tso.publish(
                        TsoHeartbeat(farm_id=farm.farm_id, tick=0, time_s=0.0, source="test")
                    )
                done.wait(0.5)

        thread = threading.Thread(target=heartbeat, daemon=True)
        thread.start()
        try:
            t0 = time.monotonic()
            w.state_after(t0, lambda s: s.tso_link == "ok", 20.0, "contact")
            command = SetpointCommand(
                farm_id=farm.farm_id,
                tick=0,
                time_s=0.0,
                command_id="faults01",
                function="absolute",
                power_w=3.5e6,
            )
            deadline = time.monotonic() + 10.0
            while not any("faults01" in s.applied_command_ids for s in w.states_between(t0, 1e12)):
                assert time.monotonic() < deadline, "setpoint never applied"
                tso.publish(command)
                time.sleep(0.3)
            w.settled(time.monotonic(), 30.0, what="tracking 3.5 MW")
            assert w.latest().reference_w == 3.5e6 and w.latest().reference_source == "absolute"

            beating.clear()  # the operator goes silent
            t_silent = time.monotonic()
            t_fb, fb = w.state_after(
                t_silent, lambda s: s.tso_link == "fallback-default", 10.0, "the fallback"
            )
            before = w.states_between(t_silent, t_fb - 0.3)
            assert before and all(s.reference_w == 3.5e6 for s in before)  # kept until the timeout
            assert fb.reference_w == 4e6 and fb.reference_source == "fallback"
            assert 2.5 < t_fb - t_silent < 3.0 + 2.0
            beating.set()
            w.state_after(
                time.monotonic(),
                lambda s: s.tso_link == "ok" and s.reference_w == 3.5e6,
                10.0,
                "contact again",
            )

            # a restart keeps the last valid reference (the state file), not the scenario's
            farm.kill(FC)
            t_start = time.monotonic()
            process = farm.start(FC, *options)
            restored = farm.reader(FC).wait_for_event("state_restored", 5.0)
            assert restored["reference_w"] == 3.5e6
            _, first = w.state_after(t_start, lambda s: True, 20.0, "the restarted controller")
            assert first.reference_w == 3.5e6 and first.reference_source == "absolute"
            assert "faults01" in first.applied_command_ids
            figure(
                "TSO silent (3 s timeout, default 4 MW)",
                fallback_after_s=t_fb - t_silent,
                restart_reference_mw=first.reference_w / MW,
            )

            # a corrupt state file: refused, reported; the controller starts curtailed (from
            # zero, rising at the release gradient: 50 kW/s of the 30 MW farm)
            farm.kill(FC)
            farm.state_file.write_bytes(b"\x00{not json")
            t_start = time.monotonic()
            process = farm.start(FC, *options)
            refused = farm.reader(FC).wait_for_event("state_file_refused", 5.0)
            assert "not a JSON" in refused["reason"]
            _, first = w.state_after(t_start, lambda s: True, 20.0, "a controller despite the file")
            assert first.reference_w <= 0.1e6 and process.poll() is None
            assert first.reference_source == "release"
        finally:
            done.set()
            thread.join(5.0)
            # the farm controller as the fixture started it (its options, the scenario's
            # reference: no state file), whatever test runs next
            farm.kill(FC)
            farm.state_file.unlink(missing_ok=True)
            farm.start(FC)
