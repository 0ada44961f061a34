"""Grid-code functions of the farm controller: each function's arithmetic by hand, arbitration,
and validation."""

from __future__ import annotations

import math

import pytest

from windfarm_apc.base.grid_code import (
    AbsoluteConstraint,
    DeltaConstraint,
    FallbackSettings,
    FrequencyResponseSettings,
    GradientConstraint,
    PointSchedule,
    ReferenceManager,
    RegulationSchedule,
    StopCommand,
    mw_per_min_to_w_per_s,
)
from windfarm_apc.base.quantities import MW

CAPACITY_W = 30 * MW  # 3 x DTU 10 MW


def manager(**kwargs) -> ReferenceManager:
    return ReferenceManager(CAPACITY_W, **kwargs)


def limits(decision) -> dict[str, float]:
    return {s.source: s.limit_w for s in decision.active_sources}


# ---------------------------------------------------------------------------- baseline


def test_without_functions_the_installed_capacity_or_the_scenario_reference_is_in_force():
    m = manager()
    d = m.step(0.0, 0.1)
    assert (d.reference_w, d.winner) == (CAPACITY_W, "capacity")
    assert limits(d) == {"capacity": CAPACITY_W}
    d = m.step(0.1, 0.1, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner) == (10 * MW, "scenario")
    assert limits(d) == {"capacity": CAPACITY_W, "scenario": 10 * MW}
    d = m.step(0.2, 0.1, scenario_reference_w=45 * MW)  # above the installed capacity
    assert (d.reference_w, d.winner) == (CAPACITY_W, "capacity")


# ---------------------------------------------------------------------------- absolute


def test_absolute_constraint_replaces_the_scenario_reference_even_above_it():
    m = manager()
    m.apply(AbsoluteConstraint(power_w=20 * MW))
    d = m.step(0.0, 0.1, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner) == (20 * MW, "absolute")
    assert "scenario" not in limits(d)
    m.apply(AbsoluteConstraint(power_w=6 * MW))
    assert m.step(0.1, 0.1, scenario_reference_w=10 * MW).reference_w == 6 * MW
    m.clear("absolute")
    d = m.step(0.2, 0.1, scenario_reference_w=10 * MW)  # back at the release gradient
    assert (d.reference_w, d.winner) == (pytest.approx(6 * MW + 5e3), "release")
    assert d.lowest_limit_w == 10 * MW and "scenario" in limits(d)


def test_absolute_constraint_ramps_from_the_reference_in_force_at_its_rate():
    m = manager()
    m.step(0.0, 1.0, scenario_reference_w=20 * MW)
    # 6 MW/min = 0.1 MW/s; dt 1 s: 20 -> 19.9 -> 19.8 ... reaches 14 after 60 s, then holds
    m.apply(AbsoluteConstraint(power_w=14 * MW, ramp_w_per_s=mw_per_min_to_w_per_s(6.0)))
    seen = [m.step(float(k), 1.0, scenario_reference_w=20 * MW).reference_w for k in range(1, 71)]
    assert seen[0] == pytest.approx(19.9 * MW)
    assert seen[9] == pytest.approx(19.0 * MW)
    assert seen[59] == pytest.approx(14.0 * MW)
    assert seen[69] == 14 * MW
    # and up again at the same rate
    m.apply(AbsoluteConstraint(power_w=15 * MW, ramp_w_per_s=0.1 * MW))
    assert m.step(71.0, 1.0).reference_w == pytest.approx(14.1 * MW)
    assert m.step(72.0, 0.5).reference_w == pytest.approx(14.15 * MW)


def test_absolute_constraint_acts_between_its_start_and_end_times():
    m = manager()
    m.apply(AbsoluteConstraint(power_w=4 * MW, start_s=5.0, end_s=10.0))
    ref = {t: m.step(t, 1.0, scenario_reference_w=10 * MW).reference_w for t in range(0, 13)}
    assert [ref[t] / MW for t in range(0, 10)] == [10] * 5 + [4] * 5
    assert m.absolute is None  # expired: back at the release gradient, 50 kW/s
    assert [ref[t] / MW for t in range(10, 13)] == pytest.approx([4.05, 4.1, 4.15])


