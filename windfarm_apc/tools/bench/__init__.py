"""The benchmarks: one module each, and what every stored result under ``benchmarks/results/``
is made from (``registry.py``) and was made at (``provenance.py``).

Each module here runs as ``python -m windfarm_apc.tools.bench.<name>`` and writes its JSON under
``benchmarks/results/``; the benchmarks that are ``windfarm-apc bench`` subcommands (``control``,
``estimation``, ``estimation-cost``, ``scale``) are reached through :data:`COMMANDS` until they
move here. ``make bench`` runs every benchmark the README quotes (``scripts/results_check.py
--run``), ``make bench ARGS=--quick`` a short form of each into a scratch folder.
"""

from __future__ import annotations

import importlib
from types import ModuleType

# the benchmarks still living as CLI command modules, by name (imported when asked for, so that
# this package does not import the commands that import it)
COMMANDS = {
    "control": "windfarm_apc.tools.commands.bench_control",
    "control-shares": "windfarm_apc.tools.commands.bench_control_shares",
    "estimation": "windfarm_apc.tools.commands.bench_estimation",
    "estimation-cost": "windfarm_apc.tools.commands.bench_estimation_cost",
    "scale": "windfarm_apc.tools.commands.bench_scale",
}
MODULES = (
    "bus",
    "farm_available_power",
    "farm_controller",
    "faults",
    "law_scale",
    "load",
    "near_limit",
    "networked",
    "plant",
    "soak",
)


def benchmark(name: str) -> ModuleType:
    """The module of the benchmark ``name`` (one of :data:`MODULES` or :data:`COMMANDS`)."""
    if name in COMMANDS:
        return importlib.import_module(COMMANDS[name])
    if name in MODULES:
        return importlib.import_module(f"windfarm_apc.tools.bench.{name}")
    known = ", ".join((*MODULES, *COMMANDS))
    raise ValueError(f"no benchmark named {name!r} (one of {known})")
