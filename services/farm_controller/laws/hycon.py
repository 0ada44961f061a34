"""NREL hycon's ``WindFarmPowerTrackingController`` as a farm law (``laws/protocol.py``; the
law ``hycon``).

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

from collections.abc import Sequence

from windfarm_apc.base.dtu10mw import RATED_POWER_W
from windfarm_apc_services.farm_controller.laws.params import FarmControllerParams
from windfarm_apc_services.farm_controller.laws.protocol import FarmTick, LawStep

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
    interface=None,
):
    """hycon's own ``WindFarmPowerTrackingController`` on a bench interface (``interface``:
    one of :func:`make_interface`'s, to set its ``dt`` later; a new one if None)."""
    from hycon.controllers.wind_farm_power_tracking_controller import (
        WindFarmPowerTrackingController,
    )

    parameters = {"proportional_gain": float(proportional_gain)}
    if ramp_rate_limit_kw_s is not None:
        parameters["ramp_rate_limit"] = float(ramp_rate_limit_kw_s)
    if interface is None:
        interface = make_interface(n_turbines, dt_s)
    return WindFarmPowerTrackingController(interface, CNAME, controller_parameters=parameters)


def measurements_dict(reference_w: float, p_gen_w: Sequence[float]) -> dict:
    """hycon's measurements for one tick, in kW."""
    return {
        CNAME: {
            "turbine_powers": [float(p) / KW for p in p_gen_w],
            "power_reference": float(reference_w) / KW,
        }
    }


class HyconPowerTracking:
    """hycon's ``WindFarmPowerTrackingController`` as a farm law: each tick builds hycon's
    measurements dict and calls its ``compute_controls``."""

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
        self._interface = make_interface(self.n_turbines, dt_s)  # hycon reads dt from it
        self.controller = make_hycon_controller(
            self.n_turbines,
            dt_s,
            proportional_gain=proportional_gain,
            ramp_rate_limit_kw_s=ramp_rate_limit_kw_s,
            interface=self._interface,
        )
        self.last_hycon_setpoints_kw: list[float] | None = None

    def step(self, tick: FarmTick) -> LawStep:
        """One tick through hycon; only the reference and the powers are used (hycon's law has
        no integrator and no saturation input); it splits the error evenly (alpha 1/N)."""
        if float(tick.dt_s) != self._interface.dt:
            self._interface.dt = float(tick.dt_s)
        powers = [float(p) for p in tick.p_gen_w]
        if len(powers) != self.n_turbines:
            raise ValueError(f"p_gen_w must be {self.n_turbines} numbers, got {len(powers)}")
        controls = self.controller.compute_controls(measurements_dict(tick.reference_w, powers))
        setpoints_kw = [float(x) for x in controls[CNAME]["power_setpoint"]]
        self.last_hycon_setpoints_kw = setpoints_kw
        p_dem = tuple(min(max(x * KW, 0.0), self.rated_power_w) for x in setpoints_kw)
        return LawStep(
            p_dem,
            "off",
            0.0,
            tuple(d - p for d, p in zip(p_dem, powers)),
            (1.0 / self.n_turbines,) * self.n_turbines,
        )


class Hycon(HyconPowerTracking):
    """The law ``hycon``: hycon's law with its defaults (proportional gain 1, no ramp limit),
    built from the farm controller's settings."""

    name = "hycon"

    def __init__(self, params: FarmControllerParams) -> None:
        super().__init__(params.n_turbines, params.dt_s, rated_power_w=params.rated_power_w)
