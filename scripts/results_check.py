"""Which stored results are stale: made before a change of the code or scenarios they measure.

Each stored result is declared below with the modules that make it (a benchmark or command,
and what it runs: the in-process simulator, or the services) and the data it reads (scenarios,
tables). Its inputs are the repository's Python files those modules import, directly or not
(found by importing them in a fresh interpreter), and the declared data files. A result was made at the last commit that wrote it (``git log -1 -- <result>``); it
is stale when the fingerprint of its inputs at that commit differs from the fingerprint now.
A Python file's fingerprint is its syntax tree without comments or layout (``ast.dump``), so
reformatting or a comment does not count and a changed line of code does; any other file's is
its bytes.

``python scripts/results_check.py`` (``make results-check``) prints every stale result with the
inputs that changed, and exits 1 if there is one; ``--json`` prints the same as JSON.
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import json
import subprocess
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]

# What a run imports only when it runs (inside functions) is declared with it: the in-process
# simulator, or the services' processes.
SIM = ("windfarm_apc.tools.simulator",)
SERVICES = (
    "windfarm_apc.tools.networked",
    "windfarm_apc.tools.launcher",
    "windfarm_apc_services.plant.node",
    "windfarm_apc_services.turbine_agent.node",
    "windfarm_apc_services.farm_controller.node",
    "windfarm_apc_services.telemetry.node",
)
TURBINE = ("windfarm_apc.tools.single_turbine",)

# result (a file or a folder of the repository) -> (the modules that make it, data it reads)
RESULTS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "benchmarks/results/control": (
        ("windfarm_apc.tools.commands.bench_control", *SIM),
        ("scenarios",),
    ),
    "benchmarks/results/control-shares": (
        ("windfarm_apc.tools.commands.bench_control_shares", *SIM),
        ("scenarios",),
    ),
    "benchmarks/results/estimation": (("windfarm_apc.tools.commands.bench_estimation", *SIM), ()),
    "benchmarks/results/estimation-cost": (
        ("windfarm_apc.tools.commands.bench_estimation_cost", *SIM),
        ("scenarios",),
    ),
    "benchmarks/results/scale": (
        ("windfarm_apc.tools.commands.bench_scale", *SERVICES),
        ("scenarios",),
    ),
    "benchmarks/results/paper": (("windfarm_apc.tools.commands.paper", *SIM), ("scenarios",)),
    "benchmarks/results/derate-scan": (("windfarm_apc.tools.derate_scan", *TURBINE), ()),
    "benchmarks/results/docs-figures/power-curve": (
        ("windfarm_apc.tools.commands.power_curve", *TURBINE),
        (),
    ),
    "benchmarks/results/docs-figures/step-test": (
        ("windfarm_apc.tools.commands.step_test", *TURBINE),
        (),
    ),
    "benchmarks/results/law_scale.json": (("benchmarks.bench_law_scale", *SIM), ("scenarios",)),
    "benchmarks/results/near_limit.json": (("benchmarks.bench_near_limit", *SIM), ("scenarios",)),
    "benchmarks/results/farm_controller.json": (("benchmarks.bench_farm_controller",), ()),
    "benchmarks/results/farm_available_power.json": (
        ("benchmarks.bench_farm_available_power",),
        (),
    ),
    "benchmarks/results/plant.json": (("benchmarks.bench_plant",), ()),
    "benchmarks/results/bus.json": (("benchmarks.bench_bus",), ()),
    "benchmarks/results/faults.json": (("benchmarks.bench_faults", *SERVICES), ("scenarios",)),
    "benchmarks/results/load.json": (("benchmarks.bench_load", *SERVICES), ("scenarios",)),
    "benchmarks/results/soak.json": (("benchmarks.bench_soak", *SERVICES), ("scenarios",)),
    "benchmarks/results/networked.json": (
        ("benchmarks.bench_networked", *SERVICES),
        ("scenarios",),
    ),
}

# the data every run reads (the turbine's tables, the PJM signal, the greedy curve); ROSCO's
# files (windfarm_apc/data/dtu10mw/rosco/) only a run on ROSCO reads
COMMON_DATA = ("windfarm_apc/data",)
NOT_COMMON = ("windfarm_apc/data/dtu10mw/rosco/",)

_IMPORTS = """
import importlib, json, sys
from pathlib import Path
root = Path(sys.argv[1]).resolve()
sys.path.insert(0, str(root))
for name in sys.argv[2:]:
    importlib.import_module(name)
