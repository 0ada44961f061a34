"""The in-process simulator: plant, one turbine controller per turbine, and the farm controller.

The factories below are the one place where a scenario becomes cores; the networked services
call the same factories, so a lockstep run through Zenoh runs exactly the same arithmetic.

Tick order (the lockstep contract, see README "Two clocks"), the study's one-sample loop: the
demand a turbine applies at tick k is computed from the statuses of tick k.

1. the plant's sensor readings of tick k are known (the plant stepped with tick k-1's commands);
2. farm phase: each turbine's status of tick k is its measured power and its saturation flag as
   its controller left it at tick k-1 (not saturated at tick 0); the farm controller steps on
   the reference at t_k and these statuses, giving the demands of tick k;
3. turbine phase: each turbine controller steps on its readings and its demand of tick k,
   giving its actuator commands of tick k;
4. the plant steps with the commands of tick k, giving the readings of tick k+1.

So ``P_gen[k+1]`` answers ``P_dem[k]`` (the torque law tracks in one sample), as the study's
deadbeat gain ``K_I = 1/(N dt)`` assumes.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from services.farm_controller.core import FarmController, FarmControllerParams
from services.plant.farm import FarmPlant, FarmSensors
from services.plant.rotor import RotorParams
from services.turbine_agent.controller import (
    ControllerParams,
    ControllerStatus,
    PowerTrackingController,
    TurbineCommands,
    TurbineMeasurements,
)
from windfarm_apc import dtu10mw, trace
from windfarm_apc.metrics import summarise
from windfarm_apc.scenario import Scenario, reference_w


def build_plant(scenario: Scenario) -> FarmPlant:
    rotor = RotorParams(max_pitch_rate_deg_s=scenario.plant.max_pitch_rate_deg_s)
    return FarmPlant(
        x_m=[t.x_m for t in scenario.turbines],
        y_m=[t.y_m for t in scenario.turbines],
        wind_speed_m_s=scenario.inflow.wind_speed_m_s,
        wind_direction_deg=scenario.inflow.wind_direction_deg,
        turbulence_intensity=scenario.inflow.turbulence_intensity,
        wake=scenario.plant.wake_preset,
        rotor_params=rotor,
        dt_s=scenario.plant.dt_s,
        duration_s=scenario.duration_s,
        seed=scenario.seed,
        wake_advection_factor=scenario.plant.wake_advection_factor,
    )


def turbine_controller_params(scenario: Scenario) -> ControllerParams:
    return ControllerParams(
        torque_mode=scenario.turbine_controller.torque_mode,
        speed_reference_margin=scenario.turbine_controller.speed_reference_margin,
        max_pitch_rate_deg_s=scenario.plant.max_pitch_rate_deg_s,
    )


def build_turbine_controller(scenario: Scenario, generator_speed_rad_s: float,
                             pitch_deg: float) -> PowerTrackingController:
    """A controller started bumplessly at the plant's initial operating point."""
    return PowerTrackingController(
        turbine_controller_params(scenario),
        initial_generator_speed_rad_s=generator_speed_rad_s,
        initial_pitch_deg=pitch_deg,
    )


def build_farm_controller(scenario: Scenario) -> FarmController:
    return FarmController(
        FarmControllerParams(
            n_turbines=scenario.n_turbines,
            dt_s=scenario.plant.dt_s,
            alpha=scenario.alpha,
            integrator_gain_per_s=scenario.farm_controller.integrator_gain_per_s,
            rated_power_w=dtu10mw.RATED_POWER_W,
            law=scenario.farm_controller.law,
        )
    )


def initial_demands_w(scenario: Scenario, reference0_w: float) -> list[float]:
    """Tick 0's demands: the feed-forward share (rated power for the greedy law)."""
    if scenario.farm_controller.law == "greedy":
        return [dtu10mw.RATED_POWER_W] * scenario.n_turbines
    return [min(max(a * reference0_w, 0.0), dtu10mw.RATED_POWER_W) for a in scenario.alpha]


def reference_series_w(scenario: Scenario) -> np.ndarray:
    """The farm reference at every tick 0 .. n_ticks - 1."""
    return reference_w(scenario.reference, np.arange(scenario.n_ticks) * scenario.plant.dt_s)


def measurements(sensors: FarmSensors, i: int) -> TurbineMeasurements:
    return TurbineMeasurements(
        generator_speed_rad_s=float(sensors.generator_speed_rad_s[i]),
        pitch_deg=float(sensors.pitch_deg[i]),
    )


