"""``windfarm-apc bench control --shares``: fixed shares beside shares that follow each
turbine's available power (``farm_controller.alpha_mode``), same plant, seeds and alphas.

For each of the study's alphas of cases 1-3 (equal, 50/33/17, 17/33/50) and each law variant
(``VARIANTS``: the study's ``closed_loop`` with fixed alpha, with available-power shares, and
with those and the saturation-aware gain ``N/(N - n_sat)``; ``closed_loop_aw`` fixed and
available), in process (``windfarm_apc.tools.simulator.run_in_process``) on the study farm
(``scenarios/study-realtime.yaml``, TI 5 %):

* ``near-limit``: a constant reference of ``NEAR_LIMIT_MW``, 95 % of what the farm sustains
  (the greedy farm's 9.77 MW mean, Table 3 case 4): steady RMS error, turbine-hours saturated;
* ``steps``: 9 MW, then every 60 s 6 -> 8 -> 4 -> 7.5 -> 5 -> 9.3 MW: settling, power above
  the new setpoint once 15 s have passed;
* ``delta``: the TSO's delta function, ``DELTA_MW`` in reserve (the scenario's absolute
  setpoint far above it): the reserve held, the farm's true greedy power of the tick minus its
  power (from the trace), against the one ordered; and the same against the sum of the
  turbines' available power in the wakes they cast now (derated, shallower: more).

Writes DIR/shares.json and DIR/shares.md.
"""

from __future__ import annotations

import json
import multiprocessing
import time
from pathlib import Path

import numpy as np

from windfarm_apc.base.quantities import MW

CASES = {
    "case1": (1 / 3, 1 / 3, 1 / 3),
    "case2": (0.5, 1 / 3, 1 / 6),
    "case3": (1 / 6, 1 / 3, 0.5),
}
# name -> (law, alpha_mode, saturation_gain)
VARIANTS = {
    "closed_loop fixed (study)": ("closed_loop", "fixed", False),
    "closed_loop available": ("closed_loop", "available", False),
    "closed_loop available + gain": ("closed_loop", "available", True),
    "closed_loop_aw fixed": ("closed_loop_aw", "fixed", False),
    "closed_loop_aw available": ("closed_loop_aw", "available", False),
}
SCENARIOS = ("near-limit", "steps", "delta")
NEAR_LIMIT_MW = 9.3
DELTA_MW = 1.0
RESERVE_BAND_MW = 0.3
WARMUP_S = 240.0  # the wakes need ~2 x 99 s to settle after the distribution changes
RUN_S = 540.0
STEP_POINTS = ((0.0, 9.0), (240.0, 6.0), (300.0, 8.0), (360.0, 4.0), (420.0, 7.5), (480.0, 5.0))
STEP_POINTS += ((540.0, NEAR_LIMIT_MW),)
STEPS_RUN_S = 600.0

DEFINITIONS = {
    "steady_rms_mw": "RMS of P_farm - r after the warm-up and at least 30 s after the last "
    "change (bench control's definition)",
    "saturated_turbine_h": "sum over turbines of the time each is flagged saturated after the "
    "warm-up [turbine-hours per hour of run, i.e. how many turbines are saturated on average]",
    "settling_median_s / settling_worst_s": "bench control's: until |P_farm - r| <= 0.3 MW for 10 s",
    "above_limit_after15s_mw": "max(0, P_farm - r) at least 15 s after each change",
    "reserve_error_rms_mw": f"delta case: RMS of (the farm's true greedy power of the tick - "
    f"P_farm) - {DELTA_MW:g} MW after the warm-up (the tick's turbulence included)",
    "reserve_mean_mw": "delta case: mean of (the farm's true greedy power of the tick - P_farm) "
    "after the warm-up: the reserve on the definition the delta function is on",
    "reserve_turbine_sum_mean_mw": "delta case: mean of (the sum of the turbines' true "
    "available power at their present, waked, inflow - P_farm): more than the farm could "
    "make greedy, whose wakes would be deeper",
    "reserve_within_band": f"delta case: fraction of the samples after the warm-up with the "
    f"reserve held within {RESERVE_BAND_MW:g} MW of the one ordered",
}
COLUMNS = {
    "near-limit": ("steady_rms_mw", "mean_power_mw", "saturated_turbine_h"),
    "steps": ("settling_median_s", "settling_worst_s", "above_limit_after15s_mw", "n_unsettled"),
    "delta": ("reserve_error_rms_mw", "reserve_mean_mw", "reserve_within_band"),
}
LABELS = {
    "steady_rms_mw": "steady RMS [MW]",
    "mean_power_mw": "mean power [MW]",
    "saturated_turbine_h": "saturated [turbine-h/h]",
    "settling_median_s": "settling median [s]",
    "settling_worst_s": "settling worst [s]",
    "above_limit_after15s_mw": "max P-r after 15 s [MW]",
    "n_unsettled": "steps never settled",
    "reserve_error_rms_mw": "reserve error RMS [MW]",
    "reserve_mean_mw": "reserve mean [MW]",
    "reserve_within_band": f"reserve within {RESERVE_BAND_MW:g} MW",
}
# metric -> True if higher is worse (for the worst over seeds)
WORSE_HIGH = {
    "steady_rms_mw": True,
    "mean_power_mw": False,
    "saturated_turbine_h": True,
    "settling_median_s": True,
    "settling_worst_s": True,
    "above_limit_after15s_mw": True,
    "n_unsettled": True,
    "reserve_error_rms_mw": True,
    "reserve_mean_mw": False,
    "reserve_within_band": False,
}


