"""Seeded rotor-effective turbulent wind speed, pure numpy core (docs/physics.md, "Turbulent
inflow").

The longitudinal turbulence at a point follows the IEC 61400-1 Kaimal spectrum; a rotor
averages it over its disk, which removes the small eddies. With the IEC exponential coherence
the rotor-effective spectrum is the point spectrum times the *rotor-averaging admittance*, the
mean of the coherence over all pairs of points of the disk::

    S_rotor(f) = S_u(f) * A(f),   A(f) = mean over point pairs of coh(f, r),
    coh(f, r) = exp(-12 sqrt((f r / U)^2 + (0.12 r / L_c)^2)) = exp(-kappa(f) r),
    kappa(f) = 12 sqrt((f / U)^2 + (0.12 / L_c)^2).

Because the coherence is exponential in the separation r, the pair mean reduces to a 1-D
integral over the known distribution of the distance between two uniform random points of a
disk ("disk line picking"), evaluated by a fixed Gauss-Legendre rule: deterministic, exact to
quadrature accuracy (the normalisation and the mean distance 128 R / (45 pi) are checked in the
tests), and valid up to any frequency.

Series are synthesised by inverse FFT with deterministic amplitudes ``sqrt(2 S df)`` and
random phases from ``numpy.random.default_rng``. They are periodic over their length and
represent the spectrum from ``1 / duration`` up to the Nyquist frequency: variance below
``1 / duration`` is absent, which is what ``rotor_effective_sigma(..., duration_s, dt_s)``
predicts for a given series.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from windfarm_apc.base.dtu10mw import ROTOR_RADIUS_M
from windfarm_apc.base.protocol import MAX_WIND_FIELD_CELLS

KAIMAL_LENGTH_SCALE_M = 340.2  # IEC 61400-1: 8.1 * Lambda_1, Lambda_1 = 42 m above 60 m height
COHERENCE_LENGTH_M = 340.2  # IEC 61400-1 exponential coherence scale L_c


def _check_positive(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value}")
    return float(value)


def _check_frequency(frequency_hz) -> np.ndarray:
    f = np.asarray(frequency_hz, dtype=float)
    if not np.all(np.isfinite(f)) or np.any(f < 0.0):
        raise ValueError("frequency_hz must be finite and >= 0")
    return f


def kaimal_spectrum(
    frequency_hz, sigma_m_s, mean_wind_speed_m_s, length_scale_m=KAIMAL_LENGTH_SCALE_M
) -> np.ndarray:
    """One-sided IEC Kaimal spectrum of the longitudinal wind speed [m^2/s^2/Hz].

    ``S_u(f) = 4 sigma^2 (L/U) / (1 + 6 f L / U)^(5/3)``; its integral over 0..inf is sigma^2.
    """
    f = _check_frequency(frequency_hz)
    if isinstance(sigma_m_s, bool) or not (math.isfinite(sigma_m_s) and sigma_m_s >= 0.0):
        raise ValueError(f"sigma_m_s must be finite and >= 0, got {sigma_m_s}")
    u = _check_positive(mean_wind_speed_m_s, "mean_wind_speed_m_s")
    length = _check_positive(length_scale_m, "length_scale_m")
    time_scale_s = length / u
    return 4.0 * sigma_m_s**2 * time_scale_s / (1.0 + 6.0 * f * time_scale_s) ** (5.0 / 3.0)


@cache
def _disk_distance_rule(n_panels: int = 24, n_nodes: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Nodes d (in rotor radii, 0..2) and weights w with sum w g(d) = mean g(|p - q|) over pairs
    of uniform points p, q of the unit disk.

    The pair-distance density on the unit disk is
    ``p(d) = (4 d / pi) arccos(d / 2) - (2 d^2 / pi) sqrt(1 - d^2 / 4)``. With ``d = 2 sin u``
    it becomes the smooth ``(16 / pi) sin u cos u (pi/2 - u - sin u cos u) du``, u in
    [0, pi/2]; panels graded geometrically toward u = 0 resolve ``exp(-kappa R d)`` at high
    frequency (kappa R up to ~1e5).
    """
    edges = np.concatenate(([0.0], (math.pi / 2.0) * np.geomspace(1e-6, 1.0, n_panels)))
    x, w = np.polynomial.legendre.leggauss(n_nodes)
    lo, hi = edges[:-1, None], edges[1:, None]
    u = (0.5 * (hi - lo) * x + 0.5 * (hi + lo)).ravel()
    du = (0.5 * (hi - lo) * w).ravel()
    s, c = np.sin(u), np.cos(u)
    weights = (16.0 / math.pi) * s * c * (math.pi / 2.0 - u - s * c) * du
    return 2.0 * s, weights


