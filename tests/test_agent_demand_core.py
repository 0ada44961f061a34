"""Unit tests of the turbine agent's demand in force (``windfarm_apc_services.turbine_agent.demand``).

Explicit times, no clock: the bumpless demand before the first one, the farm controller's
demand, held, then each fallback; a demand ending a fallback; late demands; reset and restart.
"""

from __future__ import annotations

import pytest

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.scenario import load_scenario
from windfarm_apc_services.turbine_agent import node as agent_node
from windfarm_apc_services.turbine_agent.demand import DemandEvent, DemandInForce
from windfarm_apc_services.turbine_agent.node import TurbineAgent

T0 = 1000.0  # the agent's start on some monotonic clock
HOLD_S = 2.0
CAP_W = 1.5e6
START_W = 2.5e6  # the feed-forward share at tick 0
LIMIT_W = 2.4e6  # the turbine's share of the farm's reference, sent with a demand


def demand_in_force(fallback: str = "last", **overrides) -> DemandInForce:
    options = dict(hold_s=HOLD_S, fallback=fallback, cap_w=CAP_W, start_w=START_W, start_s=T0)
    return DemandInForce(**{**options, **overrides})


# ---------------------------------------------------------------------------- before any demand


def test_before_any_demand_a_bumpless_one() -> None:
    demand = demand_in_force()
    # a farm starting: the turbine stays where it is until the farm's first demand (sent its
    # feed-forward share at once, a turbine making 9 MW would pitch for a tick or two)
    assert demand.for_reading(0, 9e6, T0) == (9e6, "initial")
    joining = demand_in_force()
    assert joining.for_reading(40, 1.3e6, T0) == (1.3e6, "initial")  # its present power
    # fixed on the first reading: the turbine's power moving does not move it
    assert joining.for_reading(41, 1.7e6, T0 + 0.1) == (1.3e6, "initial")
    # a turbine motoring (negative power) asks for zero, not less
    assert demand_in_force().for_reading(7, -2e4, T0) == (0.0, "initial")


def test_the_feed_forward_share_of_the_agent_at_tick_0() -> None:
    # what the node passes as start_w: the turbine's share of the reference at tick 0
    scenario = load_scenario("study-realtime")
    agent = TurbineAgent(scenario, scenario.farm_id, "T2")
    assert agent.initial_demand_w() == pytest.approx(9e6 / 3)  # alpha 1/3 of 9 MW


