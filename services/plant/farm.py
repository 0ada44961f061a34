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

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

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


# --- calibration of the "study" wake preset ---
#: The study's greedy case (Table 3, case 4): 3 turbines in a row at 5 D, 9 m/s, TI 5 %.
STUDY_GREEDY_TOTAL_POWER_W = 9.834e6
STUDY_GREEDY_MEAN_THRUST_N = (11.70e5, 5.01e5, 5.73e5)
STUDY_SPACING_D = 5.0
STUDY_WIND_SPEED_M_S = 9.0
STUDY_TURBULENCE_INTENSITY = 0.05


def study_row_layout(rotor_diameter_m: float = dtu10mw.ROTOR_DIAMETER_M) -> tuple[list, list]:
    """The study's three turbines, west to east, 5 D apart."""
    spacing_m = STUDY_SPACING_D * rotor_diameter_m
    return [0.0, spacing_m, 2.0 * spacing_m], [0.0, 0.0, 0.0]


def calibrate_study_wake(
    greedy_curve: GreedyCurve | Mapping[str, object] | None = None,
    base: WakeParams = wk.FLORIS_WAKE,
    tolerance: float = 1e-9,
    total_power_w: float = STUDY_GREEDY_TOTAL_POWER_W,
) -> tuple[WakeParams, SteadyFarm]:
    """Fit ``alpha`` (near-wake length) and ``ka`` (far-wake expansion) of ``base`` to the LES.

    Two targets for the study's greedy case (Table 3, case 4, TI 5 %): the farm's total power,
    9.834 MW, and the split between the two waked turbines, taken from their mean thrusts
    (5.01 and 5.73 x 1e5 N): in region 2 both run at the same Ct, so thrust scales with U^2
    and ``U3 / U2 = sqrt(5.73 / 5.01) = 1.069``. Damped Newton iterations on the two
    residuals (total power in MW, speed ratio) with a finite-difference Jacobian, from
    FLORIS's values; returns the fitted parameters and the fitted steady state.
    ``total_power_w`` replaces the LES's total (e.g. by the one our rotor would make in the
    LES's wakes, ``rotor_difference``).
    """
    curve = as_greedy_curve(greedy_curve)
    x, y = study_row_layout()
    ratio_target = math.sqrt(STUDY_GREEDY_MEAN_THRUST_N[2] / STUDY_GREEDY_MEAN_THRUST_N[1])

    def solve(knobs: np.ndarray) -> SteadyFarm:
        params = replace(base, alpha=float(knobs[0]), ka=float(knobs[1]))
        return steady_state_farm(
            x, y, STUDY_WIND_SPEED_M_S, STUDY_TURBULENCE_INTENSITY, params, curve
        )

    def residual(knobs: np.ndarray) -> np.ndarray:
        steady = solve(knobs)
        u = steady.rotor_wind_speed_m_s
        return np.array(
            [
                (steady.total_power_w - total_power_w) / 1e6,
                u[2] / u[1] - ratio_target,
            ]
        )

    knobs = np.array([base.alpha, base.ka])
    r = residual(knobs)
    for _ in range(50):
        if np.max(np.abs(r)) < tolerance:
            break
        jacobian = np.empty((2, 2))
        for k in range(2):
            h = 1e-6 * max(abs(knobs[k]), 1.0)
            bumped = knobs.copy()
            bumped[k] += h
            jacobian[:, k] = (residual(bumped) - r) / h
        step = np.linalg.solve(jacobian, -r)
        scale = 1.0
        while scale > 1e-3:  # halve the step until the residual falls and the knobs stay > 0
            trial = knobs + scale * step
            if np.all(trial > 0.0):
                r_trial = residual(trial)
                if np.max(np.abs(r_trial)) < np.max(np.abs(r)):
                    break
            scale *= 0.5
        knobs, r = trial, r_trial
    else:
        raise ValueError("calibrate_study_wake: no convergence")
    params = replace(base, alpha=float(knobs[0]), ka=float(knobs[1]))
    return params, solve(knobs)


