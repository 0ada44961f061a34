"""The study's case 4, greedy: every turbine asked for its rated power, whatever the
reference (what the farm makes with no farm control)."""

from __future__ import annotations

from windfarm_apc_services.farm_controller.laws.params import FarmControllerParams
from windfarm_apc_services.farm_controller.laws.protocol import FarmTick, LawStep


class Greedy:
    """``greedy``: rated power for every turbine."""

    name = "greedy"

    def __init__(self, params: FarmControllerParams) -> None:
        self._params = params

    def step(self, tick: FarmTick) -> LawStep:
        n = tick.n_turbines
        return LawStep([self._params.rated_power_w] * n, "off", 0.0, (0.0,) * n)
