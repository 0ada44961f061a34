"""The farm's available power in waked conditions: what the farm would make if every turbine ran
greedy now (pure numpy core, no clock: the caller passes what it knows of this instant).

The sum of each turbine's greedy power at its current inflow overstates it when upstream
turbines are derated: they let more wind through than they would greedy, so a downstream
turbine's present inflow is more than it would get if the farm ran greedy. Here:

1. **Each rotor's waked fraction now.** With the present thrust coefficients ``Ct_i`` the
   steady wake model (``windfarm_apc/base/wake.py``) gives every rotor-effective wind speed as
   ``u_j = g_j U_j``: deficits are fractions of the free stream, superposed as root sum of
   squares and cubic-averaged over the rotor, so ``g_j`` depends on the thrusts, the rotor
   turbulence and the geometry, not on the free-stream speed (except through the 0.05 m/s
   overlap threshold of the wake-added turbulence: two passes settle it).
2. **The free stream that explains the estimated rotor winds**, ``U_j = u_j / g_j`` per turbine
   (``free_stream="per_turbine"``, the default: each turbine's own gusts and lanes), or one
   least-squares speed for the farm, ``U = sum g_j u_j / sum g_j^2`` (``"uniform"``).
3. **A greedy steady solve** in that free stream: turbines visited from upstream to downstream
   (FLORIS's sequential solver, as ``steady_state_farm`` of the plant), each at the greedy
   curve's Ct of its rotor wind, its power from the shipped greedy power curve
   (``dtu10mw.greedy_power_curve()``, interpolated as the plant's ``GreedyCurve``).

Each turbine's present ``Ct`` is taken from its operating point (rotor speed and pitch, both
in every ``TurbineStatus``, and its estimated wind through the tip-speed ratio):
``operating_point_thrust_coefficient``. Not from its power: a given Cp is reached at many
(tip-speed ratio, pitch) points with different Ct, so power and wind alone do not fix the
thrust of a derated rotor.

Cost: O(N^2) in turbines (N sources each evaluated at N rotors of P grid points), three solves
per call; the turbines side by side across the wind (a layer: none more than 0.1 m downstream
of another, so none wakes another) are solved at once, so a 10 x 10 grid costs 10 steps, not
100 (``windfarm_apc/tools/bench/farm_available_power.py``); see ``docs/physics.md``, "Available power
of a waked farm".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from typing import Literal

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base import wake as wk
from windfarm_apc.base.quantities import number
from windfarm_apc.base.rotor_coefficients import RotorCoefficients
from windfarm_apc.base.wake import WakeParams

FreeStream = Literal["per_turbine", "uniform"]
FREE_STREAM_MODES: tuple[str, ...] = ("per_turbine", "uniform")

# Passes of the present-thrust solve: the first with each rotor's estimated wind as its free
# stream, the next with the inferred one (only the overlap threshold of the added turbulence,
# in m/s, depends on it); more only if an overlap count still changes.
_MAX_INFERENCE_PASSES = 4
# As the plant's rotors: the tip-speed ratio at a standstill wind.
_MIN_WIND_SPEED_FOR_TSR_M_S = 1.0e-6


# --- the greedy curve ---
@dataclass(frozen=True)
class GreedyTable:
    """Greedy power and Ct vs wind speed, interpolated linearly; below the first point the
    power falls with the cube of the wind speed (constant Cp) and Ct is held, above the last
    one both are held. The one home of this interpolation: the plant's ``GreedyCurve`` is one,
    with the greedy operating point beside."""

    wind_speed_m_s: np.ndarray
    power_w: np.ndarray
    ct: np.ndarray

    @classmethod
    def from_curve(cls, curve: Mapping[str, object] | object | None = None) -> GreedyTable:
        """From ``dtu10mw.greedy_power_curve()`` (the default), a mapping like it, or any object
        with ``wind_speed_m_s``, ``power_w`` and ``ct`` attributes (the plant's GreedyCurve)."""
        if curve is None:
            curve = dtu10mw.greedy_power_curve()
        values = {}
        for key in ("wind_speed_m_s", "power_w", "ct"):
            raw = curve.get(key) if isinstance(curve, Mapping) else getattr(curve, key, None)
            if raw is None:
                raise ValueError(f"greedy_curve: missing {key!r}")
            try:
                array = np.array(raw, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"greedy_curve: {key!r} must be numbers") from None
            if array.ndim != 1 or not np.all(np.isfinite(array)):
                raise ValueError(f"greedy_curve: {key!r} must be a 1-D array of finite numbers")
            values[key] = array
        speeds = values["wind_speed_m_s"]
        if speeds.size < 2 or np.any(np.diff(speeds) <= 0.0) or speeds[0] <= 0.0:
            raise ValueError("greedy_curve: 'wind_speed_m_s' must be > 0 and increase (2+ points)")
        for key, array in values.items():
            if array.size != speeds.size:
                raise ValueError(
                    f"greedy_curve: {key!r} has {array.size} points, not {speeds.size}"
                )
        return cls(**values)

    def power_at(self, wind_speed_m_s) -> np.ndarray:
        u = np.asarray(wind_speed_m_s, dtype=float)
        u0 = self.wind_speed_m_s[0]
        power = np.interp(u, self.wind_speed_m_s, self.power_w)
        if np.any(u < u0):  # rare: keep the common path (the plant's every tick) to one call
            below = self.power_w[0] * np.power(np.clip(u, 0.0, u0) / u0, 3)
            power = np.where(u < u0, below, power)
        return power

    def ct_at(self, wind_speed_m_s) -> np.ndarray:
        return np.interp(wind_speed_m_s, self.wind_speed_m_s, self.ct)


# --- a rotor's present thrust coefficient ---
def operating_point_thrust_coefficient(
    rotor_speed_rad_s,
    pitch_deg,
    wind_speed_m_s,
    coefficients: RotorCoefficients | None = None,
    rotor_radius_m: float = dtu10mw.ROTOR_RADIUS_M,
) -> np.ndarray:
    """Ct of each rotor at its operating point: the plant's lookup (``RotorCoefficients``,
    bilinear in tip-speed ratio ``omega R / V`` and pitch, clamped to the table) at its rotor
    speed, pitch and (estimated) rotor-effective wind speed. ``coefficients``: the DTU 10 MW
    tables by default (built once)."""
    omega = _array("rotor_speed_rad_s", rotor_speed_rad_s, minimum=0.0)
    pitch = _array("pitch_deg", pitch_deg, size=omega.size)
    wind = _array("wind_speed_m_s", wind_speed_m_s, size=omega.size, minimum=0.0)
    radius = number("rotor_radius_m", rotor_radius_m, above=0.0)
    if coefficients is None:
        coefficients = _default_coefficients()
    tsr = omega * radius / np.maximum(wind, _MIN_WIND_SPEED_FOR_TSR_M_S)
    return coefficients.lookup(tsr, pitch)[1]


@cache
def _default_coefficients() -> RotorCoefficients:
    return RotorCoefficients()


# --- the result ---
@dataclass(frozen=True)
class FarmAvailablePower:
    """What the farm would make with every turbine greedy now; arrays per turbine (layout order).

    ``power_w``: the farm's greedy power, the sum of ``turbine_power_w`` (each turbine's greedy
    power in the greedy farm, at ``greedy_rotor_wind_speed_m_s``). ``naive_power_w``: the sum of
    each turbine's greedy power at its present inflow (what the farm summed before: an
    overstatement while upstream turbines are derated). ``free_stream_m_s``: the inferred free
    stream; ``waked_fraction``: each rotor's wind over its free stream at the present thrusts
    (1 unwaked); ``greedy_ct``: the thrusts of the greedy farm.
    """

    power_w: float
    naive_power_w: float
    turbine_power_w: np.ndarray
    greedy_rotor_wind_speed_m_s: np.ndarray
    greedy_ct: np.ndarray
    free_stream_m_s: np.ndarray
    waked_fraction: np.ndarray

    @property
    def wake_loss_of_derating_w(self) -> float:
        """How much the naive sum overstates the farm's greedy power."""
        return self.naive_power_w - self.power_w


# --- the core ---
class FarmAvailablePowerEstimator:
    """The geometry of one farm in one wind direction, set once; ``estimate`` per call.

    ``x_m``, ``y_m``: the layout [m]; ``wind_direction_deg``: meteorological (270 = from the
    west); ``turbulence_intensity``: the ambient TI (floored by the wake model); ``wake``: a
    ``WakeParams`` or a preset name (``"study"``, ``"floris"``); ``greedy_curve``: the shipped
    one by default. Build a new one when the wind direction or the ambient TI changes (it costs
    about one estimate).
    """

    def __init__(
        self,
        x_m,
        y_m,
        *,
        wind_direction_deg: float = 270.0,
        turbulence_intensity: float,
        wake: WakeParams | str = "study",
        greedy_curve: Mapping[str, object] | object | None = None,
        rotor_diameter_m: float = dtu10mw.ROTOR_DIAMETER_M,
    ) -> None:
        self.params = params = wk.as_wake_params(wake)
        self.curve = GreedyTable.from_curve(greedy_curve)
        x = _array("x_m", x_m)
        y = _array("y_m", y_m)
        if x.size != y.size:
            raise ValueError(f"x_m and y_m must be equally long, got {x.size} and {y.size}")
        if np.unique(np.stack([x, y], axis=1), axis=0).shape[0] != x.size:
            raise ValueError("x_m, y_m: two turbines at the same position")
        self.x_m, self.y_m = x, y
        self.n_turbines = x.size
        self.wind_direction_deg = number("wind_direction_deg", wind_direction_deg)
        self.turbulence_intensity = number(
            "turbulence_intensity", turbulence_intensity, minimum=0.0
        )
        if self.turbulence_intensity >= 1.0:
            raise ValueError(f"turbulence_intensity must be < 1, got {self.turbulence_intensity}")
        self.rotor_diameter_m = d = number("rotor_diameter_m", rotor_diameter_m, above=0.0)
        self._ti_amb = float(wk.floored_ti(self.turbulence_intensity, params))
        downstream, crosswind = wk.wind_aligned_coordinates(x, y, self.wind_direction_deg)
        # Everything per pair is kept in upstream-to-downstream order, so that the rotors a
        # source can wake are one slice (those after it): no gathers in the solve.
        order = np.argsort(downstream, kind="stable")
        self._order = order
        down, cross = downstream[order], crosswind[order]
        self._dx = dx = down[None, :] - down[:, None]  # rows: source; columns: rotor
        # layers [a, b) of the sorted turbines none of which is more than 0.1 m downstream of
        # the layer's first: they wake none of each other (the guard below)
        self._layers: list[tuple[int, int]] = []
        start = 0
        for k in range(1, down.size + 1):
            if k == down.size or down[k] - down[start] > 0.1:
                self._layers.append((start, k))
                start = k
        dy = cross[None, :] - cross[:, None]
        self._behind = (dx > 0.1).astype(float)  # FLORIS's guard: no deficit within 0.1 m
        self._dx_pos = np.maximum(dx, 0.0)
        grid_dy, grid_dz = wk.rotor_grid_offsets_m(d, params)
        self._n_points = grid_dy.size
        self._neg_half_r_sq = -0.5 * (np.square(dy[:, :, None] + grid_dy) + np.square(grid_dz))
        # Crespo-Hernandez's geometric factor (range masks included), per pair.
        in_range = (
            (dx > 0.0)
            & (dx <= params.added_ti_max_distance_d * d)
            & (np.abs(dy) < params.added_ti_max_lateral_d * d)
        )
        safe_dx = np.where(dx > 0.0, dx, d)
        self._ti_factor = (
            np.where(
                in_range,
                params.ti_constant
                * self._ti_amb**params.ti_initial
                * np.power(safe_dx / d, params.ti_downstream),
                0.0,
            )
            / self._n_points
        )  # over the points: times the count of points inside the wake

    # --- public ---
    def estimate(
        self,
        rotor_wind_speed_m_s,
        thrust_coefficient,
        *,
        free_stream: FreeStream = "per_turbine",
    ) -> FarmAvailablePower:
        """The farm's greedy power from each turbine's estimated rotor-effective wind speed
        [m/s] and present thrust coefficient (``operating_point_thrust_coefficient``)."""
        n = self.n_turbines
        wind = _array("rotor_wind_speed_m_s", rotor_wind_speed_m_s, size=n, minimum=0.0)
        ct = _array("thrust_coefficient", thrust_coefficient, size=n, minimum=0.0)
        if free_stream not in FREE_STREAM_MODES:
            raise ValueError(
                f"free_stream must be one of {', '.join(FREE_STREAM_MODES)}, got {free_stream!r}"
            )
        free = self.infer_free_stream(wind, ct, free_stream=free_stream)
        fraction = free[1]
        greedy_wind, greedy_ct = self.greedy_inflow(free[0])
        turbine_power = self.curve.power_at(greedy_wind)
        return FarmAvailablePower(
            power_w=float(turbine_power.sum()),
            naive_power_w=float(self.curve.power_at(wind).sum()),
            turbine_power_w=turbine_power,
            greedy_rotor_wind_speed_m_s=greedy_wind,
            greedy_ct=greedy_ct,
            free_stream_m_s=free[0],
            waked_fraction=fraction,
        )

    def infer_free_stream(
        self, rotor_wind_speed_m_s, thrust_coefficient, *, free_stream: FreeStream = "per_turbine"
    ) -> tuple[np.ndarray, np.ndarray]:
        """(free stream [m/s] per turbine, waked fraction per turbine) that explain the rotor
        winds at the present thrusts (inputs as checked by ``estimate``)."""
        wind = np.asarray(rotor_wind_speed_m_s, dtype=float)
        ct = np.asarray(thrust_coefficient, dtype=float)
        guess = wind.copy()
        overlap = None
        for _ in range(_MAX_INFERENCE_PASSES):
            fraction, _, new_overlap = self._solve(guess, ct=ct)
            if free_stream == "uniform":
                speed = float(np.dot(fraction, wind) / np.dot(fraction, fraction))
                guess = np.full(self.n_turbines, speed)
            else:
                guess = wind / fraction
            if overlap is not None and np.array_equal(new_overlap, overlap):
                break
            overlap = new_overlap
        return guess, fraction

    def greedy_inflow(self, free_stream_m_s) -> tuple[np.ndarray, np.ndarray]:
        """(rotor-effective wind speed, Ct) of every turbine with the farm greedy in this free
        stream (per turbine, or one number)."""
        free = np.broadcast_to(np.asarray(free_stream_m_s, dtype=float), (self.n_turbines,))
        fraction, ct, _ = self._solve(free, ct=None)
        return free * fraction, ct

    # --- internals ---
    def _source_terms(
        self, ct: float, ti: float, sigma0: float
    ) -> tuple[float, float, float, float, float]:
        """One source's wake constants: (x0, near-wake sigma less sigma0, far-wake spread, the
        centre's thrust term, the added turbulence's induction term), Ct clipped as FLORIS."""
        p, d = self.params, self.rotor_diameter_m
        c = min(max(ct, 1e-4), 0.9999)
        s = math.sqrt(1.0 - c)
        x0 = (1.0 + s) * (d / math.sqrt(2.0)) / (4.0 * p.alpha * ti + 2.0 * p.beta * (1.0 - s))
        near_sigma = 0.501 * d * math.sqrt(0.5 * c) - sigma0
        return x0, near_sigma, p.ka * ti + p.kb, c * d * d / 8.0, (0.5 * (1.0 - s)) ** p.ti_ai

    def _solve(self, free: np.ndarray, ct: np.ndarray | None):
        """Sorted-sequential steady solve: (waked fraction, Ct used, overlap counts), in the
        layout's order.

        ``ct`` given: the present thrusts; None: greedy, each turbine at the curve's Ct of its
        rotor wind once every turbine upstream of it has been visited. The wake of a source is
        ``wake.wake_shape_unchecked``'s, its far-wake constants in scalars.
        """
        p = self.params
        n, d, n_points = self.n_turbines, self.rotor_diameter_m, self._n_points
        order = self._order
        free_s = free[order]
        ct_s = None if ct is None else ct[order]
        wake_sq = np.zeros((n, n_points))  # summed squared deficit fractions, sorted rotors
        rotor_ti = np.full(n, self._ti_amb)
        fraction = np.empty(n)
        ct_used = np.empty(n)
        overlap_counts = np.zeros((n, n), dtype=np.intp)
        ti_amb_sq = self._ti_amb * self._ti_amb
        sigma0 = d / (2.0 * math.sqrt(2.0))
        # Turbines within 0.1 m of each other downstream wake none of each other (FLORIS's
        # guard), so each such layer's wakes are computed at once; the layer's sources still
        # add their deficits one after the other, in order, so the sums are the same to the bit.
        layers = self._layers
        for a, b in layers:
            for k in range(a, b):
                speed = 1.0 - np.sqrt(wake_sq[k])
                fraction[k] = float(np.dot(speed * speed, speed) / n_points) ** (1.0 / 3.0)
                if ct_s is None:
                    ct_used[k] = float(
                        np.interp(free_s[k] * fraction[k], self.curve.wind_speed_m_s, self.curve.ct)
                    )
                else:
                    ct_used[k] = float(ct_s[k])
            if b == n:
                break
            # per source, as Python floats: the same operations as one source at a time; a
            # layer of one is indexed as a single source (the arrays one dimension less), a
            # larger one with a column per source
            single = b - a == 1
            src = a if single else slice(a, b)
            terms = [
                self._source_terms(float(ct_used[k]), float(rotor_ti[k]), sigma0)
                for k in range(a, b)
            ]
            if single:
                x0, near_sigma, spread, thrust, induction_term = terms[0]
            else:
                x0, near_sigma, spread, thrust, induction_term = np.array(terms).T[:, :, None]
            rest = slice(b, n)
            dx = self._dx[src, rest]
            sigma = (1.0 - np.minimum(dx / x0, 1.0)) * near_sigma + sigma0
            sigma += spread * np.maximum(dx - x0, 0.0)
            inv_sigma_sq = 1.0 / (sigma * sigma)
            centre = 1.0 - np.sqrt(np.maximum(1.0 - thrust * inv_sigma_sq, 0.0))
            centre *= self._behind[src, rest]
            deficit = np.exp(self._neg_half_r_sq[src, rest] * inv_sigma_sq[..., None])
            deficit *= centre[..., None]  # fraction of the free stream, ([sources,] rotors, points)
            # Crespo-Hernandez: the overlap of the wake in m/s of the rotor's free stream
            count = np.count_nonzero(
                deficit * free_s[rest, None] > p.overlap_threshold_m_s, axis=-1
            )
            overlap_counts[src, rest] = count
            added = count * induction_term * self._ti_factor[src, rest]
            added_ti = np.sqrt(added * added + ti_amb_sq)
            for one, ti_one in [(deficit, added_ti)] if single else zip(deficit, added_ti):
                wake_sq[rest] += one * one
                np.maximum(rotor_ti[rest], ti_one, out=rotor_ti[rest])
        back = np.empty(n, dtype=np.intp)
        back[order] = np.arange(n)
        return fraction[back], ct_used[back], overlap_counts


def estimate_farm_available_power(
    x_m,
    y_m,
    rotor_wind_speed_m_s,
    thrust_coefficient,
    *,
    wind_direction_deg: float = 270.0,
    turbulence_intensity: float,
    wake: WakeParams | str = "study",
    greedy_curve: Mapping[str, object] | object | None = None,
    free_stream: FreeStream = "per_turbine",
) -> FarmAvailablePower:
    """One call of ``FarmAvailablePowerEstimator(...).estimate(...)`` (the geometry rebuilt)."""
    estimator = FarmAvailablePowerEstimator(
        x_m,
        y_m,
        wind_direction_deg=wind_direction_deg,
        turbulence_intensity=turbulence_intensity,
        wake=wake,
        greedy_curve=greedy_curve,
    )
    return estimator.estimate(rotor_wind_speed_m_s, thrust_coefficient, free_stream=free_stream)


# --- input checks ---
def _array(name: str, value, size: int | None = None, minimum: float | None = None) -> np.ndarray:
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{name} must be a sequence of numbers, got {value!r}")
    try:
        array = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of numbers") from None
    if array.size == 0:
        raise ValueError(f"{name} must not be empty")
    if size is not None and array.size != size:
        raise ValueError(f"{name} has {array.size} values, expected {size} (one per turbine)")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    if minimum is not None and np.any(array < minimum):
        raise ValueError(f"{name} must be >= {minimum}, got {array.min()}")
    return array
