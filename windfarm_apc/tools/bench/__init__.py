"""The benchmarks: one module each, and what every stored result under ``benchmarks/results/``
is made from (``registry.py``) and was made at (``provenance.py``).

Each module here runs as ``python -m windfarm_apc.tools.bench.<name>`` and writes its JSON under
``benchmarks/results/``, or is a ``windfarm-apc bench`` subcommand (:data:`CLI_BENCHMARKS`:
``control``, ``estimation``, ``estimation-cost``, ``scale``; ``commands/bench.py`` registers
them). ``make bench`` runs every benchmark the README quotes (``scripts/results_check.py
--run``), ``make bench ARGS=--quick`` a short form of each into a scratch folder.
"""

from __future__ import annotations

import importlib
from types import ModuleType

#: the benchmarks that are ``windfarm-apc bench NAME`` subcommands (``register(subparsers)``)
CLI_BENCHMARKS = ("control", "estimation", "estimation-cost", "scale")
MODULES = (
    "bus",
    "control",
    "control_shares",
    "estimation",
    "estimation_cost",
    "farm_available_power",
    "farm_controller",
    "fatigue",
    "faults",
    "law_scale",
    "load",
    "near_limit",
    "networked",
    "plant",
    "scale",
    "soak",
)


def benchmark(name: str) -> ModuleType:
    """The module of the benchmark ``name`` (one of :data:`MODULES`; ``-`` for ``_``)."""
    module = name.replace("-", "_")
    if module in MODULES:
        return importlib.import_module(f"windfarm_apc.tools.bench.{module}")
    raise ValueError(f"no benchmark named {name!r} (one of {', '.join(MODULES)})")
