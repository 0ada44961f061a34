"""``windfarm-apc bench estimation-cost``: what estimating the wind and the available power
costs the farm's control, against an oracle that knows them.

Every case runs twice in process with the same seed (``run_in_process(available_power=...)``):

* ``estimated``: the farm as it runs (each agent's ``TurbineEstimation``, the farm controller's
  wake solve on the agents' estimates);
* ``oracle``: the statuses carry the plant's true rotor wind and available power, and the farm
  controller gets the plant's steady greedy farm power.

The cases (``CASES``) are bench control's scenarios with ``closed_loop_aw`` (fixed alpha, as
bench control stores them; the PJM test with the study's ``closed_loop`` too, docs/operating.md's
PJM figure) and bench control --shares' study-farm cases with up's default law
(``closed_loop_aw``, shares following the available power, case-3 alpha): near the limit, steps
and the delta (reserve) function, where the available power is the reference itself.

Each figure is bench control's (``run_metrics``) or --shares' (``shares_metrics``).
A figure is *within 10 %* when ``|estimated - oracle| <= max(0.10 |oracle|, floor)``, the floor
in the figure's unit (``FLOORS``: what bench control counts as no difference), so that a figure
near zero (an RMS of a few kW, a settling of a few tenths of a second) is not failed on noise.

Writes DIR/estimation-cost.json and DIR/estimation-cost.md.
"""

from __future__ import annotations

import json
import multiprocessing
import shlex
import time
from pathlib import Path

import numpy as np

MODES = ("estimated", "oracle")
RELATIVE_TOLERANCE = 0.10
SHARES_VARIANT = "closed_loop_aw available"  # up's default law (bench control --shares' name)
SHARES_CASE = "case3"

# case -> (source, scenario key, law or None for the scenario's own, figures)
CASES = {
    "setpoint-steps": (
        "control",
        "setpoint-steps",
        "closed_loop_aw",
        (
            "steady_rms_mw",
            "above_limit_after15s_mw",
            "settling_median_s",
            "settling_worst_s",
            "n_unsettled",
            "saturated_turbine_h",
            "del_thrust_mean_kn",
        ),
    ),
    "startup": (
        "control",
        "startup",
        "closed_loop_aw",
        ("startup_settling_s", "startup_overshoot_mw", "steady_rms_mw", "saturated_turbine_h"),
    ),
    "case3-9mw": (
        "control",
        "paper-case3-ti5-9mw",
        "closed_loop_aw",
        ("steady_rms_mw", "above_limit_after15s_mw", "mean_power_mw", "saturated_turbine_h"),
    ),
    "pjm-rega closed_loop": (
        "control",
        "pjm-rega",
        "closed_loop",
        ("pjm_composite", "pjm_accuracy", "pjm_delay", "pjm_precision", "steady_rms_mw"),
    ),
    "pjm-rega closed_loop_aw": (
        "control",
        "pjm-rega",
        "closed_loop_aw",
        ("pjm_composite", "pjm_accuracy", "pjm_delay", "pjm_precision", "steady_rms_mw"),
    ),
    "shares near-limit": (
        "shares",
        "near-limit",
        None,
        ("steady_rms_mw", "mean_power_mw", "saturated_turbine_h"),
    ),
    "shares steps": (
        "shares",
        "steps",
        None,
        (
            "settling_median_s",
            "settling_worst_s",
            "above_limit_after15s_mw",
            "n_unsettled",
            "saturated_turbine_h",
        ),
    ),
    "shares delta": (
        "shares",
        "delta",
        None,
        (
            "reserve_error_rms_mw",
            "reserve_mean_mw",
            "reserve_within_band",
            "reserve_turbine_sum_mean_mw",
            "saturated_turbine_h",
        ),
    ),
}
# absolute floors of "within 10 %", by the figure's name (first match)
FLOORS = {
    "n_unsettled": 0.5,  # the same count
    "pjm_": 0.005,
    "reserve_within_band": 0.02,
    "saturated_turbine_h": 0.05,
    "_mw": 0.01,
    "_s": 0.5,
    "_kn": 1.0,
}
LABELS = {
    "steady_rms_mw": "steady RMS [MW]",
    "above_limit_after15s_mw": "max P-r after 15 s [MW]",
    "settling_median_s": "settling median [s]",
    "settling_worst_s": "settling worst [s]",
    "n_unsettled": "steps never settled",
    "saturated_turbine_h": "saturated [turbine-h/h]",
    "del_thrust_mean_kn": "thrust DEL mean [kN]",
    "startup_settling_s": "start-up settling [s]",
    "startup_overshoot_mw": "start-up overshoot [MW]",
    "mean_power_mw": "mean power [MW]",
    "pjm_composite": "PJM composite",
    "pjm_accuracy": "PJM accuracy",
    "pjm_delay": "PJM delay",
    "pjm_precision": "PJM precision",
    "reserve_error_rms_mw": "reserve error RMS [MW] (greedy farm power of the tick - P vs ordered)",
    "reserve_mean_mw": "reserve mean [MW] (greedy farm power of the tick - P)",
    "reserve_within_band": "reserve within 0.3 MW of ordered",
    "reserve_turbine_sum_mean_mw": "reserve mean [MW] (sum of turbines' available - P)",
}
# which way is worse: +1 higher, -1 lower; "reserve": farther from the reserve ordered
WORSE = {
    "mean_power_mw": -1,
    "pjm_composite": -1,
    "pjm_accuracy": -1,
    "pjm_delay": -1,
    "pjm_precision": -1,
    "reserve_within_band": -1,
    "reserve_mean_mw": "reserve",
    "reserve_turbine_sum_mean_mw": "reserve",
}
DEFINITIONS = {
    "within 10 %": f"|estimated - oracle| <= max({RELATIVE_TOLERANCE:g} |oracle|, floor); floors "
    + ", ".join(f"{k!r} {v:g}" for k, v in FLOORS.items())
    + " (the figure's unit; first match by name)",
    "ratio": "estimated / oracle (None when the oracle's figure is 0)",
    "estimated is": "better or worse than the oracle's (a higher figure is worse, except mean "
    "power, the PJM scores and the share within band; a reserve mean is worse farther from "
    "the reserve ordered); 'same' within the floor",
    "estimation": "the estimated run's summary estimation block: RMS and bias of the farm "
    "controller's greedy-power estimate and of each turbine's available-power estimate, as "
    "fractions of the truth",
}