def rotor_averaging_admittance(
    frequency_hz,
    mean_wind_speed_m_s,
    rotor_radius_m=ROTOR_RADIUS_M,
    coherence_length_m=COHERENCE_LENGTH_M,
) -> np.ndarray:
    """Mean over all pairs of points of the rotor disk of the IEC coherence (dimensionless).

    Equals 1 only for a point rotor; below 1 even at f = 0 (the ``0.12 r / L_c`` term), and
    falls like ``2 / (kappa R)^2`` at high frequency.
    """
    f = _check_frequency(frequency_hz)
    u = _check_positive(mean_wind_speed_m_s, "mean_wind_speed_m_s")
    radius = _check_positive(rotor_radius_m, "rotor_radius_m")
    coherence_length = _check_positive(coherence_length_m, "coherence_length_m")
    distance, weights = _disk_distance_rule()
    kappa = 12.0 * np.sqrt((f / u) ** 2 + (0.12 / coherence_length) ** 2)
    flat = kappa.reshape(-1, 1) * radius
    admittance = np.exp(-flat * distance) @ weights
    return admittance.reshape(f.shape)


def rotor_effective_spectrum(
    frequency_hz,
    sigma_m_s,
    mean_wind_speed_m_s,
    rotor_radius_m=ROTOR_RADIUS_M,
    length_scale_m=KAIMAL_LENGTH_SCALE_M,
    coherence_length_m=COHERENCE_LENGTH_M,
) -> np.ndarray:
    """One-sided spectrum of the rotor-effective wind speed: Kaimal times the admittance."""
    return kaimal_spectrum(
        frequency_hz, sigma_m_s, mean_wind_speed_m_s, length_scale_m
    ) * rotor_averaging_admittance(
        frequency_hz, mean_wind_speed_m_s, rotor_radius_m, coherence_length_m
    )


def rotor_effective_sigma(
    sigma_m_s,
    mean_wind_speed_m_s,
    rotor_radius_m=ROTOR_RADIUS_M,
    length_scale_m=KAIMAL_LENGTH_SCALE_M,
    coherence_length_m=COHERENCE_LENGTH_M,
    duration_s: float | None = None,
    dt_s: float | None = None,
) -> float:
    """Standard deviation of the rotor-effective wind speed [m/s].

    Without ``duration_s``/``dt_s``: the integral of the rotor-effective spectrum over all
    frequencies. With both: the standard deviation that ``rotor_effective_wind_speed`` gives a
    series of that length and step (the discrete sum over its frequency bins).
    """
    if (duration_s is None) != (dt_s is None):
        raise ValueError("duration_s and dt_s must be given together")
    if duration_s is not None:
        frequency, df = _series_frequencies(_n_samples(duration_s, dt_s), dt_s)
        spectrum = rotor_effective_spectrum(
            frequency,
            sigma_m_s,
            mean_wind_speed_m_s,
            rotor_radius_m,
            length_scale_m,
            coherence_length_m,
        )
        return float(math.sqrt(np.sum(spectrum) * df))
    # Substitute f = (U / L) * 10^z: the spectrum spans decades, a log grid integrates it well.
    u = _check_positive(mean_wind_speed_m_s, "mean_wind_speed_m_s")
    length = _check_positive(length_scale_m, "length_scale_m")
    z = np.linspace(-6.0, 6.0, 4801)
    frequency = (u / length) * 10.0**z
    spectrum = rotor_effective_spectrum(
        frequency, sigma_m_s, u, rotor_radius_m, length, coherence_length_m
    )
    integrand = spectrum * frequency * math.log(10.0)
    return float(math.sqrt(np.sum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(z))))


def _n_samples(duration_s, dt_s) -> int:
    dt = _check_positive(dt_s, "dt_s")
    duration = _check_positive(duration_s, "duration_s")
    if duration < dt * (1.0 - 1e-9):
        raise ValueError(f"duration_s ({duration}) must be >= dt_s ({dt})")
    return int(round(duration / dt)) + 1