def turbine_trace_row(tick: int, time_s: float, turbine_id: str, sensors: FarmSensors, i: int,
                      status: ControllerStatus) -> tuple:
    return trace.turbine_row(
        tick, time_s, turbine_id,
        p_dem_w=float(status.p_dem_w),
        p_gen_w=float(sensors.generator_power_w[i]),
        saturated=bool(status.saturated),
        mode=status.mode,
        pitch_deg=float(sensors.pitch_deg[i]),
        rotor_speed_rad_s=float(sensors.rotor_speed_rad_s[i]),
        rotor_wind_speed_m_s=float(sensors.rotor_wind_speed_m_s[i]),
        generator_torque_n_m=float(sensors.generator_torque_n_m[i]),
        thrust_n=float(sensors.thrust_n[i]),
        available_power_w=float(sensors.available_power_w[i]),
    )


@dataclass
class SimulationResult:
    scenario: Scenario
    trace: "trace.pa.Table"
    summary: dict


def run_in_process(scenario: Scenario, *, recorder=None, farm_controller=None) -> SimulationResult:
    """Run the scenario in this process; returns the trace and its summary.

    ``farm_controller``: a farm law other than the scenario's (an object with
    ``FarmController.step``'s signature and output), e.g. a peer's law in the control benchmark.

    ``recorder`` (e.g. a ``recording.ChunkedTraceWriter``) gets each tick's rows as soon as
    the tick is done (``recorder.add_tick(rows)``), so a crash keeps the ticks run so far;
    finishing it is the caller's job.
    """
    dt_s = scenario.plant.dt_s
    ids = scenario.turbine_ids
    wall_start = time.perf_counter()

    plant = build_plant(scenario)
    sensors = plant.sensors()
    controllers = [
        build_turbine_controller(scenario, float(sensors.generator_speed_rad_s[i]),
                                 float(sensors.pitch_deg[i]))
        for i in range(scenario.n_turbines)
    ]
    farm = build_farm_controller(scenario) if farm_controller is None else farm_controller
    reference = reference_series_w(scenario)

    rows = trace.TraceBuffer()
    pitch_cmd = np.empty(scenario.n_turbines)
    torque_cmd = np.empty(scenario.n_turbines)
    for tick in range(scenario.n_ticks):
        time_s = tick * dt_s
        first_row = len(rows.rows)
        # farm phase: the statuses of tick k (measured power, saturation as latched) -> P_dem[k]
        p_gen = [float(p) for p in sensors.generator_power_w]
        saturated = [c.saturated for c in controllers]
        out = farm.step(float(reference[tick]), p_gen, saturated, dt_s,
                        available_w=[float(a) for a in sensors.available_power_w])
        demands = out.p_dem_w
        # turbine phase: each controller applies its demand of tick k to the readings of tick k
        statuses = []
        for i, controller in enumerate(controllers):
            commands: TurbineCommands
            commands, status = controller.step(measurements(sensors, i), demands[i], dt_s)
            pitch_cmd[i] = commands.pitch_deg
            torque_cmd[i] = commands.generator_torque_n_m
            statuses.append(status)
            rows.append(turbine_trace_row(tick, time_s, ids[i], sensors, i, status))
        rows.append(farm_trace_row(tick, time_s, sensors, statuses, out))
        if recorder is not None:
            recorder.add_tick(rows.rows[first_row:])
        sensors = plant.step(pitch_cmd, torque_cmd)

    wall_s = time.perf_counter() - wall_start
    table = rows.table()
    summary = summarise(table, scenario)
    summary["run"] = {
        "mode": "in-process",
        "wall_time_s": wall_s,
        "real_time_factor": scenario.duration_s / wall_s if wall_s > 0 else None,
    }
    return SimulationResult(scenario=scenario, trace=table, summary=summary)


def farm_trace_row(tick: int, time_s: float, sensors: FarmSensors, statuses, out) -> tuple:
    """The farm row of tick k: the reference and the totals the farm controller acted on."""
    return trace.farm_row(
        tick, time_s,
        reference_w=out.reference_w,
        total_p_dem_w=math.fsum(s.p_dem_w for s in statuses),
        total_p_gen_w=out.p_farm_w,
        total_available_power_w=math.fsum(sensors.available_power_w.tolist()),
        total_thrust_n=math.fsum(sensors.thrust_n.tolist()),
        error_w=out.error_w,
        integrator_w=out.integrator_w,
        n_saturated=out.n_saturated,
    )