def test_a_constraint_without_start_starts_at_the_tick_that_sees_it():
    m = manager()
    m.step(3.0, 0.1)
    m.apply(AbsoluteConstraint(power_w=5 * MW, end_s=3.5))
    assert m.step(3.1, 0.1).reference_w == 5 * MW
    assert m.absolute.start_s == 3.1
    d = m.step(3.5, 0.1)  # its end: back towards the capacity at the release gradient
    assert (d.reference_w, d.winner, d.lowest_limit_w) == (5.005 * MW, "release", CAPACITY_W)
    # an end already in the past when it arrives: never acts (the release goes on)
    m.apply(AbsoluteConstraint(power_w=5 * MW, end_s=2.0))
    assert m.step(3.6, 0.1).reference_w == pytest.approx(5.01 * MW)
    assert m.absolute is None


# ---------------------------------------------------------------------------- schedules


def test_point_schedule_linear_and_hold():
    points = ((0.0, 10 * MW), (100.0, 20 * MW), (200.0, 5 * MW))
    linear = manager()
    linear.apply(PointSchedule(points, interpolation="linear", start_s=50.0))
    expected = {
        40.0: 30.0,
        50.0: 10.0,
        100.0: 15.0,
        150.0: 20.0,
        200.0: 12.5,
        250.0: 5.0,
        900.0: 5.0,
    }
    for t, mw in expected.items():
        d = linear.step(t, 0.1)
        assert d.reference_w == pytest.approx(mw * MW), t
    assert d.winner == "schedule"
    hold = manager()
    hold.apply(PointSchedule(points, interpolation="hold", start_s=50.0))
    expected = {50.0: 10.0, 100.0: 10.0, 149.9: 10.0, 150.0: 20.0, 249.9: 20.0, 250.0: 5.0}
    for t, mw in expected.items():
        assert hold.step(t, 0.1).reference_w == pytest.approx(mw * MW), t


def test_point_schedule_sets_no_limit_before_its_first_point():
    m = manager()
    m.apply(PointSchedule(((10.0, 8 * MW),), start_s=0.0))
    d = m.step(5.0, 0.1, scenario_reference_w=9 * MW)
    assert (d.reference_w, d.winner) == (9 * MW, "scenario")
    d = m.step(10.0, 0.1, scenario_reference_w=9 * MW)
    assert (d.reference_w, d.winner) == (8 * MW, "schedule")


def test_regulation_schedule_is_base_plus_capacity_times_held_signal():
    m = manager()
    m.apply(
        RegulationSchedule(
            base_point_w=7 * MW,
            capacity_w=2 * MW,
            signal=(0.0, 0.5, -1.0),
            signal_period_s=2.0,
            start_s=10.0,
        )
    )
    expected = {
        9.9: 30.0,
        10.0: 7.0,
        11.9: 7.0,
        12.0: 8.0,
        13.9: 8.0,
        14.0: 5.0,
        16.0: 7.0,
        99.0: 7.0,
    }
    for t, mw in expected.items():
        assert m.step(t, 0.1).reference_w == pytest.approx(mw * MW), t


def test_absolute_and_schedule_together_the_lowest_wins():
    m = manager()
    m.apply(PointSchedule(((0.0, 12 * MW),), start_s=0.0))
    m.apply(AbsoluteConstraint(power_w=9 * MW))
    d = m.step(0.0, 0.1)
    assert (d.reference_w, d.winner) == (9 * MW, "absolute")
    assert limits(d) == {"capacity": CAPACITY_W, "absolute": 9 * MW, "schedule": 12 * MW}
    m.apply(AbsoluteConstraint(power_w=15 * MW))
    d = m.step(0.1, 0.1)
    assert (d.reference_w, d.winner) == (12 * MW, "schedule")