# --- the calibration on more of Table 3: the downstream thrust ratios of cases 1-4 ---
#: Table 3's mean thrusts [N] of T1 / T2 / T3 in the cases the extended calibration uses: the
#: closed-loop cases 1-3 and greedy case 4 (case 0, open loop, asks T2 and T3 for less than
#: they can make, so their thrust is not the greedy one).
STUDY_CASE_MEAN_THRUST_N = {
    1: (8.50e5, 6.50e5, 6.07e5),
    2: (10.33e5, 5.62e5, 5.19e5),
    3: (8.14e5, 6.83e5, 5.99e5),
    4: STUDY_GREEDY_MEAN_THRUST_N,
}
#: The LES rotor's maximum power coefficient and air density (ours: the rotor tables' 0.470 and
#: 1.225 kg/m^3).
LES_ROTOR_CP_MAX = 0.495
LES_AIR_DENSITY_KG_M3 = 1.23


@dataclass(frozen=True)
class WakeKnob:
    """One parameter of ``WakeParams`` the calibration may move, its bounds and their reason."""

    name: str
    lower: float
    upper: float
    reason: str


#: The three knobs of the extended calibration and their bounds (docs/physics.md, "Wake
#: presets"). Everything else stays FLORIS's.
STUDY_WAKE_KNOBS = (
    WakeKnob(
        "alpha",
        0.58,
        2.196,
        "how fast ambient turbulence shortens the near wake (x0); from FLORIS's 0.58 "
        "(Bastankhah & Porte-Agel 2016, alpha* = 4 alpha = 2.32; the LES recovers faster than "
        "FLORIS's defaults, 9.834 against 7.88 MW, so not slower) up to the value at which the "
        "far wake would start 2 D behind a rotor at Ct 0.777, TI 5 %: closer than that the "
        "Gaussian far-wake form has no support",
    ),
    WakeKnob(
        "ka",
        0.38,
        0.76,
        "how fast the far wake widens with turbulence (k = ka TI + kb); from the published fits "
        "of this form (FLORIS 0.38, Niayifar & Porte-Agel 2016 0.3837) to twice them",
    ),
    WakeKnob(
        "ti_ai",
        wk.TI_AI_RANGE[0],
        wk.TI_AI_RANGE[1],
        "how strongly the wake-added turbulence follows the source's axial induction (derating "
        "T1 lowers T2's turbulence, so T2's wake recovers more slowly); the published "
        "Crespo-Hernandez exponents, FLORIS 0.8 and Crespo & Hernandez 1996 0.8325",
    ),
)


def study_wake_targets(
    total_power_w: float = STUDY_GREEDY_TOTAL_POWER_W,
) -> list[tuple[str, float, str]]:
    """The targets (name, value, what it is) from Table 3.

    In greedy operation (T2, T3 in region 2 at one Ct) and with T2, T3 saturated to greedy in
    cases 1-3 (as the study reports), a downstream turbine's thrust scales with U^2, so the
    ratio of its mean thrust in case c to case 4 is its (U_c / U_4)^2 whatever the rotor's Ct.
    """
    f = STUDY_CASE_MEAN_THRUST_N
    targets = [
        ("greedy_total_power_mw", total_power_w / 1e6, "case 4, farm mean power"),
        ("case4_t3_over_t2_thrust", f[4][2] / f[4][1], "case 4, T3 over T2 mean thrust"),
    ]
    for c in (1, 2, 3):
        for i, name in ((1, "t2"), (2, "t3")):
            targets.append(
                (
                    f"case{c}_{name}_thrust_vs_greedy",
                    f[c][i] / f[4][i],
                    f"case {c} over case 4, {name.upper()} mean thrust, with T1's thrust at "
                    f"{f[c][0] / f[4][0]:.3f} of greedy",
                )
            )
    return targets


def study_t1_thrust_ratios() -> dict[int, float]:
    """T1's mean thrust in cases 1-3 over greedy case 4 (Table 3): the derating to impose."""
    f = STUDY_CASE_MEAN_THRUST_N
    return {c: f[c][0] / f[4][0] for c in (1, 2, 3)}


