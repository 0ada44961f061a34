"""Benchmark: where the operator's law falls short near the farm's limit, beside the study's law.

The study farm with shares following the available power (``bench control --shares``'
near-limit case: constant 9.3 MW, 95 % of the greedy farm, TI 5 %, case-3 alpha, in process)
run by the study's ``closed_loop``, by ``closed_loop_aw`` and by ``closed_loop_aw`` without its
5 % headroom, on the same seeds. Measured after the warm-up: RMS and mean of P - r, the share
of the time the farm is more than ``SHORT_MW`` short, and in those moments, per turbine, its
estimated available power against the plant's truth, its demand against its estimate (does
the law ask a turbine for less than it could make?) and its power against the truth (does it
make more than its steady available power, from its rotor's stored energy?), and the rotors'
slowest speed. Writes benchmarks/results/near_limit.json.

    .venv/bin/python -m windfarm_apc.tools.bench.near_limit [--seeds 1,2,3]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from windfarm_apc.base.quantities import MW  # noqa: E402
from windfarm_apc.tools.bench import provenance  # noqa: E402

SHORT_MW = 0.05
VARIANTS = {  # name -> (shares bench variant, headroom fraction of closed_loop_aw or None)
    "closed_loop available (study's law)": ("closed_loop available", None),
    "closed_loop_aw available": ("closed_loop_aw available", None),
    "closed_loop_aw available, no headroom": ("closed_loop_aw available", 0.0),
}


def run(variant: str, seed: int) -> dict:
    import dataclasses

    from windfarm_apc.base import trace
    from windfarm_apc.tools.bench.control_shares import shares_scenario
    from windfarm_apc.tools.simulator import run_in_process
    from windfarm_apc_services.farm_controller.core import FarmController
    from windfarm_apc_services.farm_controller.factories import build_farm_controller

    shares_variant, headroom = VARIANTS[variant]
    scenario = shares_scenario("near-limit", "case3", shares_variant, seed, 0.05, False)
    controller = None
    if headroom is not None:  # the scenario's own controller, but for the headroom
        params = build_farm_controller(scenario).params
        controller = FarmController(dataclasses.replace(params, headroom_fraction=headroom))
    table = run_in_process(scenario, farm_controller=controller).trace
    t = trace.farm_series(table, "time_s")
    warm = t >= scenario.warmup_s - 1e-9
    error = (trace.farm_series(table, "p_gen_w") - trace.farm_series(table, "reference_w"))[warm]
    short = error < -SHORT_MW * MW
    turbines = {}
    for tid in scenario.turbine_ids:

        def series(column: str, tid=tid) -> np.ndarray:
            return np.asarray(trace.turbine_series(table, tid, column), dtype=float)[warm]

        estimate, truth = series("available_power_est_w"), series("available_power_w")
        demand, generated = series("p_dem_w"), series("p_gen_w")
        when_short = short.any()
        turbines[tid] = {
            "estimate_minus_truth_when_short_mw": (
                float(np.mean((estimate - truth)[short]) / MW) if when_short else None
            ),
            "demand_minus_estimate_when_short_mw": (
                float(np.mean((demand - estimate)[short]) / MW) if when_short else None
            ),
            "generated_minus_truth_when_short_mw": (
                float(np.mean((generated - truth)[short]) / MW) if when_short else None
            ),
            "saturated_when_short": float(np.mean(series("saturated")[short]))
            if when_short
            else None,
            "rotor_speed_min_rad_s": float(np.min(series("rotor_speed_rad_s"))),
        }
    return {
        "rms_mw": float(np.sqrt(np.mean(error**2)) / MW),
        "mean_error_mw": float(np.mean(error) / MW),
        "short_fraction": float(np.mean(short)),
        "turbines": turbines,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1,2,3", help="comma-separated seeds (default 1,2,3)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/near_limit.json")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    results: dict = {}
    for variant in VARIANTS:
        results[variant] = {str(seed): run(variant, seed) for seed in seeds}
        rms = [r["rms_mw"] for r in results[variant].values()]
        print(f"{variant}: RMS {', '.join(f'{v:.3f}' for v in rms)} MW (seeds {seeds})")
    report = {
        "what": __doc__.splitlines()[0],
        "command": " ".join(provenance.bench_command("near_limit", None)),
        "reference_mw": 9.3,
        "short_mw": SHORT_MW,
        "seeds": seeds,
        "results": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    provenance.record(args.out, provenance.bench_command("near_limit", None))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
