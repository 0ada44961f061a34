"""Where a scenario becomes the turbine's cores: the turbine controller (the agent's, and the
plant's local controller of a lost agent), the agent's wind estimator, the demands of tick 0
and the reference series.

The services and the in-process simulator call these same factories, so a lockstep run through
Zenoh runs exactly the arithmetic of ``windfarm_apc.tools.simulator.run_in_process``. The plant's
and the farm controller's own factories live beside their cores
(``windfarm_apc_services.plant.factories``, ``windfarm_apc_services.farm_controller.factories``).
"""

from __future__ import annotations

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.rotor import RotorParams
from windfarm_apc.base.scenario import Scenario, reference_w
from windfarm_apc.base.turbine_controller import (
    ControllerParams,
    ControllerStatus,
    PowerTrackingController,
)
from windfarm_apc.base.wind_estimator import WindSpeedEstimator


def turbine_controller_params(scenario: Scenario) -> ControllerParams:
    return ControllerParams(
        torque_mode=scenario.turbine_controller.torque_mode,
        speed_reference_margin=scenario.turbine_controller.speed_reference_margin,
        max_pitch_rate_deg_s=scenario.plant.max_pitch_rate_deg_s,
    )


def _rosco_controller(
    scenario: Scenario,
    generator_speed_rad_s: float,
    pitch_deg: float,
    generator_torque_n_m: float | None,
):
    """NREL ROSCO (``windfarm_apc.base.rosco``), started at an operating point: the torque,
    if not measured, the greedy law's at that speed; the wind, the estimator's steady start."""
    from windfarm_apc.base.rosco import RoscoController
    from windfarm_apc.base.turbine_controller import TurbineMeasurements

    speed, pitch = float(generator_speed_rad_s), float(pitch_deg)
    if generator_torque_n_m is None:
        generator_torque_n_m, _ = turbine_controller_params(scenario).torque_law.torque_n_m(speed)
    torque = max(float(generator_torque_n_m), 0.0)
    wind = WindSpeedEstimator(
        initial_generator_speed_rad_s=speed,
        initial_pitch_deg=pitch,
        initial_generator_torque_n_m=torque,
    ).rotor_wind_speed_m_s
    return RoscoController(
        dt_s=scenario.plant.dt_s,
        initial=TurbineMeasurements(generator_speed_rad_s=speed, pitch_deg=pitch),
        initial_generator_torque_n_m=torque,
        initial_wind_speed_m_s=wind,
    )


def build_turbine_controller(
    scenario: Scenario, generator_speed_rad_s: float, pitch_deg: float
) -> PowerTrackingController:
    """A controller started bumplessly at the plant's initial operating point (the scenario's
    ``turbine_controller.kind``: the study's, or ROSCO, which the caller must ``close``)."""
    if scenario.turbine_controller.kind == "rosco":
        return _rosco_controller(scenario, generator_speed_rad_s, pitch_deg, None)
    return PowerTrackingController(
        turbine_controller_params(scenario),
        initial_generator_speed_rad_s=generator_speed_rad_s,
        initial_pitch_deg=pitch_deg,
    )


def joining_turbine_controller(
    scenario: Scenario, generator_speed_rad_s: float, pitch_deg: float, generator_torque_n_m: float
) -> PowerTrackingController:
    """The controller of an agent joining a running farm (``TurbineAgent`` on its first reading
    after tick 0, a scripted agent back in process): from the turbine as it is, torque
    included."""
    if scenario.turbine_controller.kind == "rosco":
        return _rosco_controller(
            scenario, generator_speed_rad_s, pitch_deg, max(float(generator_torque_n_m), 0.0)
        )
    return PowerTrackingController(
        turbine_controller_params(scenario),
        initial_generator_speed_rad_s=float(generator_speed_rad_s),
        initial_pitch_deg=float(pitch_deg),
        initial_generator_torque_n_m=max(float(generator_torque_n_m), 0.0),
    )


