"""Steady wake model of the farm (the plant's, and the farm controller's estimates): FLORIS v4
"gauss" deficits, "sosfs" superposition and Crespo-Hernandez wake-added turbulence, as pure
vectorised numpy functions. In the base so that any service can use it; the plant's wake
dynamics (advection of the wake states) are in ``services/plant/farm.py``.

The equations are those of FLORIS 4.7 (``floris/core/wake_velocity/gauss.py``,
``wake_turbulence/crespo_hernandez.py``, ``wake_combination/sosfs.py`` and the
``sequential_solver`` in ``solver.py``), restricted to what an aligned farm needs: no yaw, no
veer, no shear, one hub height. With preset ``"floris"`` they reproduce ``FlorisModel("defaults")``
(checked in ``tests/test_floris_crosscheck.py``). What FLORIS's defaults add on top and this
module leaves out: the wake-rotation vortex of its transverse-velocity model, which through
"yaw-added recovery" raises a rotor's turbulence slightly even without yaw (0.4 % on the third
rotor of a 5 D row at 9 m/s, TI 5 %).

Geometry is in a wind-aligned frame: ``dx_m`` downstream of the wake source, ``dy_m`` crosswind
and ``dz_m`` vertical offsets of a point from the wake centre (the source's hub).

Model (Bastankhah & Porte-Agel 2016 with FLORIS's near-wake ramp), for a source with thrust
coefficient ``Ct`` and turbulence intensity ``TI`` at its rotor, ``s = sqrt(1 - Ct)``::

    x0      = D (1 + s) / (sqrt(2) (4 alpha TI + 2 beta (1 - s)))         far-wake onset
    sigma0  = D/2 sqrt(uR / (U + u0)) = D / (2 sqrt(2))
    sigma   = (ka TI + kb)(dx - x0) + sigma0                               dx >= x0
            = (1 - dx/x0) 0.501 D sqrt(Ct/2) + (dx/x0) sigma0              0.1 m < dx < x0
    dU/U_inf = (1 - sqrt(1 - Ct D^2 / (8 sigma^2))) exp(-(dy^2 + dz^2) / (2 sigma^2))

Deficits of several sources add as root sum of squares, in m/s of the free stream. A rotor's
effective wind speed is the cubic mean of the wind speed on a square grid of points over it
(FLORIS's 3 x 3 turbine grid spanning half the rotor radius by default). Wake-added turbulence::

    TI_add = overlap * c a^ai TI_amb^init (dx/D)^down,   a = (1 - s)/2

for 0 < dx <= 15 D and a lateral offset below 2 D, ``overlap`` the fraction of the downstream
rotor's points that the source's wake slows by more than 0.05 m/s; a rotor's turbulence is
``max(TI_amb, max_i sqrt(TI_add_i^2 + TI_amb^2))`` (FLORIS combines by the maximum, not a sum).

The ambient turbulence intensity is floored at ``WakeParams.ti_floor`` before it enters the
model: the Gaussian model's near wake grows without bound as TI -> 0 (x0 = 12.8 D at TI 0 and
Ct 0.777), outside the range it was fitted on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

SQRT_2 = math.sqrt(2.0)

#: The published exponents on the axial induction in the Crespo-Hernandez added-turbulence form
#: ``c a^ai TI^init (x/D)^down``: FLORIS's 0.8 (``default_inputs.yaml`` and the
#: ``CrespoHernandez`` class) and Crespo & Hernandez 1996's own 0.8325 (with c 0.73, init
#: 0.0325). ``WakeParams.ti_ai`` must lie in this range: it is the model's dependence of the
#: added turbulence on the source's induction, and other correlations (Quarton & Ainslie's
#: ``Ct^0.7``) are of another form, not a value of this exponent.
TI_AI_RANGE = (0.8, 0.8325)


@dataclass(frozen=True)
class WakeParams:
    """Parameters of the wake model; defaults are FLORIS 4.7's ``defaults`` configuration.

    Velocity deficit (FLORIS ``GaussVelocityDeficit``): ``alpha``, ``beta`` (near-wake length),
    ``ka``, ``kb`` (far-wake expansion rate ``k = ka TI + kb``). Wake-added turbulence (FLORIS
    ``CrespoHernandez`` with the values of ``default_inputs.yaml``): ``ti_constant``, ``ti_ai``
    (the exponent on the source's axial induction, bounded to ``TI_AI_RANGE``),
    ``ti_initial``, ``ti_downstream``; it acts up to ``added_ti_max_distance_d`` rotor diameters
    downstream and ``added_ti_max_lateral_d`` diameters aside; ``overlap_threshold_m_s`` is the
    deficit above which a rotor point counts as inside a wake. ``ti_floor`` is the lowest
    ambient turbulence intensity the model is evaluated at. ``rotor_grid_points`` per side and
    ``rotor_grid_radius_ratio`` (half-width of the grid over the rotor radius) set the points a
    rotor-effective wind speed is averaged over.
    """

    alpha: float = 0.58
    beta: float = 0.077
    ka: float = 0.38
    kb: float = 0.004
    ti_constant: float = 0.5
    ti_ai: float = 0.8
    ti_initial: float = 0.1
    ti_downstream: float = -0.32
    added_ti_max_distance_d: float = 15.0
    added_ti_max_lateral_d: float = 2.0
    overlap_threshold_m_s: float = 0.05
    ti_floor: float = 0.03
    rotor_grid_points: int = 3
    rotor_grid_radius_ratio: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "rotor_grid_points":
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                    raise ValueError(f"rotor_grid_points must be an integer, got {value!r}")
                if value < 1:
                    raise ValueError(f"rotor_grid_points must be >= 1, got {value}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ValueError(f"{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value}")
        for name in ("alpha", "beta", "added_ti_max_distance_d", "added_ti_max_lateral_d"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("ka", "kb", "ti_constant", "ti_ai", "ti_initial", "overlap_threshold_m_s"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        low, high = TI_AI_RANGE
        if not low <= self.ti_ai <= high:
            raise ValueError(
                f"ti_ai must be in [{low}, {high}], the published Crespo-Hernandez exponents on "
                f"the axial induction (FLORIS {low}, Crespo & Hernandez 1996 {high}), "
                f"got {self.ti_ai}"
            )
        if self.ti_downstream > 0.0:
            raise ValueError(
                f"ti_downstream must be <= 0 (added turbulence decays), got {self.ti_downstream}"
            )
        if not 0.0 <= self.ti_floor < 1.0:
            raise ValueError(f"ti_floor must be in [0, 1), got {self.ti_floor}")
        if not 0.0 < self.rotor_grid_radius_ratio <= 1.0:
            raise ValueError(
                f"rotor_grid_radius_ratio must be in (0, 1], got {self.rotor_grid_radius_ratio}"
            )


#: FLORIS 4.7 ``FlorisModel("defaults")`` (GCH configuration, gauss / sosfs / crespo_hernandez).
FLORIS_WAKE = WakeParams()

#: Calibrated to the study's LES in greedy operation (``calibrate_study_wake`` in
#: ``windfarm_apc/tools/wake_calibration.py``).
#:
#: Knobs: ``alpha`` (how fast ambient turbulence shortens the near wake) and ``ka`` (how fast
#: the far wake widens with turbulence); everything else is FLORIS's. Targets, the study's
#: greedy case (Table 3, case 4: 3 turbines in a row, 5 D, 9 m/s, TI 5 %): total power
#: 9.834 MW, and U3/U2 = sqrt(5.73 / 5.01) = 1.069 from the mean thrusts of the two waked
#: turbines (same Ct in region 2, thrust ~ U^2). Search: damped Newton on the two residuals
#: with a finite-difference Jacobian, starting from FLORIS (alpha 0.58, ka 0.38), with the
#: shipped greedy power curve; ``tests/test_wake.py`` re-runs it and checks these numbers.
#: Result: alpha 1.2372, ka 0.5875 (near-wake onset at 3.2 D instead of 5.3 D for Ct 0.777,
#: TI 5 %); rotors at 9.00 / 6.59 / 7.05 m/s, 5.244 + 2.065 + 2.524 = 9.834 MW (FLORIS's
#: defaults: 9.00 / 5.56 / 5.81 m/s, 7.88 MW). Checked against more of Table 3 (the downstream
#: thrust ratios of cases 1-4, with ``ti_ai`` as a third knob: ``windfarm-apc calibrate-wakes``,
#: docs/physics.md "Wake presets"): kept, as the extended fit gives up 4.3 % of the greedy total
#: for 0.7 % of RMS residual and leaves ``ti_ai`` at its bound.
STUDY_WAKE = replace(FLORIS_WAKE, alpha=1.2372, ka=0.5875)

WAKE_PRESETS: dict[str, WakeParams] = {"floris": FLORIS_WAKE, "study": STUDY_WAKE}


def wake_params(preset_name: str) -> WakeParams:
    """The wake parameters of a named preset; ValueError listing the valid names."""
    try:
        return WAKE_PRESETS[preset_name]
    except (KeyError, TypeError):
        valid = ", ".join(sorted(WAKE_PRESETS))
        raise ValueError(f"unknown wake preset {preset_name!r}: use one of {valid}") from None


def as_wake_params(wake: WakeParams | str) -> WakeParams:
    """A ``WakeParams`` from either itself or a preset name."""
    if isinstance(wake, WakeParams):
        return wake
    if isinstance(wake, str):
        return wake_params(wake)
    raise ValueError(f"wake must be a WakeParams or a preset name, got {type(wake).__name__}")


# --- geometry ---
def wind_aligned_coordinates(x_m, y_m, wind_direction_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(downstream, crosswind) coordinates [m] of points for a meteorological wind direction.

    ``wind_direction_deg`` is where the wind comes from, clockwise from north: 270 blows from
    the west towards +x, and then downstream = x, crosswind = y.
    """
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    theta = math.radians(float(wind_direction_deg))
    sin_t, cos_t = math.sin(theta), math.cos(theta)
    downstream = -sin_t * x - cos_t * y
    crosswind = cos_t * x - sin_t * y
    return downstream, crosswind


def rotor_grid_offsets_m(
    rotor_diameter_m: float, params: WakeParams = FLORIS_WAKE
) -> tuple[np.ndarray, np.ndarray]:
    """(crosswind, vertical) offsets [m] from the hub of the points a rotor is averaged over.

    A square grid of ``rotor_grid_points`` per side over +- ``rotor_grid_radius_ratio`` times
    the rotor radius (FLORIS ``TurbineGrid``), flattened to ``n**2`` points.
    """
    n = params.rotor_grid_points
    half_width = params.rotor_grid_radius_ratio * rotor_diameter_m / 2.0
    side = np.zeros(1) if n == 1 else np.linspace(-half_width, half_width, n)
    dy, dz = np.meshgrid(side, side, indexing="ij")
    return dy.reshape(-1), dz.reshape(-1)


# --- the wake of one source ---
def axial_induction(ct) -> np.ndarray:
    """Axial induction factor of an actuator disk, ``(1 - sqrt(1 - Ct)) / 2``."""
    return 0.5 * (1.0 - np.sqrt(1.0 - np.clip(ct, 0.0, 1.0)))


def floored_ti(turbulence_intensity, params: WakeParams = FLORIS_WAKE) -> np.ndarray:
    return np.maximum(np.asarray(turbulence_intensity, dtype=float), params.ti_floor)


def near_wake_length_m(
    ct, turbulence_intensity, rotor_diameter_m: float, params: WakeParams = FLORIS_WAKE
) -> np.ndarray:
    """Distance from the rotor to the onset of the far wake, FLORIS's ``x0 - x_i``."""
    s = np.sqrt(1.0 - np.clip(ct, 1e-4, 0.9999))
    ti = np.asarray(turbulence_intensity, dtype=float)
    return (
        rotor_diameter_m
        * (1.0 + s)
        / (SQRT_2 * (4.0 * params.alpha * ti + 2.0 * params.beta * (1.0 - s)))
    )


def gauss_wake_shape(
    dx_m, ct, turbulence_intensity, rotor_diameter_m: float, params: WakeParams = FLORIS_WAKE
) -> tuple[np.ndarray, np.ndarray]:
    """(centre-line deficit as a fraction of the free stream, wake width sigma [m]) of a source
    at a downstream distance ``dx_m`` (broadcast). Zero deficit upstream of the source and
    within 0.1 m behind it (FLORIS's guard against a rotor sitting in its own wake)."""
    dx = np.asarray(dx_m, dtype=float)
    ct = np.clip(np.asarray(ct, dtype=float), 1e-4, 0.9999)  # FLORIS's clip of Ct
    ti = np.asarray(turbulence_intensity, dtype=float)
    centre, sigma = wake_shape_unchecked(dx, ct, ti, rotor_diameter_m, params)
    return np.where(dx > 0.1, centre, 0.0), sigma


def wake_shape_unchecked(
    dx_m: np.ndarray,
    ct: np.ndarray,
    ti: np.ndarray,
    rotor_diameter_m: float,
    params: WakeParams,
) -> tuple[np.ndarray, np.ndarray]:
    """``gauss_wake_shape`` for float arrays with Ct already in [1e-4, 0.9999] and no mask:
    the plant's hot path (a few numpy calls, no conversions)."""
    d = rotor_diameter_m
    s = np.sqrt(1.0 - ct)
    one_minus_s = 1.0 - s
    x0 = (1.0 + s) * (d / SQRT_2) / ((4.0 * params.alpha) * ti + (2.0 * params.beta) * one_minus_s)
    # FLORIS's D/2 sqrt(uR / (U + u0)) with uR = U Ct / (2 (1 - s)), u0 = U s: as
    # (1 - s)(1 + s) = Ct, the initial far-wake width is D / (2 sqrt(2)) whatever the thrust.
    sigma0 = d / (2.0 * SQRT_2)
    # Near wake: a linear ramp from 0.501 D sqrt(Ct / 2) at the rotor to sigma0 at x0; far
    # wake: sigma0 + k (dx - x0). One expression for both: the ramp term vanishes for
    # dx >= x0 and the expansion term for dx < x0.
    near_left = 1.0 - np.minimum(dx_m / x0, 1.0)
    sigma = near_left * ((0.501 * d) * np.sqrt(0.5 * ct) - sigma0)
    sigma += sigma0
    sigma += (params.ka * ti + params.kb) * np.maximum(dx_m - x0, 0.0)
    centre = 1.0 - np.sqrt(np.maximum(1.0 - ct * (d * d / 8.0) / (sigma * sigma), 0.0))
    return centre, sigma


def gauss_velocity_deficit(
    dx_m,
    dy_m,
    dz_m,
    ct,
    turbulence_intensity,
    rotor_diameter_m: float,
    params: WakeParams = FLORIS_WAKE,
) -> np.ndarray:
    """Wake velocity deficit as a fraction of the free stream (broadcast over all inputs).

    ``ct`` and ``turbulence_intensity`` are the source's (its local TI, already floored by the
    caller if wanted); ``dy_m``, ``dz_m`` the point's offsets from the wake centre.
    """
    centre, sigma = gauss_wake_shape(dx_m, ct, turbulence_intensity, rotor_diameter_m, params)
    r_sq = np.square(dy_m) + np.square(dz_m)
    return centre * np.exp(-0.5 * r_sq / (sigma * sigma))


def crespo_hernandez_ti(
    dx_m, ct, ambient_ti, rotor_diameter_m: float, params: WakeParams = FLORIS_WAKE
) -> np.ndarray:
    """Crespo-Hernandez wake-added turbulence intensity (no overlap or range masks); 0 at and
    upstream of the source."""
    dx = np.asarray(dx_m, dtype=float)
    downstream = dx > 0.0
    safe_dx = np.where(downstream, dx, rotor_diameter_m)
    ti_add = (
        params.ti_constant
        * np.power(axial_induction(ct), params.ti_ai)
        * np.power(np.asarray(ambient_ti, dtype=float), params.ti_initial)
        * np.power(safe_dx / rotor_diameter_m, params.ti_downstream)
    )
    return np.where(downstream, ti_add, 0.0)


def wake_added_ti(
    dx_m,
    dy_m,
    point_deficit_m_s,
    ct,
    ambient_ti,
    rotor_diameter_m: float,
    params: WakeParams = FLORIS_WAKE,
) -> np.ndarray:
    """Turbulence one source adds at one downstream rotor, FLORIS's sequential-solver rule.

    ``dx_m``, ``dy_m`` are the rotor's hub offsets from the source, shape S;
    ``point_deficit_m_s`` the source's deficit [m/s] at the rotor's grid points, shape S + (P,).
    """
    overlap = np.mean(point_deficit_m_s > params.overlap_threshold_m_s, axis=-1)
    dx = np.asarray(dx_m, dtype=float)
    in_range = (
        (dx > 0.0)
        & (dx <= params.added_ti_max_distance_d * rotor_diameter_m)
        & (np.abs(dy_m) < params.added_ti_max_lateral_d * rotor_diameter_m)
    )
    return overlap * in_range * crespo_hernandez_ti(dx, ct, ambient_ti, rotor_diameter_m, params)


# --- combining several sources at a rotor ---
def rotor_effective_wind_speed(point_speeds_m_s, axis: int = -1) -> np.ndarray:
    """Cubic mean over a rotor's grid points (FLORIS's ``cubic-mean``), the power-equivalent
    uniform wind speed."""
    return np.cbrt(np.mean(np.power(point_speeds_m_s, 3), axis=axis))


def rotor_turbulence_intensity(ambient_ti, added_ti, axis: int = 0) -> np.ndarray:
    """A rotor's turbulence from the turbulence each source adds, FLORIS's maximum rule."""
    ambient = np.asarray(ambient_ti, dtype=float)
    combined = np.sqrt(np.square(added_ti) + np.square(ambient))
    return np.maximum(np.max(combined, axis=axis, initial=0.0), ambient)