# ---------------------------------------------------------------------------- delta


def test_delta_constraint_keeps_a_reserve_below_the_available_power():
    m = manager()
    m.apply(DeltaConstraint(delta_w=1.5 * MW))
    d = m.step(0.0, 0.1, available_power_w=9.8 * MW, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner) == (pytest.approx(8.3 * MW), "delta")
    m.apply(AbsoluteConstraint(power_w=8 * MW))
    d = m.step(0.1, 0.1, available_power_w=9.8 * MW)
    assert (d.reference_w, d.winner) == (8 * MW, "absolute")
    assert limits(d)["delta"] == pytest.approx(8.3 * MW)
    # without an estimate of the available power it cannot act, and says so
    d = m.step(0.2, 0.1, available_power_w=None)
    assert d.waiting == ("delta",) and "delta" not in limits(d)
    # a reserve larger than the available power asks for zero, not less
    m.apply(DeltaConstraint(delta_w=12 * MW))
    assert m.step(0.3, 0.1, available_power_w=9.8 * MW).reference_w == 0.0


# ---------------------------------------------------------------------------- gradient, stop


def test_power_gradient_constraint_limits_the_rate_of_the_reference_in_force():
    m = manager()
    m.apply(GradientConstraint(ramp_up_w_per_s=0.5 * MW, ramp_down_w_per_s=1.0 * MW))
    assert m.step(0.0, 0.1, scenario_reference_w=10 * MW).reference_w == 10 * MW
    m.apply(AbsoluteConstraint(power_w=5 * MW))  # a step down of 5 MW: 1 MW/s -> 0.1 MW a tick
    d = m.step(0.1, 0.1)
    assert (d.reference_w, d.winner) == (pytest.approx(9.9 * MW), "gradient")
    for k in range(2, 51):
        d = m.step(0.1 * k, 0.1)
    assert d.reference_w == pytest.approx(5 * MW)
    assert d.winner == "absolute"  # reached: the limit itself sets it again
    m.apply(AbsoluteConstraint(power_w=6 * MW))  # up at 0.5 MW/s -> 0.05 MW a tick
    assert m.step(5.1, 0.1).reference_w == pytest.approx(5.05 * MW)
    assert m.step(5.2, 0.2).reference_w == pytest.approx(5.15 * MW)  # a longer tick moves further


def test_stop_ramps_to_zero_at_its_rate_and_release_ramps_back_at_the_gradient():
    m = manager()
    m.step(0.0, 0.5, scenario_reference_w=10 * MW)
    m.apply(StopCommand(ramp_w_per_s=1 * MW))  # 0.5 MW a tick of 0.5 s
    seen = [m.step(0.5 * k, 0.5, scenario_reference_w=10 * MW) for k in range(1, 25)]
    assert seen[0].reference_w == pytest.approx(9.5 * MW) and seen[0].winner == "stop"
    assert seen[9].reference_w == pytest.approx(5.0 * MW)
    assert seen[19].reference_w == 0.0 and seen[23].reference_w == 0.0
    m.apply(GradientConstraint(ramp_up_w_per_s=0.2 * MW))
    m.clear("stop")
    # the release gradient (10 % of 30 MW a minute, 50 kW/s) is stricter than the gradient's
    d = m.step(12.5, 0.5, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner) == (pytest.approx(0.025 * MW), "release")
    m.apply(GradientConstraint(ramp_up_w_per_s=0.01 * MW))  # now the gradient is stricter
    d = m.step(13.0, 0.5, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner) == (pytest.approx(0.03 * MW), "gradient")