def study_wake_table3(
    params: WakeParams,
    t1_points: Mapping[int, tuple[float, float]],
    greedy_curve: GreedyCurve | Mapping[str, object] | None = None,
    total_power_w: float = STUDY_GREEDY_TOTAL_POWER_W,
) -> dict:
    """The model's values of ``study_wake_targets`` and the relative residuals.

    ``t1_points`` maps cases 1-3 to T1's settled ``(power_w, ct)`` at its Table 3 thrust ratio
    (the controller's, e.g. ``windfarm-apc calibrate-wakes``); T2 and T3 run greedy.
    Residuals are ``model / target - 1``.
    """
    if sorted(t1_points) != [1, 2, 3]:
        raise ValueError(f"t1_points must give cases 1, 2, 3, got {sorted(t1_points)}")
    curve = as_greedy_curve(greedy_curve)
    x, y = study_row_layout()

    def solve(point=None) -> SteadyFarm:
        points = None if point is None else {0: lambda _u, p=point: (float(p[0]), float(p[1]))}
        return steady_state_farm(
            x,
            y,
            STUDY_WIND_SPEED_M_S,
            STUDY_TURBULENCE_INTENSITY,
            params,
            curve,
            operating_points=points,
        )

    def thrust(steady: SteadyFarm) -> np.ndarray:  # / (0.5 rho A): ratios only
        return steady.ct * steady.rotor_wind_speed_m_s**2

    greedy = solve()
    f_greedy = thrust(greedy)
    values = {
        "greedy_total_power_mw": greedy.total_power_w / 1e6,
        "case4_t3_over_t2_thrust": float(f_greedy[2] / f_greedy[1]),
    }
    cases = {}
    for c in (1, 2, 3):
        steady = solve(t1_points[c])
        f = thrust(steady)
        values[f"case{c}_t2_thrust_vs_greedy"] = float(f[1] / f_greedy[1])
        values[f"case{c}_t3_thrust_vs_greedy"] = float(f[2] / f_greedy[2])
        u = steady.rotor_wind_speed_m_s
        cases[c] = {
            "t1_ct": float(steady.ct[0]),
            "t1_power_mw": float(steady.power_w[0]) / 1e6,
            "rotor_wind_speed_m_s": [float(v) for v in u],
            "turbulence_intensity": [float(v) for v in steady.turbulence_intensity],
            "u2_change": float(u[1] / greedy.rotor_wind_speed_m_s[1] - 1.0),
            "u3_change": float(u[2] / greedy.rotor_wind_speed_m_s[2] - 1.0),
            "total_power_mw": steady.total_power_w / 1e6,
            "gain_vs_greedy_mw": (steady.total_power_w - greedy.total_power_w) / 1e6,
        }
    targets = study_wake_targets(total_power_w)
    residuals = {name: values[name] / target - 1.0 for name, target, _ in targets}
    r = np.array(list(residuals.values()))
    return {
        "params": {k.name: float(getattr(params, k.name)) for k in STUDY_WAKE_KNOBS},
        "values": values,
        "residuals": residuals,
        "rms_residual": float(np.sqrt(np.mean(r * r))),
        "greedy": {
            "rotor_wind_speed_m_s": [float(v) for v in greedy.rotor_wind_speed_m_s],
            "power_mw": [float(v) / 1e6 for v in greedy.power_w],
            "turbulence_intensity": [float(v) for v in greedy.turbulence_intensity],
        },
        "cases": cases,
    }


def fit_study_wake_table3(
    t1_points: Mapping[int, tuple[float, float]],
    greedy_curve: GreedyCurve | Mapping[str, object] | None = None,
    total_power_w: float = STUDY_GREEDY_TOTAL_POWER_W,
    base: WakeParams = wk.FLORIS_WAKE,
    knobs: tuple[WakeKnob, ...] = STUDY_WAKE_KNOBS,
    exclude: tuple[str, ...] = (),
) -> dict:
    """Bounded least squares of ``knobs`` on all of ``study_wake_targets`` (equal weights on
    the relative residuals), from a 3 x 3 grid of starts over the first two knobs' bounds (the
    problem has several local minima); returns the best, as ``study_wake_table3`` plus the
    knobs' bounds, which ones end at a bound, and the Jacobian of the residuals. Targets named
    in ``exclude`` are left out of the fit (their residuals are still reported)."""
    from scipy.optimize import least_squares

    curve = as_greedy_curve(greedy_curve)
    lower = np.array([k.lower for k in knobs])
    upper = np.array([k.upper for k in knobs])
    all_names = [name for name, _, _ in study_wake_targets(total_power_w)]
    unknown = sorted(set(exclude) - set(all_names))
    if unknown:
        raise ValueError(f"exclude: unknown targets {unknown}; valid: {all_names}")
    names = [n for n in all_names if n not in exclude]

    def params_of(v: np.ndarray) -> WakeParams:
        return replace(
            base, **{k.name: float(np.clip(x, k.lower, k.upper)) for k, x in zip(knobs, v)}
        )

    def residual(v: np.ndarray) -> np.ndarray:
        res = study_wake_table3(params_of(v), t1_points, curve, total_power_w)["residuals"]
        return np.array([res[n] for n in names])

    best = None
    minima = []
    for f0 in (0.15, 0.5, 0.85):
        for f1 in (0.15, 0.5, 0.85):
            start = lower + (upper - lower) * np.array([f0, f1] + [0.5] * (len(knobs) - 2))
            sol = least_squares(residual, start, bounds=(lower, upper), x_scale=upper - lower)
            minima.append(
                {
                    "start": [float(v) for v in start],
                    "knobs": [float(v) for v in sol.x],
                    "rms_residual": float(np.sqrt(2.0 * sol.cost / len(names))),
                }
            )
            if best is None or sol.cost < best.cost:
                best = sol
    result = study_wake_table3(params_of(best.x), t1_points, curve, total_power_w)
    span = upper - lower
    result["knobs"] = [
        {
            "name": k.name,
            "value": float(x),
            "lower": k.lower,
            "upper": k.upper,
            "at_bound": bool(min(x - k.lower, k.upper - x) < 1e-3 * s),
            "reason": k.reason,
        }
        for k, x, s in zip(knobs, best.x, span)
    ]
    result["excluded_targets"] = list(exclude)
    result["starts"] = minima  # each start's minimum: the problem has several
    result["jacobian"] = {
        n: {k.name: float(best.jac[i, j]) for j, k in enumerate(knobs)} for i, n in enumerate(names)
    }
    return result


