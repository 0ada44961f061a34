"""Benchmark: the farm controller's law at N turbines (in process, the services' own cores).

A row of N turbines (``launch_plan.row_scenario`` of study-realtime: 5 D apart at 9 m/s, TI
5 %, ``closed_loop_aw``, shares following the available power; the study's ``closed_loop`` with
the same shares beside it) tracking a reference that scales with N: ``P_MW_PER_TURBINE`` per
turbine, a step down to ``STEP_MW_PER_TURBINE`` per turbine at ``STEP_S`` and back up at
``BACK_S``. The integrator gain is the study's ``K_I = 1 / (N dt)`` (per turbine the correction
is e / N, over the N turbines the farm's error is gone in one tick).

Measured per N and law: RMS and mean of reference - power over the steady window before the
step, and after each step the time until the farm's power stays within ``BAND`` of the new
reference, the largest overshoot, and the turbines saturated on average; the wall time of the
run (the simulator's cost at N). Writes benchmarks/results/law_scale.json.

    .venv/bin/python -m windfarm_apc.tools.bench.law_scale [--sizes 3,30,100]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from windfarm_apc.base import trace  # noqa: E402
from windfarm_apc.base.scenario import Scenario, load_scenario  # noqa: E402
from windfarm_apc.tools.bench import provenance  # noqa: E402
from windfarm_apc.tools.farm_bench import load  # noqa: E402
from windfarm_apc.tools.launch_plan import row_scenario  # noqa: E402
from windfarm_apc.tools.simulator import run_in_process  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "law_scale.json"
from windfarm_apc.base.quantities import MW  # noqa: E402

P_MW_PER_TURBINE = 2.0
STEP_MW_PER_TURBINE = 1.4
STEADY_FROM_S = 60.0  # the steady window: [STEADY_FROM_S, STEP_S)
STEP_S = 150.0
BACK_S = 250.0
DURATION_S = 350.0
BAND = 0.01  # settled: |P - r| <= 1 % of r, until the next step


def scenario_at(n: int, law: str) -> Scenario:
    data = row_scenario(load_scenario("study-realtime"), n).model_dump()
    data["name"] = f"law-scale-{law}-{n}"
    data["farm_controller"]["law"] = law
    data["reference"] = {
        "kind": "steps",
        "points": [
            (0.0, P_MW_PER_TURBINE * n),
            (STEP_S, STEP_MW_PER_TURBINE * n),
            (BACK_S, P_MW_PER_TURBINE * n),
        ],
    }
    data["duration_s"] = DURATION_S
    data["warmup_s"] = 0.0
    return Scenario.model_validate(data)


def settling(time_s, power_w, reference_w, start_s: float, end_s: float) -> dict:
    window = (time_s >= start_s) & (time_s < end_s)
    t, p, r = time_s[window], power_w[window], reference_w[window]
    outside = np.abs(p - r) > BAND * r
    if not outside.any():
        settle_s = 0.0
    elif outside[-1]:
        settle_s = None  # never settled in the window
    else:
        settle_s = float(t[np.nonzero(outside)[0][-1] + 1] - start_s)
    going_down = r[0] < np.interp(start_s - 1.0, time_s, reference_w)
    over_w = (r - p) if going_down else (p - r)  # beyond the new reference, past it
    return {
        "settling_s": settle_s,
        "overshoot_mw": round(float(max(over_w.max(), 0.0)) / MW, 4),
    }


def run(n: int, law: str) -> dict:
    scenario = scenario_at(n, law)
    t0 = time.perf_counter()
    result = run_in_process(scenario)
    wall_s = time.perf_counter() - t0
    table = result.trace
    time_s = trace.farm_series(table, "time_s")
    power_w = trace.farm_series(table, "p_gen_w")
    reference_w = trace.farm_series(table, "reference_w")
    steady = (time_s >= STEADY_FROM_S) & (time_s < STEP_S)
    error_w = reference_w[steady] - power_w[steady]
    saturated = np.mean(
        [
            trace.turbine_series(table, t, "saturated")[steady].astype(float)
            for t in scenario.turbine_ids
        ],
        axis=1,
    )
    return {
        "n": n,
        "law": law,
        "integrator_gain_per_s": 1.0 / (n * scenario.plant.dt_s),
        "reference_mw": P_MW_PER_TURBINE * n,
        "mean_available_power_mw": round(
            float(np.mean(trace.farm_series(table, "available_power_w")[steady])) / MW, 3
        ),
        "steady_rms_mw": round(float(np.sqrt(np.mean(error_w**2))) / MW, 4),
        "steady_rms_pct_of_reference": round(
            100 * float(np.sqrt(np.mean(error_w**2))) / (P_MW_PER_TURBINE * n * MW), 3
        ),
        "steady_mean_error_mw": round(float(np.mean(error_w)) / MW, 4),
        "turbines_saturated_mean": round(float(np.sum(saturated)), 2),
        "step_down": settling(time_s, power_w, reference_w, STEP_S, BACK_S),
        "step_up": settling(time_s, power_w, reference_w, BACK_S, DURATION_S),
        "wall_s": round(wall_s, 1),
        "simulated_s": DURATION_S,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="3,30,100")
    parser.add_argument("--laws", default="closed_loop_aw,closed_loop")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    results = {
        "command": " ".join(provenance.bench_command("law_scale", None)),
        "machine": {"cpus": os.cpu_count(), "load_at_start": load()},
        "reference": f"{P_MW_PER_TURBINE} MW per turbine, {STEP_MW_PER_TURBINE} MW per turbine "
        f"from {STEP_S:g} s to {BACK_S:g} s, then back; steady window {STEADY_FROM_S:g}-"
        f"{STEP_S:g} s; settled within {100 * BAND:g} % of the reference",
        "runs": [],
    }
    for n in (int(x) for x in args.sizes.split(",")):
        for law in args.laws.split(","):
            r = run(n, law)
            results["runs"].append(r)
            print(json.dumps(r), flush=True)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(results, indent=1))
    provenance.record(args.out, provenance.bench_command("law_scale", None))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
