"""The study's case 0, open loop: ``P_dem_i = alpha_i r`` (no integrator)."""

from __future__ import annotations

from windfarm_apc_services.farm_controller.laws.params import FarmControllerParams
from windfarm_apc_services.farm_controller.laws.protocol import FarmTick, LawStep


class OpenLoop:
    """``open_loop``: each turbine its share of the reference."""

    name = "open_loop"

    def __init__(self, params: FarmControllerParams) -> None:
        self._params = params

    def step(self, tick: FarmTick) -> LawStep:
        r = tick.reference_w
        raw = [float(a) * r for a in tick.alpha]
        return LawStep(raw, "off", 0.0, (0.0,) * tick.n_turbines)
