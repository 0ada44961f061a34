"""The farm's flow: ambient turbulence and wakes at ``flow_dt_s`` (pure numpy core).

FAST.Farm's split (docs/architecture.md, "The farm's flow and its turbines"): each turbine's
rotor, drivetrain and actuators are stepped at the turbine's rate ``dt_s``
(``windfarm_apc.base.rotor``, behind ``windfarm_apc.base.turbine_io``); the ambient wind and
the wakes are solved here at the low rate ``flow_dt_s``, an integer multiple ``K`` of ``dt_s``,
and the two exchange once per flow step:

- each turbine reports its **wake state** (its thrust coefficient at each of its ticks) once
  per flow step (``take_wake_state``);
- the flow hands each turbine its **rotor-effective wind** for a coming flow step, all ``K``
  samples at once (``advance``).

Flow step ``w`` is the ticks ``(w K, (w + 1) K]`` (the winds the rotors step into). Its winds
are computed one flow step ahead (``lookahead_steps``), once the turbines' wake states up to
tick ``(w - 1) K`` are in: a turbine has a whole flow step of slack to get them, in real time
too. The first flow steps are computed at the start, from the initial state (the farm as if it
had always run so). ``lookahead_steps=0`` computes flow step ``w`` from the states up to ``w K``
(no slack): with ``flow_dt_s == dt_s`` that is the plant that stepped wakes every tick, exactly.

**What the multi-rate coupling changes.** Turbine ``j`` sees turbine ``i``'s wake state of
``d_ij`` ticks ago (``d_ij = round(dx_ij / (c_adv U dt))``, at least one tick). A wake that
travels at least two flow steps (``d_ij >= 2 K``; 18 m at 9 m/s and ``flow_dt_s`` 1 s) reads
exactly the state it read when the plant stepped wakes every tick. A shorter one reads the
newest state the flow holds, that of tick ``(w - 1) K``: it arrives up to ``2 K - d_ij`` ticks
late. Only turbines nearly side by side have such pairs (closer than 18 m along the wind); a
turbine's own wake never acts on itself. With ``flow_dt_s == dt_s`` the coupling is today's
plant but for pairs less than two ticks apart (``lookahead_steps=0``: exactly). The turbulence series, the lanes and the
Taylor delays are the flow's own and unchanged: they do not depend on the rotors.

The mean inflow (deficits on a grid of points over the rotor, root-sum-square superposed,
cubic mean), the rotor turbulence intensity (Crespo-Hernandez, max rule) and the frozen
turbulence per lane are the plant's as documented in ``windfarm_apc_services.plant.farm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from windfarm_apc.base import dtu10mw, quantities
from windfarm_apc.base import wake as wk
from windfarm_apc.base.wake import WakeParams
from windfarm_apc_services.plant import wind


def ticks_per_flow_step(dt_s: float, flow_dt_s: float) -> int:
    """``flow_dt_s / dt_s`` as a whole number; ``ValueError`` naming both if it is not one."""
    dt = quantities.number("dt_s", dt_s, above=0.0)
    flow_dt = quantities.number("flow_dt_s", flow_dt_s, above=0.0)
    ratio = flow_dt / dt
    k = round(ratio)
    if k < 1 or abs(ratio - k) > 1e-9 * max(1.0, ratio):
        raise ValueError(
            f"flow_dt_s ({flow_dt:g} s) must be a whole multiple of dt_s ({dt:g} s), "
            f"got {ratio:.6g} ticks"
        )
    return int(k)


@dataclass(frozen=True)
class FlowWindow:
    """The flow's answer for one flow step: ticks ``first_tick .. first_tick + K - 1``;
    arrays of shape (K, N), turbines in the layout's order."""

    first_tick: int
    rotor_wind_speed_m_s: np.ndarray  # what each rotor steps into (mean + fluctuations)
    mean_rotor_wind_speed_m_s: np.ndarray  # its waked mean inflow, without fluctuations
    rotor_turbulence_intensity: np.ndarray

    @property
    def n_ticks(self) -> int:
        return int(self.rotor_wind_speed_m_s.shape[0])


def _lanes(crosswind_m: np.ndarray, lane_width_m: float) -> np.ndarray:
    """Lane index per turbine: sorted crosswind positions split where the gap exceeds the
    width."""
    order = np.argsort(crosswind_m, kind="stable")
    new_lane = np.concatenate(([0], np.diff(crosswind_m[order]) > lane_width_m))
    lanes = np.empty(crosswind_m.size, dtype=np.intp)
    lanes[order] = np.cumsum(new_lane)
    return lanes


