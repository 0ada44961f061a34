"""Scripted faults (a scenario's ``events:``): in process they do what the real-time farm does
with the same fault, and a lockstep run through Zenoh gives the in-process trace value for
value."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_same_trace

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.events import ScriptedEvents
from windfarm_apc.base.lost_agents import LOST_AGENT_HOLD_S
from windfarm_apc.base.scenario import load_scenario, parse_scenario
from windfarm_apc.base.trace import sort_trace
from windfarm_apc.tools.networked import run_networked
from windfarm_apc.tools.simulator import run_in_process


def _turbine(table, turbine_id: str) -> dict[str, np.ndarray]:
    rows = sort_trace(table).to_pandas()
    rows = rows[rows["turbine_id"] == turbine_id]
    return {c: rows[c].to_numpy() for c in rows.columns}


def test_scripted_faults_in_process_lose_an_agent_freeze_a_status_and_take_a_setpoint() -> None:
    scenario = load_scenario("scripted-faults")
    run = run_in_process(scenario)
    t2 = _turbine(run.trace, "T2")
    farm = _turbine(run.trace, "farm")
    time_s = farm["time_s"]
    lost = (time_s >= 20.0) & (time_s < 35.0)
    assert set(t2["mode"][lost]) == {"offline"}
    assert "offline" not in set(t2["mode"][~lost])
    # the plant holds T2's last commands for the hold time (its torque the one it had when its
    # agent went), then T2's local controller keeps the power it made then, never more
    first = np.searchsorted(time_s, 20.0) + 1
    before = t2["generator_torque_n_m"][first]
    holding = lost & (time_s < 20.0 + LOST_AGENT_HOLD_S)
    assert np.all(np.abs(t2["generator_torque_n_m"][holding][1:] - before) < 1e-6)
    local = lost & (time_s >= 20.0 + LOST_AGENT_HOLD_S + 0.2)
    assert np.any(np.abs(t2["generator_torque_n_m"][local] - before) > 1.0)  # closed loop
    assert t2["p_gen_w"][local].max() <= t2["p_gen_w"][first] + 0.005 * dtu10mw.RATED_POWER_W
    # the others carry the farm meanwhile: within 0.3 MW of 9 MW by 10 s after the loss
    error_mw = np.abs(farm["p_gen_w"] - farm["reference_w"]) / 1e6
    assert error_mw[(time_s >= 30.0) & (time_s < 35.0)].max() < 0.3
    # T1's statuses frozen for 3 s: offline once they are older than 1 s, back after
    t1 = _turbine(run.trace, "T1")
    assert "offline" not in set(t1["mode"])  # its agent runs: its own mode is in the trace
    # the setpoint reaches the farm at 55 s and the farm follows it
    assert np.all(farm["reference_w"][time_s < 55.0] == 9e6)
    assert np.all(farm["reference_w"][time_s >= 55.0] == 7e6)
    # T3's link cut: offline while cut (the trace has no status of it), the farm kept on 7 MW
    t3 = _turbine(run.trace, "T3")
    cut = (time_s >= 60.0) & (time_s < 64.0)
    assert set(t3["mode"][cut]) == {"offline"} and "offline" not in set(t3["mode"][time_s >= 64.0])
    assert error_mw[time_s >= 62.0].max() < 0.15


def test_the_farm_state_shows_the_scripted_faults() -> None:
    """The farm controller's core, stepped in process: T2 offline while its agent is lost, T1
    offline once its frozen status is older than its age limit, the setpoint applied."""
    scenario = load_scenario("scripted-faults").with_overrides(duration_s=70.0)
    events = ScriptedEvents(scenario)
    dt_s = scenario.plant.dt_s
    assert events.live(scenario.turbine_ids, int(25.0 / dt_s)) == {"T1", "T3"}
    # a cut link's token lives on for its lease, its agent is cut off at once
    assert events.agent_lost("T3", int(60.5 / dt_s)) and events.token_alive("T3", int(60.5 / dt_s))
    assert not events.token_alive("T3", int(62.0 / dt_s))
    assert events.agent_back("T2", int(35.0 / dt_s))
    assert not events.status_reaches_farm("T1", int(46.0 / dt_s))
    assert [c.power_w for c in events.commands(int(55.0 / dt_s))] == [7e6]


@pytest.mark.parametrize(
    ("event", "message"),
    [
        ({"kind": "agent_lost", "turbine": "T9", "at_s": 1.0}, "no turbine 'T9'"),
        ({"kind": "agent_lost", "turbine": "T1", "at_s": 5.0, "until_s": 2.0}, "must be after"),
        ({"kind": "status_frozen", "turbine": "T1", "at_s": 500.0}, "not before the end"),
        ({"kind": "setpoint", "at_s": 1.0, "function": "absolute"}, "power_mw is required"),
        ({"kind": "setpoint", "at_s": 1.0, "power_mw": -1.0}, "power_mw"),
        ({"kind": "meteor", "at_s": 1.0}, "events.0"),
    ],
)
def test_a_bad_event_is_refused_naming_it(event, message) -> None:
    data = load_scenario("scripted-faults").model_dump()
    data["events"] = [event]
    with pytest.raises(ValueError, match=message):
        parse_scenario(data, "test")


@pytest.mark.usefixtures("no_leftover_children")
def test_scripted_faults_lockstep_through_zenoh_gives_the_in_process_trace() -> None:
    scenario = load_scenario("scripted-faults")
    local = run_in_process(scenario)
    remote = run_networked(scenario)
    assert_same_trace(local, remote, scenario)
    assert remote.summary["rms_error_mw"] == local.summary["rms_error_mw"]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_default_law_rejoins_a_lost_agent_without_a_swing(seed) -> None:
    """T2's agent lost for 30 s (its turbine held by the plant) and back as a fresh agent: the
    farm stays within the grid code's 0.5 % of installed capacity (0.15 MW) throughout."""
    data = load_scenario("scripted-faults").model_dump(mode="json")
    data.update(seed=seed, duration_s=100.0)
    data["reference"] = {"kind": "constant", "power_mw": 4.5}
    data["events"] = [{"kind": "agent_lost", "turbine": "T2", "at_s": 40.0, "until_s": 70.0}]
    farm = _turbine(run_in_process(parse_scenario(data)).trace, "farm")
    time_s = farm["time_s"]
    error_mw = np.abs(farm["p_gen_w"] - farm["reference_w"]) / 1e6
    assert error_mw[time_s >= 30.0].max() < 0.15
