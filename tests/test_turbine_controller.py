"""Unit tests of the power-tracking turbine controller core (no plant: synthetic measurements)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.turbine_controller import DTU10MW_GREEDY_TORQUE_LAW as LAW
from windfarm_apc.base.turbine_controller import (
    ControllerParams,
    GreedyTorqueLaw,
    PowerTrackingController,
    TurbineMeasurements,
    greedy_generator_torque_n_m,
)

RPM = dtu10mw.RPM_TO_RAD_S
K = dtu10mw.K_GREEDY_N_M_S2
DT = 0.1
W405 = 405.0 * RPM
# The study's law taken literally (no speed-reference margin), without rate limits.
NO_RATE_LIMITS = dict(
    max_torque_rate_n_m_s=None, max_pitch_rate_deg_s=None, speed_reference_margin=0.0
)


def meas(speed_rad_s: float, pitch_deg: float) -> TurbineMeasurements:
    return TurbineMeasurements(generator_speed_rad_s=speed_rad_s, pitch_deg=pitch_deg)


def controller(speed_rad_s: float, pitch_deg: float, **overrides) -> PowerTrackingController:
    params = ControllerParams(**{**NO_RATE_LIMITS, **overrides})
    return PowerTrackingController(
        params, initial_generator_speed_rad_s=speed_rad_s, initial_pitch_deg=pitch_deg
    )


# --- greedy torque law --------------------------------------------------------------------


def test_derived_torque_law_numbers():
    assert LAW.region_1_5_slope_n_m_s == pytest.approx(7487.0, abs=0.5)
    assert LAW.region_3_start_rad_s == pytest.approx(44.337, abs=5e-4)
    assert LAW.region_3_start_rad_s / RPM == pytest.approx(423.4, abs=0.05)
    assert LAW.rated_generator_speed_rad_s == pytest.approx(46.671, abs=5e-4)
    assert LAW.rated_generator_speed_rad_s / RPM == pytest.approx(
        dtu10mw.RATED_GENERATOR_SPEED_RPM, abs=0.01
    )
    assert LAW.rated_generator_torque_n_m == pytest.approx(214.3e3, abs=50.0)
    assert LAW.synchronous_speed_rad_s == pytest.approx(405.0 * RPM / 1.1, rel=1e-12)
    # the region 2.5 line makes exactly 95 % of rated power at its end
    w_end = LAW.region_3_start_rad_s
    torque_end = LAW.region_2_5_slope_n_m_s * (w_end - LAW.synchronous_speed_rad_s)
    assert torque_end * w_end == pytest.approx(0.95 * 10e6, rel=1e-9)


@pytest.mark.parametrize(
    ("rpm", "region", "expected"),
    [
        (150.0, "1", lambda w: 0.0),
        (250.0, "1.5", lambda w: 7487.03 * (w - 200.0 * RPM)),
        (350.0, "2", lambda w: K * w * w),
        (415.0, "2.5", lambda w: K * W405**2 / (W405 - W405 / 1.1) * (w - W405 / 1.1)),
        (440.0, "3", lambda w: 10e6 / 46.671),
        (600.0, "3", lambda w: 10e6 / 46.671),
    ],
)
def test_torque_law_values_per_region(rpm, region, expected):
    w = rpm * RPM
    torque, got_region = greedy_generator_torque_n_m(w)
    assert got_region == region
    assert torque == pytest.approx(expected(w), rel=2e-5, abs=1e-9)


def test_region_2_value_at_greedy_operating_point():
    torque, region = greedy_generator_torque_n_m(0.808 * 50.0)
    assert region == "2"
    assert torque * 0.808 * 50.0 == pytest.approx(5.24e6, rel=0.01)


@pytest.mark.parametrize(
    ("boundary_rad_s", "below", "above"),
    [
        (200.0 * RPM, "1", "1.5"),
        (300.0 * RPM, "1.5", "2"),
        (405.0 * RPM, "2", "2.5"),
        (LAW.region_3_start_rad_s, "2.5", "3"),
    ],
)
def test_torque_law_is_continuous_at_region_boundaries(boundary_rad_s, below, above):
    eps = 1e-7
    torque_below, region_below = greedy_generator_torque_n_m(boundary_rad_s - eps)
    torque_above, region_above = greedy_generator_torque_n_m(boundary_rad_s + eps)
    assert (region_below, region_above) == (below, above)
    # steepest slope anywhere is region 2.5's 37 kN m/(rad/s): 2 eps of it is < 0.01 N m
    assert abs(torque_above - torque_below) < 0.01


def test_torque_law_is_monotonic_and_capped():
    speeds = np.linspace(0.0, 60.0, 6001)
    torques = np.array([greedy_generator_torque_n_m(w)[0] for w in speeds])
    assert np.all(np.diff(torques) >= -1e-9)
    capped = GreedyTorqueLaw(max_generator_torque_n_m=200e3)
    assert capped.torque_n_m(50.0)[0] == 200e3
    assert capped.torque_n_m(30.0)[0] == LAW.torque_n_m(30.0)[0]


# --- torque modes ----------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["I", "II"])
def test_mode_i_vs_mode_ii_torque(mode):
    speed = 40.0  # region 2: greedy 127.1 kN m, greedy power 5.08 MW
    greedy_torque = K * speed**2
    for p_dem_w, expect_mode_ii in ((3e6, 3e6 / speed), (7e6, greedy_torque)):
        # pitch above the switch angle: never saturated, the torque law alone decides
        ctrl = controller(speed, 5.0, torque_mode=mode)
        cmd, status = ctrl.step(meas(speed, 5.0), p_dem_w, DT)
        assert not status.saturated
        assert status.torque_tracking_n_m == pytest.approx(p_dem_w / speed)
        assert status.torque_greedy_n_m == pytest.approx(greedy_torque)
        expected = p_dem_w / speed if mode == "I" else expect_mode_ii
        assert cmd.generator_torque_n_m == pytest.approx(expected)


def test_tracking_torque_uses_efficiency_and_cap():
    # another efficiency needs the torque law of that efficiency (checked, never adjusted)
    law = GreedyTorqueLaw(rated_mechanical_power_w=dtu10mw.RATED_POWER_W / 0.95)
    ctrl = controller(40.0, 5.0, torque_mode="I", generator_efficiency=0.95, torque_law=law)
    cmd, status = ctrl.step(meas(40.0, 5.0), 3e6, DT)
    assert cmd.generator_torque_n_m == pytest.approx(3e6 / (40.0 * 0.95))
    ctrl = controller(1.0, 5.0, torque_mode="I")
    cmd, _ = ctrl.step(meas(0.0, 5.0), 3e6, DT)  # standstill: no division by zero, capped
    assert cmd.generator_torque_n_m == dtu10mw.MAX_GENERATOR_TORQUE_N_M


def test_measured_speed_torque_gives_one_sample_delay():
    """tau[k] omega[k] = P_dem[k] exactly while the rotor accelerates (design choice)."""
    results = {}
    for signal in ("measured", "filtered"):
        ctrl = controller(38.0, 5.0, torque_mode="I", torque_speed_signal=signal)
        worst = 0.0
        for k in range(50):
            speed = 38.0 + 0.05 * k  # 0.5 rad/s^2 generator acceleration
            p_dem = 4e6 + 1e4 * k
            cmd, _ = ctrl.step(meas(speed, 5.0), p_dem, DT)
            worst = max(worst, abs(cmd.generator_torque_n_m * speed / p_dem - 1.0))
        results[signal] = worst
    assert results["measured"] < 1e-12
    assert results["filtered"] > 5e-3  # the filter lag the design avoids


# --- tables ---------------------------------------------------------------------------------


def test_speed_reference_table_lookups():
    ctrl = PowerTrackingController()
    assert ctrl.rotor_speed_reference_rad_s(10e6) == pytest.approx(0.9334, abs=1e-4)
    for p_w in np.linspace(3e6, 6e6, 7):
        assert ctrl.rotor_speed_reference_rad_s(p_w) == pytest.approx(
            (p_w / (K * 50.0**3)) ** (1.0 / 3.0), rel=1e-5
        )
    # clamped at the table ends
    assert ctrl.rotor_speed_reference_rad_s(0.0) == pytest.approx(0.41888, abs=1e-5)
    assert ctrl.rotor_speed_reference_rad_s(20e6) == ctrl.rotor_speed_reference_rad_s(10e6)


def test_speed_reference_is_inverse_of_greedy_power():
    """The saturation test relies on it: speed < reference <=> P_greedy(speed) < P_dem."""
    ctrl = PowerTrackingController()
    for p_w in (0.3e6, 1e6, 2e6, 4e6, 6.5e6, 8e6, 9.7e6, 9.99e6):
        speed = 50.0 * ctrl.rotor_speed_reference_rad_s(p_w)
        assert ctrl.greedy_power_w(speed) == pytest.approx(p_w, rel=1e-4)


def test_pitch_gain_schedule():
    ctrl = PowerTrackingController()
    for pitch in (0.0, 2.0, 4.39):
        kp, ki = ctrl.pitch_gains(pitch)
        assert kp == pytest.approx(1.408, abs=1e-3)
        assert ki == pytest.approx(0.278, abs=1e-3)
    pitch_deg, kp_s, ki_s = dtu10mw.pitch_gain_schedule()
    mid = 0.5 * (pitch_deg[3] + pitch_deg[4])
    kp, ki = ctrl.pitch_gains(mid)
    assert kp == pytest.approx(0.5 * (kp_s[3] + kp_s[4]), rel=1e-12)
    assert ki == pytest.approx(0.5 * (ki_s[3] + ki_s[4]), rel=1e-12)
    assert kp_s[3] > kp > kp_s[4]
    assert ctrl.pitch_gains(40.0) == pytest.approx((0.03925, 0.06705), abs=1e-5)
    assert ctrl.pitch_gains(pitch_deg[-1]) == ctrl.pitch_gains(60.0)


def test_controller_applies_scheduled_gains_to_filtered_rotor_speed_error():
    pitch = 12.0  # between schedule points
    p_dem = 4e6
    ctrl = controller(40.0, pitch, pitch_schedule_filter_corner_rad_s=None)
    ref = ctrl.rotor_speed_reference_rad_s(p_dem)
    speed = 50.0 * ref + 0.5  # 0.01 rad/s rotor over-speed; the filter starts here
    ctrl.reset(meas(speed, pitch))
    cmd, status = ctrl.step(meas(speed, pitch), p_dem, DT)
    kp, ki = ctrl.pitch_gains(pitch)
    assert status.speed_error_rad_s == pytest.approx(0.01, rel=1e-9)
    assert status.pitch_p_term_deg == pytest.approx(math.degrees(kp * 0.01), rel=1e-9)
    assert status.pitch_i_term_deg == pytest.approx(pitch + math.degrees(ki * 0.01 * DT), rel=1e-9)
    assert cmd.pitch_deg == pytest.approx(status.pitch_p_term_deg + status.pitch_i_term_deg)
    assert cmd.pitch_deg > pitch  # positive error pitches up


# --- speed filter ---------------------------------------------------------------------------


def test_speed_filter_step_response():
    ctrl = controller(40.0, 5.0)
    for n in range(1, 61):
        _, status = ctrl.step(meas(41.0, 5.0), 3e6, DT)
        expected = 40.0 + (1.0 - math.exp(-1.12975 * n * DT))
        assert status.generator_speed_filtered_rad_s == pytest.approx(expected, rel=1e-12)


# --- PI anti-windup ---------------------------------------------------------------------------


def test_no_windup_while_pinned_at_fine_pitch():
    ctrl = controller(40.0, 5.0)
    p_dem = 4e6
    low = 50.0 * ctrl.rotor_speed_reference_rad_s(p_dem) - 3.0
    for _ in range(1000):  # 100 s of negative error
        cmd, status = ctrl.step(meas(low, 5.0), p_dem, DT)
    assert cmd.pitch_deg == 0.75
    assert status.pitch_i_term_deg == 0.75
    # over-speed: the filtered error turns positive after a few samples (filter lag), then the
    # pitch must leave fine pitch within two samples (a wound-up integrator would hold it)
    high = low + 6.0
    for k in range(100):  # noqa: B007 (k: where the loop stopped)
        cmd, status = ctrl.step(meas(high, 5.0), p_dem, DT)
        if status.speed_error_rad_s > 0.0:
            break
    assert 0 < k < 20
    lifted = [cmd.pitch_deg, ctrl.step(meas(high, 5.0), p_dem, DT)[0].pitch_deg]
    assert max(lifted) > 0.75 + 1e-3
    assert lifted[1] > lifted[0]


def test_no_windup_at_max_pitch():
    ctrl = controller(40.0, 5.0, max_pitch_rate_deg_s=10.0)
    p_dem = 4e6
    ref_gen = 50.0 * ctrl.rotor_speed_reference_rad_s(p_dem)
    for _ in range(3000):  # 300 s of positive error, pitch runs to its 90 deg stop
        cmd, status = ctrl.step(meas(ref_gen + 10.0, 30.0), p_dem, DT)
    assert cmd.pitch_deg == 90.0
    assert status.pitch_i_term_deg == 90.0
    for k in range(100):  # noqa: B007 (k: where the loop stopped)
        cmd, status = ctrl.step(meas(ref_gen - 10.0, 30.0), p_dem, DT)
        if status.speed_error_rad_s < 0.0:
            break
    assert 0 < k < 20
    released = [cmd.pitch_deg, ctrl.step(meas(ref_gen - 10.0, 30.0), p_dem, DT)[0].pitch_deg]
    assert min(released) < 90.0 - 1e-3
    assert released[1] < released[0]


def test_pitch_and_torque_rate_limits():
    params = ControllerParams(max_pitch_rate_deg_s=2.5, max_torque_rate_n_m_s=15_000.0)
    ctrl = PowerTrackingController(
        params, initial_generator_speed_rad_s=40.0, initial_pitch_deg=5.0
    )
    torque_0 = K * 40.0**2  # initial torque: greedy at the initial speed
    pitches, torques = [5.0], [torque_0]
    for _ in range(20):
        cmd, _ = ctrl.step(meas(45.0, 5.0), 2e6, DT)  # big over-speed, demand halved
        pitches.append(cmd.pitch_deg)
        torques.append(cmd.generator_torque_n_m)
    assert np.max(np.abs(np.diff(pitches))) == pytest.approx(0.25, rel=1e-9)
    assert np.max(np.abs(np.diff(torques))) == pytest.approx(1500.0, rel=1e-9)
    assert torques[-1] < torque_0


# --- saturation --------------------------------------------------------------------------------


def test_saturation_entry_needs_switch_pitch_and_under_speed():
    p_dem = 7e6
    speed = 40.0  # below the 7 MW reference (42.95 rad/s)
    for pitch, speed_, expect in (
        (0.9, speed, True),  # at the switch angle, under-speed: saturated
        (1.0, speed, True),
        (1.5, speed, False),  # pitch still has margin
        (0.9, 44.0, False),  # speed above reference
    ):
        ctrl = controller(speed_, pitch)
        cmd, status = ctrl.step(meas(speed_, pitch), p_dem, DT)
        assert status.saturated is expect, (pitch, speed_)
        assert status.mode == ("saturated" if expect else "tracking")


def test_mode_i_is_forced_tracking_without_the_latch():
    # the study's mode I: at the switch angle and under-speed it still asks P_dem / omega
    speed, pitch = 40.0, 0.75
    ctrl = controller(speed, pitch, torque_mode="I")
    for _ in range(3):
        cmd, status = ctrl.step(meas(speed, pitch), 7e6, DT)
        assert not status.saturated and status.mode == "tracking"
        assert cmd.generator_torque_n_m == pytest.approx(7e6 / speed)
    # the pitch loop regulates to the demand's reference (with the headroom), not rated speed
    assert status.pitch_rotor_speed_reference_rad_s == pytest.approx(
        min(
            ctrl.rotor_speed_reference_rad_s(7e6) * (1.0 + ctrl.params.speed_reference_margin),
            ctrl.rated_rotor_speed_rad_s,
        )
    )
    # mode II at the same point latches
    _, status = controller(speed, pitch).step(meas(speed, pitch), 7e6, DT)
    assert status.saturated


def test_saturation_switch_both_ways_in_mode_i_with_the_latch():
    speed, pitch = 40.0, 0.75
    greedy_torque = K * speed**2
    greedy_power = greedy_torque * speed
    ctrl = controller(speed, pitch, torque_mode="I", saturation_latch_in_mode_i=True)
    cmd, status = ctrl.step(meas(speed, pitch), 7e6, DT)
    assert status.saturated
    assert cmd.generator_torque_n_m == pytest.approx(greedy_torque)  # not 7 MW / 40
    assert status.greedy_power_w == pytest.approx(greedy_power)
    assert status.pitch_rotor_speed_reference_rad_s == pytest.approx(ctrl.rated_rotor_speed_rad_s)
    # demand just under the greedy power but inside the hysteresis band: stays saturated
    cmd, status = ctrl.step(meas(speed, pitch), 0.998 * greedy_power, DT)
    assert status.saturated
    # demand clearly below greedy power: back to tracking, torque = P_dem / omega
    cmd, status = ctrl.step(meas(speed, pitch), 0.98 * greedy_power, DT)
    assert not status.saturated
    assert cmd.generator_torque_n_m == pytest.approx(0.98 * greedy_power / speed)
    # and it does not re-enter on the next sample at the same speed
    cmd, status = ctrl.step(meas(speed, pitch), 0.98 * greedy_power, DT)
    assert not status.saturated


def test_without_hysteresis_exit_is_immediate():
    speed, pitch = 40.0, 0.75
    greedy_power = K * speed**3
    ctrl = controller(speed, pitch, saturation_exit_margin=0.0)
    ctrl.step(meas(speed, pitch), 7e6, DT)
    _, status = ctrl.step(meas(speed, pitch), 0.998 * greedy_power, DT)
    assert not status.saturated


def test_hysteresis_stops_chattering_under_speed_noise():
    rng = np.random.default_rng(1)
    speed0, pitch = 40.0, 0.75
    p_dem = K * speed0**3  # exactly the greedy power at the mean speed
    toggles = {}
    for margin in (0.0, 0.005):
        ctrl = controller(speed0, pitch, saturation_exit_margin=margin)
        ctrl.step(meas(speed0 - 1.0, pitch), p_dem, DT)
        last, count = True, 0
        for noise in rng.normal(0.0, 0.01, 500):  # 0.025 % speed noise
            _, status = ctrl.step(meas(speed0 + noise, pitch), p_dem, DT)
            count += status.saturated != last
            last = status.saturated
        toggles[margin] = count
    assert toggles[0.0] > 50
    assert toggles[0.005] == 0


def test_greedy_operation_is_classic_greedy_controller():
    """Case 4: P_dem = rated power -> greedy torque, fine pitch below rated (the latch: mode
    II's, or mode I's when asked for; mode I alone is forced tracking)."""
    for mode, latch in (("II", False), ("I", True)):
        ctrl = PowerTrackingController(
            ControllerParams(torque_mode=mode, saturation_latch_in_mode_i=latch),
            initial_generator_speed_rad_s=40.4,
            initial_pitch_deg=0.75,
        )
        for k in range(100):
            speed = 40.4 + 0.3 * math.sin(0.2 * k)  # below rated, varying
            cmd, status = ctrl.step(meas(speed, 0.75), dtu10mw.RATED_POWER_W, DT)
            assert status.saturated
            assert cmd.pitch_deg == 0.75
            assert cmd.generator_torque_n_m == pytest.approx(
                greedy_generator_torque_n_m(speed)[0], abs=1500.0 * DT + 1e-6
            )
        # with a steady speed the torque settles on the greedy law exactly
        for _ in range(20):
            cmd, _ = ctrl.step(meas(40.4, 0.75), dtu10mw.RATED_POWER_W, DT)
        assert cmd.generator_torque_n_m == pytest.approx(K * 40.4**2, rel=1e-12)


def test_bumpless_start_at_greedy_steady_state():
    ctrl = PowerTrackingController(initial_generator_speed_rad_s=40.4, initial_pitch_deg=0.75)
    cmd, status = ctrl.step(meas(40.4, 0.75), 10e6, DT)
    assert cmd.generator_torque_n_m == pytest.approx(K * 40.4**2, rel=1e-12)
    assert cmd.pitch_deg == 0.75
    # derated start at the reference speed (the study's law: no margin): the pitch holds
    ctrl = PowerTrackingController(ControllerParams(speed_reference_margin=0.0))
    ref_gen = 50.0 * ctrl.rotor_speed_reference_rad_s(4e6)
    ctrl.reset(meas(ref_gen, 6.0), generator_torque_n_m=4e6 / ref_gen)
    cmd, status = ctrl.step(meas(ref_gen, 6.0), 4e6, DT)
    assert cmd.pitch_deg == pytest.approx(6.0, abs=1e-9)
    assert cmd.generator_torque_n_m == pytest.approx(4e6 / ref_gen, rel=1e-5)
    assert not status.saturated


def test_first_step_initialises_from_measurements():
    ctrl = PowerTrackingController()
    _, status = ctrl.step(meas(37.0, 3.0), 4e6, DT)
    assert status.generator_speed_filtered_rad_s == pytest.approx(37.0, rel=1e-12)


# --- inputs and parameters -----------------------------------------------------------------


def test_demand_clipping():
    ctrl = controller(40.0, 5.0)
    _, status = ctrl.step(meas(40.0, 5.0), 12e6, DT)
    assert status.p_dem_w == 10e6
    _, status = ctrl.step(meas(40.0, 5.0), -1e6, DT)
    assert status.p_dem_w == 0.0
    assert status.torque_tracking_n_m == 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_demand_rejected(bad):
    ctrl = controller(40.0, 5.0)
    with pytest.raises(ValueError, match="p_dem_w"):
        ctrl.step(meas(40.0, 5.0), bad, DT)


def test_bad_step_inputs_rejected():
    ctrl = controller(40.0, 5.0)
    with pytest.raises(ValueError, match="dt_s"):
        ctrl.step(meas(40.0, 5.0), 4e6, 0.0)
    with pytest.raises(ValueError, match="generator_speed_rad_s"):
        meas(math.nan, 5.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("torque_mode", "III"),
        ("generator_efficiency", 0.0),
        ("generator_efficiency", 1.5),
        ("rated_power_w", -1.0),
        ("gearbox_ratio", 0.0),
        ("fine_pitch_deg", 2.0),  # above the switch pitch
        ("switch_pitch_deg", 95.0),
        ("generator_speed_filter_corner_rad_s", -1.0),
        ("max_pitch_rate_deg_s", 0.0),
        ("max_torque_rate_n_m_s", math.nan),
        ("speed_reference_table", "constq"),
        ("torque_speed_signal", "raw"),
        ("saturation_exit_margin", 0.6),
    ],
)
def test_bad_parameters_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        ControllerParams(**{field: value})


@pytest.mark.parametrize(
    ("field", "value"), [("region_2_start_rpm", 150.0), ("region_3_start_fraction", 1.2)]
)
def test_bad_torque_law_constants_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        GreedyTorqueLaw(**{field: value})


def test_a_torque_law_of_another_rating_is_refused():
    with pytest.raises(ValueError, match="rated_power_w / generator_efficiency"):
        ControllerParams(generator_efficiency=0.95)


def test_unknown_torque_mode_lists_valid_ones():
    with pytest.raises(ValueError, match=r"'I', 'II'"):
        ControllerParams(torque_mode="III")


def test_default_params_are_the_study_table():
    p = ControllerParams()
    assert (p.torque_mode, p.fine_pitch_deg, p.switch_pitch_deg, p.max_pitch_deg) == (
        "II",
        0.75,
        1.0,
        90.0,
    )
    assert p.generator_speed_filter_corner_rad_s == pytest.approx(2 * math.pi * 0.1798, rel=1e-3)
    assert dataclasses.replace(p, torque_mode="I").torque_mode == "I"


# --- speed-reference margin (our variant; 0 is the study) ---------------------------------


def test_speed_reference_margin_raises_the_pitch_loop_reference_only():
    speed = 35.0
    plain = controller(speed, 5.0)
    margin = controller(speed, 5.0, speed_reference_margin=0.05)
    _, s0 = plain.step(meas(speed, 5.0), 4.0e6, DT)
    _, s1 = margin.step(meas(speed, 5.0), 4.0e6, DT)
    assert s1.rotor_speed_reference_rad_s == s0.rotor_speed_reference_rad_s
    assert s1.pitch_rotor_speed_reference_rad_s == pytest.approx(
        1.05 * s0.pitch_rotor_speed_reference_rad_s
    )
    # a lower pitch-loop error, so the margin pitches less at the same speed
    assert s1.speed_error_rad_s < s0.speed_error_rad_s


def test_speed_reference_margin_is_capped_at_rated_speed_and_validated():
    c = controller(46.0, 10.0, speed_reference_margin=0.05)
    _, status = c.step(meas(46.0, 10.0), 10.0e6, DT)
    assert status.pitch_rotor_speed_reference_rad_s == pytest.approx(c.rated_rotor_speed_rad_s)
    with pytest.raises(ValueError, match="speed_reference_margin"):
        ControllerParams(speed_reference_margin=0.5)