def test_stop_uses_the_gradient_down_rate_else_stops_at_once():
    m = manager()
    m.apply(GradientConstraint(ramp_up_w_per_s=0.1 * MW, ramp_down_w_per_s=2 * MW))
    m.step(0.0, 0.1, scenario_reference_w=10 * MW)
    m.apply(StopCommand())
    assert m.step(0.1, 0.1, scenario_reference_w=10 * MW).reference_w == pytest.approx(9.8 * MW)
    m2 = manager()
    m2.step(0.0, 0.1, scenario_reference_w=10 * MW)
    m2.apply(StopCommand())
    d = m2.step(0.1, 0.1, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner) == (0.0, "stop")


# ---------------------------------------------------------------------------- frequency


def test_lfsm_o_reduces_relative_to_the_frozen_pre_disturbance_reference():
    m = manager()
    m.apply(AbsoluteConstraint(power_w=20 * MW))
    assert m.step(0.0, 0.1, frequency_hz=50.1).reference_w == 20 * MW  # below 50.2: nothing
    # 20 MW * (1 - (50.5 - 50.2) / 50 / 0.05) = 20 * (1 - 0.12) = 17.6 MW
    d = m.step(0.1, 0.1, frequency_hz=50.5)
    assert (d.reference_w, d.winner) == (pytest.approx(17.6 * MW), "lfsm_o")
    # the TSO raises its setpoint during the event: the basis stays frozen at 20 MW
    m.apply(AbsoluteConstraint(power_w=25 * MW))
    assert m.step(0.2, 0.1, frequency_hz=50.7).reference_w == pytest.approx(20 * 0.8 * MW)
    # a lower limit than LFSM-O wins
    m.apply(AbsoluteConstraint(power_w=12 * MW))
    d = m.step(0.3, 0.1, frequency_hz=50.5)
    assert (d.reference_w, d.winner) == (12 * MW, "absolute")
    assert limits(d)["lfsm_o"] == pytest.approx(17.6 * MW)
    # back at or below the threshold: released, and the next event freezes a new basis
    assert m.step(0.4, 0.1, frequency_hz=50.2).reference_w == 12 * MW
    assert m.step(0.5, 0.1, frequency_hz=50.45).reference_w == pytest.approx(12 * 0.9 * MW)


def test_lfsm_o_relative_to_rated_power():
    m = manager(
        frequency_response=FrequencyResponseSettings(lfsm_o_basis="rated", lfsm_o_droop=0.04)
    )
    m.apply(AbsoluteConstraint(power_w=20 * MW))
    # 30 MW * (1 - 0.4 / 50 / 0.04) = 30 * 0.8 = 24 MW: above 20 MW, no effect
    d = m.step(0.0, 0.1, frequency_hz=50.6)
    assert d.reference_w == 20 * MW and limits(d)["lfsm_o"] == pytest.approx(24 * MW)
    # 30 * (1 - 0.8 / 50 / 0.04) = 30 * 0.6 = 18 MW
    assert m.step(0.1, 0.1, frequency_hz=51.0).reference_w == pytest.approx(18 * MW)


def test_lfsm_o_is_not_slowed_by_the_gradient_constraint():
    m = manager()
    m.apply(GradientConstraint(ramp_up_w_per_s=0.01 * MW))
    m.step(0.0, 0.1, scenario_reference_w=20 * MW)
    assert m.step(
        0.1, 0.1, frequency_hz=50.7, scenario_reference_w=20 * MW
    ).reference_w == pytest.approx(16 * MW)


def test_lfsm_u_raises_relative_to_installed_capacity_from_the_reserve_only():
    m = manager()
    m.measure_frequency(49.7, source="meter-2")  # two meters agree (one alone: a dwell, a cap)
    # without a known available power there is no reserve to take it from: nothing
    d = m.step(0.0, 0.1, frequency_hz=49.7, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.frequency_adjustment_w, d.frequency_sources) == (10 * MW, 0.0, 2)
    # 30 MW * (49.8 - 49.7) / 50 / 0.05 = 1.2 MW
    d = m.step(
        0.05, 0.05, frequency_hz=49.7, available_power_w=20 * MW, scenario_reference_w=10 * MW
    )
    assert (d.reference_w, d.winner) == (pytest.approx(11.2 * MW), "lfsm_u")
    assert d.frequency_adjustment_w == pytest.approx(1.2 * MW)
    d = m.step(
        0.1, 0.1, frequency_hz=49.7, available_power_w=10.5 * MW, scenario_reference_w=10 * MW
    )
    assert d.reference_w == pytest.approx(10.5 * MW)
    d = m.step(0.2, 0.1, frequency_hz=49.7, available_power_w=9 * MW, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner, d.frequency_adjustment_w) == (10 * MW, "scenario", 0.0)


