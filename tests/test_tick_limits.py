"""One well-formed message with a huge tick must not latch a service on a time that never
comes: the agent's demand in force, the farm supervisor's clock and statuses, and the span a
late tick integrates over. Each test failed before the check it covers."""

from __future__ import annotations

import numpy as np

from windfarm_apc.base.protocol import MAX_TICKS_AHEAD, TurbineStatus
from windfarm_apc.base.quantities import MW
from windfarm_apc_services.farm_controller.core import FarmController, FarmControllerParams
from windfarm_apc_services.farm_controller.supervisor import MAX_SPAN_TICKS, FarmSupervisor
from windfarm_apc_services.turbine_agent.demand import DemandInForce

IDS = ("T1", "T2", "T3")
DT = 0.1


def test_a_demand_far_ahead_is_rejected_and_the_real_ones_still_apply():
    demand = DemandInForce(hold_s=2.0, fallback="last", cap_w=1 * MW, start_w=2 * MW, start_s=0.0)
    assert demand.take(100, 3 * MW, 10.0, clock_tick=100)
    assert not demand.take(10**9, 9 * MW, 10.05, clock_tick=100)  # a forged tick
    assert demand.ahead == 1
    assert demand.take(101, 4 * MW, 10.1, clock_tick=101)  # the next real one is not "late"
    assert demand.for_reading(101, 4 * MW, 10.1) == (4 * MW, "farm")
    assert demand.take(101 + MAX_TICKS_AHEAD, 4 * MW, 10.2, clock_tick=101)  # within the margin


def _status(tick, turbine_id, p_gen_w=1.5 * MW):
    return TurbineStatus(
        farm_id="f",
        tick=tick,
        time_s=tick * DT,
        turbine_id=turbine_id,
        p_gen_w=p_gen_w,
        saturated=turbine_id == "T3",
        mode="tracking",
        p_dem_w=p_gen_w,
        available_power_w=5 * MW,
        pitch_deg=0.0,
        rotor_speed_rad_s=0.8,
        rotor_speed_reference_rad_s=0.8,
        demand_source="farm",
    )


def _supervisor(law="closed_loop") -> FarmSupervisor:
    farm = FarmController(FarmControllerParams(n_turbines=3, dt_s=DT, law=law))
    return FarmSupervisor("f", IDS, DT, farm, np.full(10, 6 * MW))


def test_a_status_or_a_clock_tick_far_ahead_does_not_move_farm_time():
    core = _supervisor()
    live = frozenset(IDS)
    core.take_clock(10, live)
    for t in IDS[:-1]:  # the first step waits for the whole farm's statuses (or a status age)
        assert core.take_status(_status(10, t), live) == []
    # the last one completes it: the first step, tick 10, before the next clock
    assert [s.tick for s in core.take_status(_status(10, IDS[-1]), live)] == [10]
    assert core.take_clock(11, live) == [] and core.last_stepped == 10
    forged = _status(10**6, "T1")
    assert core.take_status(forged, live) == []
    assert core.take_clock(10**6, live) == []  # one tick far ahead: no clock of this farm
    assert core.counters.ticks_ahead_rejected == 2
    assert core.latest_status.get("T1") is None or core.latest_status["T1"].tick < 10**6
    # the farm goes on with the plant's ticks
    steps = [s for t in IDS for s in core.take_status(_status(11, t), live)]
    assert [s.tick for s in steps] == [11]
    # ticks lost for a while (a router restart): the clock jumps, and the next tick confirms it
    assert core.take_clock(40, live) == []
    assert [s.tick for s in core.take_clock(41, live)] == [40]


def test_a_late_plant_clock_is_no_restart_and_a_clock_back_to_0_is(caplog):
    """In real time the farm steps on the agents' statuses: a plant whose loop ran late sends
    its clock a few ticks behind the ticks stepped. Taken as a restart, every tick was
    forgotten (1.5 s of misses for 100 agents at N = 100); it steps nothing and forgets
    nothing. A clock back to 0 from tick 100 is a restart."""
    core = _supervisor()
    live = frozenset(IDS)
    core.take_clock(10, live)
    steps = [s for t in IDS for s in core.take_status(_status(10, t), live)]
    assert [s.tick for s in steps] == [10] and core.take_clock(11, live) == []
    with caplog.at_level("WARNING", logger="farm_controller"):
        for tick in range(11, 101):
            steps = [s for t in IDS for s in core.take_status(_status(tick, t), live)]
            assert [s.tick for s in steps] == [tick]
            if tick >= 13:  # the plant's clock (11 last) 2 ticks behind the ticks stepped
                assert core.take_clock(tick - 2, live) == []
            assert core.last_stepped == tick and core.latest_status["T1"].tick == tick
    assert "restarted" not in caplog.text
    with caplog.at_level("WARNING", logger="farm_controller"):
        assert core.take_clock(0, live) == []
    assert "the clock went back to tick 0: the plant restarted" in caplog.text
    assert core.last_stepped == -1 and core.latest_status == {}


def test_a_tick_after_a_stall_integrates_over_at_most_the_span_limit():
    core = _supervisor()
    live = frozenset(IDS)
    core.take_clock(0, live)
    got = {t: _status(1, t) for t in IDS}
    core.step(1, got, live)
    u_before = core.farm.integrator_w
    got = {t: _status(11, t) for t in IDS}
    step = core.step(11, got, live)  # ten ticks later (the controller stalled for 1 s)
    error_w = 6 * MW - 3 * 1.5 * MW
    k_i = 1.0 / (3 * DT)
    assert step.law.integrator_w - u_before == np.float64(k_i * error_w * MAX_SPAN_TICKS * DT)


def test_the_first_step_waits_for_every_live_turbines_status_at_most_a_status_age():
    """Each agent sends its status on its own turbine's schedule: a (re)started farm
    controller's first clock can come before some of them, and its first step would take
    those turbines as making nothing."""
    core = _supervisor()
    live = frozenset(IDS)
    core.take_clock(10, live)
    for t in IDS[:2]:
        core.take_status(_status(10, t), live)
    assert core.take_clock(11, live) == []  # T3's status of tick 10 is not in
    steps = [s for t in IDS for s in core.take_status(_status(11, t), live)]
    assert [s.tick for s in steps] == [11]  # the whole farm's of tick 11: stepped at once
    assert core.take_clock(12, live) == []
    # a live turbine that never reports holds the first step back a status age, no longer
    core = _supervisor()
    core.take_clock(0, live)
    tick, steps = 0, []
    while not steps:
        tick += 1
        for t in IDS[:2]:
            core.take_status(_status(tick - 1, t), live)
        steps = core.take_clock(tick, live)
        assert tick <= core.max_age_ticks + 2
    assert tick > core.max_age_ticks


def test_statuses_before_the_first_clock_count_for_the_first_step():
    """Each agent starts on the flow's start message: its status of tick 0 may come before
    the plant's first clock; it is kept (the last few per turbine) and judged at that clock."""
    core = _supervisor()
    live = frozenset(IDS)
    for t in IDS:
        assert core.take_status(_status(0, t), live) == []
    assert core.take_status(_status(10**6, "T1"), live) == []  # forged: refused at the clock
    steps = core.take_clock(0, live)  # the kept statuses complete tick 0 at once
    assert [s.tick for s in steps] == [0]
    assert core.counters.ticks_ahead_rejected == 1
    steps = [s for t in IDS for s in core.take_status(_status(1, t), live)]
    assert [s.tick for s in steps] == [1] and core.take_clock(1, live) == []
