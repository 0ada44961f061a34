"""Benchmark: the farm's available-power solve (``FarmAvailablePowerEstimator.estimate``) at N
turbines, a row along the wind and a square grid across it, and the grid solved one source at
a time as before the layers (the same bits: tests/test_farm_available_power.py).

This thread's CPU time (``time.thread_time``) per call, median of ``--calls``; writes
benchmarks/results/farm_available_power.json.

    .venv/bin/python -m windfarm_apc.tools.bench.farm_available_power [--sizes 9,36,100] [--calls 31]
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from windfarm_apc.base import dtu10mw  # noqa: E402
from windfarm_apc.base.farm_available_power import FarmAvailablePowerEstimator  # noqa: E402
from windfarm_apc.tools.bench import provenance  # noqa: E402

SPACING_D = 5.0


def _layouts(n: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    d = dtu10mw.ROTOR_DIAMETER_M
    side = math.isqrt(n)
    gx, gy = np.meshgrid(np.arange(side) * SPACING_D * d, np.arange(side) * SPACING_D * d)
    return {
        "row": (np.arange(n) * SPACING_D * d, np.zeros(n)),
        "grid": (gx.ravel(), gy.ravel()),
    }


def _median_ms(estimator, wind, ct, calls: int) -> float:
    times = []
    for _ in range(calls):
        start = time.thread_time()
        estimator.estimate(wind, ct)
        times.append(time.thread_time() - start)
    return 1e3 * statistics.median(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="9,36,100")
    parser.add_argument("--calls", type=int, default=31)
    parser.add_argument("--out", default=str(ROOT / "benchmarks/results/farm_available_power.json"))
    args = parser.parse_args(argv)
    rng = np.random.default_rng(1)
    rows = []
    for n in (int(s) for s in args.sizes.split(",")):
        wind = rng.uniform(7.0, 9.0, n)
        ct = rng.uniform(0.5, 0.8, n)
        row = {"n": n}
        for name, (x, y) in _layouts(n).items():
            estimator = FarmAvailablePowerEstimator(x, y, turbulence_intensity=0.05)
            row[f"{name}_ms"] = round(_median_ms(estimator, wind, ct, args.calls), 3)
            row[f"{name}_layers"] = len(estimator._layers)
            if name == "grid":
                one_by_one = copy.copy(estimator)
                one_by_one._layers = [(k, k + 1) for k in range(n)]
                row["grid_one_by_one_ms"] = round(_median_ms(one_by_one, wind, ct, args.calls), 3)
        row["grid_speed_up"] = round(row["grid_one_by_one_ms"] / row["grid_ms"], 2)
        rows.append(row)
        print(json.dumps(row))
    result = {
        "command": " ".join(provenance.bench_command("farm_available_power", argv)),
        "machine": {
            "python": platform.python_version(),
            "cpus": len(os.sched_getaffinity(0)),
        },
        "sizes": rows,
    }
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    provenance.record(Path(args.out), provenance.bench_command("farm_available_power", argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