def test_fsm_droop_and_deadband_both_directions():
    m = manager(frequency_response=FrequencyResponseSettings(fsm_enabled=True))
    ref = 20 * MW
    cases = {
        50.005: 0.0,  # inside the 10 mHz deadband
        50.11: -1.2,  # -30 MW * (0.11 - 0.01) / 50 / 0.05
        49.95: +0.48,  # +30 MW * (0.05 - 0.01) / 50 / 0.05
    }
    for k, (f, change_mw) in enumerate(cases.items()):
        m.measure_frequency(f, source="meter-2")  # two meters agree
        d = m.step(
            0.1 * k, 0.1, frequency_hz=f, scenario_reference_w=ref, available_power_w=25 * MW
        )  # the upward response needs a known reserve
        assert d.reference_w == pytest.approx(ref + change_mw * MW), f
        assert d.winner == ("scenario" if change_mw == 0.0 else "fsm")
    # beyond 50.2 Hz: FSM stays at its 50.2 Hz value (-2.28 MW), LFSM-O adds its own part:
    # min(20, 20 * (1 - 0.2 / 50 / 0.05)) - 30 * 0.19 / 50 / 0.05 = 18.4 - 2.28 = 16.12 MW
    m.measure_frequency(50.4, source="meter-2")
    d = m.step(1.0, 0.1, frequency_hz=50.4, scenario_reference_w=ref)
    assert d.reference_w == pytest.approx(16.12 * MW)
    assert limits(d)["lfsm_o"] == pytest.approx(18.4 * MW)


def test_an_old_frequency_measurement_is_ignored():
    m = manager(frequency_response=FrequencyResponseSettings(measurement_timeout_s=10.0))
    m.step(0.0, 1.0, frequency_hz=50.7, scenario_reference_w=20 * MW)
    assert m.step(10.0, 1.0, scenario_reference_w=20 * MW).reference_w == pytest.approx(16 * MW)
    d = m.step(11.0, 1.0, scenario_reference_w=20 * MW)
    assert (d.reference_w, d.frequency_hz) == (20 * MW, None)


def test_a_measurement_given_between_steps_is_timed_by_the_next_step():
    m = manager()
    m.measure_frequency(50.7)
    assert m.step(4.0, 0.1, scenario_reference_w=20 * MW).frequency_hz == 50.7
    assert m.step(14.0, 0.1, scenario_reference_w=20 * MW).frequency_hz == 50.7
    assert m.step(14.2, 0.1, scenario_reference_w=20 * MW).frequency_hz is None


def test_stop_overrides_frequency_response():
    m = manager()
    m.step(0.0, 0.1, scenario_reference_w=10 * MW)
    m.apply(StopCommand())
    d = m.step(0.1, 0.1, frequency_hz=49.0, scenario_reference_w=10 * MW)
    assert (d.reference_w, d.winner) == (0.0, "stop")


# ---------------------------------------------------------------------------- fallback


def test_communication_loss_falls_back_to_the_default_setpoint_and_recovers():
    m = manager(fallback=FallbackSettings(silence_s=5.0, mode="default", default_power_w=4 * MW))
    m.apply(AbsoluteConstraint(power_w=12 * MW))
    m.note_contact(0.0)
    assert m.step(4.9, 0.1).reference_w == 12 * MW
    d = m.step(5.0, 0.1)
    assert (d.reference_w, d.winner, d.in_fallback) == (4 * MW, "fallback", True)
    assert "absolute" not in limits(d)
    m.note_contact()  # a message (or heartbeat) from the TSO
    d = m.step(5.1, 0.1)  # back up to the absolute 12 MW at the release gradient (50 kW/s)
    assert (d.reference_w, d.winner, d.in_fallback) == (4.005 * MW, "release", False)


