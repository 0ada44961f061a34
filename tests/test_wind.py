"""Unit tests of the rotor-effective turbulent wind generator (services/plant/wind.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, signal

from windfarm_apc.base.dtu10mw import ROTOR_RADIUS_M
from windfarm_apc_services.plant.wind import (
    kaimal_spectrum,
    rotor_averaging_admittance,
    rotor_effective_sigma,
    rotor_effective_spectrum,
    rotor_effective_wind_speed,
    unit_rotor_fluctuation,
)

U, TI = 9.0, 0.05
SIGMA = U * TI


def test_kaimal_formula_and_integral():
    f = 0.05
    expected = 4 * SIGMA**2 * (340.2 / U) / (1 + 6 * f * 340.2 / U) ** (5 / 3)
    assert kaimal_spectrum(f, SIGMA, U) == pytest.approx(expected, rel=1e-12)
    variance, _ = integrate.quad(lambda x: kaimal_spectrum(x, SIGMA, U), 0, np.inf, limit=200)
    assert variance == pytest.approx(SIGMA**2, rel=1e-6)
    assert kaimal_spectrum(0.0, SIGMA, U, length_scale_m=100.0) == pytest.approx(
        4 * SIGMA**2 * 100.0 / U
    )


def polar_grid_admittance(f_hz: float, n_rings: int = 30, n_angles: int = 60) -> float:
    """Brute force: mean coherence over all pairs of an equal-area polar grid of the disk."""
    r = ROTOR_RADIUS_M * np.sqrt((np.arange(n_rings) + 0.5) / n_rings)
    theta = (np.arange(n_angles) + 0.5) * 2 * np.pi / n_angles
    x = (r[:, None] * np.cos(theta)).ravel()
    y = (r[:, None] * np.sin(theta)).ravel()
    d = np.hypot(x[:, None] - x, y[:, None] - y)
    coherence = np.exp(-12 * np.sqrt((f_hz * d / U) ** 2 + (0.12 * d / 340.2) ** 2))
    return float(coherence.mean())


@pytest.mark.parametrize("f_hz", [0.0, 0.003, 0.01, 0.03])
def test_admittance_is_the_pair_mean_of_the_coherence(f_hz):
    assert rotor_averaging_admittance(f_hz, U, ROTOR_RADIUS_M) == pytest.approx(
        polar_grid_admittance(f_hz), rel=3e-3
    )


def test_admittance_limits():
    f = np.array([0.0, 0.01, 0.1, 1.0, 10.0])
    a = rotor_averaging_admittance(f, U, ROTOR_RADIUS_M)
    assert np.all(np.diff(a) < 0) and np.all(a > 0) and a[0] < 1.0
    # a point rotor does not filter
    np.testing.assert_allclose(rotor_averaging_admittance(f, U, 1e-6), 1.0, atol=1e-4)
    # high-frequency asymptote: pair-distance density ~ 2 d near 0, so A -> 2 / (kappa R)^2
    kappa_r = 12 * np.sqrt((10.0 / U) ** 2 + (0.12 / 340.2) ** 2) * ROTOR_RADIUS_M
    assert a[-1] == pytest.approx(2 / kappa_r**2, rel=1e-2)
    assert rotor_averaging_admittance(f, U, ROTOR_RADIUS_M).shape == f.shape


def test_rotor_effective_sigma_matches_the_reference_value():
    sigma_rotor = rotor_effective_sigma(SIGMA, U, ROTOR_RADIUS_M)
    # independent check: adaptive quadrature of the rotor-effective spectrum
    variance, _ = integrate.quad(
        lambda f: rotor_effective_spectrum(f, SIGMA, U, ROTOR_RADIUS_M),
        0,
        50,
        limit=400,
        points=[0.001, 0.01, 0.1, 1],
    )
    assert sigma_rotor == pytest.approx(math.sqrt(variance), rel=1e-3)
    # docs/physics.md, "Turbulent inflow": about 0.27 m/s at the rotor against 0.45 m/s at a point
    assert sigma_rotor == pytest.approx(0.27, rel=0.06)
    assert sigma_rotor < 0.7 * SIGMA


def test_long_series_mean_and_std():
    duration, dt = 7200.0, 0.1
    series = rotor_effective_wind_speed(U, TI, duration, dt, seed=11, n_series=2)
    assert series.shape == (2, 72001)
    np.testing.assert_allclose(series.mean(axis=1), U, rtol=0, atol=1e-12)
    predicted = rotor_effective_sigma(SIGMA, U, ROTOR_RADIUS_M)
    np.testing.assert_allclose(series.std(axis=1), predicted, rtol=0.03)
    # the finite-length prediction is what the synthesis gives, to rounding
    finite = rotor_effective_sigma(SIGMA, U, ROTOR_RADIUS_M, duration_s=duration, dt_s=dt)
    np.testing.assert_allclose(series.std(axis=1), finite, rtol=1e-9)
    assert finite < predicted  # no variance below 1 / duration


def test_periodogram_follows_the_rotor_spectrum():
    dt = 0.1
    series = rotor_effective_wind_speed(U, TI, 3600.0, dt, seed=5, n_series=8)
    f, pxx = signal.welch(series, fs=1 / dt, nperseg=4096, axis=1)
    pxx = pxx.mean(axis=0)
    for f_hz in (0.005, 0.01, 0.02, 0.05, 0.1):
        band = (f > f_hz / 1.25) & (f < f_hz * 1.25)
        measured = pxx[band].mean()
        predicted = rotor_effective_spectrum(f[band], SIGMA, U, ROTOR_RADIUS_M).mean()
        assert measured == pytest.approx(predicted, rel=0.2), f_hz


def test_point_turbulence_has_the_kaimal_minus_five_thirds_slope():
    # A vanishing rotor radius leaves the Kaimal spectrum unfiltered.
    dt = 0.05
    series = unit_rotor_fluctuation(U, 1800.0, dt, seed=2, rotor_radius_m=1e-3, n_series=4)
    f, pxx = signal.welch(series, fs=1 / dt, nperseg=2048, axis=1)
    pxx = pxx.mean(axis=0)
    band = (f > 0.5) & (f < 5.0)
    slope = np.polyfit(np.log(f[band]), np.log(pxx[band]), 1)[0]
    assert slope == pytest.approx(-5 / 3, abs=0.1)
    # the rotor steepens it well beyond -5/3 in the same band
    rotor = unit_rotor_fluctuation(U, 1800.0, dt, seed=2, n_series=4)
    f, pxx = signal.welch(rotor, fs=1 / dt, nperseg=2048, axis=1)
    rotor_slope = np.polyfit(np.log(f[band]), np.log(pxx.mean(axis=0)[band]), 1)[0]
    assert rotor_slope < -3.0


def test_unit_fluctuation_scales_to_the_series():
    unit = unit_rotor_fluctuation(U, 600.0, 0.1, seed=4, n_series=2)
    series = rotor_effective_wind_speed(U, TI, 600.0, 0.1, seed=4, n_series=2)
    np.testing.assert_allclose(
        series, U + SIGMA * (unit - unit.mean(axis=1, keepdims=True)), rtol=0, atol=1e-12
    )
    assert abs(unit.mean()) < 1e-12
    assert unit.std(axis=1) == pytest.approx(
        rotor_effective_sigma(1.0, U, duration_s=600.0, dt_s=0.1), rel=1e-9
    )


def test_seeds_and_independence():
    a = rotor_effective_wind_speed(U, TI, 1800.0, 0.1, seed=1, n_series=3)
    b = rotor_effective_wind_speed(U, TI, 1800.0, 0.1, seed=1, n_series=3)
    c = rotor_effective_wind_speed(U, TI, 1800.0, 0.1, seed=2, n_series=3)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.1
    # series i depends on (seed, i) only
    more = rotor_effective_wind_speed(U, TI, 1800.0, 0.1, seed=1, n_series=5)
    np.testing.assert_array_equal(more[:3], a)
    # neighbours are independent: the synthesis is periodic, so the FFT returns each series'
    # phases; between two independent series the phase differences are uniform, and the mean
    # of exp(i dphi) over the ~9000 bins is ~1/sqrt(9000) = 0.01 (shared phases would give 1)
    spectra = np.fft.rfft(more - more.mean(axis=1, keepdims=True), axis=1)[:, 1:-1]
    unit_phasors = spectra / np.abs(spectra)
    for i in range(4):
        resultant = abs(np.mean(unit_phasors[i] * np.conj(unit_phasors[i + 1])))
        assert resultant < 0.05, i
    assert not np.allclose(more[0], more[1])


def test_zero_turbulence_gives_a_constant_series_of_the_right_length():
    series = rotor_effective_wind_speed(7.5, 0.0, 10.0, 0.1, seed=0, n_series=2)
    assert series.shape == (2, 101)
    assert np.all(series == 7.5)
    assert rotor_effective_wind_speed(7.5, 0.0, 0.3, 0.1, seed=0).shape == (1, 4)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"mean_wind_speed_m_s": 0.0}, "mean_wind_speed_m_s"),
        ({"mean_wind_speed_m_s": -3.0}, "mean_wind_speed_m_s"),
        ({"mean_wind_speed_m_s": float("nan")}, "mean_wind_speed_m_s"),
        ({"turbulence_intensity": -0.01}, "turbulence_intensity"),
        ({"turbulence_intensity": 1.0}, "turbulence_intensity"),
        ({"turbulence_intensity": float("nan")}, "turbulence_intensity"),
        ({"dt_s": 0.0}, "dt_s"),
        ({"dt_s": -0.1}, "dt_s"),
        ({"duration_s": 0.05}, "duration_s"),
        ({"duration_s": -1.0}, "duration_s"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"seed": None}, "seed"),
        ({"n_series": 0}, "n_series"),
        ({"rotor_radius_m": 0.0}, "rotor_radius_m"),
    ],
)
def test_bad_inputs_are_rejected_with_the_field_named(kwargs, field):
    arguments = dict(
        mean_wind_speed_m_s=U, turbulence_intensity=TI, duration_s=60.0, dt_s=0.1, seed=0
    )
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=field):
        rotor_effective_wind_speed(**arguments)


def test_bad_spectrum_inputs_are_rejected():
    with pytest.raises(ValueError, match="frequency_hz"):
        kaimal_spectrum(-0.1, SIGMA, U)
    with pytest.raises(ValueError, match="sigma_m_s"):
        kaimal_spectrum(0.1, -1.0, U)
    with pytest.raises(ValueError, match="length_scale_m"):
        kaimal_spectrum(0.1, SIGMA, U, length_scale_m=0.0)
    with pytest.raises(ValueError, match="coherence_length_m"):
        rotor_averaging_admittance(0.1, U, ROTOR_RADIUS_M, coherence_length_m=-1.0)
    with pytest.raises(ValueError, match="duration_s and dt_s"):
        rotor_effective_sigma(SIGMA, U, duration_s=600.0)