class FarmFlow:
    """The ambient turbulence and the wakes of a farm of N turbines; see the module docstring.

    ``x_m``, ``y_m``: the layout (checked by the caller); ``initial_ct``: each rotor's thrust
    coefficient in its initial state, its wake history filled with it as if it had always run
    so. ``wind_speed_m_s``, ``turbulence_intensity``, ``wind_direction_deg``, ``wake``,
    ``dt_s``, ``duration_s``, ``seed``, ``wake_advection_factor``, ``lane_width_m`` and
    ``fluctuations`` as ``FarmPlant``'s; ``flow_dt_s`` a whole multiple of ``dt_s``.
    """

    def __init__(
        self,
        x_m: np.ndarray,
        y_m: np.ndarray,
        *,
        initial_ct,
        wind_speed_m_s: float,
        turbulence_intensity: float,
        wind_direction_deg: float = 270.0,
        wake: WakeParams | str = "study",
        rotor_diameter_m: float = dtu10mw.ROTOR_DIAMETER_M,
        dt_s: float = 0.1,
        flow_dt_s: float | None = None,
        duration_s: float = 600.0,
        seed: int = 0,
        wake_advection_factor: float = 1.0,
        lane_width_m: float | None = None,
        fluctuations: bool = True,
        lookahead_steps: int = 1,
    ) -> None:
        if lookahead_steps not in (0, 1):
            raise ValueError(f"lookahead_steps must be 0 or 1, got {lookahead_steps!r}")
        self.lookahead_steps = lookahead_steps
        self.params = wk.as_wake_params(wake)
        self.x_m = np.asarray(x_m, dtype=float)
        self.y_m = np.asarray(y_m, dtype=float)
        self.n_turbines = n = self.x_m.size
        self.wind_speed_m_s = u = quantities.number("wind_speed_m_s", wind_speed_m_s, above=0.0)
        self.turbulence_intensity = quantities.number(
            "turbulence_intensity", turbulence_intensity, minimum=0.0
        )
        self.wind_direction_deg = quantities.number("wind_direction_deg", wind_direction_deg)
        self.dt_s = dt = quantities.number("dt_s", dt_s, above=0.0)
        self.flow_dt_s = dt if flow_dt_s is None else float(flow_dt_s)
        self.ticks_per_step = k_flow = ticks_per_flow_step(dt, self.flow_dt_s)
        self.duration_s = quantities.number("duration_s", duration_s, above=0.0)
        self.wake_advection_factor = quantities.number(
            "wake_advection_factor", wake_advection_factor, above=0.0
        )
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"seed must be an integer, got {seed!r}")
        self.rotor_diameter_m = d = quantities.number(
            "rotor_diameter_m", rotor_diameter_m, above=0.0
        )
        lane_width = (
            0.5 * d
            if lane_width_m is None
            else quantities.number("lane_width_m", lane_width_m, minimum=0.0)
        )
        ct0 = np.broadcast_to(np.asarray(initial_ct, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(ct0)):
            raise ValueError("initial_ct must be finite")
        self._ti_amb = ti_amb = float(wk.floored_ti(self.turbulence_intensity, self.params))
        self._free_speed = np.full(n, u)
        self._free_ti = np.full(n, ti_amb)

        # Geometry in the wind-aligned frame.
        downstream, crosswind = wk.wind_aligned_coordinates(
            self.x_m, self.y_m, self.wind_direction_deg
        )
        self._downstream_m = downstream
        self._crosswind_m = crosswind
        self._grid_dy, self._grid_dz = wk.rotor_grid_offsets_m(d, self.params)

        # Source -> target pairs (target at least 0.1 m downstream), grouped by target.
        tgt, src = np.nonzero(downstream[:, None] - downstream[None, :] > 0.1)
        self._pair_src = src
        dx = downstream[tgt] - downstream[src]
        dy = crosswind[tgt] - crosswind[src]
        self._pair_dx_m = dx
        self._pair_r_sq = (dy[:, None] + self._grid_dy) ** 2 + self._grid_dz**2  # (pairs, points)
        in_range = (dx <= self.params.added_ti_max_distance_d * d) & (
            np.abs(dy) < self.params.added_ti_max_lateral_d * d
        )
        # Crespo-Hernandez without the induction factor, masked to its range.
        self._pair_ti_factor = in_range * (
            self.params.ti_constant
            * ti_amb**self.params.ti_initial
            * np.power(dx / d, self.params.ti_downstream)
        )
        self._inv_points = 1.0 / self._grid_dy.size
        self._waked, starts = np.unique(tgt, return_index=True)
        self._starts = starts
        delays = np.maximum(np.rint(dx / (self.wake_advection_factor * u * dt)), 1).astype(np.intp)
        self.wake_delay_ticks = delays
        #: the pairs whose wake reads a newer state than its travel time (docstring)
        self.short_pairs = int(np.count_nonzero(delays < (1 + lookahead_steps) * k_flow))
        # Ring of the wake states (Ct reported by the rotors, the rotor TI computed here), one
        # row per tick: rows from the oldest a pair reads to the look-ahead's end are live.
        self._history_len = (
            (int(delays.max()) if delays.size else 1) + (1 + lookahead_steps) * k_flow + 1
        )
        self._history_ct = np.empty(self._history_len * n)
        self._history_ti = np.empty(self._history_len * n)
        self._pair_delay = delays

        # Turbulence series.
        taylor = np.rint((downstream - downstream.min()) / (u * dt)).astype(np.intp)
        self.taylor_delay_ticks = taylor
        n_samples = int(math.ceil(self.duration_s / dt)) + int(taylor.max()) + 1
        self.lanes = _lanes(crosswind, lane_width)
        self._series = None
        if bool(fluctuations):
            self._build_series(int(seed), n_samples, 0.5 * d)

        # The initial state, as if it had always been so: Ct given, the rotor TI settled.
        self._history_ct[:] = np.tile(ct0, self._history_len)
        rotor_ti = np.full(n, ti_amb)
        for _ in range(n):  # a rotor's TI depends on its upstream wakes' widths: settle it
            self._history_ti[:] = np.tile(rotor_ti, self._history_len)
            _, new_ti = self._mean_inflow(0, 0)
            if np.array_equal(new_ti, rotor_ti):
                break
            rotor_ti = new_ti
        self._history_ti[:] = np.tile(rotor_ti, self._history_len)
        #: the newest tick whose wake states are all in (rows up to it are the rotors')
        self.known_tick = 0
        # per turbine: its newest tick reported (its first report starts at tick 0)
        self._reported = np.full(n, -1, dtype=np.int64)
        wind_0, mean_0, ti_0 = self._inflow(0, -1)
        self.initial = FlowWindow(0, wind_0[None, :], mean_0[None, :], ti_0[None, :])
        self._windows: dict[int, FlowWindow] = {}
        for step in range(lookahead_steps + 1):  # from the initial state only
            self._compute_window(step, -1)

    # --- public ---
    def window(self, step: int) -> FlowWindow:
        """The winds of flow step ``step`` (ticks ``step K + 1 .. (step + 1) K``), computed."""
        try:
            return self._windows[step]
        except KeyError:
            raise ValueError(
                f"flow step {step} is not computed (have {sorted(self._windows)}): its wake "
                "states are not all in"
            ) from None

    def inflow_at(self, tick: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rotor wind, mean wind, rotor TI) of every turbine at ``tick`` (computed)."""
        if tick == 0:
            w = self.initial
            return (
                w.rotor_wind_speed_m_s[0],
                w.mean_rotor_wind_speed_m_s[0],
                w.rotor_turbulence_intensity[0],
            )
        step, row = divmod(tick - 1, self.ticks_per_step)
        w = self.window(step)
        return (
            w.rotor_wind_speed_m_s[row],
            w.mean_rotor_wind_speed_m_s[row],
            w.rotor_turbulence_intensity[row],
        )

    def take_wake_state(self, turbine: int | slice, first_tick: int, ct) -> None:
        """The wake state (thrust coefficient) of ``turbine`` (an index, or a slice of them)
        at ticks ``first_tick, first_tick + 1, ...`` (``ct`` of shape (ticks,) or, for a
        slice, (ticks, turbines)). Ticks already past are ignored; a gap is an error."""
        values = np.asarray(ct, dtype=float)
        if values.ndim == 0:
            values = values[None]
        cols = np.arange(self.n_turbines)[turbine]
        cols = np.atleast_1d(cols)
        if values.ndim == 1:
            values = values[:, None]
        if values.shape[1] != cols.size:
            raise ValueError(f"ct: {values.shape[1]} columns for {cols.size} turbines")
        if not np.all(np.isfinite(values)):
            raise ValueError("ct must be finite")
        newest = self._reported[cols]
        if np.any(first_tick > newest + 1):
            raise ValueError(
                f"wake state from tick {first_tick}: turbines {cols.tolist()} reported up to "
                f"{newest.tolist()} (a gap)"
            )
        n = self.n_turbines
        for row, tick in enumerate(range(first_tick, first_tick + values.shape[0])):
            fresh = tick > newest
            if not np.any(fresh):
                continue
            slot = (tick % self._history_len) * n
            self._history_ct[slot + cols[fresh]] = values[row, fresh]
        self._reported[cols] = np.maximum(newest, first_tick + values.shape[0] - 1)

    def ready(self, boundary_tick: int) -> bool:
        """Whether every turbine's wake state up to ``boundary_tick`` is in."""
        return bool(np.all(self._reported >= boundary_tick))

    def advance(self) -> FlowWindow:
        """Compute the next flow step's winds from the wake states up to the next boundary
        (``known_tick + K``, every turbine's in: ``ready``), and return them."""
        boundary = self.known_tick + self.ticks_per_step
        if not self.ready(boundary):
            late = np.nonzero(self._reported < boundary)[0].tolist()
            raise ValueError(f"advance: wake states up to tick {boundary} missing for {late}")
        self.known_tick = boundary
        step = boundary // self.ticks_per_step + self.lookahead_steps
        self._compute_window(step, boundary)
        for old in [s for s in self._windows if s < step - 2]:
            del self._windows[old]
        return self._windows[step]

    def wind_field(self, x_m, y_m, tick: int | None = None) -> np.ndarray:
        """Hub-height mean wind speed [m/s] at points (any matching shapes), from every
        turbine's wake state of ``tick`` (default: the newest all are in) and its rotor TI:
        a picture of the wakes as they would settle, for maps. No turbulent fluctuations."""
        tick = self.known_tick if tick is None else int(tick)
        x = np.asarray(x_m, dtype=float)
        y = np.asarray(y_m, dtype=float)
        x, y = np.broadcast_arrays(x, y)
        downstream, crosswind = wk.wind_aligned_coordinates(
            x.reshape(-1), y.reshape(-1), self.wind_direction_deg
        )
        slot = (tick % self._history_len) * self.n_turbines
        ct = np.clip(self._history_ct[slot : slot + self.n_turbines], 1e-4, 0.9999)
        ti = self._history_ti[slot : slot + self.n_turbines]
        dx = downstream[None, :] - self._downstream_m[:, None]
        dy = crosswind[None, :] - self._crosswind_m[:, None]
        deficit = wk.gauss_velocity_deficit(
            dx, dy, 0.0, ct[:, None], ti[:, None], self.rotor_diameter_m, self.params
        )
        total = self.wind_speed_m_s * (1.0 - np.sqrt(np.sum(deficit * deficit, axis=0)))
        return total.reshape(x.shape)

    # --- internals ---
    def _compute_window(self, step: int, known_tick: int) -> None:
        k_flow = self.ticks_per_step
        n = self.n_turbines
        first = step * k_flow + 1
        wind = np.empty((k_flow, n))
        mean = np.empty((k_flow, n))
        ti = np.empty((k_flow, n))
        for row in range(k_flow):
            tick = first + row
            wind[row], mean[row], ti[row] = self._inflow(tick, known_tick)
            slot = (tick % self._history_len) * n
            self._history_ti[slot : slot + n] = ti[row]
        self._windows[step] = FlowWindow(first, wind, mean, ti)

    def _build_series(self, seed: int, n_samples: int, rotor_radius_m: float) -> None:
        """Unit rotor-effective fluctuations (point sigma 1 m/s): one per lane for the ambient
        turbulence (scaled to TI U here), one per turbine for the wake-added part, from
        separate seed streams.

        Stored sample-major in one table, columns ``[lanes..., turbines...]``, padded at the
        end with a wrapped copy of its start (the series are periodic), so that one ``take``
        with precomputed indices fetches every turbine's two samples of a tick.
        """
        u = self.wind_speed_m_s
        span_s = (n_samples - 1) * self.dt_s  # wind.* returns round(span / dt) + 1 samples
        n_lanes = int(self.lanes.max()) + 1
        ambient = wind.unit_rotor_fluctuation(
            u, span_s, self.dt_s, seed, rotor_radius_m=rotor_radius_m, n_series=n_lanes
        )
        ambient -= ambient.mean(axis=1, keepdims=True)
        ambient *= self.turbulence_intensity * u
        wake_seed = int(np.random.SeedSequence([seed, 1]).generate_state(1)[0])
        wake_unit = wind.unit_rotor_fluctuation(
            u,
            span_s,
            self.dt_s,
            wake_seed,
            rotor_radius_m=rotor_radius_m,
            n_series=self.n_turbines,
        )
        wake_unit -= wake_unit.mean(axis=1, keepdims=True)
        table = np.concatenate([ambient, wake_unit], axis=0).T  # (samples, columns)
        self._n_samples = table.shape[0]
        max_offset = int(self.taylor_delay_ticks.max())
        table = np.concatenate([table, table[: max_offset + 1]], axis=0)
        self._series = np.ascontiguousarray(table).reshape(-1)
        self._series_columns = n_columns = n_lanes + self.n_turbines
        # turbine j reads sample (tick mod n) + max_offset - taylor_j of its columns
        offset = (max_offset - self.taylor_delay_ticks) * n_columns
        self._series_read = np.concatenate(
            [offset + self.lanes, offset + n_lanes + np.arange(self.n_turbines)]
        )

    def _mean_inflow(self, tick: int, known_tick: int) -> tuple[np.ndarray, np.ndarray]:
        """(waked mean rotor-effective wind speed, rotor TI) of every turbine at ``tick`` from
        the delayed wake states in the history, none newer than ``known_tick`` (the hot path:
        few, fused numpy calls)."""
        n = self.n_turbines
        u = self.wind_speed_m_s
        speed = self._free_speed.copy()
        rotor_ti = self._free_ti.copy()
        if self._pair_src.size == 0:
            return speed, rotor_ti
        p = self.params
        read_tick = np.minimum(tick - self._pair_delay, known_tick)
        rows = (read_tick % self._history_len) * n + self._pair_src
        ct = self._history_ct.take(rows)
        np.minimum(ct, 0.9999, out=ct)  # FLORIS's clip of Ct (the tables reach above 1)
        np.maximum(ct, 1e-4, out=ct)
        ti = self._history_ti.take(rows)
        centre, sigma = wk.wake_shape_unchecked(self._pair_dx_m, ct, ti, self.rotor_diameter_m, p)
        sigma *= sigma
        deficit = self._pair_r_sq * (-0.5 / sigma)[:, None]
        np.exp(deficit, out=deficit)
        deficit *= (u * centre)[:, None]  # m/s, (pairs, points)
        overlap = (deficit > p.overlap_threshold_m_s).sum(axis=1) * self._inv_points
        deficit *= deficit
        point_speed = np.sqrt(np.add.reduceat(deficit, self._starts, axis=0))
        np.subtract(u, point_speed, out=point_speed)
        cubed = point_speed * point_speed
        cubed *= point_speed
        speed[self._waked] = np.cbrt(cubed.sum(axis=1) * self._inv_points)
        # Crespo-Hernandez with the induction a = (1 - sqrt(1 - Ct)) / 2; max rule per rotor
        induction = np.sqrt(1.0 - ct)
        np.subtract(1.0, induction, out=induction)
        induction *= 0.5
        added = np.power(induction, p.ti_ai, out=induction)
        added *= overlap
        added *= self._pair_ti_factor
        added *= added
        added += self._ti_amb * self._ti_amb
        np.sqrt(added, out=added)
        rotor_ti[self._waked] = np.maximum.reduceat(added, self._starts)
        np.maximum(rotor_ti, self._ti_amb, out=rotor_ti)
        return speed, rotor_ti

    def _inflow(self, tick: int, known_tick: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rotor-effective wind speed, its mean part, rotor TI) at ``tick``."""
        mean_wind, rotor_ti = self._mean_inflow(tick, known_tick)
        if self._series is None:
            return mean_wind, mean_wind.copy(), rotor_ti
        n = self.n_turbines
        samples = self._series.take(
            self._series_read + (tick % self._n_samples) * self._series_columns
        )
        # wake-added part: sqrt(TI_rotor^2 - TI_amb^2) of the free-stream speed
        added = rotor_ti * rotor_ti
        added -= self._ti_amb * self._ti_amb
        np.maximum(added, 0.0, out=added)
        np.sqrt(added, out=added)
        added *= self.wind_speed_m_s
        speed = samples[n:] * added
        speed += samples[:n]
        speed += mean_wind
        np.maximum(speed, 0.0, out=speed)
        return speed, mean_wind, rotor_ti