def test_communication_loss_in_last_mode_keeps_the_last_valid_setpoint():
    m = manager(fallback=FallbackSettings(silence_s=5.0, mode="last"))
    m.apply(AbsoluteConstraint(power_w=12 * MW))
    d = m.step(0.0, 0.1)
    d = m.step(6.0, 0.1)
    assert (d.reference_w, d.winner, d.in_fallback) == (12 * MW, "absolute", True)


def test_supervision_from_the_first_heartbeat_counts_no_silence_before_it():
    m = manager(fallback=FallbackSettings(silence_s=5.0, mode="last", supervision="heartbeat"))
    m.apply(AbsoluteConstraint(power_w=12 * MW))
    assert not m.supervised
    m.note_contact()  # a command is contact, but not a heartbeat: still unsupervised
    for k in range(100):  # 10 s of silence before any heartbeat: no fallback
        assert not m.step(0.1 * k, 0.1).in_fallback
    m.note_contact(heartbeat=True)
    assert m.supervised and not m.step(10.0, 0.1).in_fallback
    assert not m.step(14.9, 0.1).in_fallback
    assert m.step(15.0, 0.1).in_fallback  # 5 s after the heartbeat
    with pytest.raises(ValueError, match="supervision must be one of start, heartbeat"):
        FallbackSettings(silence_s=5.0, supervision="never")


# ---------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: AbsoluteConstraint(power_w=-1.0), "power_w"),
        (lambda: AbsoluteConstraint(power_w=math.nan), "power_w"),
        (lambda: AbsoluteConstraint(power_w=math.inf), "power_w"),
        (lambda: AbsoluteConstraint(power_w=True), "power_w"),
        (lambda: AbsoluteConstraint(power_w=1.0, ramp_w_per_s=0.0), "ramp_w_per_s"),
        (lambda: AbsoluteConstraint(power_w=1.0, start_s=10.0, end_s=5.0), "end_s"),
        (lambda: DeltaConstraint(delta_w=-2.0), "delta_w"),
        (lambda: DeltaConstraint(delta_w=2.0, start_s=3.0, end_s=3.0), "end_s"),
        (lambda: PointSchedule(()), "points"),
        (lambda: PointSchedule(((0.0, 1.0), (0.0, 2.0))), r"points\[1\].offset_s"),
        (lambda: PointSchedule(((5.0, 1.0), (1.0, 2.0))), r"points\[1\].offset_s"),
        (lambda: PointSchedule(((0.0, -1.0),)), r"points\[0\].power_w"),
        (lambda: PointSchedule(((0.0, 1.0),), interpolation="cubic"), "interpolation"),
        (lambda: RegulationSchedule(7e6, 2e6, (0.0, 1.5)), r"signal\[1\]"),
        (lambda: RegulationSchedule(7e6, 2e6, ()), "signal"),
        (lambda: RegulationSchedule(1e6, 2e6, (0.0,)), "base_point_w - capacity_w"),
        (lambda: RegulationSchedule(7e6, 0.0, (0.0,)), "capacity_w"),
        (lambda: GradientConstraint(ramp_up_w_per_s=-1.0), "ramp_up_w_per_s"),
        (lambda: StopCommand(ramp_w_per_s=math.nan), "ramp_w_per_s"),
        (lambda: FrequencyResponseSettings(lfsm_o_droop=0.0), "lfsm_o_droop"),
        (lambda: FrequencyResponseSettings(fsm_droop=5.0), "fsm_droop"),
        (lambda: FrequencyResponseSettings(lfsm_o_threshold_hz=49.9), "lfsm_o_threshold_hz"),
        (lambda: FrequencyResponseSettings(fsm_deadband_hz=0.5), "fsm_deadband_hz"),
        (lambda: FrequencyResponseSettings(lfsm_o_basis="actual"), "lfsm_o_basis"),
        (lambda: FallbackSettings(silence_s=5.0, mode="default"), "default_power_w"),
        (lambda: ReferenceManager(0.0), "installed_capacity_w"),
        (lambda: manager().step(0.0, 0.0), "dt_s"),
        (lambda: manager().step(-1.0, 0.1), "time_s"),
        (lambda: manager().step(0.0, 0.1, available_power_w=-5.0), "available_power_w"),
        (lambda: manager().step(0.0, 0.1, frequency_hz=math.nan), "frequency_hz"),
        (lambda: manager().clear("everything"), "function"),
    ],
)
def test_bad_parameters_raise_value_error_naming_the_field(build, field):
    with pytest.raises(ValueError, match=field):
        build()


