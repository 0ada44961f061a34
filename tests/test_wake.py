"""Unit tests of the steady wake model (windfarm_apc/base/wake.py) against its equations."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from windfarm_apc.base import wake as wk
from windfarm_apc.base.dtu10mw import ROTOR_DIAMETER_M
from windfarm_apc.tools.wake_calibration import (
    STUDY_GREEDY_MEAN_THRUST_N,
    STUDY_GREEDY_TOTAL_POWER_W,
    calibrate_study_wake,
    study_row_layout,
)
from windfarm_apc_services.plant.farm import steady_state_farm

D = ROTOR_DIAMETER_M
FLORIS = wk.wake_params("floris")


# --- parameters and presets ---
@pytest.mark.parametrize(
    "field, value",
    [
        ("alpha", 0.0),
        ("ka", -0.1),
        ("ti_floor", 1.0),
        ("ti_downstream", 0.3),
        ("rotor_grid_points", 0),
        ("rotor_grid_points", 2.5),
        ("rotor_grid_radius_ratio", 1.5),
        ("beta", float("nan")),
        ("kb", "0.004"),
    ],
)
def test_bad_wake_params_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        replace(FLORIS, **{field: value})


def test_unknown_preset_lists_the_valid_names():
    with pytest.raises(ValueError, match="floris, study"):
        wk.wake_params("les")
    assert wk.as_wake_params("study") is wk.WAKE_PRESETS["study"]


def test_floris_preset_is_floris_4_7_defaults():
    assert (FLORIS.alpha, FLORIS.beta, FLORIS.ka, FLORIS.kb) == (0.58, 0.077, 0.38, 0.004)
    # default_inputs.yaml of FLORIS 4.7, not the CrespoHernandez class defaults (constant 0.9)
    assert (FLORIS.ti_constant, FLORIS.ti_ai, FLORIS.ti_initial, FLORIS.ti_downstream) == (
        0.5,
        0.8,
        0.1,
        -0.32,
    )


# --- geometry ---
def test_wind_aligned_coordinates():
    x, y = np.array([100.0, 0.0]), np.array([0.0, 50.0])
    down, cross = wk.wind_aligned_coordinates(x, y, 270.0)  # from the west: towards +x
    np.testing.assert_allclose(down, x, atol=1e-9)
    np.testing.assert_allclose(cross, y, atol=1e-9)
    down, _ = wk.wind_aligned_coordinates(x, y, 0.0)  # from the north: towards -y
    np.testing.assert_allclose(down, -y, atol=1e-9)
    down, _ = wk.wind_aligned_coordinates(x, y, 225.0)  # from the south-west
    np.testing.assert_allclose(down, (x + y) / math.sqrt(2.0), atol=1e-9)


def test_rotor_grid_is_floris_3x3_over_half_the_radius():
    dy, dz = wk.rotor_grid_offsets_m(D)
    assert dy.size == dz.size == 9
    np.testing.assert_allclose(sorted(set(np.round(dy, 9))), [-D / 4, 0.0, D / 4])
    dy1, dz1 = wk.rotor_grid_offsets_m(D, replace(FLORIS, rotor_grid_points=1))
    np.testing.assert_array_equal(np.r_[dy1, dz1], [0.0, 0.0])


# --- the deficit ---
def test_near_wake_length_matches_reference_numbers():
    # docs/physics.md, "Wake model": at Ct 0.777, x0 ~ 5.3 D at TI 5 % and 12.8 D at TI 0
    assert wk.near_wake_length_m(0.777, 0.05, D) / D == pytest.approx(5.28, abs=0.01)
    assert wk.near_wake_length_m(0.777, 0.0, D) / D == pytest.approx(12.8, abs=0.05)


def test_far_wake_centre_deficit_is_bastankhah():
    ct, ti = 0.777, 0.08
    x0 = wk.near_wake_length_m(ct, ti, D)
    for dx in (x0 + 0.5 * D, x0 + 4 * D):
        sigma = (0.38 * ti + 0.004) * (dx - x0) + D / math.sqrt(8.0)
        expected = 1.0 - math.sqrt(1.0 - ct / (8.0 * (sigma / D) ** 2))
        assert wk.gauss_velocity_deficit(dx, 0.0, 0.0, ct, ti, D) == pytest.approx(expected)
        # Gaussian lateral profile
        r = 0.7 * D
        assert wk.gauss_velocity_deficit(dx, r * 0.6, r * 0.8, ct, ti, D) == pytest.approx(
            expected * math.exp(-r * r / (2 * sigma * sigma))
        )


def test_near_wake_width_ramps_continuously_into_the_far_wake():
    ct, ti = 0.7, 0.05
    x0 = float(wk.near_wake_length_m(ct, ti, D))
    _, sigma_start = wk.gauss_wake_shape(1.0, ct, ti, D)
    _, sigma_below = wk.gauss_wake_shape(x0 * (1 - 1e-9), ct, ti, D)
    _, sigma_above = wk.gauss_wake_shape(x0 * (1 + 1e-9), ct, ti, D)
    assert sigma_start == pytest.approx(0.501 * D * math.sqrt(ct / 2.0), rel=1e-3)
    assert sigma_below == pytest.approx(D / math.sqrt(8.0), rel=1e-6)
    assert sigma_above == pytest.approx(sigma_below, rel=1e-6)


def test_no_deficit_upstream_or_on_the_rotor_itself():
    values = wk.gauss_velocity_deficit(np.array([-5 * D, 0.0, 0.05]), 0.0, 0.0, 0.8, 0.06, D)
    np.testing.assert_array_equal(values, 0.0)
    assert wk.gauss_velocity_deficit(3 * D, 0.0, 0.0, 0.8, 0.06, D) > 0.3


def test_weaker_thrust_and_more_turbulence_give_a_weaker_wake():
    at = lambda ct, ti: float(wk.gauss_velocity_deficit(7 * D, 0.0, 0.0, ct, ti, D))  # noqa: E731
    assert at(0.4, 0.06) < at(0.777, 0.06)
    assert at(0.777, 0.12) < at(0.777, 0.06)


# --- turbulence ---
def test_crespo_hernandez_value():
    ct, ti, dx = 0.777, 0.06, 5 * D
    a = 0.5 * (1 - math.sqrt(1 - ct))
    expected = 0.5 * a**0.8 * ti**0.1 * 5.0**-0.32
    assert wk.crespo_hernandez_ti(dx, ct, ti, D) == pytest.approx(expected)
    assert wk.crespo_hernandez_ti(-dx, ct, ti, D) == 0.0


def test_wake_added_ti_masks_range_and_overlap():
    points = np.full(9, 1.0)  # every rotor point inside the wake
    half = np.r_[np.full(3, 1.0), np.zeros(6)]
    full = wk.wake_added_ti(5 * D, 0.0, points, 0.777, 0.06, D)
    assert full == pytest.approx(wk.crespo_hernandez_ti(5 * D, 0.777, 0.06, D))
    assert wk.wake_added_ti(5 * D, 0.0, half, 0.777, 0.06, D) == pytest.approx(full / 3)
    assert wk.wake_added_ti(16 * D, 0.0, points, 0.777, 0.06, D) == 0.0  # beyond 15 D
    assert wk.wake_added_ti(5 * D, 2.5 * D, points, 0.777, 0.06, D) == 0.0  # beyond 2 D aside


def test_rotor_turbulence_is_the_maximum_not_a_sum():
    combined = wk.rotor_turbulence_intensity(0.06, np.array([[0.08], [0.05]]))
    assert combined[0] == pytest.approx(math.hypot(0.08, 0.06))
    assert wk.rotor_turbulence_intensity(0.06, np.zeros((0, 1)))[0] == 0.06


def test_ti_floor():
    np.testing.assert_allclose(wk.floored_ti([0.0, 0.01, 0.07], FLORIS), [0.03, 0.03, 0.07])


def test_rotor_effective_speed_is_the_cubic_mean():
    speeds = np.array([[6.0, 8.0, 10.0]])
    assert wk.rotor_effective_wind_speed(speeds)[0] == pytest.approx((1728 / 3) ** (1 / 3))


# --- the study preset is what its calibration finds ---
def test_study_preset_reproduces_the_les_greedy_case():
    fitted, steady = calibrate_study_wake()
    study = wk.wake_params("study")
    assert study.alpha == pytest.approx(fitted.alpha, abs=5e-4)
    assert study.ka == pytest.approx(fitted.ka, abs=5e-4)
    assert steady.total_power_w == pytest.approx(STUDY_GREEDY_TOTAL_POWER_W, rel=1e-6)
    x, y = study_row_layout()
    stored = steady_state_farm(x, y, 9.0, 0.05, "study")
    u = stored.rotor_wind_speed_m_s
    assert stored.total_power_w == pytest.approx(STUDY_GREEDY_TOTAL_POWER_W, rel=1e-3)
    thrust_ratio = STUDY_GREEDY_MEAN_THRUST_N[2] / STUDY_GREEDY_MEAN_THRUST_N[1]
    assert u[2] / u[1] == pytest.approx(math.sqrt(thrust_ratio), abs=1e-3)
    assert 6.4 < u[1] < 6.8 < u[2] < 7.2  # "downstream rotors near 6.8 m/s"
    # the FLORIS defaults fall well short of the LES: that is why the preset exists
    floris = steady_state_farm(x, y, 9.0, 0.05, "floris")
    assert floris.total_power_w < 0.85 * STUDY_GREEDY_TOTAL_POWER_W
