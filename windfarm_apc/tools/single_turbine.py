"""Single-turbine experiments: the closed-loop power curve and the study's demand-step test.

Both run the real cores (``windfarm_apc.base.rotor`` under ``windfarm_apc.base.turbine_controller``)
in closed loop; nothing here solves the rotor tables directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.rotor import RotorBank, RotorParams
from windfarm_apc.base.turbine_controller import (
    ControllerParams,
    PowerTrackingController,
    TurbineMeasurements,
)
from windfarm_apc_services.plant.wind import rotor_effective_wind_speed

DT_S = 0.1


class ClosedLoopTurbine:
    """One rotor under its controller; ``step(wind, P_dem)`` advances one sample.

    The sample order is the plant's: the controller acts on the readings of tick k and the
    rotor then steps with those commands, so ``P_gen[k+1]`` answers ``P_dem[k]``.
    """

    def __init__(
        self,
        wind_speed_m_s: float,
        controller_params: ControllerParams,
        rotor_params: RotorParams,
        dt_s: float = DT_S,
        tip_speed_ratio: float = 8.0,
        pitch_deg: float = dtu10mw.FINE_PITCH_DEG,
    ):
        self.dt_s = dt_s
        rated_rotor_speed = (
            dtu10mw.RATED_GENERATOR_SPEED_RPM * dtu10mw.RPM_TO_RAD_S / dtu10mw.GEARBOX_RATIO
        )
        # Start near the operating point: the greedy tip-speed ratio, capped at rated speed.
        tsr = min(tip_speed_ratio, rated_rotor_speed * rotor_params.rotor_radius_m / wind_speed_m_s)
        self.rotor = RotorBank.in_equilibrium(
            1, wind_speed_m_s, tip_speed_ratio=tsr, pitch_deg=pitch_deg, params=rotor_params
        )
        out = self.rotor.outputs(wind_speed_m_s)
        self.outputs = out
        self.controller = PowerTrackingController(
            controller_params,
            initial_generator_speed_rad_s=float(out.generator_speed_rad_s[0]),
            initial_pitch_deg=float(out.pitch_deg[0]),
            initial_generator_torque_n_m=float(out.generator_torque_n_m[0]),
        )

    def step(self, wind_speed_m_s: float, p_dem_w: float):
        out = self.outputs
        commands, status = self.controller.step(
            TurbineMeasurements(
                generator_speed_rad_s=float(out.generator_speed_rad_s[0]),
                pitch_deg=float(out.pitch_deg[0]),
            ),
            p_dem_w,
            self.dt_s,
        )
        self.outputs = self.rotor.step(
            wind_speed_m_s, commands.pitch_deg, commands.generator_torque_n_m, self.dt_s
        )
        return self.outputs, status


class RoscoClosedLoopTurbine:
    """One rotor under NREL ROSCO (``windfarm_apc.base.rosco``), the same sample order and
    ``step(wind, P_dem)`` as ``ClosedLoopTurbine``. The rating R comes from the turbine's own
    available-power estimate (``WindSpeedEstimator``, as the agent's); ``close`` shuts ROSCO
    down (its final call)."""

    def __init__(
        self,
        wind_speed_m_s: float,
        rotor_params: RotorParams,
        dt_s: float = DT_S,
        tip_speed_ratio: float = 8.0,
        pitch_deg: float = dtu10mw.FINE_PITCH_DEG,
    ):
        from windfarm_apc.base.rosco import RoscoController
        from windfarm_apc.base.wind_estimator import WindSpeedEstimator

        self.dt_s = dt_s
        rated_rotor_speed = (
            dtu10mw.RATED_GENERATOR_SPEED_RPM * dtu10mw.RPM_TO_RAD_S / dtu10mw.GEARBOX_RATIO
        )
        tsr = min(tip_speed_ratio, rated_rotor_speed * rotor_params.rotor_radius_m / wind_speed_m_s)
        self.rotor = RotorBank.in_equilibrium(
            1, wind_speed_m_s, tip_speed_ratio=tsr, pitch_deg=pitch_deg, params=rotor_params
        )
        out = self.rotor.outputs(wind_speed_m_s)
        self.outputs = out
        first = TurbineMeasurements(
            generator_speed_rad_s=float(out.generator_speed_rad_s[0]),
            pitch_deg=float(out.pitch_deg[0]),
        )
        torque = float(out.generator_torque_n_m[0])
        self.estimator = WindSpeedEstimator(
            initial_generator_speed_rad_s=first.generator_speed_rad_s,
            initial_pitch_deg=first.pitch_deg,
            initial_generator_torque_n_m=torque,
        )
        self.controller = RoscoController(
            dt_s=dt_s,
            initial=first,
            initial_generator_torque_n_m=torque,
            initial_wind_speed_m_s=self.estimator.rotor_wind_speed_m_s,
        )

    def step(self, wind_speed_m_s: float, p_dem_w: float):
        out = self.outputs
        measurements = TurbineMeasurements(
            generator_speed_rad_s=float(out.generator_speed_rad_s[0]),
            pitch_deg=float(out.pitch_deg[0]),
        )
        torque = float(out.generator_torque_n_m[0])
        estimate = self.estimator.step(
            measurements.generator_speed_rad_s, measurements.pitch_deg, torque, self.dt_s
        )
        commands, status = self.controller.step(
            measurements,
            p_dem_w,
            self.dt_s,
            generator_torque_n_m=torque,
            p_available_w=estimate.available_power_w,
            wind_speed_m_s=estimate.rotor_wind_speed_m_s,
        )
        if status.fallback:
            raise RuntimeError(f"ROSCO failed: {status.message}")
        self.outputs = self.rotor.step(
            wind_speed_m_s, commands.pitch_deg, commands.generator_torque_n_m, self.dt_s
        )
        return self.outputs, status

    def close(self) -> None:
        self.controller.close()


TURBINE_CONTROLLERS = ("study", "rosco")


def make_turbine(
    turbine_controller: str,
    wind_speed_m_s: float,
    controller_params: ControllerParams,
    rotor_params: RotorParams,
):
    """A closed-loop turbine under the study's controller or ROSCO."""
    if turbine_controller == "study":
        return ClosedLoopTurbine(wind_speed_m_s, controller_params, rotor_params)
    if turbine_controller == "rosco":
        return RoscoClosedLoopTurbine(wind_speed_m_s, rotor_params)
    raise ValueError(
        f"turbine_controller must be one of {TURBINE_CONTROLLERS}, got {turbine_controller!r}"
    )


def _close(turbine) -> None:
    close = getattr(turbine, "close", None)
    if close is not None:
        close()


def greedy_steady_state(
    wind_speed_m_s: float,
    rotor_params: RotorParams = RotorParams(),
    max_time_s: float = 900.0,
    settle_tolerance: float = 1e-5,
    turbine_controller: str = "study",
) -> dict:
    """Run the greedy turbine (P_dem = rated) at a constant wind until it settles.

    Settled means the rotor speed and pitch change by less than ``settle_tolerance``
    (relative) over 20 s; the values are then averaged over the last 10 s.
    """
    turbine = make_turbine(turbine_controller, wind_speed_m_s, ControllerParams(), rotor_params)
    window = int(round(20.0 / DT_S))
    history = []
    settled = False
    out_of_table = False
    for k in range(int(round(max_time_s / DT_S))):
        out, status = turbine.step(wind_speed_m_s, dtu10mw.RATED_POWER_W)
        history.append(
            (
                float(out.rotor_speed_rad_s[0]),
                float(out.pitch_deg[0]),
                float(out.generator_power_w[0]),
                float(out.ct[0]),
                float(out.tip_speed_ratio[0]),
                float(out.generator_torque_n_m[0]),
                float(out.thrust_n[0]),
            )
        )
        out_of_table = bool(out.out_of_table[0])
        if k >= 2 * window and k % 50 == 0:
            now, before = np.array(history[-1]), np.array(history[-1 - window])
            if (
                abs(now[0] - before[0]) <= settle_tolerance * max(abs(now[0]), 1e-3)
                and abs(now[1] - before[1]) <= settle_tolerance * 10 + 1e-6
            ):
                settled = True
                break
    _close(turbine)
    last = np.array(history[-int(round(10.0 / DT_S)) :])
    mean = last.mean(axis=0)
    return {
        "wind_speed_m_s": float(wind_speed_m_s),
        "power_w": float(mean[2]),
        "ct": float(mean[3]),
        "pitch_deg": float(mean[1]),
        "rotor_speed_rad_s": float(mean[0]),
        "tip_speed_ratio": float(mean[4]),
        "generator_torque_n_m": float(mean[5]),
        "thrust_n": float(mean[6]),
        "settle_time_s": float(len(history) * DT_S),
        "settled": settled,
        # The Cp/Ct table stops at 24.75 deg of pitch: near cut-out the pitch the rotor needs
        # lies beyond it, the lookup clamps, and the point is flagged rather than extrapolated.
        "out_of_table": out_of_table,
    }


def greedy_power_curve(
    wind_speeds_m_s=None, rotor_params: RotorParams = RotorParams(), turbine_controller="study"
) -> list[dict]:
    if wind_speeds_m_s is None:
        wind_speeds_m_s = np.arange(4.0, 25.0 + 1e-9, 0.5)
    return [
        greedy_steady_state(float(u), rotor_params, turbine_controller=turbine_controller)
        for u in wind_speeds_m_s
    ]


# --- the study's section 3.2 demand-step test ---

# (start time s, demand MW) at 9 m/s, where the greedy turbine makes about 5.2 MW: steps down
# and up inside what the wind allows, one up to 6.5 MW (beyond it: the turbine saturates),
# and back down from saturation.
STEP_SEQUENCE_MW = (
    (0.0, 4.0),
    (100.0, 2.5),
    (200.0, 4.0),
    (300.0, 3.0),
    (400.0, 6.5),
    (500.0, 3.5),
    (600.0, 4.5),
)
STEP_TEST_DURATION_S = 700.0
# A turbine "follows as a pure delay" while |P_gen[k] - P_dem[k-1]| stays within 0.5 % of rated
# power (the setpoint accuracy grid codes ask of a plant: docs/grid-code.md, "Setpoint accuracy").
DELAY_TOLERANCE_W = 0.005 * dtu10mw.RATED_POWER_W
STUDY_RATES_KW_S = {"II": (112.0, -592.0), "I": (545.0, -593.0)}


@dataclass
class StepTestResult:
    time_s: np.ndarray
    p_dem_w: np.ndarray
    p_gen_w: np.ndarray
    generator_speed_rad_s: np.ndarray
    pitch_deg: np.ndarray
    saturated: np.ndarray
    summary: dict


def step_demand_w(time_s: np.ndarray) -> np.ndarray:
    starts = np.array([t for t, _ in STEP_SEQUENCE_MW])
    values = np.array([p for _, p in STEP_SEQUENCE_MW]) * 1e6
    return values[np.searchsorted(starts, time_s, side="right") - 1]


def _run(
    wind_m_s: np.ndarray,
    demand_w: np.ndarray,
    controller_params: ControllerParams,
    rotor_params: RotorParams,
    start_demand_w: float,
    turbine_controller: str = "study",
) -> dict:
    """Closed loop over the given wind and demand series, starting settled at start_demand_w."""
    turbine = make_turbine(turbine_controller, float(wind_m_s[0]), controller_params, rotor_params)
    for _ in range(int(round(120.0 / DT_S))):  # settle on the first demand before recording
        turbine.step(float(wind_m_s[0]), start_demand_w)
    n = demand_w.size
    names = ("p_gen_w", "generator_speed_rad_s", "pitch_deg", "thrust_n", "shaft_torque_n_m")
    record = {name: np.empty(n) for name in names}
    record["saturated"] = np.zeros(n, dtype=bool)
    for k in range(n):
        out = turbine.outputs
        record["p_gen_w"][k] = out.generator_power_w[0]
        record["generator_speed_rad_s"][k] = out.generator_speed_rad_s[0]
        record["pitch_deg"][k] = out.pitch_deg[0]
        record["thrust_n"][k] = out.thrust_n[0]
        record["shaft_torque_n_m"][k] = out.aero_torque_n_m[0]  # low-speed shaft
        _, status = turbine.step(float(wind_m_s[k]), float(demand_w[k]))
        record["saturated"][k] = status.saturated
    _close(turbine)
    return record


def follows_as_delay(p_dem_w: np.ndarray, p_gen_w: np.ndarray) -> bool:
    return bool(np.all(np.abs(p_gen_w[1:] - p_dem_w[:-1]) <= DELAY_TOLERANCE_W))


def fastest_followed_ramp_kw_s(
    direction: int,
    controller_params: ControllerParams,
    rotor_params: RotorParams,
    wind_speed_m_s: float = 9.0,
    turbulence_intensity: float = 0.0,
    seed: int = 1,
    turbine_controller: str = "study",
) -> float:
    """Bisect the steepest demand ramp (3.0 <-> 4.5 MW) the turbine follows as a pure delay,
    in the same inflow as the step test (mean speed, turbulence intensity, seed)."""
    low_w, high_w = 3.0e6, 4.5e6
    start_w, end_w = (low_w, high_w) if direction > 0 else (high_w, low_w)
    span_w = abs(end_w - start_w)

    def followed(rate_w_s: float) -> bool:
        ramp_s = span_w / rate_w_s
        n = int(round((ramp_s + 30.0) / DT_S))
        t = np.arange(n) * DT_S
        demand = start_w + np.sign(end_w - start_w) * np.minimum(t * rate_w_s, span_w)
        wind = rotor_effective_wind_speed(
            wind_speed_m_s, turbulence_intensity, n * DT_S, DT_S, seed
        )[0]
        rec = _run(wind, demand, controller_params, rotor_params, start_w, turbine_controller)
        return follows_as_delay(demand, rec["p_gen_w"])

    lo, hi = 1.0e3, 5.0e6  # W/s
    if not followed(lo):
        return 0.0
    for _ in range(30):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if followed(mid) else (lo, mid)
        if hi / lo < 1.01:
            break
    return direction * lo / 1e3


def step_test(
    torque_mode: str,
    turbulence_intensity: float,
    seed: int = 1,
    max_pitch_rate_deg_s: float = dtu10mw.MAX_PITCH_RATE_TABLE_DEG_S,
    wind_speed_m_s: float = 9.0,
    speed_reference_margin: float = 0.05,
    saturation_latch_in_mode_i: bool = False,
    turbine_controller: str = "study",
) -> StepTestResult:
    controller_params = ControllerParams(
        torque_mode=torque_mode,
        max_pitch_rate_deg_s=max_pitch_rate_deg_s,
        speed_reference_margin=speed_reference_margin,
        saturation_latch_in_mode_i=saturation_latch_in_mode_i,
    )
    rotor_params = RotorParams(max_pitch_rate_deg_s=max_pitch_rate_deg_s)
    n = int(round(STEP_TEST_DURATION_S / DT_S))
    time_s = np.arange(n) * DT_S
    demand = step_demand_w(time_s)
    wind = rotor_effective_wind_speed(
        wind_speed_m_s, turbulence_intensity, STEP_TEST_DURATION_S + 200.0, DT_S, seed
    )[0]
    rec = _run(
        wind[:n], demand, controller_params, rotor_params, float(demand[0]), turbine_controller
    )
    free = ~rec["saturated"][1:]
    residual = rec["p_gen_w"][1:] - demand[:-1]
    # Mode I is forced tracking: asked for more than the wind gives (the 6.5 MW step) it draws
    # the rotor down until it stalls (the study's reason for mode II). Stalled = the generator
    # speed below the greedy law's region 1.5 (no torque, no power).
    stalled = rec["generator_speed_rad_s"] < controller_params.torque_law.region_1_5_start_rad_s
    stall_index = int(np.argmax(stalled)) if stalled.any() else None
    before_stall = free.copy()
    if stall_index is not None:
        before_stall[max(stall_index - 1, 0) :] = False
        before_stall &= time_s[1:] < STEP_SEQUENCE_MW[4][0]  # up to the step beyond the wind
    summary = {
        "turbine_controller": turbine_controller,
        "mode": torque_mode,
        "ti": turbulence_intensity,
        "wind_speed_m_s": wind_speed_m_s,
        "max_pitch_rate_deg_s": max_pitch_rate_deg_s,
        "speed_reference_margin": speed_reference_margin,
        "rate_up_kw_s": fastest_followed_ramp_kw_s(
            +1,
            controller_params,
            rotor_params,
            wind_speed_m_s,
            turbulence_intensity,
            seed,
            turbine_controller,
        ),
        "rate_down_kw_s": fastest_followed_ramp_kw_s(
            -1,
            controller_params,
            rotor_params,
            wind_speed_m_s,
            turbulence_intensity,
            seed,
            turbine_controller,
        ),
        "saturation_latch_in_mode_i": saturation_latch_in_mode_i,
        "delay_fit_rms_w": float(np.sqrt(np.mean(residual[free] ** 2))) if free.any() else None,
        "stalled_at_s": float(time_s[stall_index]) if stall_index is not None else None,
        # over the unsaturated samples before the step beyond the wind, if the rotor stalled
        "delay_fit_rms_before_stall_w": (
            float(np.sqrt(np.mean(residual[before_stall] ** 2))) if before_stall.any() else None
        ),
        "saturated_fraction": float(np.mean(rec["saturated"])),
        "delay_tolerance_w": DELAY_TOLERANCE_W,
        "study_rate_up_kw_s": STUDY_RATES_KW_S[torque_mode][0],
        "study_rate_down_kw_s": STUDY_RATES_KW_S[torque_mode][1],
        "demand_steps_mw": [list(p) for p in STEP_SEQUENCE_MW],
    }
    return StepTestResult(
        time_s=time_s,
        p_dem_w=demand,
        p_gen_w=rec["p_gen_w"],
        generator_speed_rad_s=rec["generator_speed_rad_s"],
        pitch_deg=rec["pitch_deg"],
        saturated=rec["saturated"],
        summary=summary,
    )
