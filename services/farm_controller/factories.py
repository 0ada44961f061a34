"""Where a scenario becomes the farm controller's core (the law inside the supervisor), for the
farm controller service and the in-process simulator alike."""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.factories import reference_series_w
from windfarm_apc.base.farm_available_power import FarmAvailablePowerEstimator
from windfarm_apc.base.grid_code import FallbackSettings
from windfarm_apc.base.scenario import Scenario
from windfarm_apc_services.farm_controller.core import FarmController, FarmControllerParams
from windfarm_apc_services.farm_controller.supervisor import FarmSupervisor


def build_farm_controller(
    scenario: Scenario, *, on_law_error: Literal["raise", "fallback"] = "fallback"
) -> FarmController:
    """The scenario's farm law, hosted. ``on_law_error``: ``"fallback"`` (a running farm: a law
    that fails is replaced by a safe one, and the log says so) or ``"raise"`` (the in-process
    simulator: the run stops with an error naming the law)."""
    return FarmController(
        FarmControllerParams(
            n_turbines=scenario.n_turbines,
            dt_s=scenario.plant.dt_s,
            alpha=scenario.alpha,
            integrator_gain_per_s=scenario.farm_controller.integrator_gain_per_s,
            rated_power_w=dtu10mw.RATED_POWER_W,
            law=scenario.farm_controller.law,
            alpha_mode=scenario.farm_controller.alpha_mode,
            alpha_time_constant_s=scenario.farm_controller.alpha_time_constant_s,
            saturation_gain=scenario.farm_controller.saturation_gain,
        ),
        on_law_error=on_law_error,
    )


def build_farm_supervisor(
    scenario: Scenario,
    farm_id: str,
    *,
    farm: FarmController | None = None,
    status_max_age_s: float = 1.0,
    alpha_ramp_s: float = 10.0,
    fallback: FallbackSettings | None = None,
    release_gradient_w_per_s: float | None = None,
    farm_available_w: Callable[[int], float | None] | None = None,
    on_law_error: Literal["raise", "fallback"] = "fallback",
) -> FarmSupervisor:
    """The farm controller's core (the law ``farm``, by default the scenario's, inside the live
    set, stale-status and grid-code handling) that the networked node runs too.
    ``farm_available_w``: the farm's available power given from outside (tick -> W) instead of
    its estimate; the in-process simulator's oracle run only. ``on_law_error``: as
    :func:`build_farm_controller`'s."""
    return FarmSupervisor(
        farm_id,
        scenario.turbine_ids,
        scenario.plant.dt_s,
        build_farm_controller(scenario, on_law_error=on_law_error) if farm is None else farm,
        reference_series_w(scenario),
        status_max_age_s=status_max_age_s,
        alpha_ramp_s=alpha_ramp_s,
        fallback=fallback,
        release_gradient_w_per_s=release_gradient_w_per_s,
        farm_available=farm_available_estimator(scenario),
        farm_available_w=farm_available_w,
    )


def farm_available_estimator(scenario: Scenario) -> FarmAvailablePowerEstimator:
    """The farm's greedy-power estimator on the site's layout, its wind direction and ambient
    turbulence (what a farm controller knows from its met mast) and the scenario's wake model."""
    return FarmAvailablePowerEstimator(
        [t.x_m for t in scenario.turbines],
        [t.y_m for t in scenario.turbines],
        wind_direction_deg=scenario.inflow.wind_direction_deg,
        turbulence_intensity=scenario.inflow.turbulence_intensity,
        wake=scenario.plant.wake_preset,
    )
