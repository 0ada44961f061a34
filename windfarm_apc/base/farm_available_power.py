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

Cost: O(N^2) in turbines (N sources each evaluated at N rotors of P grid points), up to four
solves per call; the turbines side by side across the wind (a layer: none more than 0.1 m
downstream of another, so none wakes another) are solved at once, so a 10 x 10 grid costs 10
steps, not 100 (``windfarm_apc/tools/bench/farm_available_power.py``). The solves at the present
thrusts (step 1) need no walk from source to source at all: the rotor turbulence is a fixed
point found on the few pairs within the added turbulence's range, then every wake is evaluated
at once, the same to the bit (``_solve_given_thrusts``); only the greedy solve (step 3) walks.
See ``docs/physics.md``, "Available power of a waked farm".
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
        # built now, not in the first estimate (a farm controller's real-time tick)
        self._pair_geometry: _PairGeometry | None = _PairGeometry.build(self, tuple(self._layers))
        self._last_rotor_ti: np.ndarray | None = None  # the last solve's, a guess for the next
        self._last_wakes: tuple | None = None  # (pairs, Ct, TI, deficits, fractions) of the last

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
            fraction, _, new_overlap = self._solve_given_thrusts(guess, ct)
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

    def _pairs(self) -> _PairGeometry:
        """The source-rotor pairs of the present layers (built once per layering)."""
        layers = tuple(self._layers)
        if self._pair_geometry is None or self._pair_geometry.layers != layers:
            self._pair_geometry = _PairGeometry.build(self, layers)
        return self._pair_geometry

    def _solve_given_thrusts(self, free: np.ndarray, ct: np.ndarray):
        """``_solve(free, ct)`` at the present thrusts, the same to the bit, without its walk
        from source to source.

        With the thrusts given, a source's wake depends on the rest only through its rotor
        turbulence (the largest added TI of the sources upstream within range, a function of
        their integer overlap counts), so the rotor TIs are a fixed point ``ti = T(ti)`` of a
        map that is triangular in the upstream order: its one fixed point is the sequential
        solve's. It is found by iterating ``T`` on the pairs within the added turbulence's
        range (a few at each rotor), starting from the last solve's (two or three iterations:
        an overlap count rarely changes); then every wake of every pair is evaluated at once.
        An iteration that has not settled after ``_MAX_TI_ITERATIONS`` hands over to the
        sequential solve."""
        pairs = self._pairs()
        n, order = self.n_turbines, self._order
        free_s = free[order]
        ct_s = ct[order]
        terms = _ThrustTerms(self, ct_s)
        thr = self.params.overlap_threshold_m_s
        ti_amb_sq = self._ti_amb * self._ti_amb
        guess = self._last_rotor_ti
        ti = guess.copy() if guess is not None and guess.size == n else pairs.base_ti.copy()
        s_idx, r_idx = pairs.ti_sources, pairs.ti_rotors
        free_ti = free_s[r_idx, None]
        for _ in range(_MAX_TI_ITERATIONS):
            x0, spread = terms.of_turbulence(ti)
            deficit = _wake_deficit(
                pairs.ti_dx,
                pairs.ti_neg_half_r_sq,
                pairs.ti_behind,
                x0[s_idx],
                terms.near_sigma[s_idx],
                spread[s_idx],
                terms.thrust[s_idx],
                terms.sigma0,
            )
            count = (deficit * free_ti > thr).sum(axis=-1)
            added = count * terms.induction[s_idx] * pairs.ti_factor
            added_ti = np.sqrt(added * added + ti_amb_sq)
            new_ti = pairs.base_ti.copy()
            np.maximum.at(new_ti, r_idx, added_ti)
            if np.array_equal(new_ti, ti):
                break
            ti = new_ti
        else:
            return self._solve(free, ct=ct)
        self._last_rotor_ti = ti
        # the wakes depend on the thrusts and the rotor TIs only (the free stream enters the
        # overlap counts alone): the inference's last pass, which only confirms the counts,
        # finds them as the pass before left them
        last = self._last_wakes
        if last is not None and last[0] is pairs and _same(last[1], ct_s) and _same(last[2], ti):
            deficit, fraction_sorted = last[3], last[4]
        else:
            deficit, fraction_sorted = self._wakes_of_pairs(pairs, terms, ti)
            self._last_wakes = (pairs, ct_s, ti, deficit, fraction_sorted)
        overlap_counts = np.zeros((n, n), dtype=np.intp)
        overlap_counts[pairs.sources, pairs.rotors] = (
            deficit * free_s[pairs.rotors, None] > thr
        ).sum(axis=-1)
        back = np.empty(n, dtype=np.intp)
        back[order] = np.arange(n)
        return fraction_sorted[back], ct_s.astype(float)[back], overlap_counts

    def _wakes_of_pairs(
        self, pairs: _PairGeometry, terms: _ThrustTerms, ti: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(deficit of every pair, waked fraction of every rotor), sorted, at rotor TIs ``ti``:
        every pair at once, source after source (each one's rotors from its layer's end)."""
        n, n_points = self.n_turbines, self._n_points
        x0, spread = terms.of_turbulence(ti)
        sources = pairs.sources
        deficit = _wake_deficit(
            pairs.dx,
            pairs.neg_half_r_sq,
            pairs.behind,
            x0[sources],
            terms.near_sigma[sources],
            spread[sources],
            terms.thrust[sources],
            terms.sigma0,
        )
        # summed source after source, as the sequential solve adds them (numpy's reduce may
        # sum in another order: other bits)
        squared = deficit * deficit
        wake_sq = np.zeros((n, n_points))
        for first_rotor, start, stop in pairs.blocks:
            wake_sq[first_rotor:] += squared[start:stop]
        speed = 1.0 - np.sqrt(wake_sq)
        squared = speed * speed
        fraction = np.array(
            [float(np.dot(squared[k], speed[k]) / n_points) ** (1.0 / 3.0) for k in range(n)]
        )
        return deficit, fraction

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
        pairs = self._pairs()
        wake_sq = np.zeros((n, n_points))  # summed squared deficit fractions, sorted rotors
        # a waked rotor out of every source's added-TI range still takes the max with
        # sqrt(0 + TI_amb^2): given at the start, so the added TI is worked out within range only
        rotor_ti = pairs.base_ti.copy()
        fraction = np.empty(n)
        ct_used = np.empty(n)
        overlap_counts = np.zeros((n, n), dtype=np.intp)
        ti_amb_sq = self._ti_amb * self._ti_amb
        sigma0 = d / (2.0 * math.sqrt(2.0))
        threshold = p.overlap_threshold_m_s
        curve_speed, curve_ct = self.curve.wind_speed_m_s, self.curve.ct
        # Turbines within 0.1 m of each other downstream wake none of each other (FLORIS's
        # guard), so each such layer's wakes are computed at once; the layer's sources still
        # add their deficits one after the other, in order, so the sums are the same to the bit.
        for layer in pairs.sequential:
            a, b = layer.sources
            for k in range(a, b):
                speed = 1.0 - np.sqrt(wake_sq[k])
                fraction[k] = float(np.dot(speed * speed, speed) / n_points) ** (1.0 / 3.0)
                if ct_s is None:
                    ct_used[k] = float(np.interp(free_s[k] * fraction[k], curve_speed, curve_ct))
                else:
                    ct_used[k] = float(ct_s[k])
            if b == n:
                break
            # per source, as Python floats: the same operations as one source at a time; a
            # layer of one is indexed as a single source (the arrays one dimension less), a
            # larger one with a column per source
            terms = [
                self._source_terms(float(ct_used[k]), float(rotor_ti[k]), sigma0)
                for k in range(a, b)
            ]
            if layer.single:
                x0, near_sigma, spread, thrust, induction_term = terms[0]
            else:
                x0, near_sigma, spread, thrust, induction_term = np.array(terms).T[:, :, None]
            deficit = _wake_deficit(
                layer.dx, layer.neg_half_r_sq, layer.behind, x0, near_sigma, spread, thrust, sigma0
            )  # fraction of the free stream, ([sources,] rotors, points)
            # Crespo-Hernandez: the overlap of the wake in m/s of the rotor's free stream, at
            # every rotor with the thrusts given (the counts are compared between passes),
            # within the added TI's range only in the greedy solve (beyond it they add none)
            ti_rotors = layer.ti_rotors
            if ct_s is None:
                overlap = deficit[..., : ti_rotors.stop - b, :] * free_s[ti_rotors, None]
                count = (overlap > threshold).sum(axis=-1)
            else:
                count = (deficit * free_s[b:, None] > threshold).sum(axis=-1)
                overlap_counts[a if layer.single else slice(a, b), b:] = count
                count = count[..., : ti_rotors.stop - b]
            added = count * induction_term * layer.ti_factor
            added_ti = np.sqrt(added * added + ti_amb_sq)
            for one, ti_one in [(deficit, added_ti)] if layer.single else zip(deficit, added_ti):
                wake_sq[b:] += one * one
                np.maximum(rotor_ti[ti_rotors], ti_one, out=rotor_ti[ti_rotors])
        back = np.empty(n, dtype=np.intp)
        back[order] = np.arange(n)
        return fraction[back], ct_used[back], overlap_counts


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """The same numbers to the bit (no NaN here)."""
    return a.shape == b.shape and bool(np.array_equal(a, b))


# Iterations of the rotor-TI fixed point before the sequential solve takes over (it settles in
# two or three: an iteration changes a rotor's TI only where an overlap count changes).
_MAX_TI_ITERATIONS = 8


def _wake_deficit(dx, neg_half_r_sq, behind, x0, near_sigma, spread, thrust, sigma0):
    """Deficit fractions (pairs..., points) of sources with the far-wake constants given, at
    rotors ``dx`` downstream: the operations of ``_solve``, in its order, so the same bits."""
    # in place where it can be (the same operations: a third less time on small arrays)
    sigma = dx / x0  # sigma = (1 - min(dx / x0, 1)) near_sigma + sigma0 + spread max(dx - x0, 0)
    np.minimum(sigma, 1.0, out=sigma)
    np.subtract(1.0, sigma, out=sigma)
    sigma *= near_sigma
    sigma += sigma0
    far = dx - x0
    np.maximum(far, 0.0, out=far)
    far *= spread
    sigma += far
    inv_sigma_sq = np.multiply(sigma, sigma, out=sigma)
    np.divide(1.0, inv_sigma_sq, out=inv_sigma_sq)
    centre = thrust * inv_sigma_sq  # centre = 1 - sqrt(max(1 - thrust / sigma^2, 0)), behind
    np.subtract(1.0, centre, out=centre)
    np.maximum(centre, 0.0, out=centre)
    np.sqrt(centre, out=centre)
    np.subtract(1.0, centre, out=centre)
    centre *= behind
    deficit = neg_half_r_sq * inv_sigma_sq[..., None]
    np.exp(deficit, out=deficit)
    deficit *= centre[..., None]
    return deficit


class _ThrustTerms:
    """``FarmAvailablePowerEstimator._source_terms`` of every source (sorted) at given thrusts,
    as arrays: the parts that depend on Ct once, the two that depend on the rotor TI per call
    of ``of_turbulence``; the same operations as the scalar ones, so the same bits."""

    def __init__(self, estimator: FarmAvailablePowerEstimator, ct_sorted: np.ndarray) -> None:
        p, d = estimator.params, estimator.rotor_diameter_m
        self.params, self.d = p, d
        self.sigma0 = sigma0 = d / (2.0 * math.sqrt(2.0))
        c = np.minimum(np.maximum(ct_sorted, 1e-4), 0.9999)
        self.s = s = np.sqrt(1.0 - c)
        self.near_sigma = 0.501 * d * np.sqrt(0.5 * c) - sigma0
        self.thrust = c * d * d / 8.0
        # Python's power, as the scalar terms (numpy's may round differently)
        self.induction = np.array([float(x) ** p.ti_ai for x in 0.5 * (1.0 - s)])
        self._x0_numerator = (1.0 + s) * (d / math.sqrt(2.0))
        self._x0_thrust = 2.0 * p.beta * (1.0 - s)

    def of_turbulence(self, ti: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x0, far-wake spread) of every source at rotor TIs ``ti``."""
        p = self.params
        x0 = self._x0_numerator / (4.0 * p.alpha * ti + self._x0_thrust)
        return x0, p.ka * ti + p.kb


@dataclass(frozen=True)
class _PairGeometry:
    """Which source wakes which rotor in the sorted-sequential solve of one layering, as arrays:
    every pair (a source in an earlier layer than the rotor) in a square with no wake elsewhere,
    and the pairs within the added turbulence's range as a list."""

    layers: tuple[tuple[int, int], ...]
    # every pair, source after source, each source's rotors those after its layer, in order
    sources: np.ndarray
    rotors: np.ndarray
    dx: np.ndarray
    behind: np.ndarray  # FLORIS's guard
    neg_half_r_sq: np.ndarray  # (pairs, points)
    blocks: tuple[tuple[int, int, int], ...]  # (first rotor, first pair, end) of each source
    base_ti: np.ndarray  # a rotor's TI before any added: ambient, or sqrt(0 + TI^2) if waked
    ti_sources: np.ndarray
    ti_rotors: np.ndarray
    ti_dx: np.ndarray
    ti_behind: np.ndarray
    ti_neg_half_r_sq: np.ndarray
    ti_factor: np.ndarray
    sequential: tuple[_LayerGeometry, ...]

    @classmethod
    def build(cls, e: FarmAvailablePowerEstimator, layers) -> _PairGeometry:
        n = e.n_turbines
        layer_of = np.empty(n, dtype=np.intp)
        for index, (a, b) in enumerate(layers):
            layer_of[a:b] = index
        pair = layer_of[:, None] < layer_of[None, :]
        # the last layer casts no wake in the sequential solve
        pair &= (layer_of < len(layers) - 1)[:, None]
        ti_amb = e._ti_amb
        waked = pair.any(axis=0)
        # a pair out of the added TI's range still takes the max with sqrt(0 + TI_amb^2)
        base_ti = np.where(waked, max(ti_amb, float(np.sqrt(0.0 * 0.0 + ti_amb * ti_amb))), ti_amb)
        sources, rotors = np.nonzero(pair)  # row-major: source after source
        starts = np.searchsorted(sources, np.arange(n))
        ends = np.searchsorted(sources, np.arange(n), side="right")
        blocks = tuple(
            (int(rotors[start]), int(start), int(end))
            for start, end in zip(starts, ends)
            if end > start
        )
        ti_pair = pair & (e._ti_factor != 0.0)
        s_idx, r_idx = np.nonzero(ti_pair)
        return cls(
            layers=tuple(layers),
            sources=sources,
            rotors=rotors,
            dx=e._dx[sources, rotors],
            behind=e._behind[sources, rotors],
            neg_half_r_sq=e._neg_half_r_sq[sources, rotors],
            blocks=blocks,
            base_ti=base_ti,
            ti_sources=s_idx,
            ti_rotors=r_idx,
            ti_dx=e._dx[s_idx, r_idx],
            ti_behind=e._behind[s_idx, r_idx],
            ti_neg_half_r_sq=e._neg_half_r_sq[s_idx, r_idx],
            ti_factor=e._ti_factor[s_idx, r_idx],
            sequential=tuple(_LayerGeometry.build(e, a, b) for a, b in layers),
        )


@dataclass(frozen=True)
class _LayerGeometry:
    """One layer's sources ``[a, b)`` of the sequential solve and what their wakes need: the
    pairs with every rotor downstream (``b:``), and the rotors within the added TI's range
    (``ti_rotors``, from ``b``; beyond them no source of the layer adds any)."""

    sources: tuple[int, int]
    single: bool
    dx: np.ndarray
    behind: np.ndarray
    neg_half_r_sq: np.ndarray
    ti_rotors: slice
    ti_factor: np.ndarray

    @classmethod
    def build(cls, e: FarmAvailablePowerEstimator, a: int, b: int) -> _LayerGeometry:
        single = b - a == 1
        src = a if single else slice(a, b)
        in_range = np.nonzero(np.atleast_2d(e._ti_factor[src, b:] != 0.0).any(axis=0))[0]
        stop = b + (int(in_range[-1]) + 1 if in_range.size else 0)
        return cls(
            sources=(a, b),
            single=single,
            dx=e._dx[src, b:],
            behind=e._behind[src, b:],
            neg_half_r_sq=e._neg_half_r_sq[src, b:],
            ti_rotors=slice(b, stop),
            ti_factor=e._ti_factor[src, b:stop],
        )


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
