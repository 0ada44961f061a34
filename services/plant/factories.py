"""Where a scenario becomes the plant's core, and the sensor reading and ground truth the plant
publishes (one home for both the plant service and the in-process simulator)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from windfarm_apc.base.factories import turbine_rotor_params
from windfarm_apc.base.protocol import PlantTruth, SensorReading
from windfarm_apc.base.scenario import Scenario
from windfarm_apc_services.plant.farm import FarmPlant, FarmSensors


def build_plant(scenario: Scenario) -> FarmPlant:
    rotor = turbine_rotor_params(scenario)
    return FarmPlant(
        x_m=[t.x_m for t in scenario.turbines],
        y_m=[t.y_m for t in scenario.turbines],
        wind_speed_m_s=scenario.inflow.wind_speed_m_s,
        wind_direction_deg=scenario.inflow.wind_direction_deg,
        turbulence_intensity=scenario.inflow.turbulence_intensity,
        wake=scenario.plant.wake_preset,
        rotor_params=rotor,
        dt_s=scenario.plant.dt_s,
        flow_dt_s=scenario.plant.flow_dt_s,
        duration_s=scenario.duration_s,
        seed=scenario.seed,
        wake_advection_factor=scenario.plant.wake_advection_factor,
    )


def greedy_farm_power_now_w(plant: FarmPlant) -> float:
    """The farm's true greedy power at this tick: each turbine at its rotor wind in the farm's
    settled greedy wakes (``FarmPlant.greedy_steady_state``, the mean flow) plus the turbulent
    fluctuation it sees now (its rotor wind minus its waked mean inflow), on the greedy curve.

    What the farm could make if every turbine ran greedy in today's gusts and lulls: a
    turbulence realisation a few percent above or below the nominal wind for minutes moves it by
    several percent, where the mean-flow solve alone would not move at all (and would score an
    estimator that follows the real wind as biased)."""
    steady = plant.greedy_steady_state()
    fluctuation = plant.sensors().rotor_wind_speed_m_s - plant.mean_rotor_wind_speed_m_s
    wind = np.maximum(steady.rotor_wind_speed_m_s + fluctuation, 0.0)
    return float(np.sum(plant.curve.power_at(wind)))


def sensor_reading(
    farm_id: str,
    tick: int,
    time_s: float,
    turbine_id: str,
    sensors: FarmSensors,
    i: int,
    online: bool,
    *,
    validate: bool = True,
) -> SensorReading:
    """Turbine i's ``SensorReading`` of tick k, as the plant publishes it (``validate=False``:
    values straight from the plant core, in process, where nothing needs checking)."""
    fields = dict(
        farm_id=farm_id,
        tick=tick,
        time_s=time_s,
        turbine_id=turbine_id,
        rotor_speed_rad_s=float(sensors.rotor_speed_rad_s[i]),
        generator_speed_rad_s=float(sensors.generator_speed_rad_s[i]),
        pitch_deg=float(sensors.pitch_deg[i]),
        generator_torque_n_m=float(sensors.generator_torque_n_m[i]),
        generator_power_w=float(sensors.generator_power_w[i]),
        thrust_n=float(sensors.thrust_n[i]),
        online=online,
    )
    if validate:
        return SensorReading(**fields)
    return SensorReading.model_construct(sent_wall_time_s=0.0, **fields)


def plant_truth(
    farm_id: str, tick: int, time_s: float, turbine_ids: Sequence[str], plant: FarmPlant
) -> PlantTruth:
    """The plant's ground truth of tick k (every turbine's rotor-effective wind and available
    power, the farm's greedy power now: ``greedy_farm_power_now_w``), for the records: what no turbine measures."""
    sensors = plant.sensors()
    return PlantTruth(
        farm_id=farm_id,
        tick=tick,
        time_s=time_s,
        turbine_ids=tuple(turbine_ids),
        rotor_wind_speed_m_s=tuple(float(v) for v in sensors.rotor_wind_speed_m_s),
        available_power_w=tuple(float(v) for v in sensors.available_power_w),
        greedy_farm_power_w=greedy_farm_power_now_w(plant),
    )


def plant_truth_of(
    farm_id: str,
    tick: int,
    time_s: float,
    turbine_ids: Sequence[str],
    plant: FarmPlant,
    rotor_wind_speed_m_s: np.ndarray,
    mean_rotor_wind_speed_m_s: np.ndarray,
) -> PlantTruth:
    """The plant's truth of tick k from the flow's winds of that tick (the flow service: it
    computes them a flow step ahead), as ``plant_truth`` gives it from the plant's readings."""
    steady = plant.greedy_steady_state()
    wind = np.maximum(
        steady.rotor_wind_speed_m_s + (rotor_wind_speed_m_s - mean_rotor_wind_speed_m_s), 0.0
    )
    return PlantTruth(
        farm_id=farm_id,
        tick=tick,
        time_s=time_s,
        turbine_ids=tuple(turbine_ids),
        rotor_wind_speed_m_s=tuple(float(v) for v in rotor_wind_speed_m_s),
        available_power_w=tuple(float(v) for v in plant.curve.power_at(rotor_wind_speed_m_s)),
        greedy_farm_power_w=float(np.sum(plant.curve.power_at(wind))),
    )