@pytest.mark.parametrize("scenario_name", ["study-realtime", "pjm-rega"])
def test_the_initial_demand_is_computed_once_whatever_the_run(
    scenario_name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The lockstep loop asks it every tick: building the reference series each time (for
    # pjm-rega, parsing the regulation signal's CSV) made a tick's cost grow with the run.
    scenario = load_scenario(scenario_name)
    calls = []
    real = agent_node.reference_series_w

    def counted(scenario):
        calls.append(1)
        return real(scenario)

    monkeypatch.setattr(agent_node, "reference_series_w", counted)
    agent = TurbineAgent(scenario, scenario.farm_id, "T1")
    first = agent.initial_demand_w()
    assert all(agent.initial_demand_w() == first for _ in range(1000))
    assert len(calls) == 1
    reference = real(scenario)
    assert first == pytest.approx(float(agent_node.initial_demands_w(scenario, reference[0])[0]))


def test_the_silence_counts_from_the_start() -> None:
    demand = demand_in_force("cap")
    assert demand.for_reading(5, 2e6, T0 + HOLD_S) == (2e6, "initial")  # exactly the hold time
    assert demand.for_reading(6, 2e6, T0 + HOLD_S + 0.01) == (CAP_W, "fallback-cap")
    assert demand.fallbacks == 1 and demand.in_fallback


# ---------------------------------------------------------------------------- hold and fallback


@pytest.mark.parametrize(
    ("fallback", "after_w", "source"),
    [
        ("last", 2.0e6, "fallback-last"),
        ("cap", CAP_W, "fallback-cap"),
        ("greedy", LIMIT_W, "fallback-greedy"),  # what the wind gives, up to the limit
    ],
)
def test_the_last_demand_is_held_then_the_fallback(fallback, after_w, source) -> None:
    demand = demand_in_force(fallback)
    assert demand.for_reading(10, 1.3e6, T0) == (1.3e6, "initial")
    assert demand.take(11, 2e6, T0 + 0.5, limit_w=LIMIT_W)
    assert demand.for_reading(11, 1.3e6, T0 + 0.55) == (2e6, "farm")
    assert demand.for_reading(12, 1.3e6, T0 + 0.65) == (2e6, "hold")  # an older tick's demand
    assert demand.for_reading(30, 1.9e6, T0 + 0.5 + HOLD_S) == (2e6, "hold")  # the hold's end
    assert not demand.in_fallback and demand.pop_events() == []
    late_s = T0 + 0.5 + HOLD_S + 0.01
    assert demand.for_reading(31, 1.9e6, late_s) == (after_w, source)
    assert demand.for_reading(32, 1.9e6, late_s + 3.0) == (after_w, source)  # and it stays
    assert demand.fallbacks == 1 and demand.in_fallback  # entered once
    assert demand.pop_events() == [DemandEvent("fallback", late_s, 2e6)]
    assert demand.pop_events() == []


@pytest.mark.parametrize("fallback", ["last", "cap", "greedy"])
def test_a_farm_start_holds_the_turbine_and_its_share_is_the_limit(fallback) -> None:
    demand = demand_in_force(fallback, cap_w=dtu10mw.RATED_POWER_W)
    assert demand.for_reading(0, 5.2e6, T0) == (5.2e6, "initial")
    assert demand.for_reading(1, 5.1e6, T0 + 0.1) == (5.2e6, "initial")
    # no farm controller after all: the fallback keeps to the feed-forward share at tick 0
    assert demand.for_reading(30, 5.1e6, T0 + HOLD_S + 0.1) == (START_W, "fallback-" + fallback)
    demand.reset(T0 + 10.0)  # the link was down: a mid-run start, no farm-start limit
    assert demand.for_reading(200, 4e6, T0 + 10.0 + HOLD_S + 0.1)[0] == 4e6


@pytest.mark.parametrize("fallback", ["last", "cap", "greedy"])
def test_no_fallback_exceeds_the_last_limit_in_force(fallback) -> None:
    demand = demand_in_force(fallback, cap_w=dtu10mw.RATED_POWER_W)
    # before any demand the initial one is the limit: greedy does not go to rated power
    assert demand.for_reading(10, 1.3e6, T0 + HOLD_S + 1.0)[0] == 1.3e6
    demand.take(11, 6e6, T0 + 3.5, limit_w=2.2e6)  # a demand above the turbine's share
    demand.take(12, 5e6, T0 + 3.6)  # a demand without a limit: the last one stays
    p_dem_w, source = demand.for_reading(13, 2e6, T0 + 3.6 + HOLD_S + 0.1)
    assert (p_dem_w, source) == (2.2e6, "fallback-" + fallback)
    demand.take(14, 1e6, T0 + 10.0, limit_w=0.5e6)
    assert demand.for_reading(15, 1e6, T0 + 10.0 + HOLD_S + 0.1)[0] == 0.5e6
    demand.reset(T0 + 20.0)  # the link was down: the limit is forgotten with the demand
    assert demand.limit_w is None


def test_cap_never_raises_a_demand_below_the_cap() -> None:
    demand = demand_in_force("cap")
    demand.take(3, 1e6, T0)
    assert demand.for_reading(50, 2e6, T0 + HOLD_S + 1.0) == (1e6, "fallback-cap")


def test_a_demand_ends_the_fallback_and_the_next_silence_is_a_new_one() -> None:
    demand = demand_in_force("greedy")
    demand.take(1, 2e6, T0, limit_w=3e6)
    assert demand.for_reading(40, 2e6, T0 + 3.0)[1] == "fallback-greedy"
    demand.pop_events()
    assert demand.take(41, 1.8e6, T0 + 3.05)
    assert not demand.in_fallback
    assert demand.pop_events() == [DemandEvent("fallback-over", T0 + 3.05, 1.8e6)]
    assert demand.for_reading(41, 2e6, T0 + 3.1) == (1.8e6, "farm")
    # a demand without a fallback before it is no event
    demand.take(42, 1.7e6, T0 + 3.2)
    assert demand.pop_events() == []
    # the hold time counts from the last demand received
    assert demand.for_reading(50, 2e6, T0 + 3.2 + HOLD_S) == (1.7e6, "hold")
    assert demand.for_reading(51, 2e6, T0 + 3.3 + HOLD_S)[1] == "fallback-greedy"
    assert demand.fallbacks == 2


# ---------------------------------------------------------------------------- late, reset, restart


def test_a_late_demand_never_replaces_the_one_in_force() -> None:
    demand = demand_in_force()
    assert demand.take(33, 1.8e6, T0 + 1.0)
    assert not demand.take(20, 0.1e6, T0 + 1.1)
    assert (demand.p_dem_w, demand.tick, demand.late) == (1.8e6, 33, 1)
    assert demand.for_reading(33, 2e6, T0 + 1.2) == (1.8e6, "farm")
    # nor does it restart the hold time
    assert demand.for_reading(34, 2e6, T0 + 1.0 + HOLD_S + 0.01)[1] == "fallback-last"
    # the same tick again (a re-sent demand) is taken
    assert demand.take(33, 1.9e6, T0 + 3.5) and demand.late == 1
    assert demand.for_reading(33, 2e6, T0 + 3.5) == (1.9e6, "farm")


def test_after_a_plant_restart_the_next_demand_is_new_whatever_its_tick() -> None:
    demand = demand_in_force()
    demand.take(500, 2e6, T0)
    demand.forget_tick()
    assert demand.take(2, 1.2e6, T0 + 0.1) and demand.late == 0
    assert demand.for_reading(2, 1e6, T0 + 0.1) == (1.2e6, "farm")


def test_reset_forgets_the_demand_and_gives_the_hold_time_again() -> None:
    demand = demand_in_force()
    demand.take(10, 2e6, T0)
    assert demand.for_reading(60, 1.4e6, T0 + 5.0)[1] == "fallback-last"
    demand.reset(T0 + 6.0)  # the link was down
    assert not demand.in_fallback and demand.tick == -1
    assert demand.for_reading(80, 1.4e6, T0 + 6.1) == (1.4e6, "initial")  # bumpless again
    assert demand.for_reading(81, 1.6e6, T0 + 6.0 + HOLD_S) == (1.4e6, "initial")
    assert demand.for_reading(82, 1.6e6, T0 + 6.1 + HOLD_S) == (1.4e6, "fallback-last")
    assert demand.fallbacks == 2


def test_bad_arguments_name_the_field() -> None:
    with pytest.raises(ValueError, match="fallback"):
        demand_in_force("zero")
    with pytest.raises(ValueError, match="hold_s"):
        demand_in_force(hold_s=0.0)
    with pytest.raises(ValueError, match="cap_w"):
        demand_in_force(cap_w=float("nan"))


@pytest.mark.parametrize("scenario_name", ["study-realtime", "pjm-rega"])
def test_a_lockstep_tick_never_builds_the_runs_reference_again(scenario_name, monkeypatch) -> None:
    """The lockstep loop asks ``initial_demand_w`` every tick: it is the run's reference series
    (for pjm-rega, the PJM signal parsed from its CSV) once, so a tick's cost does not grow with
    the run's length or its reference kind (built per tick, pjm-rega's 2,700 s ran at 1.2x real
    time, the agents at 59 % CPU each)."""
    scenario = load_scenario(scenario_name)
    built = []

    def counted(s):
        built.append(s.name)
        return reference_series_w(s)

    reference_series_w = agent_node.reference_series_w
    monkeypatch.setattr(agent_node, "reference_series_w", counted)
    agent = TurbineAgent(scenario, scenario.farm_id, "T1")
    first_w = agent.initial_demand_w()
    for _ in range(1000):  # a thousand lockstep ticks: the series is not built again
        assert agent.initial_demand_w() == first_w
    assert len(built) == 1