files = set()
for module in list(sys.modules.values()):
    path = getattr(module, "__file__", None)
    if path:
        path = Path(path).resolve()
        if root in path.parents and ".venv" not in path.parts:
            files.add(str(path.relative_to(root)))
print(json.dumps(sorted(files)))
"""


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=REPO_ROOT, capture_output=True, text=True, check=True
    ).stdout


def imported_files(modules: tuple[str, ...]) -> list[str]:
    """The repository's files a fresh interpreter loads to import ``modules``."""
    done = subprocess.run(
        [sys.executable, "-c", _IMPORTS, str(REPO_ROOT), *modules],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    if done.returncode != 0:
        raise RuntimeError(f"importing {modules} failed:\n{done.stderr.strip()}")
    return json.loads(done.stdout)


def _data_files(folders: tuple[str, ...]) -> list[str]:
    listed = _git("ls-files", "--", *folders).split()
    return [
        path
        for path in listed
        if not path.endswith((".png", ".md")) and not path.startswith(NOT_COMMON)
    ]


def fingerprint(path: str, text: bytes | None) -> str:
    """``absent``, or a hash of the code (Python: its syntax tree) or the bytes."""
    if text is None:
        return "absent"
    if path.endswith(".py"):
        try:
            text = ast.dump(ast.parse(text)).encode()
        except SyntaxError:
            pass
    return hashlib.sha256(text).hexdigest()[:16]


def _at(commit: str, path: str) -> bytes | None:
    done = subprocess.run(
        ["git", "show", f"{commit}:{path}"], cwd=REPO_ROOT, capture_output=True, timeout=60
    )
    return done.stdout if done.returncode == 0 else None


def _now(path: str) -> bytes | None:
    file = REPO_ROOT / path
    return file.read_bytes() if file.is_file() else None


def check(result: str) -> dict:
    modules, data = RESULTS[result]
    made_at = _git("log", "-1", "--format=%H %cs", "--", result).split()
    if not made_at:
        return {"result": result, "state": "not in git", "changed": []}
    commit, day = made_at
    inputs = sorted(set(imported_files(modules)) | set(_data_files(data + COMMON_DATA)))
    changed = [p for p in inputs if fingerprint(p, _at(commit, p)) != fingerprint(p, _now(p))]
    return {
        "result": result,
        "made_at": commit[:10],
        "made_on": day,
        "inputs": len(inputs),
        "state": "stale" if changed else "fresh",
        "changed": changed,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="*", help="only these (default: every declared one)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.results) - set(RESULTS))
    if unknown:
        parser.error(f"not a declared result: {', '.join(unknown)} (one of {', '.join(RESULTS)})")
    report = [check(result) for result in (args.results or RESULTS)]
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        for entry in report:
            if entry["state"] == "stale":
                shown = ", ".join(entry["changed"][:6])
                more = len(entry["changed"]) - 6
                print(
                    f"STALE {entry['result']} (made at {entry['made_at']}, {entry['made_on']}): "
                    f"{len(entry['changed'])} of {entry['inputs']} inputs changed since: {shown}"
                    + (f" and {more} more" if more > 0 else "")
                )
            else:
                print(f"{entry['state']:5} {entry['result']}")
    return 1 if any(entry["state"] != "fresh" for entry in report) else 0


if __name__ == "__main__":
    sys.exit(main())
