"""The waked wind-farm plant: a bank of rotors coupled by dynamic wakes (pure numpy core).

Two entry points:

- ``steady_state_farm``: the settled wake field of a farm in greedy operation, solved turbine by
  turbine from upstream to downstream like FLORIS's sequential solver. Used to initialise the
  plant and by ``windfarm-apc steady-farm``.
- ``FarmPlant``: the dynamic plant the controllers act on, stepped with an explicit ``dt_s``.

How the dynamic plant works, per step of ``dt_s``:

1. **Wakes from the actual rotors.** Each turbine emits, every tick, its *wake state*: its
   thrust coefficient from its actual tip-speed ratio and pitch (``RotorOutputs.ct``, so pitching
   to derate weakens its wake) and the turbulence intensity at its rotor (which sets how fast
   its wake widens). The states go into a ring buffer, one row per tick.
2. **Wake advection.** Turbine j sees turbine i's wake state of ``d_ij`` ticks ago, ``d_ij =
   round(dx_ij / (c_adv U dt))`` (at least one tick), ``dx_ij`` the downstream distance and
   ``c_adv`` the ``wake_advection_factor`` (default 1.0, FLORIDyn's published value; FAST.Farm
   and other work advect slower, c_adv 0.6-0.8: a parameter). For 5 D at 9 m/s that is 99 s.
   The steady wake model (``wake.py``) then turns those delayed states into each rotor's mean
   inflow: deficits on a grid of points over the rotor, root-sum-square superposed, cubic mean.
3. **Frozen turbulence (Taylor).** The rotor-effective ambient fluctuation is a Kaimal series
   (``wind.unit_rotor_fluctuation`` times ``TI U``, as ``wind.rotor_effective_wind_speed``)
   per *lane*; turbine j reads its lane's series
   ``dx_j / U`` later than the most upstream position of the farm, so a downstream rotor sees the
   fluctuations its upstream neighbour saw, one travel time later. Lanes: turbines whose
   crosswind positions lie within ``lane_width_m`` (default half a rotor diameter) of their
   neighbour share one series; distinct lanes get independent series. At 5 D lateral spacing
   the IEC coherence is below 0.03 even at zero frequency (0.47 at 1 D), so independence is the
   honest approximation for rows that are not aligned. On top, each waked rotor gets its own
   wake-added fluctuation: an independent unit series per turbine, scaled by the wake-added
   turbulence intensity ``sqrt(TI_rotor^2 - TI_amb^2)`` (of the free-stream speed) of the tick.
4. **Rotors.** ``RotorBank.step`` integrates the drivetrains and actuators over the step with
   the rotor-effective wind speed of the tick the step ends at (wakes arrive at least one tick
   late and the turbulence is precomputed, so it is known); all readings of a tick are thus of
   one instant: the new state at the new tick's wind speed.

The series span ``duration_s`` plus the longest Taylor delay; beyond that they wrap around.
A turbulence intensity of 0 gives no fluctuations (the wake model still floors the TI it uses,
``WakeParams.ti_floor``, and wakes still add their own turbulence); ``fluctuations=False``
switches all fluctuations off (a mean-flow plant).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from windfarm_apc.base import dtu10mw, quantities
from windfarm_apc.base import wake as wk
from windfarm_apc.base.farm_available_power import GreedyTable
from windfarm_apc.base.rotor import (
    RotorBank,
    RotorCoefficients,
    RotorOutputs,
    RotorParams,
    RotorState,
)
from windfarm_apc.base.wake import WakeParams
from windfarm_apc_services.plant.flow import FarmFlow

GREEDY_CURVE_KEYS = (
    "wind_speed_m_s",
    "power_w",
    "ct",
    "pitch_deg",
    "rotor_speed_rad_s",
    "generator_torque_n_m",
)


# --- the greedy steady-state curve ---
@dataclass(frozen=True)
class GreedyCurve(GreedyTable):
    """The turbine's steady state in greedy operation under its own controller, vs wind speed:
    the greedy power and Ct (``GreedyTable``'s interpolation) and the operating point.

    Interpolated linearly. Below the first tabulated speed the power falls with the cube of the
    wind speed (constant Cp) and everything else is held; above the last one everything is held
    (the plant does not model a cut-out).
    """

    pitch_deg: np.ndarray
    rotor_speed_rad_s: np.ndarray
    generator_torque_n_m: np.ndarray

    @classmethod
    def from_mapping(cls, curve: Mapping[str, object]) -> GreedyCurve:
        """From a dict like ``windfarm_apc.base.dtu10mw.greedy_power_curve()``; extra keys ignored."""
        values = {}
        for key in GREEDY_CURVE_KEYS:
            if key not in curve:
                raise ValueError(f"greedy curve: missing {key!r}")
            array = np.array(curve[key], dtype=float)  # a copy: the loader caches its arrays
            if array.ndim != 1 or not np.all(np.isfinite(array)):
                raise ValueError(f"greedy curve: {key!r} must be a 1-D array of finite numbers")
            values[key] = array
        n = values["wind_speed_m_s"].size
        if n < 2 or np.any(np.diff(values["wind_speed_m_s"]) <= 0.0):
            raise ValueError("greedy curve: 'wind_speed_m_s' must increase, at least 2 points")
        for key, array in values.items():
            if array.size != n:
                raise ValueError(f"greedy curve: {key!r} has {array.size} points, expected {n}")
        return cls(**values)

    def operating_point(self, wind_speed_m_s) -> RotorState:
        """Rotor speed, pitch and generator torque of the greedy steady state."""
        u = np.asarray(wind_speed_m_s, dtype=float)
        return RotorState(
            rotor_speed_rad_s=np.interp(u, self.wind_speed_m_s, self.rotor_speed_rad_s),
            pitch_deg=np.interp(u, self.wind_speed_m_s, self.pitch_deg),
            generator_torque_n_m=np.interp(u, self.wind_speed_m_s, self.generator_torque_n_m),
        )


_DEFAULT_GREEDY_CURVE: GreedyCurve | None = None


def default_greedy_curve() -> GreedyCurve:
    """The shipped curve, ``windfarm_apc.base.dtu10mw.greedy_power_curve()``."""
    global _DEFAULT_GREEDY_CURVE
    if _DEFAULT_GREEDY_CURVE is None:
        _DEFAULT_GREEDY_CURVE = GreedyCurve.from_mapping(dtu10mw.greedy_power_curve())
    return _DEFAULT_GREEDY_CURVE


def as_greedy_curve(curve: GreedyCurve | Mapping[str, object] | None) -> GreedyCurve:
    if curve is None:
        return default_greedy_curve()
    if isinstance(curve, GreedyCurve):
        return curve
    return GreedyCurve.from_mapping(curve)


# --- input checks ---
def _layout(x_m, y_m) -> tuple[np.ndarray, np.ndarray]:
    try:
        x = np.asarray(x_m, dtype=float).reshape(-1)
        y = np.asarray(y_m, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError("x_m and y_m must be sequences of numbers") from None
    if x.size == 0 or x.size != y.size:
        raise ValueError(f"x_m and y_m must be non-empty and equally long, got {x.size}, {y.size}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("x_m and y_m must be finite")
    positions = np.stack([x, y], axis=1)
    if np.unique(positions, axis=0).shape[0] != x.size:
        raise ValueError("x_m, y_m: two turbines at the same position")
    return x, y


# --- steady state ---
@dataclass(frozen=True)
class SteadyFarm:
    """Settled greedy operation of a farm, per turbine (in the layout's order)."""

    x_m: np.ndarray
    y_m: np.ndarray
    rotor_wind_speed_m_s: np.ndarray
    power_w: np.ndarray
    ct: np.ndarray
    turbulence_intensity: np.ndarray  # at each rotor, ambient (floored) plus wake-added

    @property
    def total_power_w(self) -> float:
        return float(np.sum(self.power_w))


def steady_state_farm(
    x_m,
    y_m,
    wind_speed_m_s: float,
    turbulence_intensity: float,
    wake: WakeParams | str = "study",
    greedy_curve: GreedyCurve | Mapping[str, object] | None = None,
    wind_direction_deg: float = 270.0,
    rotor_diameter_m: float = dtu10mw.ROTOR_DIAMETER_M,
    operating_points: Mapping[int, Callable[[float], tuple[float, float]]] | None = None,
) -> SteadyFarm:
    """Each turbine's settled rotor-effective wind speed, power and Ct in greedy operation.

    Sorted-sequential, as FLORIS's ``sequential_solver``: turbines are visited from upstream to
    downstream; a turbine's inflow is final once every turbine upstream of it has been visited,
    its Ct then follows from the greedy curve at its rotor-effective wind speed, and its wake
    is added to every turbine downstream. Exact in one pass (no iteration needed).

    ``operating_points`` (optional) maps a turbine's index in the layout to a function of its
    rotor-effective wind speed returning its settled ``(power_w, ct)``, e.g. a derated turbine
    (``windfarm-apc derate-scan``); the other turbines run greedy.
    """
    params = wk.as_wake_params(wake)
    curve = as_greedy_curve(greedy_curve)
    x, y = _layout(x_m, y_m)
    u_inf = quantities.number("wind_speed_m_s", wind_speed_m_s, above=0.0)
    ti = quantities.number("turbulence_intensity", turbulence_intensity, minimum=0.0)
    ti_amb = float(wk.floored_ti(ti, params))
    quantities.number("wind_direction_deg", wind_direction_deg)
    d = quantities.number("rotor_diameter_m", rotor_diameter_m, above=0.0)
    downstream, crosswind = wk.wind_aligned_coordinates(x, y, wind_direction_deg)
    grid_dy, grid_dz = wk.rotor_grid_offsets_m(d, params)
    n = x.size
    wake_sq = np.zeros((n, grid_dy.size))  # summed squared deficits [(m/s)^2] at rotor points
    rotor_ti = np.full(n, ti_amb)
    rotor_speed = np.empty(n)
    ct = np.empty(n)
    points = dict(operating_points or {})
    if any(not (isinstance(i, int) and 0 <= i < n) for i in points):
        raise ValueError(
            f"operating_points: turbine indices must be in [0, {n}), got {sorted(points)}"
        )
    power = np.empty(n)
    for i in np.argsort(downstream, kind="stable"):
        rotor_speed[i] = wk.rotor_effective_wind_speed(u_inf - np.sqrt(wake_sq[i]))
        if i in points:
            power[i], ct[i] = points[i](float(rotor_speed[i]))
        else:
            power[i], ct[i] = curve.power_at(rotor_speed[i]), curve.ct_at(rotor_speed[i])
        dx = downstream - downstream[i]
        dy = crosswind - crosswind[i]
        deficit_m_s = u_inf * wk.gauss_velocity_deficit(
            dx[:, None], dy[:, None] + grid_dy, grid_dz, ct[i], rotor_ti[i], d, params
        )
        wake_sq += deficit_m_s * deficit_m_s
        added = wk.wake_added_ti(dx, dy, deficit_m_s, ct[i], ti_amb, d, params)
        rotor_ti = np.maximum(rotor_ti, np.sqrt(added * added + ti_amb * ti_amb))
    return SteadyFarm(
        x_m=x,
        y_m=y,
        rotor_wind_speed_m_s=rotor_speed,
        power_w=power,
        ct=ct,
        turbulence_intensity=rotor_ti,
    )


# --- the dynamic plant ---
@dataclass(frozen=True)
class FarmSensors:
    """The plant's readings at one tick; arrays of shape (N,) in the layout's order.

    ``available_power_w`` is ground truth, not a sensor a real turbine has: the greedy
    steady-state power at the current rotor-effective wind speed.
    """

    tick: int
    time_s: float
    rotor_wind_speed_m_s: np.ndarray
    rotor_speed_rad_s: np.ndarray
    generator_speed_rad_s: np.ndarray
    pitch_deg: np.ndarray
    generator_torque_n_m: np.ndarray
    generator_power_w: np.ndarray
    thrust_n: np.ndarray
    ct: np.ndarray
    available_power_w: np.ndarray
    out_of_table: np.ndarray


class FarmPlant:
    """N rotors in a farm, coupled by advected wakes: the farm's flow (``flow.FarmFlow``, at
    ``flow_dt_s``) and the rotors (``RotorBank``, at ``dt_s``) in one object, with the
    multi-rate coupling the networked turbines and flow run (the module docstring, and
    ``windfarm_apc_services.plant.flow``).

    Parameters: the layout ``x_m``, ``y_m`` [m] (any positions), the free-stream
    ``wind_speed_m_s``, ``wind_direction_deg`` (meteorological, 270 = from the west, blowing
    towards +x), the ambient ``turbulence_intensity``, ``wake`` (``WakeParams`` or a preset
    name), ``rotor_params``, ``dt_s``, ``flow_dt_s`` (default ``dt_s``: wakes every tick),
    ``lookahead_steps`` (``FarmFlow``'s), ``duration_s`` and ``seed`` of the turbulence series,
    ``wake_advection_factor`` (c_adv), ``greedy_curve`` (default: the shipped one), and the
    initial state: each turbine starts in its greedy steady state at ``initial_wind_speed_m_s``
    (default: the settled waked inflow of ``steady_state_farm``) with its wake history filled
    with that state, as if it had run so forever.
    """

    def __init__(
        self,
        x_m,
        y_m,
        *,
        wind_speed_m_s: float,
        turbulence_intensity: float,
        wind_direction_deg: float = 270.0,
        wake: WakeParams | str = "study",
        rotor_params: RotorParams = RotorParams(),
        dt_s: float = 0.1,
        flow_dt_s: float | None = None,
        lookahead_steps: int | None = None,
        duration_s: float = 600.0,
        seed: int = 0,
        wake_advection_factor: float = 1.0,
        greedy_curve: GreedyCurve | Mapping[str, object] | None = None,
        initial_wind_speed_m_s=None,
        lane_width_m: float | None = None,
        fluctuations: bool = True,
        coefficients: RotorCoefficients | None = None,
    ) -> None:
        self.params = wk.as_wake_params(wake)
        self.curve = as_greedy_curve(greedy_curve)
        self.x_m, self.y_m = _layout(x_m, y_m)
        self.n_turbines = n = self.x_m.size
        self.wind_speed_m_s = u = quantities.number("wind_speed_m_s", wind_speed_m_s, above=0.0)
        self.turbulence_intensity = quantities.number(
            "turbulence_intensity", turbulence_intensity, minimum=0.0
        )
        self.wind_direction_deg = quantities.number("wind_direction_deg", wind_direction_deg)
        self.dt_s = dt = quantities.number("dt_s", dt_s, above=0.0)
        if not isinstance(rotor_params, RotorParams):
            raise ValueError(
                f"rotor_params must be a RotorParams, got {type(rotor_params).__name__}"
            )
        self.rotor_params = rotor_params
        d = 2.0 * rotor_params.rotor_radius_m
        self.rotor_diameter_m = d
        flow_dt = dt if flow_dt_s is None else flow_dt_s
        if lookahead_steps is None:  # wakes every tick: the plant as it always stepped
            lookahead_steps = 0 if flow_dt == dt else 1

        # Rotors in their initial greedy state, wake history as if it had always been so.
        self._greedy_steady: SteadyFarm | None = None
        if initial_wind_speed_m_s is None:
            steady = steady_state_farm(
                self.x_m,
                self.y_m,
                u,
                self.turbulence_intensity,
                self.params,
                self.curve,
                self.wind_direction_deg,
                d,
            )
            initial_speed = steady.rotor_wind_speed_m_s
            self._greedy_steady = steady
        else:
            initial_speed = np.broadcast_to(np.asarray(initial_wind_speed_m_s, dtype=float), (n,))
            if not np.all(np.isfinite(initial_speed)) or np.any(initial_speed <= 0.0):
                raise ValueError("initial_wind_speed_m_s must be finite and > 0")
        self.initial_wind_speed_m_s = np.array(initial_speed, dtype=float)
        state = greedy_initial_state(self.curve, initial_speed, rotor_params)
        self._rotor = RotorBank(
            n,
            params=rotor_params,
            coefficients=coefficients,
            rotor_speed_rad_s=state.rotor_speed_rad_s,
            pitch_deg=state.pitch_deg,
            generator_torque_n_m=state.generator_torque_n_m,
        )
        self.flow = FarmFlow(
            self.x_m,
            self.y_m,
            initial_ct=self._rotor.outputs(initial_speed).ct,
            wind_speed_m_s=u,
            turbulence_intensity=self.turbulence_intensity,
            wind_direction_deg=self.wind_direction_deg,
            wake=self.params,
            rotor_diameter_m=d,
            dt_s=dt,
            flow_dt_s=flow_dt,
            duration_s=duration_s,
            seed=seed,
            wake_advection_factor=wake_advection_factor,
            lane_width_m=lane_width_m,
            fluctuations=fluctuations,
            lookahead_steps=lookahead_steps,
        )
        self.flow_dt_s = self.flow.flow_dt_s
        self.duration_s = self.flow.duration_s
        self.wake_advection_factor = self.flow.wake_advection_factor
        self.wake_delay_ticks = self.flow.wake_delay_ticks
        self.taylor_delay_ticks = self.flow.taylor_delay_ticks
        self.lanes = self.flow.lanes
        self.tick = 0
        wind, mean_wind, rotor_ti = self.flow.inflow_at(0)
        self._record(self._rotor.outputs(wind), wind, mean_wind, rotor_ti)

    # --- public ---
    def sensors(self) -> FarmSensors:
        """The readings of the current tick (no stepping)."""
        return self._sensors

    def step(self, pitch_command_deg, generator_torque_command_n_m) -> FarmSensors:
        """Advance one ``dt_s`` with the commands held; returns the readings of the new tick.

        The rotors integrate over the step with the wind speed of the tick the step ends at
        (the flow computed it ahead: ``FarmFlow``), so that the readings are all of one
        instant. At a flow step's boundary the rotors' wake states go to the flow, which
        computes the coming flow step's winds.
        """
        tick = self.tick + 1
        wind, mean_wind, rotor_ti = self.flow.inflow_at(tick)
        out = self._rotor.step(wind, pitch_command_deg, generator_torque_command_n_m, self.dt_s)
        self.tick = tick
        self._record(out, wind, mean_wind, rotor_ti)
        return self._sensors

    @property
    def time_s(self) -> float:
        return self.tick * self.dt_s

    @property
    def rotor_turbulence_intensity(self) -> np.ndarray:
        """Turbulence intensity at each rotor (ambient, floored, plus wake-added) this tick."""
        return self._rotor_ti.copy()

    @property
    def mean_rotor_wind_speed_m_s(self) -> np.ndarray:
        """Each rotor's waked mean inflow this tick, without the turbulent fluctuations."""
        return self._mean_wind.copy()

    def greedy_steady_state(self) -> SteadyFarm:
        """The farm's true available power in waked conditions: its settled state with every
        turbine greedy in the plant's own free stream, direction, ambient turbulence and wakes
        (``steady_state_farm``; ``.total_power_w`` is the farm's). Ground truth to score the
        farm controller's estimate (``windfarm_apc.base.farm_available_power``) and for the
        trace: the mean flow, without the turbulent fluctuations; whatever the turbines do
        now, so computed once."""
        if self._greedy_steady is None:
            self._greedy_steady = steady_state_farm(
                self.x_m,
                self.y_m,
                self.wind_speed_m_s,
                self.turbulence_intensity,
                self.params,
                self.curve,
                self.wind_direction_deg,
                self.rotor_diameter_m,
            )
        return self._greedy_steady

    def wind_field(self, x_m, y_m) -> np.ndarray:
        """Hub-height mean wind speed [m/s] at points (any matching shapes).

        From every turbine's *current* wake state (Ct and rotor TI of this tick), not the
        delayed one each rotor sees: a picture of the wakes as they would settle, for maps.
        No turbulent fluctuations.
        """
        return self.flow.wind_field(x_m, y_m, self.tick)

    # --- internals ---
    def _record(self, out: RotorOutputs, wind, mean_wind, rotor_ti) -> None:
        """Give this tick's wake state to the flow (advancing it at a boundary) and build
        the tick's readings."""
        self.flow.take_wake_state(slice(None), self.tick, out.ct[None, :])
        if self.tick > 0 and self.tick % self.flow.ticks_per_step == 0:
            self.flow.advance()
        self._wind = wind
        self._mean_wind = mean_wind
        self._rotor_ti = rotor_ti
        self._sensors = FarmSensors(
            tick=self.tick,
            time_s=self.tick * self.dt_s,
            rotor_wind_speed_m_s=wind,
            rotor_speed_rad_s=out.rotor_speed_rad_s,
            generator_speed_rad_s=out.generator_speed_rad_s,
            pitch_deg=out.pitch_deg,
            generator_torque_n_m=out.generator_torque_n_m,
            generator_power_w=out.generator_power_w,
            thrust_n=out.thrust_n,
            ct=out.ct,
            available_power_w=self.curve.power_at(wind),
            out_of_table=out.out_of_table,
        )


def greedy_initial_state(curve: GreedyCurve, wind_speed_m_s, params: RotorParams) -> RotorState:
    """The greedy operating point at ``wind_speed_m_s``, inside the rotor's limits: a turbine's
    state at the start of a run (the plant's, and an agent's own turbine's)."""
    state = curve.operating_point(wind_speed_m_s)
    return RotorState(
        rotor_speed_rad_s=state.rotor_speed_rad_s,
        pitch_deg=np.clip(state.pitch_deg, params.min_pitch_deg, params.max_pitch_deg),
        generator_torque_n_m=np.clip(
            state.generator_torque_n_m, 0.0, params.max_generator_torque_n_m
        ),
    )