def rotor_difference(
    steady_greedy_total_w: float,
    greedy_curve: GreedyCurve | Mapping[str, object] | None = None,
    rotor: RotorParams | None = None,
) -> dict:
    """What the LES rotor's Cp (0.495 against ours) and air density mean for the calibration
    target: the greedy total our wakes would give with the LES's rotor (all three turbines at
    their optimum in region 2, so every power scales by rho Cp), the total for our rotor that
    is consistent with the LES's 9.834 MW, and whether Table 3's thrusts close with one rotor."""
    curve = as_greedy_curve(greedy_curve)
    rotor = rotor if rotor is not None else RotorParams()
    u = STUDY_WIND_SPEED_M_S
    half_rho_area = 0.5 * rotor.air_density_kg_m3 * math.pi * rotor.rotor_radius_m**2
    cp_ours = float(curve.power_at(u)) / (half_rho_area * u**3)
    ct_ours = float(curve.ct_at(u))
    cp_scale = LES_ROTOR_CP_MAX / cp_ours
    rho_scale = LES_AIR_DENSITY_KG_M3 / rotor.air_density_kg_m3
    f = np.array(STUDY_GREEDY_MEAN_THRUST_N)
    # with one rotor at one Ct in region 2, P_i ~ U_i^3 ~ F_i^1.5: T1's share of 9.834 MW
    t1_share_mw = STUDY_GREEDY_TOTAL_POWER_W / 1e6 * f[0] ** 1.5 / np.sum(f**1.5)
    les_half_rho_area = half_rho_area * rho_scale
    return {
        "cp_max_ours": cp_ours,
        "cp_max_les": LES_ROTOR_CP_MAX,
        "cp_scale": cp_scale,
        "air_density_scale": rho_scale,
        "greedy_total_same_wakes_les_cp_mw": steady_greedy_total_w * cp_scale / 1e6,
        "greedy_total_same_wakes_les_cp_and_density_mw": steady_greedy_total_w
        * cp_scale
        * rho_scale
        / 1e6,
        "rotor_consistent_target_mw": STUDY_GREEDY_TOTAL_POWER_W / cp_scale / 1e6,
        "rotor_consistent_target_with_density_mw": STUDY_GREEDY_TOTAL_POWER_W
        / (cp_scale * rho_scale)
        / 1e6,
        "t1_greedy_thrust_ours_n": half_rho_area * ct_ours * u**2,
        "t1_greedy_thrust_les_n": float(f[0]),
        "t1_ct_implied_by_les_thrust": float(f[0]) / (les_half_rho_area * u**2),
        "t1_ct_ours": ct_ours,
        "les_t1_power_if_one_rotor_mw": float(t1_share_mw),
        "les_t1_cp_if_one_rotor": float(t1_share_mw * 1e6 / (les_half_rho_area * u**3)),
    }