def _series_frequencies(n_samples: int, dt_s: float) -> tuple[np.ndarray, float]:
    """Positive FFT frequencies k / (n dt), k = 1 .. (n - 1) // 2 (no mean, no Nyquist bin)."""
    df = 1.0 / (n_samples * dt_s)
    return df * np.arange(1, (n_samples - 1) // 2 + 1), df


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def _check_n_series(n_series) -> int:
    if isinstance(n_series, bool) or not isinstance(n_series, (int, np.integer)) or n_series < 1:
        raise ValueError(f"n_series must be an integer >= 1, got {n_series!r}")
    return int(n_series)


def unit_rotor_fluctuation(
    mean_wind_speed_m_s,
    duration_s,
    dt_s,
    seed,
    rotor_radius_m=ROTOR_RADIUS_M,
    n_series=1,
    length_scale_m=KAIMAL_LENGTH_SCALE_M,
    coherence_length_m=COHERENCE_LENGTH_M,
) -> np.ndarray:
    """Zero-mean rotor-effective fluctuations for a point sigma of 1 m/s, (n_series, n_samples).

    The spectrum's shape depends on the mean wind speed (through L/U and f/U) but its level is
    sigma^2, so ``mean + TI * mean * unit_rotor_fluctuation(mean, ...)`` is the rotor-effective
    wind speed at turbulence intensity TI (that is what ``rotor_effective_wind_speed`` returns).
    Its standard deviation is ``rotor_effective_sigma(1.0, mean, ..., duration_s, dt_s)``, about
    0.6 for the DTU 10 MW rotor at 9 m/s: it is *not* normalised to unit rotor sigma.

    Series i depends only on (seed, i), not on ``n_series``: asking for more series keeps the
    first ones. Each series is periodic with period ``n_samples * dt_s``.
    """
    seed = _check_seed(seed)
    n_series = _check_n_series(n_series)
    n = _n_samples(duration_s, dt_s)
    frequency, df = _series_frequencies(n, dt_s)
    spectrum = rotor_effective_spectrum(
        frequency, 1.0, mean_wind_speed_m_s, rotor_radius_m, length_scale_m, coherence_length_m
    )
    # x_j = sum_k sqrt(2 S_k df) cos(2 pi k j / n + phi_k) is irfft of X_k = n/2 a_k e^{i phi_k}.
    amplitude = np.sqrt(2.0 * spectrum * df) * (0.5 * n)
    coefficients = np.zeros((n_series, n // 2 + 1), dtype=complex)
    for i, child in enumerate(np.random.SeedSequence(seed).spawn(n_series)):
        phase = np.random.default_rng(child).uniform(0.0, 2.0 * math.pi, frequency.size)
        coefficients[i, 1 : frequency.size + 1] = amplitude * np.exp(1j * phase)
    return np.fft.irfft(coefficients, n=n, axis=1)


def rotor_effective_wind_speed(
    mean_wind_speed_m_s,
    turbulence_intensity,
    duration_s,
    dt_s,
    seed,
    rotor_radius_m=ROTOR_RADIUS_M,
    n_series=1,
    length_scale_m=KAIMAL_LENGTH_SCALE_M,
    coherence_length_m=COHERENCE_LENGTH_M,
) -> np.ndarray:
    """Rotor-effective wind speed series [m/s], shape (n_series, round(duration/dt) + 1).

    Point turbulence intensity ``turbulence_intensity`` (sigma = TI * mean) filtered by the
    rotor; the mean of each series is the requested mean (to rounding), TI 0 gives a constant.
    Same seed, same series; the series are mutually independent. Negative speeds are possible
    in principle only at absurd TI and are not clipped.
    """
    mean = _check_positive(mean_wind_speed_m_s, "mean_wind_speed_m_s")
    ti = turbulence_intensity
    if isinstance(ti, bool) or not isinstance(ti, (int, float, np.number)):
        raise ValueError(f"turbulence_intensity must be a number, got {ti!r}")
    if not (math.isfinite(ti) and 0.0 <= ti < 1.0):
        raise ValueError(f"turbulence_intensity must be in [0, 1), got {ti}")
    fluctuation = unit_rotor_fluctuation(
        mean,
        duration_s,
        dt_s,
        seed,
        rotor_radius_m,
        n_series,
        length_scale_m,
        coherence_length_m,
    )
    # Remove the rounding residue of the mean so it is the requested one to the last bits.
    fluctuation -= fluctuation.mean(axis=1, keepdims=True)
    return mean + (ti * mean) * fluctuation


# ---------------------------------------------------------------------------- the map's grid


def wind_field_grid(
    turbine_x_m,
    turbine_y_m,
    rotor_diameter_m: float,
    *,
    margin_upstream_d: float = 2.0,
    margin_downstream_d: float = 6.0,
    margin_side_d: float = 2.0,
    spacing_d: float = 0.25,
    max_cells: int = 4096,
) -> tuple[np.ndarray, np.ndarray]:
    """Axes ``(x_m, y_m)`` of a map grid around the layout (wind from the west, +x downstream):
    margins in rotor diameters, ``spacing_d`` widened as needed to keep ``nx * ny <= max_cells``."""
    x = np.asarray(turbine_x_m, dtype=float).reshape(-1)
    y = np.asarray(turbine_y_m, dtype=float).reshape(-1)
    if x.size == 0 or x.size != y.size:
        raise ValueError("turbine_x_m and turbine_y_m must be non-empty and of one length")
    if not (math.isfinite(rotor_diameter_m) and rotor_diameter_m > 0.0):
        raise ValueError(f"rotor_diameter_m must be finite and > 0, got {rotor_diameter_m!r}")
    if not (isinstance(max_cells, int) and 4 <= max_cells <= MAX_WIND_FIELD_CELLS):
        raise ValueError(
            f"max_cells must be an int in [4, {MAX_WIND_FIELD_CELLS}], got {max_cells!r}"
        )
    if not (spacing_d > 0.0):
        raise ValueError(f"spacing_d must be > 0, got {spacing_d!r}")
    d = float(rotor_diameter_m)
    x_lo, x_hi = x.min() - margin_upstream_d * d, x.max() + margin_downstream_d * d
    y_lo, y_hi = y.min() - margin_side_d * d, y.max() + margin_side_d * d
    step = spacing_d * d
    while True:
        nx = int(math.floor((x_hi - x_lo) / step)) + 1
        ny = int(math.floor((y_hi - y_lo) / step)) + 1
        if nx * ny <= max_cells:
            break
        step *= 1.1
    return x_lo + step * np.arange(nx), y_lo + step * np.arange(ny)
