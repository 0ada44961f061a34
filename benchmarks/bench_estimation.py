"""Benchmark: the turbines' wind-speed and available-power estimator against the plant's truth.

The study farm greedy and derated (30 %, 60 %) at 9 m/s TI 5 % and 8 m/s TI 10 %, each turbine
with its ``WindSpeedEstimator``; RMS error and bias of the wind speed and the available power,
robustness runs, the cost per step (``windfarm_apc/tools/commands/bench_estimation.py``, also
``windfarm-apc bench estimation --out DIR``). Writes benchmarks/results/estimation/
estimation.json, estimation.md and estimation.png (about a minute).
Run: ``.venv/bin/python benchmarks/bench_estimation.py [--quick]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from windfarm_apc.tools.commands import bench_estimation

RESULTS = Path(__file__).parent / "results" / "estimation"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="120 s runs instead of 600 s")
    parser.add_argument("--out", type=Path, default=RESULTS, metavar="DIR")
    args = parser.parse_args()
    if args.out.is_relative_to(Path.cwd()):
        args.out = args.out.relative_to(Path.cwd())  # as the report's command line names it
    return bench_estimation.run(
        argparse.Namespace(out=args.out, duration=120.0 if args.quick else 600.0, seed=1)
    )


if __name__ == "__main__":
    sys.exit(main())