def floor_of(name: str) -> float:
    for key, value in FLOORS.items():
        if name.startswith(key) or name.endswith(key):
            return value
    return 0.0


def direction(name: str, estimated: float, oracle: float) -> str:
    """Whether the estimated run's figure is better or worse than the oracle's."""
    from windfarm_apc.tools.bench.control_shares import DELTA_MW

    way = WORSE.get(name, +1)
    if way == "reserve":
        a, b = abs(estimated - DELTA_MW), abs(oracle - DELTA_MW)
    else:
        a, b = way * estimated, way * oracle
    if abs(a - b) <= floor_of(name):
        return "same"
    return "worse" if a > b else "better"


def compare(estimated, oracle, name: str) -> dict:
    """One figure side by side: ratio estimated/oracle and within 10 % (or the floor)."""
    if estimated is None or oracle is None:
        return {"estimated": estimated, "oracle": oracle, "ratio": None, "within": None}
    tolerance = max(RELATIVE_TOLERANCE * abs(oracle), floor_of(name))
    return {
        "estimated": estimated,
        "oracle": oracle,
        "ratio": estimated / oracle if oracle != 0 else None,
        "tolerance": tolerance,
        "within": bool(abs(estimated - oracle) <= tolerance + 1e-12),
        "estimated_is": direction(name, estimated, oracle),
    }


def case_scenario(case: str, seed: int, ti: float, quick: bool):
    from windfarm_apc.tools.bench.control import bench_scenario
    from windfarm_apc.tools.bench.control_shares import shares_scenario

    source, key, _, _ = CASES[case]
    if source == "control":
        return bench_scenario(key, seed, ti, quick)
    return shares_scenario(key, SHARES_CASE, SHARES_VARIANT, seed, ti, quick)


def case_metrics(table, scenario, summary: dict) -> dict:
    """bench control's and --shares' figures of one run, the PJM parts flattened."""
    from windfarm_apc.tools.bench.control import run_metrics
    from windfarm_apc.tools.bench.control_shares import shares_metrics

    out = shares_metrics(table, scenario, run_metrics)
    for part in ("composite", "accuracy", "delay", "precision"):
        out[f"pjm_{part}"] = (out.get("pjm") or {}).get(part)
    estimation = summary.get("estimation") or {}
    out["estimation"] = {
        "farm_greedy_power_fraction": estimation.get("farm_greedy_power_fraction"),
        "turbine_available_power_fraction": {
            tid: v.get("available_power_fraction")
            for tid, v in (estimation.get("turbines") or {}).items()
        },
    }
    return out


