"""What the system tests and benchmarks share: children whose output goes to files
(``processes``), a farm started from the launcher's own plan (``farm``), a bus watcher
(``watch``) and a loop farm answering like a farm controller (``loop_farm``).

Tests import it as ``tests.support`` (``tests/conftest.py`` puts the repository on
``sys.path``); benchmarks, run as ``python benchmarks/X.py`` from the repository root, put the
root on ``sys.path`` first.
"""

from .farm import Farm, router_spec
from .loop_farm import LoopFarm
from .processes import PYTHON, REPO_ROOT, LineReader, LogReader, Processes, stop_process
from .watch import BusWatcher

__all__ = [
    "PYTHON",
    "REPO_ROOT",
    "BusWatcher",
    "Farm",
    "LineReader",
    "LogReader",
    "LoopFarm",
    "Processes",
    "router_spec",
    "stop_process",
]