class TurbineEstimation:
    """What a turbine agent knows of its wind: the rotor-effective wind speed and available
    power estimated from its own readings (``wind_estimator.WindSpeedEstimator``), stepped once
    per reading tick with ``dt`` from the ticks (so every clock, and the simulator, steps it
    alike). Built on the first reading (the estimator's steady start); a tick that goes back
    (the plant restarted) or ``reset`` (the agent rejoins) starts it again."""

    def __init__(self, dt_s: float) -> None:
        self.dt_s = float(dt_s)
        self.estimator: WindSpeedEstimator | None = None
        self.tick = -1  # the reading tick of the latest estimate
        self.latest: tuple[float, float] = (0.0, 0.0)

    def reset(self) -> None:
        self.estimator, self.tick = None, -1

    def update(
        self, tick: int, generator_speed_rad_s: float, pitch_deg: float, generator_torque_n_m: float
    ) -> tuple[float, float]:
        """(rotor-effective wind speed [m/s], available power [W]) after the reading of
        ``tick``; the same reading again gives the same estimate (no second step)."""
        if self.estimator is not None and tick == self.tick:
            return self.latest
        if self.estimator is None or tick < self.tick:
            estimator = self.estimator = WindSpeedEstimator(
                initial_generator_speed_rad_s=generator_speed_rad_s,
                initial_pitch_deg=pitch_deg,
                initial_generator_torque_n_m=generator_torque_n_m,
            )
            wind_m_s = estimator.rotor_wind_speed_m_s
            self.latest = (wind_m_s, estimator.available_power(wind_m_s))
        else:
            # the wind and the available power alone (the status carries no other term)
            self.latest = self.estimator.step_wind(
                generator_speed_rad_s,
                pitch_deg,
                generator_torque_n_m,
                (tick - self.tick) * self.dt_s,
            )
        self.tick = tick
        return self.latest


def status_demand_and_mode(
    controller: PowerTrackingController, last_step: ControllerStatus | None, in_force_w: float
) -> tuple[float, str, float]:
    """What a turbine's status says of its controller before the tick's step: the demand, mode
    and rotor speed reference of its last step, or, before any step, the demand in force
    (clipped to the turbine's range) with the mode and speed reference it gives."""
    if last_step is not None:
        return (
            float(last_step.p_dem_w),
            last_step.mode,
            float(last_step.rotor_speed_reference_rad_s),
        )
    p_dem_w = min(max(float(in_force_w), 0.0), controller.params.rated_power_w)
    mode = "saturated" if controller.saturated else "tracking"
    return p_dem_w, mode, controller.rotor_speed_reference_rad_s(p_dem_w)


def initial_demands_w(scenario: Scenario, reference0_w: float) -> list[float]:
    """Tick 0's demands: the feed-forward share (rated power for the greedy law)."""
    if scenario.farm_controller.law == "greedy":
        return [dtu10mw.RATED_POWER_W] * scenario.n_turbines
    return [min(max(a * reference0_w, 0.0), dtu10mw.RATED_POWER_W) for a in scenario.alpha]


def reference_series_w(scenario: Scenario) -> np.ndarray:
    """The farm reference at every tick 0 .. n_ticks - 1."""
    return reference_w(scenario.reference, np.arange(scenario.n_ticks) * scenario.plant.dt_s)


def turbine_rotor_params(scenario: Scenario) -> RotorParams:
    """A turbine's rotor, drivetrain and actuators as the scenario sets them (the plant's bank
    and each agent's own simulated turbine)."""
    return RotorParams(max_pitch_rate_deg_s=scenario.plant.max_pitch_rate_deg_s)


def ticks_per_meter_sample(scenario: Scenario) -> int:
    """The turbines' ticks between two samples of the PCC meter (``plant.pcc_meter_dt_s /
    plant.dt_s``): each turbine sends the flow its samples this often."""
    return int(round(scenario.plant.pcc_meter_dt_s / scenario.plant.dt_s))


def ticks_per_flow_step(scenario: Scenario) -> int:
    """The turbines' ticks in one step of the farm's flow (``plant.flow_dt_s / plant.dt_s``,
    a whole number: the scenario checks it)."""
    return int(round(scenario.plant.flow_dt_s / scenario.plant.dt_s))
