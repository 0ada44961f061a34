"""NREL hycon's ``WindFarmPowerTrackingController`` behind this project's farm-controller
interface (``windfarm_apc_services.farm_controller.core.FarmController.step``).

hycon (NREL's hybrid power plant controller, PyPI package ``hycon``, here 0.8) runs its
controllers against an *interface* object: a controller reads ``interface.plant_parameters``
(``n_turbines``, directly or under the controller's component name) and ``interface.dt`` and
its ``compute_controls(measurements_dict)`` takes ``measurements_dict[cname]["turbine_powers"]``
and ``measurements_dict[cname]["power_reference"]`` and returns
``{cname: {"power_setpoint": [...]}}``. Its units are kW (the docstrings: ramp rate limits
in kW/s, ``POWER_SETPOINT_DEFAULT = 1e9`` kW), so this adapter converts W -> kW on the way in
and kW -> W on the way out.

hycon's law (hycon/controllers/wind_farm_power_tracking_controller.py, "based on controller
developed under A2e2g project. Proportional control only"), for N turbines and gain K:

    e[k]        = r[k] - sum_i P_i[k]
    P_set_i[k]  = P_i[k] + (K / N) e[k]       then, after the first call, each setpoint is kept
                                               within +-(ramp_rate_limit / N) dt of its last one

It takes no distribution factors (each turbine gets the same share of the error) and does not
clip the setpoints; this adapter clips them to [0, rated], the range a turbine takes, and keeps
hycon's own values in ``last_hycon_setpoints_kw``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from windfarm_apc.base.dtu10mw import RATED_POWER_W
from windfarm_apc_services.farm_controller.core import FarmControllerOutput

LAW_NAME = "hycon_power_tracking"
CNAME = "wind_farm"
KW = 1e3


def hycon_version() -> str:
    from importlib.metadata import version

    return version("hycon")


def _interface_class():
    from hycon.interfaces.interface_base import InterfaceBase

    class BenchInterface(InterfaceBase):
        """A hycon interface for calling a controller's ``compute_controls`` directly: it
        holds the plant parameters and dt; measurements come in through the call itself."""

        def __init__(self, n_turbines: int, dt_s: float) -> None:
            super().__init__()
            self.dt = float(dt_s)
            self.plant_parameters = {"n_turbines": int(n_turbines)}

        def get_measurements(self, input_dict=None):
            return input_dict

        def check_controls(self, controls_dict=None):
            return None

        def send_controls(self, input_dict=None, controls_dict=None):
            return controls_dict

    return BenchInterface


def make_interface(n_turbines: int, dt_s: float):
    """A hycon ``InterfaceBase`` with ``n_turbines`` and ``dt`` set."""
    return _interface_class()(n_turbines, dt_s)


def make_hycon_controller(
    n_turbines: int,
    dt_s: float,
    *,
    proportional_gain: float = 1.0,
    ramp_rate_limit_kw_s: float | None = None,
):
    """hycon's own ``WindFarmPowerTrackingController`` on a bench interface."""
    from hycon.controllers.wind_farm_power_tracking_controller import (
        WindFarmPowerTrackingController,
    )

    parameters = {"proportional_gain": float(proportional_gain)}
    if ramp_rate_limit_kw_s is not None:
        parameters["ramp_rate_limit"] = float(ramp_rate_limit_kw_s)
    return WindFarmPowerTrackingController(
        make_interface(n_turbines, dt_s), CNAME, controller_parameters=parameters
    )


def measurements_dict(reference_w: float, p_gen_w: Sequence[float]) -> dict:
    """hycon's measurements for one tick, in kW."""
    return {
        CNAME: {
            "turbine_powers": [float(p) / KW for p in p_gen_w],
            "power_reference": float(reference_w) / KW,
        }
    }


class HyconPowerTracking:
    """hycon's ``WindFarmPowerTrackingController`` with :class:`FarmController.step`'s
    interface: each tick builds hycon's measurements dict and calls its ``compute_controls``."""

    def __init__(
        self,
        n_turbines: int,
        dt_s: float,
        *,
        proportional_gain: float = 1.0,
        ramp_rate_limit_kw_s: float | None = None,
        rated_power_w: float = RATED_POWER_W,
    ) -> None:
        self.n_turbines = int(n_turbines)
        self.rated_power_w = float(rated_power_w)
        self.controller = make_hycon_controller(
            self.n_turbines,
            dt_s,
            proportional_gain=proportional_gain,
            ramp_rate_limit_kw_s=ramp_rate_limit_kw_s,
        )
        self.last_hycon_setpoints_kw: list[float] | None = None

    def step(
        self,
        reference_w: float,
        p_gen_w: Sequence[float],
        saturated: Sequence[bool],
        dt_s: float | None = None,
        *,
        freeze_integrator: bool = False,
        available_w: Sequence[float | None] | None = None,
        new_status: Sequence[bool] | None = None,
        applied_w: Sequence[float | None] | None = None,
    ) -> FarmControllerOutput:
        """One tick through hycon; ``saturated``, ``available_w``, ``new_status``,
        ``applied_w`` and ``freeze_integrator`` are not used (hycon's law has no integrator
        and no saturation input)."""
        if dt_s is not None and float(dt_s) != self.controller.dt:
            self.controller._s.dt = float(dt_s)  # hycon reads dt from its interface
        powers = [float(p) for p in p_gen_w]
        if len(powers) != self.n_turbines or not all(math.isfinite(p) for p in powers):
            raise ValueError(f"p_gen_w must be {self.n_turbines} finite numbers, got {p_gen_w!r}")
        controls = self.controller.compute_controls(measurements_dict(reference_w, powers))
        setpoints_kw = [float(x) for x in controls[CNAME]["power_setpoint"]]
        self.last_hycon_setpoints_kw = setpoints_kw
        p_dem = tuple(min(max(x * KW, 0.0), self.rated_power_w) for x in setpoints_kw)
        p_farm = math.fsum(powers)
        return FarmControllerOutput(
            p_dem_w=p_dem,
            error_w=float(reference_w) - p_farm,
            integrator_w=0.0,
            n_saturated=sum(bool(s) for s in saturated),
            correction_w=tuple(d - p for d, p in zip(p_dem, powers)),
            law=LAW_NAME,
            integrator_mode="off",
            reference_w=float(reference_w),
            p_farm_w=p_farm,
        )
