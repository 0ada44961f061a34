"""Benchmark: detection and recovery time of every fault, measured on the real processes.

Runs the fault system tests (``tests/test_faults.py``: agent SIGKILL and restart, agent frozen,
farm controller SIGKILL and restart, router restart, TSO silence; ``tests/test_partition.py``:
an agent's and the farm controller's links cut in network namespaces, root only) ``--repeat``
times, collects the figures they print (``FAULT FIGURE`` lines), writes
benchmarks/results/faults.json (median and worst of each figure, the load average) and prints
the README table.

    .venv/bin/python -m windfarm_apc.tools.bench.faults            # 3 repeats, about 6 minutes
    .venv/bin/python -m windfarm_apc.tools.bench.faults --quick    # 1 repeat
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

from windfarm_apc.tools.bench import provenance

ROOT = Path(__file__).resolve().parents[3]
RESULTS = ROOT / "benchmarks" / "results" / "faults.json"
SYSTEM_TESTS = [
    "tests/test_faults.py::test_agent_killed_is_dropped_its_share_moves_and_it_rejoins_bumplessly",
    "tests/test_faults.py::test_agent_frozen_its_stale_status_is_dropped_and_it_comes_back",
    "tests/test_faults.py::test_farm_controller_killed_agents_hold_and_it_resumes_without_a_jump",
    "tests/test_faults.py::test_router_restart_every_service_reconnects_by_itself",
    "tests/test_faults.py::test_tso_silent_then_the_fallback_and_a_restart_keeps_the_last_reference",
    "tests/test_partition.py",
]
MARK = "FAULT FIGURE "


def run_once() -> tuple[list[dict], str]:
    """One pytest run of the fault system tests: (figures, pytest's summary line)."""
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-s",
            "-rs",
            "-p",
            "no:cacheprovider",
            *SYSTEM_TESTS,
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    figures = []
    for line in result.stdout.splitlines():
        if MARK in line:
            figures.append(json.loads(line.split(MARK, 1)[1]))
    summary = next((line for line in reversed(result.stdout.splitlines()) if " in " in line), "")
    if result.returncode != 0:
        print(result.stdout[-4000:], file=sys.stderr)
    return figures, summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs of the fault tests (default 3)")
    parser.add_argument("--quick", action="store_true", help="one run")
    args = parser.parse_args(argv)
    repeats = 1 if args.quick else max(1, args.repeat)
    collected: dict[str, dict[str, list[float]]] = {}
    summaries = []
    started = time.perf_counter()
    for i in range(repeats):
        figures, summary = run_once()
        summaries.append(summary)
        print(f"run {i + 1}/{repeats}: {summary}", flush=True)
        for record in figures:
            values = collected.setdefault(record.pop("fault"), {})
            for key, value in record.items():
                values.setdefault(key, []).append(float(value))
    results = {
        "repeats": repeats,
        "wall_time_s": time.perf_counter() - started,
        "pytest": summaries,
        "load_average": os.getloadavg(),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "faults": {
            fault: {
                key: {"median": statistics.median(v), "worst": max(v), "n": len(v)}
                for key, v in values.items()
            }
            for fault, values in collected.items()
        },
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=1) + "\n")
    provenance.record(RESULTS, provenance.bench_command("faults", argv))
    print(f"wrote {RESULTS.relative_to(ROOT)}")
    print("\n| fault | figure | median | worst |\n|---|---|---|---|")
    for fault, values in results["faults"].items():
        for key, stats in values.items():
            print(f"| {fault} | {key} | {stats['median']:.2f} | {stats['worst']:.2f} |")
    return 0 if all("failed" not in s for s in summaries) else 1


if __name__ == "__main__":
    sys.exit(main())