def shares_scenario(key: str, case: str, variant: str, seed: int, ti: float, quick: bool):
    """The study farm set up for one run of this benchmark."""
    from windfarm_apc.base.scenario import Scenario, load_scenario

    law, mode, gain = VARIANTS[variant]
    data = load_scenario("study-realtime").model_dump()
    data["name"] = f"shares-{key}-{case}"
    data["farm_controller"].update(
        law=law, alpha=list(CASES[case]), alpha_mode=mode, saturation_gain=gain
    )
    data["seed"] = int(seed)
    data["inflow"]["turbulence_intensity"] = float(ti)
    data["duration_s"], data["warmup_s"] = RUN_S, WARMUP_S
    if key == "near-limit":
        data["reference"] = {"kind": "constant", "power_mw": NEAR_LIMIT_MW}
    elif key == "steps":
        data["reference"] = {"kind": "steps", "points": [list(p) for p in STEP_POINTS]}
        data["duration_s"] = STEPS_RUN_S
    elif key == "delta":
        data["reference"] = {"kind": "constant", "power_mw": 20.0}
        data["events"] = [
            {"kind": "setpoint", "at_s": 0.0, "function": "delta", "delta_mw": DELTA_MW}
        ]
    else:
        raise ValueError(f"unknown scenario {key!r}; one of {', '.join(SCENARIOS)}")
    if quick:
        scale = 0.25
        data["duration_s"] *= scale
        data["warmup_s"] *= scale
        if key == "steps":
            data["reference"]["points"] = [[t * scale, p] for t, p in STEP_POINTS]
    return Scenario.model_validate(data)


def shares_metrics(table, scenario, run_metrics) -> dict:
    """bench control's metrics (``run_metrics``, passed in: bench/control.py imports this module)
    plus turbine-hours saturated and the reserve held."""
    from windfarm_apc.base import trace

    out = run_metrics(table, scenario)
    t = np.asarray(trace.farm_series(table, "time_s"), dtype=float)
    warm = t >= scenario.warmup_s - 1e-9
    hours = float(np.count_nonzero(warm)) * scenario.plant.dt_s / 3600.0
    saturated_h = 0.0
    for tid in scenario.turbine_ids:
        tt = np.asarray(trace.turbine_series(table, tid, "time_s"), dtype=float)
        sat = np.asarray(trace.turbine_series(table, tid, "saturated"), dtype=bool)
        saturated_h += float(np.count_nonzero(sat & (tt >= scenario.warmup_s - 1e-9)))
    out["saturated_turbine_h"] = saturated_h * scenario.plant.dt_s / 3600.0 / hours
    if any(getattr(e, "function", None) == "delta" for e in scenario.events):
        p = np.asarray(trace.farm_series(table, "p_gen_w"), dtype=float)
        greedy = np.asarray(trace.farm_series(table, "greedy_farm_power_w"), dtype=float)
        turbine_sum = np.asarray(trace.farm_series(table, "available_power_w"), dtype=float)
        reserve = (greedy - p)[warm] / MW
        error = reserve - DELTA_MW
        out["reserve_mean_mw"] = float(np.mean(reserve))
        out["reserve_turbine_sum_mean_mw"] = float(np.mean((turbine_sum - p)[warm]) / MW)
        out["reserve_error_rms_mw"] = float(np.sqrt(np.mean(error**2)))
        out["reserve_within_band"] = float(np.mean(np.abs(error) <= RESERVE_BAND_MW))
        out["steady_rms_mw"] = None  # the reference follows the available power: not a target
    return out


def run_one(task: tuple) -> dict:
    from windfarm_apc.tools.simulator import run_in_process

    key, case, variant, seed, ti, quick, run_metrics = task
    started = time.perf_counter()
    scenario = shares_scenario(key, case, variant, seed, ti, quick)
    run = run_in_process(scenario)
    metrics = shares_metrics(run.trace, scenario, run_metrics)
    metrics["wall_s"] = time.perf_counter() - started
    return {"scenario": key, "case": case, "variant": variant, "seed": seed, "metrics": metrics}


