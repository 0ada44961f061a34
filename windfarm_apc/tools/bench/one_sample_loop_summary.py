"""Summarise benchmarks/results/one-sample-loop/run.sh: medians of each side and their ratio.

.venv/bin/python -m windfarm_apc.tools.bench.one_sample_loop_summary benchmarks/results/one-sample-loop
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path


def figures(path: Path) -> dict:
    run = json.loads(path.read_text())
    realtime = run["realtime"][0] if isinstance(run["realtime"], list) else run["realtime"]
    return {
        "lockstep_real_time_factor": run["lockstep"]["median_real_time_factor"],
        "lockstep_loop_latency_p50_ms": run["lockstep"]["median_loop_latency_p50_ms"],
        "lockstep_loop_latency_p99_ms": run["lockstep"]["median_loop_latency_p99_ms"],
        "realtime_loop_latency_p50_ms": realtime["loop_latency_ms"]["p50"],
        "realtime_loop_latency_p99_ms": realtime["loop_latency_ms"]["p99"],
        "realtime_deadline_misses": realtime["deadline_misses"]["total"],
    }


def main(folder: str) -> None:
    out_dir = Path(folder)
    summary: dict = {
        "what": "the study's one-sample loop against the two-sample loop before it (commit "
        "f55d952), side by side on one machine, alternating",
        "command": "bash benchmarks/results/one-sample-loop/run.sh",
    }
    for side in ("before", "after"):
        runs = [figures(p) for p in sorted(out_dir.glob(f"{side}-*.json"))]
        summary[side] = runs
        summary[f"{side}_median"] = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    before, after = summary["before_median"], summary["after_median"]
    summary["ratio_after_over_before"] = {
        k: after[k] / before[k] if before[k] else None for k in before
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary["ratio_after_over_before"], indent=1))


if __name__ == "__main__":
    main(sys.argv[1])