def test_the_frequency_response_fields_are_declared_once():
    """The bus message and the TSO API's body carry the core's fields, with its bounds; the
    rules between them are the core's, and the API body keeps them."""
    from windfarm_apc.base.grid_code import FrequencyResponseFields
    from windfarm_apc.base.protocol import FrequencyResponseCommand
    from windfarm_apc_services.tso_api.schemas import FrequencyResponseRequest

    names = list(FrequencyResponseFields.model_fields)
    assert len(names) == 12
    for model in (FrequencyResponseSettings, FrequencyResponseCommand, FrequencyResponseRequest):
        assert issubclass(model, FrequencyResponseFields)
        assert [n for n in model.model_fields if n in names] == names
    with pytest.raises(ValueError, match="lfsm_o_droop"):
        FrequencyResponseCommand(farm_id="f", tick=0, time_s=0.0, command_id="c", lfsm_o_droop=2.0)
    with pytest.raises(ValueError, match="lfsm_o_threshold_hz"):
        FrequencyResponseRequest(lfsm_o_threshold_hz=49.9)


def test_every_setpoint_function_and_schedule_kind_maps_to_its_grid_code_function():
    from windfarm_apc.base.grid_code import CLEARABLE
    from windfarm_apc.base.protocol import (
        SCHEDULE_KINDS,
        SETPOINT_FUNCTIONS,
        ScheduleCommand,
        SetpointCommand,
    )
    from windfarm_apc_services.farm_controller.tso_link import cleared_function, function_of

    common = {"farm_id": "f", "tick": 0, "time_s": 0.0, "command_id": "c"}
    required = {
        "absolute": {"power_w": 5 * MW},
        "delta": {"delta_w": MW},
        "gradient": {"ramp_up_w_per_s": 1e4},
        "stop": {},
    }
    expected = {
        "absolute": AbsoluteConstraint,
        "delta": DeltaConstraint,
        "gradient": GradientConstraint,
        "stop": StopCommand,
    }
    assert set(required) == set(SETPOINT_FUNCTIONS)
    for function in SETPOINT_FUNCTIONS:
        command = SetpointCommand(**common, function=function, **required[function])
        assert type(function_of(command)) is expected[function]
        clear = SetpointCommand(**common, function=function, action="clear")
        assert function_of(clear) is None and cleared_function(clear) in CLEARABLE
    kinds = {
        "points": ({"points": ((0.0, MW),)}, PointSchedule),
        "regulation": (
            {"base_point_w": 7 * MW, "regulation_capacity_w": MW, "signal": (0.5,)},
            RegulationSchedule,
        ),
    }
    assert set(kinds) == set(SCHEDULE_KINDS)
    for kind, (fields, cls) in kinds.items():
        assert type(function_of(ScheduleCommand(**common, kind=kind, **fields))) is cls
    assert cleared_function(ScheduleCommand(**common, action="clear")) in CLEARABLE
