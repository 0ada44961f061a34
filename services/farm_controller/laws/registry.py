"""The one map from a law's name to its class (``windfarm_apc.base.farm_laws`` holds the names),
and the way to a plug-in's class: an entry point of the group ``windfarm_apc.farm_laws`` or
``module:Class`` (docs/writing-a-farm-law.md)."""

from __future__ import annotations

from windfarm_apc.base.farm_laws import BUILTIN_LAWS, load_law_object
from windfarm_apc_services.farm_controller.laws.closed_loop import ClosedLoop
from windfarm_apc_services.farm_controller.laws.closed_loop_aw import ClosedLoopAW
from windfarm_apc_services.farm_controller.laws.greedy import Greedy
from windfarm_apc_services.farm_controller.laws.hycon import Hycon
from windfarm_apc_services.farm_controller.laws.open_loop import OpenLoop
from windfarm_apc_services.farm_controller.laws.plant_pi import PlantPI
from windfarm_apc_services.farm_controller.laws.protocol import FarmLawError, check_law_class

LAW_CLASSES: dict[str, type] = {
    "closed_loop": ClosedLoop,
    "closed_loop_aw": ClosedLoopAW,
    "open_loop": OpenLoop,
    "greedy": Greedy,
    "plant_pi": PlantPI,
    "hycon": Hycon,  # imports hycon (the bench extra) when built
}
assert tuple(LAW_CLASSES) == BUILTIN_LAWS, "windfarm_apc.base.farm_laws.BUILTIN_LAWS"


def law_class(name: str) -> type:
    """The class of the law ``name`` (built-in, entry point or ``module:Class``), checked
    against the protocol; a :class:`FarmLawError` naming it otherwise."""
    if name in LAW_CLASSES:
        return LAW_CLASSES[name]
    try:
        obj = load_law_object(name)
    except ValueError as exc:
        raise FarmLawError(str(exc)) from exc
    return check_law_class(obj, name)