def run_one(task: tuple) -> dict:
    """Worker: one (case, mode, seed) run -> its figures."""
    from windfarm_apc.tools.bench.control import make_controller
    from windfarm_apc.tools.simulator import run_in_process

    case, mode, seed, ti, quick = task
    started = time.perf_counter()
    scenario = case_scenario(case, seed, ti, quick)
    law = CASES[case][2]
    controller = make_controller(law, scenario) if law is not None else None
    run = run_in_process(scenario, farm_controller=controller, available_power=mode)
    metrics = case_metrics(run.trace, scenario, run.summary)
    metrics["wall_s"] = time.perf_counter() - started
    return {"case": case, "mode": mode, "seed": seed, "metrics": metrics}


def _fmt(value, name: str) -> str:
    if value is None:
        return "-"
    if name == "n_unsettled":
        return f"{value:g}"
    if name == "reserve_within_band":
        return f"{100 * value:.0f} %"
    if name.endswith("_s") or name.endswith("_kn"):
        return f"{value:.1f}"
    return f"{value:.3f}"


def markdown(report: dict) -> str:
    lines = [
        "# The cost of estimating instead of knowing: estimated vs oracle",
        "",
        f"Command: `{report['command']}`",
        "",
        f"Seeds {report['seeds']}, turbulence intensity {report['turbulence_intensity'] * 100:g} %"
        f"{', quick smoke run (short scenarios)' if report['quick'] else ''}; "
        f"{report['n_runs']} runs in {report['wall_time_s']:.0f} s. Each row: the median over the "
        "seeds of each mode; within 10 %: |estimated - oracle| <= max(10 % of the oracle's, "
        "the floor).",
        "",
        f"**{report['n_within']} of {report['n_figures']} figures within 10 %**"
        + (
            "; outside: " + ", ".join(f"{c}: {LABELS[f]}" for c, f in report["outside"])
            if report["outside"]
            else ""
        )
        + ".",
        "",
        "| case | figure | estimated | oracle | ratio | floor | within 10 % | estimated is |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for case, figures in report["results"].items():
        for name, c in figures.items():
            ratio = "-" if c["ratio"] is None else f"{c['ratio']:.3f}"
            within = {True: "yes", False: "**no**", None: "-"}[c["within"]]
            lines.append(
                f"| {case} | {LABELS[name]} | {_fmt(c['estimated'], name)} | "
                f"{_fmt(c['oracle'], name)} | {ratio} | {floor_of(name):g} | {within} | "
                f"{c.get('estimated_is', '-')} |"
            )
    lines += [
        "",
        "## The estimates in the estimated runs",
        "",
        "RMS / bias of the farm controller's greedy-power estimate and of each turbine's "
        "available-power estimate, as fractions of the truth (first seed).",
        "",
        "| case | farm greedy power | " + " | ".join(report["turbine_ids"]) + " |",
        "|---|---|" + "---|" * len(report["turbine_ids"]),
    ]

    def stats(s) -> str:
        return "-" if not s else f"{s['rms']:.3f} / {s['bias']:+.3f}"

    for case, e in report["estimation"].items():
        turbines = e["turbine_available_power_fraction"]
        lines.append(
            f"| {case} | {stats(e['farm_greedy_power_fraction'])} | "
            + " | ".join(stats(turbines.get(t)) for t in report["turbine_ids"])
            + " |"
        )
    lines += ["", "## Cases", ""] + [f"- `{k}`: {v}" for k, v in report["cases"].items()]
    lines += ["", "## Definitions", ""] + [f"- {k}: {v}" for k, v in report["definitions"].items()]
    return "\n".join(lines) + "\n"


def register(subparsers) -> None:
    from windfarm_apc.tools.bench.control import parse_seeds

    parser = subparsers.add_parser(
        "estimation-cost",
        help="bench control's figures and the PJM score, estimated available power vs an oracle",
        description="Run bench control's and --shares' cases twice with the same seeds (the "
        "controllers' estimates; an oracle with the plant's true wind and available power); "
        "write DIR/estimation-cost.json and DIR/estimation-cost.md.",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--seeds", type=parse_seeds, default=[1], metavar="LIST", help="seeds (default: 1)"
    )
    parser.add_argument(
        "--ti", type=float, default=5.0, metavar="PCT", help="turbulence intensity [%%] (default 5)"
    )
    parser.add_argument(
        "--cases",
        default=",".join(CASES),
        metavar="LIST",
        help=f"cases to run (default: {','.join(CASES)})",
    )
    parser.add_argument(
        "--workers", type=int, default=2, choices=(1, 2), help="worker processes (default 2)"
    )
    parser.add_argument("--quick", action="store_true", help="a short smoke run (tests use it)")
    parser.set_defaults(func=run)


def run(args) -> int:
    from windfarm_apc.tools.bench.control_shares import SCENARIO_NOTES as SHARES_NOTES

    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    for case in cases:
        if case not in CASES:
            raise ValueError(f"unknown case {case!r}; one of {', '.join(CASES)}")
    if not 0.0 <= args.ti <= 50.0:
        raise ValueError(f"--ti must be in [0, 50] %, got {args.ti}")
    ti = args.ti / 100.0
    seeds = list(args.seeds)
    cost = {c: case_scenario(c, seeds[0], ti, args.quick).duration_s for c in cases}
    tasks = [(c, mode, s, ti, args.quick) for c in cases for mode in MODES for s in seeds]
    tasks.sort(key=lambda task: -cost[task[0]])  # longest first: the workers end together
    argv = ["--out", str(args.out), "--seeds", ",".join(map(str, seeds)), "--ti", f"{args.ti:g}"]
    if args.cases != ",".join(CASES):
        argv += ["--cases", args.cases]
    if args.quick:
        argv.append("--quick")
    command = "windfarm-apc bench estimation-cost " + " ".join(shlex.quote(a) for a in argv)
    print(f"bench estimation-cost: {len(tasks)} runs, {args.workers} worker(s)", flush=True)
    started = time.perf_counter()
    results = []
    if args.workers == 1:
        iterator = map(run_one, tasks)
        pool = None
    else:
        pool = multiprocessing.get_context("fork").Pool(args.workers)
        iterator = pool.imap_unordered(run_one, tasks)
    try:
        for done, res in enumerate(iterator, 1):
            results.append(res)
            print(
                f"[{done}/{len(tasks)}] {res['case']} {res['mode']} seed {res['seed']} "
                f"({res['metrics']['wall_s']:.1f} s)",
                flush=True,
            )
    finally:
        if pool is not None:
            pool.close()
            pool.join()

    report_results: dict = {}
    per_seed: dict = {}
    estimation: dict = {}
    outside = []
    for case in cases:
        figures = CASES[case][3]
        by_mode = {}
        for mode in MODES:
            runs = sorted(
                (r for r in results if r["case"] == case and r["mode"] == mode),
                key=lambda r: r["seed"],
            )
            by_mode[mode] = {str(r["seed"]): r["metrics"] for r in runs}
            if mode == "estimated":
                estimation[case] = runs[0]["metrics"]["estimation"]
        per_seed[case] = {
            mode: {s: {f: m.get(f) for f in figures} for s, m in by_mode[mode].items()}
            for mode in MODES
        }
        report_results[case] = {}
        for name in figures:
            medians = []
            for mode in MODES:
                values = [m[name] for m in by_mode[mode].values() if m.get(name) is not None]
                medians.append(float(np.median(values)) if values else None)
            report_results[case][name] = compare(medians[0], medians[1], name)
            if report_results[case][name]["within"] is False:
                outside.append((case, name))
    checked = [c for f in report_results.values() for c in f.values() if c["within"] is not None]
    notes = {}
    for case in cases:
        source, key, law, _ = CASES[case]
        if source == "control":
            from windfarm_apc.tools.bench.control import SCENARIO_NOTES

            notes[case] = f"bench control's {key} ({SCENARIO_NOTES[key]}), law {law}, fixed alpha"
        else:
            notes[case] = (
                f"bench control --shares' {key} ({SHARES_NOTES[key]}), {SHARES_VARIANT} "
                f"(up's default law), {SHARES_CASE} alpha"
            )
    scenario = case_scenario(cases[0], seeds[0], ti, args.quick)
    report = {
        "command": command,
        "seeds": seeds,
        "turbulence_intensity": ti,
        "quick": bool(args.quick),
        "cases": notes,
        "durations_s": cost,
        "definitions": DEFINITIONS,
        "n_runs": len(tasks),
        "n_figures": len(checked),
        "n_within": sum(1 for c in checked if c["within"]),
        "outside": outside,
        "results": report_results,
        "per_seed": per_seed,
        "estimation": estimation,
        "turbine_ids": list(scenario.turbine_ids),
        "wall_time_s": time.perf_counter() - started,
    }
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "estimation-cost.json").write_text(json.dumps(report, indent=1))
    (out / "estimation-cost.md").write_text(markdown(report))
    print(
        f"bench estimation-cost: {report['n_within']}/{report['n_figures']} figures within 10 %; "
        f"wrote {out / 'estimation-cost.json'}, {out / 'estimation-cost.md'} in "
        f"{report['wall_time_s']:.0f} s",
        flush=True,
    )
    return 0
