"""Benchmark: plant step cost (3 and 100 turbines) and the in-process simulator's speed.

Writes benchmarks/results/plant.json. Medians over repeats; these machines are noisy, so read
ratios and medians, not single numbers. Run: ``.venv/bin/python -m windfarm_apc.tools.bench.plant``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.scenario import load_scenario
from windfarm_apc.tools.bench import provenance
from windfarm_apc.tools.simulator import run_in_process
from windfarm_apc_services.plant.farm import FarmPlant

RESULTS = provenance.RESULTS_DIR / "plant.json"
D = dtu10mw.ROTOR_DIAMETER_M


def plant_step_us(x_m, y_m, n_steps: int, repeats: int) -> dict:
    plant = FarmPlant(
        x_m,
        y_m,
        wind_speed_m_s=9.0,
        turbulence_intensity=0.05,
        wake="study",
        dt_s=0.1,
        duration_s=(n_steps * repeats + 10) * 0.1,
        seed=1,
    )
    s = plant.sensors()
    pitch, torque = s.pitch_deg.copy(), s.generator_torque_n_m.copy()
    per_step = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(n_steps):
            plant.step(pitch, torque)
        per_step.append((time.perf_counter() - start) / n_steps * 1e6)
    return {
        "n_turbines": len(x_m),
        "median_us": statistics.median(per_step),
        "min_us": min(per_step),
        "repeats": repeats,
        "steps_per_repeat": n_steps,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    repeats = 3 if args.quick else 7
    row = [0.0, 5 * D, 10 * D], [0.0, 0.0, 0.0]
    gx, gy = np.meshgrid(np.arange(10) * 7 * D, np.arange(10) * 7 * D)
    results = {
        "machine": {
            "python": platform.python_version(),
            "processor": platform.processor(),
            "machine": platform.machine(),
        },
        "plant_step_3_turbines": plant_step_us(*row, n_steps=2000, repeats=repeats),
        "plant_step_100_turbines_grid_7d": plant_step_us(
            gx.ravel(), gy.ravel(), n_steps=300, repeats=repeats
        ),
    }
    factors = []
    for _ in range(3 if args.quick else 5):
        summary = run_in_process(load_scenario("paper-case1-ti5")).summary
        factors.append(summary["run"]["real_time_factor"])
    results["in_process_study_case"] = {
        "scenario": "paper-case1-ti5 (3 turbines, dt 0.1 s, 1200 s)",
        "real_time_factor_median": statistics.median(factors),
        "real_time_factor_all": factors,
        "target": ">= 200",
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=1))
    provenance.record(RESULTS, provenance.bench_command("plant", None))
    print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
