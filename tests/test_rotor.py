"""Unit tests of the rotor / drivetrain / actuator core (windfarm_apc/base/rotor.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.rotor import (
    RotorBank,
    RotorCoefficients,
    RotorOutputs,
    RotorParams,
)

TABLES = dtu10mw.rotor_performance_tables()
COEFFICIENTS = RotorCoefficients(TABLES)
PARAMS = RotorParams()
HALF_RHO_AREA = 0.5 * PARAMS.air_density_kg_m3 * math.pi * PARAMS.rotor_radius_m**2


def aero_torque_from_table(wind_m_s: float, rotor_speed_rad_s: float, pitch_deg: float) -> float:
    """Independent evaluation of 0.5 rho pi R^2 V^3 Cp / omega at an in-table point."""
    tsr = rotor_speed_rad_s * PARAMS.rotor_radius_m / wind_m_s
    interp = RegularGridInterpolator((TABLES.tip_speed_ratio, TABLES.pitch_deg), TABLES.cp)
    cp = float(interp([[tsr, pitch_deg]])[0])
    return HALF_RHO_AREA * wind_m_s**3 * cp / rotor_speed_rad_s


# --- coefficients ---


def test_lookup_exact_at_grid_nodes():
    i = np.array([0, 5, 20, 31, 47, 47, 0])
    j = np.array([0, 7, 7, 50, 103, 0, 103])
    cp, ct, out = COEFFICIENTS.lookup(TABLES.tip_speed_ratio[i], TABLES.pitch_deg[j])
    np.testing.assert_allclose(cp, TABLES.cp[i, j], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ct, TABLES.ct[i, j], rtol=0, atol=1e-12)
    assert not out.any()  # the table's own edges are in range


def test_lookup_midway_between_nodes():
    dtsr = TABLES.tip_speed_ratio[1] - TABLES.tip_speed_ratio[0]
    dpitch = TABLES.pitch_deg[1] - TABLES.pitch_deg[0]
    i, j = 17, 12
    tsr0, pitch0 = TABLES.tip_speed_ratio[i], TABLES.pitch_deg[j]
    # cell centre: mean of the four corners
    cp, ct, _ = COEFFICIENTS.lookup(tsr0 + dtsr / 2, pitch0 + dpitch / 2)
    assert cp == pytest.approx(TABLES.cp[i : i + 2, j : j + 2].mean(), abs=1e-12)
    assert ct == pytest.approx(TABLES.ct[i : i + 2, j : j + 2].mean(), abs=1e-12)
    # edge midpoints: mean of two nodes
    cp, _, _ = COEFFICIENTS.lookup(tsr0 + dtsr / 2, pitch0)
    assert cp == pytest.approx(0.5 * (TABLES.cp[i, j] + TABLES.cp[i + 1, j]), abs=1e-12)
    cp, _, _ = COEFFICIENTS.lookup(tsr0, pitch0 + dpitch / 2)
    assert cp == pytest.approx(0.5 * (TABLES.cp[i, j] + TABLES.cp[i, j + 1]), abs=1e-12)


def test_lookup_matches_generic_bilinear_at_random_points():
    rng = np.random.default_rng(3)
    tsr = rng.uniform(3.0, 14.75, 500)
    pitch = rng.uniform(-1.0, 24.75, 500)
    grid = (TABLES.tip_speed_ratio, TABLES.pitch_deg)
    expected_cp = RegularGridInterpolator(grid, TABLES.cp)(np.column_stack([tsr, pitch]))
    expected_ct = RegularGridInterpolator(grid, TABLES.ct)(np.column_stack([tsr, pitch]))
    cp, ct, out = COEFFICIENTS.lookup(tsr, pitch)
    np.testing.assert_allclose(cp, expected_cp, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ct, expected_ct, rtol=0, atol=1e-12)
    assert not out.any()


def test_lookup_clamps_and_flags_outside_the_table():
    tsr = np.array([2.0, 20.0, 8.0, 8.0, 1.0, 8.0])
    pitch = np.array([0.75, 0.75, -5.0, 40.0, 50.0, 0.75])
    cp, ct, out = COEFFICIENTS.lookup(tsr, pitch)
    np.testing.assert_array_equal(out, [True, True, True, True, True, False])
    edge_tsr = np.clip(tsr, 3.0, 14.75)
    edge_pitch = np.clip(pitch, -1.0, 24.75)
    cp_edge, ct_edge, out_edge = COEFFICIENTS.lookup(edge_tsr, edge_pitch)
    assert not out_edge.any()
    np.testing.assert_array_equal(cp, cp_edge)
    np.testing.assert_array_equal(ct, ct_edge)


def test_lookup_keeps_negative_cp_and_broadcasts():
    i, j = 44, 84  # tip-speed ratio 14, pitch 20 deg: the rotor brakes
    assert TABLES.cp[i, j] < 0.0
    cp, _, _ = COEFFICIENTS.lookup(TABLES.tip_speed_ratio[i], TABLES.pitch_deg[j])
    assert cp == pytest.approx(TABLES.cp[i, j], abs=1e-12)
    cp, _, _ = COEFFICIENTS.lookup(TABLES.tip_speed_ratio[i] + 0.1, TABLES.pitch_deg[j] + 0.1)
    assert cp < 0.0
    cp, ct, out = COEFFICIENTS.lookup(np.array([[8.0], [9.0]]), np.array([0.0, 0.75, 2.0]))
    assert cp.shape == ct.shape == out.shape == (2, 3)


def test_cp_max_at_design_point():
    cp, ct, out = COEFFICIENTS.lookup(8.0, dtu10mw.FINE_PITCH_DEG)
    assert float(cp) == pytest.approx(0.4704, abs=5e-5)
    assert float(ct) == pytest.approx(0.777, abs=5e-4)
    assert not out
    assert float(cp) == pytest.approx(TABLES.cp.max(), abs=1e-12)


def test_coefficients_reject_uneven_table():
    bad = dataclasses.replace(TABLES, tip_speed_ratio=TABLES.tip_speed_ratio**1.01)
    with pytest.raises(ValueError, match="tip_speed_ratio"):
        RotorCoefficients(bad)
    with pytest.raises(ValueError, match="cp"):
        RotorCoefficients(dataclasses.replace(TABLES, cp=TABLES.cp[:-1]))


# --- parameters ---


@pytest.mark.parametrize(
    "field, value",
    [
        ("rotor_radius_m", 0.0),
        ("rotor_radius_m", -89.0),
        ("inertia_kg_m2", 0.0),
        ("air_density_kg_m3", -1.2),
        ("gearbox_ratio", 0.0),
        ("generator_efficiency", 0.0),
        ("generator_efficiency", 1.01),
        ("max_pitch_rate_deg_s", 0.0),
        ("max_torque_rate_n_m_s", -1.0),
        ("max_generator_torque_n_m", 0.0),
        ("substeps", 0),
        ("substeps", 1.5),
        ("substeps", True),
        ("inertia_kg_m2", float("nan")),
        ("air_density_kg_m3", float("inf")),
        ("rotor_radius_m", "89"),
        ("min_pitch_deg", 90.0),
        ("max_pitch_deg", -1.0),
    ],
)
def test_bad_parameters_are_rejected_with_the_field_named(field, value):
    with pytest.raises(ValueError, match=field):
        RotorParams(**{field: value})


def test_default_parameters_are_the_dtu10mw_ones():
    p = RotorParams()
    assert p.inertia_kg_m2 == 1.601e8
    assert p.rotor_radius_m == pytest.approx(89.15)
    assert p.max_pitch_rate_deg_s == 10.0
    assert RotorParams(max_pitch_rate_deg_s=2.5).max_pitch_rate_deg_s == 2.5
    assert p.max_torque_rate_n_m_s == 15_000.0
    assert p.max_generator_torque_n_m == 218_840.1472


def test_bad_state_and_inputs_are_rejected():
    with pytest.raises(ValueError, match="n_turbines"):
        RotorBank(0)
    with pytest.raises(ValueError, match="rotor_speed_rad_s"):
        RotorBank(2, rotor_speed_rad_s=-0.1)
    with pytest.raises(ValueError, match="pitch_deg"):
        RotorBank(2, pitch_deg=95.0)
    with pytest.raises(ValueError, match="generator_torque_n_m"):
        RotorBank(2, generator_torque_n_m=3e5)
    with pytest.raises(ValueError, match="rotor_speed_rad_s"):
        RotorBank(2, rotor_speed_rad_s=[0.5, 0.5, 0.5])
    bank = RotorBank(2, rotor_speed_rad_s=0.8)
    with pytest.raises(ValueError, match="dt_s"):
        bank.step(9.0, 0.75, 1e5, 0.0)
    with pytest.raises(ValueError, match="wind_speed_m_s"):
        bank.step([9.0, -1.0], 0.75, 1e5, 0.1)
    with pytest.raises(ValueError, match="wind_speed_m_s"):
        bank.step([9.0, float("nan")], 0.75, 1e5, 0.1)
    with pytest.raises(ValueError, match="pitch_command_deg"):
        bank.step(9.0, [0.75, float("nan")], 1e5, 0.1)
    with pytest.raises(ValueError, match="generator_torque_command_n_m"):
        bank.step(9.0, 0.75, [1e5], 0.1)


# --- drivetrain ---


def test_spin_down_with_zero_wind_matches_the_analytic_answer():
    omega0, tau, dt = 1.0, 1.0e5, 0.1
    bank = RotorBank(1, rotor_speed_rad_s=omega0, generator_torque_n_m=tau)
    slope = PARAMS.gearbox_ratio * tau / PARAMS.inertia_kg_m2
    stop_time = omega0 / slope  # about 32 s
    t = 0.0
    for _ in range(int(round(60.0 / dt))):
        out = bank.step(0.0, 0.75, tau, dt)
        t += dt
        expected = max(omega0 - slope * t, 0.0)
        assert out.rotor_speed_rad_s[0] == pytest.approx(expected, abs=1e-9)
        assert out.rotor_speed_rad_s[0] >= 0.0
        assert out.aero_torque_n_m[0] == 0.0
        assert out.thrust_n[0] == 0.0
    assert t > stop_time and bank.rotor_speed_rad_s[0] == 0.0


def test_free_rotor_without_wind_or_torque_keeps_its_speed():
    bank = RotorBank(1, rotor_speed_rad_s=0.7)
    for _ in range(100):
        out = bank.step(0.0, 0.75, 0.0, 0.1)
    assert out.rotor_speed_rad_s[0] == 0.7
    assert out.out_of_table[0]  # V -> 0: tip-speed ratio far beyond the table, and flagged


def test_steady_state_stays_steady():
    wind, tsr, pitch = 9.0, 8.0, 0.75
    omega = tsr * wind / PARAMS.rotor_radius_m
    tau = aero_torque_from_table(wind, omega, pitch) / PARAMS.gearbox_ratio
    bank = RotorBank(1, rotor_speed_rad_s=omega, pitch_deg=pitch, generator_torque_n_m=tau)
    for _ in range(600):  # 60 s at 0.1 s
        out = bank.step(wind, pitch, tau, 0.1)
    assert abs(out.rotor_speed_rad_s[0] / omega - 1.0) < 1e-6
    assert out.generator_power_w[0] == pytest.approx(out.aero_power_w[0], rel=1e-6)
    # greedy point at 9 m/s, omega 0.808 rad/s, P 5.24 MW, Ct 0.777 (docs/physics.md)
    assert omega == pytest.approx(0.808, abs=5e-4)
    assert out.generator_power_w[0] == pytest.approx(5.24e6, rel=5e-3)
    assert out.ct[0] == pytest.approx(0.777, abs=5e-4)
    assert out.thrust_n[0] == pytest.approx(HALF_RHO_AREA * wind**2 * out.ct[0], rel=1e-12)
    assert out.generator_speed_rad_s[0] == pytest.approx(50.0 * omega, rel=1e-6)
    assert out.tip_speed_ratio[0] == pytest.approx(tsr, rel=1e-6)
    # the helper builds the same equilibrium
    helper = RotorBank.in_equilibrium(1, wind, tsr, pitch)
    assert helper.generator_torque_n_m[0] == pytest.approx(tau, rel=1e-9)


def test_speed_responds_to_a_torque_imbalance_with_the_right_sign_and_rate():
    bank = RotorBank.in_equilibrium(1, 9.0)
    before = bank.outputs(9.0)
    out = bank.step(9.0, 0.75, before.generator_torque_n_m, 0.1)
    assert out.rotor_speed_rad_s[0] == pytest.approx(before.rotor_speed_rad_s[0], rel=1e-9)
    out = bank.step(10.0, 0.75, before.generator_torque_n_m, 0.1)
    # initial acceleration = (T_aero(10 m/s) - G tau) / J
    accel = (
        aero_torque_from_table(10.0, before.rotor_speed_rad_s[0], 0.75)
        - PARAMS.gearbox_ratio * before.generator_torque_n_m[0]
    ) / PARAMS.inertia_kg_m2
    measured = (out.rotor_speed_rad_s[0] - before.rotor_speed_rad_s[0]) / 0.1
    assert accel > 0
    assert measured == pytest.approx(accel, rel=2e-2)


def run_transient(dt_s: float, params: RotorParams, duration_s: float = 20.0) -> np.ndarray:
    """Rotor speed every 0.1 s through gusts, a torque drop and a pitch ramp; inputs change
    only on the 0.1 s grid, so any dt that divides 0.1 sees the same inputs."""
    bank = RotorBank.in_equilibrium(1, 9.0, params=params)
    tau0 = bank.generator_torque_n_m[0]
    per_block = int(round(0.1 / dt_s))
    speeds = []
    for block in range(int(round(duration_s / 0.1))):
        t = block * 0.1
        wind = 9.0 + 2.0 * math.sin(2.0 * math.pi * t / 7.0)
        pitch = 4.0 if 3.0 <= t < 12.0 else 0.75
        torque = 0.6 * tau0 if t >= 1.0 else tau0
        for _ in range(per_block):
            out = bank.step(wind, pitch, torque, dt_s)
        speeds.append(out.rotor_speed_rad_s[0])
    return np.array(speeds)


def test_dt_0_1_agrees_with_a_much_finer_reference():
    reference = run_transient(0.001, RotorParams(substeps=4))
    assert np.ptp(reference) > 0.05  # a real transient, not a steady run
    # default (one Heun step per 0.1 s): worst error at the pitch ramps, ~2e-5 relative
    coarse = run_transient(0.1, RotorParams())
    np.testing.assert_allclose(coarse, reference, rtol=3e-5)
    # and sub-stepping converges toward the reference
    finer = run_transient(0.1, RotorParams(substeps=4))
    np.testing.assert_allclose(finer, reference, rtol=1e-6)


def test_pitch_rate_limit_both_settings():
    for rate in (10.0, 2.5):
        bank = RotorBank(
            1, params=RotorParams(max_pitch_rate_deg_s=rate), rotor_speed_rad_s=0.8, pitch_deg=0.75
        )
        pitches = [bank.step(9.0, 20.0, 0.0, 0.1).pitch_deg[0] for _ in range(5)]
        np.testing.assert_allclose(np.diff([0.75] + pitches), rate * 0.1, rtol=1e-12)
        # and back down, at the same rate
        start = bank.pitch_deg[0]
        out = bank.step(9.0, 0.0, 0.0, 0.1)
        assert out.pitch_deg[0] == pytest.approx(start - rate * 0.1, rel=1e-12)
    # a reachable command is reached exactly and held
    bank = RotorBank(1, rotor_speed_rad_s=0.8, pitch_deg=0.75)
    for _ in range(3):
        out = bank.step(9.0, 1.2, 0.0, 0.1)
    assert out.pitch_deg[0] == 1.2


def test_torque_rate_limit():
    bank = RotorBank(1, rotor_speed_rad_s=0.8, generator_torque_n_m=1.0e5)
    torques = [bank.step(9.0, 0.75, 2.0e5, 0.1).generator_torque_n_m[0] for _ in range(10)]
    np.testing.assert_allclose(np.diff([1.0e5] + torques), 1500.0, rtol=1e-9)
    out = bank.step(9.0, 0.75, 0.0, 0.5)
    assert out.generator_torque_n_m[0] == pytest.approx(torques[-1] - 7500.0, rel=1e-12)


def test_position_limits():
    bank = RotorBank(
        2, rotor_speed_rad_s=0.8, pitch_deg=[89.5, 0.5], generator_torque_n_m=[218_000.0, 500.0]
    )
    out = bank.step(9.0, [120.0, -10.0], [1.0e6, -5.0], 1.0)
    np.testing.assert_array_equal(out.pitch_deg, [90.0, 0.0])
    np.testing.assert_array_equal(out.generator_torque_n_m, [218_840.1472, 0.0])
    custom = RotorParams(min_pitch_deg=-2.0, max_pitch_deg=30.0)
    bank = RotorBank(1, params=custom, rotor_speed_rad_s=0.8, pitch_deg=0.0)
    for _ in range(50):
        out = bank.step(9.0, 45.0, 0.0, 0.1)
    assert out.pitch_deg[0] == 30.0


def test_start_from_standstill_is_finite_and_flagged():
    bank = RotorBank(1, rotor_speed_rad_s=0.0, pitch_deg=0.75)
    out = bank.outputs(9.0)
    assert out.out_of_table[0] and np.isfinite(out.aero_torque_n_m[0])
    assert out.aero_torque_n_m[0] > 0.0 and out.aero_power_w[0] == 0.0
    for _ in range(10):
        out = bank.step(9.0, 0.75, 0.0, 0.1)
    assert out.rotor_speed_rad_s[0] > 0.0


def test_generator_efficiency_scales_power_only():
    params = RotorParams(generator_efficiency=0.9)
    bank = RotorBank(1, params=params, rotor_speed_rad_s=0.8, generator_torque_n_m=1.0e5)
    out = bank.outputs(9.0)
    assert out.generator_power_w[0] == pytest.approx(0.9 * 1.0e5 * 50.0 * 0.8, rel=1e-12)


def test_vectorised_bank_equals_single_turbine_banks():
    winds = np.array([6.0, 9.0, 12.5, 0.0, 4.0])
    pitch0 = np.array([0.75, 0.75, 5.0, 10.0, 0.0])
    omega0 = np.array([0.6, 0.81, 0.95, 0.3, 0.0])
    tau0 = np.array([5.0e4, 1.2e5, 2.0e5, 0.0, 1.0e4])
    bank = RotorBank(5, rotor_speed_rad_s=omega0, pitch_deg=pitch0, generator_torque_n_m=tau0)
    singles = [
        RotorBank(1, rotor_speed_rad_s=w, pitch_deg=b, generator_torque_n_m=t)
        for w, b, t in zip(omega0, pitch0, tau0)
    ]
    rng = np.random.default_rng(7)
    for _ in range(30):
        pitch_cmd = rng.uniform(0.0, 12.0, 5)
        tau_cmd = rng.uniform(0.0, 2.2e5, 5)
        wind = winds + rng.normal(0.0, 0.5, 5).clip(-0.5, 0.5) * (winds > 0)
        many = bank.step(wind, pitch_cmd, tau_cmd, 0.1)
        one = [s.step(wind[i], pitch_cmd[i], tau_cmd[i], 0.1) for i, s in enumerate(singles)]
        for field in dataclasses.fields(RotorOutputs):
            stacked = np.array([getattr(o, field.name)[0] for o in one])
            np.testing.assert_allclose(
                getattr(many, field.name), stacked, rtol=1e-13, atol=0, err_msg=field.name
            )


def test_outputs_snapshot_and_copy_do_not_disturb_the_state():
    bank = RotorBank.in_equilibrium(3, [8.0, 9.0, 10.0])
    state = bank.snapshot()
    out = bank.outputs([8.0, 9.0, 10.0])
    out.rotor_speed_rad_s[:] = -1.0  # outputs are copies
    np.testing.assert_array_equal(bank.rotor_speed_rad_s, state.rotor_speed_rad_s)
    twin = bank.copy()
    commands = np.array([3.0, 3.0, 3.0])
    bank.step([8.0, 9.0, 10.0], commands, 1.0e5, 0.1)
    np.testing.assert_array_equal(commands, [3.0, 3.0, 3.0])  # commands not written to
    np.testing.assert_array_equal(twin.state.pitch_deg, state.pitch_deg)
    assert not np.array_equal(bank.pitch_deg, state.pitch_deg)
    bank.restore(state)
    np.testing.assert_array_equal(bank.pitch_deg, state.pitch_deg)