def _fmt(value, name: str) -> str:
    if value is None:
        return "-"
    if name == "n_unsettled":
        return f"{value:g}"
    if name == "reserve_within_band":
        return f"{100 * value:.0f} %"
    if name.endswith("_s"):
        return f"{value:.1f}"
    if name == "saturated_turbine_h":
        return f"{value:.2f}"
    return f"{value:.3f}"


def markdown(report: dict) -> str:
    lines = [
        "# Shares: fixed alpha beside shares that follow the available power",
        "",
        f"Command: `{report['command']}`",
        "",
        f"Seeds {report['seeds']}, turbulence intensity {report['turbulence_intensity'] * 100:g} %"
        f"{', quick smoke run' if report['quick'] else ''}; the study farm "
        f"(scenarios/study-realtime.yaml), warm-up {report['warmup_s']:g} s. "
        "Each cell: median / worst over the seeds.",
        "",
    ]
    for key in report["scenarios"]:
        columns = COLUMNS[key]
        lines += [
            f"## {key}",
            "",
            report["scenario_notes"][key],
            "",
            "| alpha | variant | " + " | ".join(LABELS[c] for c in columns) + " |",
            "|---|---|" + "---|" * len(columns),
        ]
        for case, by_variant in report["results"][key].items():
            for variant, r in by_variant.items():
                cells = [f"{_fmt(r['median'][c], c)} / {_fmt(r['worst'][c], c)}" for c in columns]
                lines.append(f"| {case} | {variant} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Definitions", ""] + [f"- {k}: {v}" for k, v in report["definitions"].items()]
    return "\n".join(lines) + "\n"


SCENARIO_NOTES = {
    "near-limit": f"constant {NEAR_LIMIT_MW:g} MW (95 % of the greedy farm's 9.77 MW), {RUN_S:g} s",
    "steps": "9 MW, then every 60 s from 240 s: "
    + " -> ".join(f"{p:g}" for _, p in STEP_POINTS[1:])
    + f" MW, {STEPS_RUN_S:g} s",
    "delta": f"delta function: {DELTA_MW:g} MW in reserve from t = 0 (absolute setpoint 20 MW), "
    f"{RUN_S:g} s",
}


def run(args, command: str, run_metrics) -> int:
    """``bench control --shares`` (the command's arguments: out, seeds, ti, workers, quick;
    ``run_metrics``: bench control's metrics of one run)."""
    ti = args.ti / 100.0
    seeds = list(args.seeds)
    tasks = [
        (key, case, variant, seed, ti, args.quick, run_metrics)
        for key in SCENARIOS
        for case in CASES
        for variant in VARIANTS
        for seed in seeds
    ]
    print(f"bench control --shares: {len(tasks)} runs, {args.workers} worker(s)", flush=True)
    started = time.perf_counter()
    if args.workers == 1:
        results = list(map(run_one, tasks))
    else:
        with multiprocessing.get_context("fork").Pool(args.workers) as pool:
            results = pool.map(run_one, tasks, chunksize=1)
    report_results: dict = {}
    for key in SCENARIOS:
        report_results[key] = {}
        for case in CASES:
            report_results[key][case] = {}
            for variant in VARIANTS:
                runs = [
                    r
                    for r in results
                    if (r["scenario"], r["case"], r["variant"]) == (key, case, variant)
                ]
                per_seed = {str(r["seed"]): r["metrics"] for r in runs}
                median, worst = {}, {}
                for name, high_is_worse in WORSE_HIGH.items():
                    values = [m[name] for m in per_seed.values() if m.get(name) is not None]
                    median[name] = float(np.median(values)) if values else None
                    worst[name] = (
                        (max(values) if high_is_worse else min(values)) if values else None
                    )
                report_results[key][case][variant] = {
                    "median": median,
                    "worst": worst,
                    "per_seed": per_seed,
                }
    report = {
        "command": command,
        "seeds": seeds,
        "turbulence_intensity": ti,
        "quick": bool(args.quick),
        "warmup_s": WARMUP_S * (0.25 if args.quick else 1.0),
        "variants": {
            k: dict(zip(("law", "alpha_mode", "saturation_gain"), v)) for k, v in VARIANTS.items()
        },
        "cases": {k: list(v) for k, v in CASES.items()},
        "scenarios": list(SCENARIOS),
        "scenario_notes": SCENARIO_NOTES,
        "definitions": DEFINITIONS,
        "results": report_results,
        "wall_time_s": time.perf_counter() - started,
    }
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "shares.json").write_text(json.dumps(report, indent=1))
    (out / "shares.md").write_text(markdown(report))
    print(
        f"bench control --shares: wrote {out / 'shares.json'}, {out / 'shares.md'} in "
        f"{report['wall_time_s']:.0f} s",
        flush=True,
    )
    return 0
