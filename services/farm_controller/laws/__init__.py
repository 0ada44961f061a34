"""The farm laws, one module each, behind one interface (``protocol.py``: :class:`FarmLaw`,
what it gets each tick, :class:`FarmTick`, and what it returns, :class:`LawStep`), and the
registry from name to class (``registry.py``). A law of one's own: docs/writing-a-farm-law.md.

Pure: the laws import no service node, bus or tool (``lint-imports`` checks it)."""

from windfarm_apc_services.farm_controller.laws.params import FarmControllerParams
from windfarm_apc_services.farm_controller.laws.protocol import (
    INTEGRATOR_MODES,
    FarmLaw,
    FarmLawError,
    FarmTick,
    IntegratorMode,
    LawStep,
    check_law_class,
    check_step,
)
from windfarm_apc_services.farm_controller.laws.registry import LAW_CLASSES, law_class

__all__ = [
    "INTEGRATOR_MODES",
    "LAW_CLASSES",
    "FarmControllerParams",
    "FarmLaw",
    "FarmLawError",
    "FarmTick",
    "IntegratorMode",
    "LawStep",
    "check_law_class",
    "check_step",
    "law_class",
]
