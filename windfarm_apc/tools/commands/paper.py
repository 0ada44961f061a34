"""``windfarm-apc paper``: the study's Table 3 (cases 0-4 at TI 5 % and 0 %) on our plant."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

# The study's Table 3 (constant 10 MW reference; docs/physics.md, "The reference study in brief").
STUDY_TABLE3 = {
    0: {
        "alpha": "33.3 / 33.3 / 33.3",
        "mean_power_mw": 8.654,
        "change_pct": None,
        "rms_error_mw": 1.48,
        "mean_thrust_1e5_n": (4.75, 7.44, 5.74),
    },
    1: {
        "alpha": "33.3 / 33.3 / 33.3",
        "mean_power_mw": 9.955,
        "change_pct": 15.04,
        "rms_error_mw": 0.16,
        "mean_thrust_1e5_n": (8.50, 6.50, 6.07),
    },
    2: {
        "alpha": "50.0 / 33.3 / 16.7",
        "mean_power_mw": 9.937,
        "change_pct": 14.82,
        "rms_error_mw": 0.14,
        "mean_thrust_1e5_n": (10.33, 5.62, 5.19),
    },
    3: {
        "alpha": "16.7 / 33.3 / 50.0",
        "mean_power_mw": 9.980,
        "change_pct": 15.32,
        "rms_error_mw": 0.11,
        "mean_thrust_1e5_n": (8.14, 6.83, 5.99),
    },
    4: {
        "alpha": "n/a (greedy)",
        "mean_power_mw": 9.834,
        "change_pct": 13.64,
        "rms_error_mw": None,
        "mean_thrust_1e5_n": (11.70, 5.01, 5.73),
    },
}
CASES = (0, 1, 2, 3, 4)
TURBULENCE_PCT = (5, 0)
# The study's operating point: its 10 MW reference against its farm's greedy power (case 4).
STUDY_REFERENCE_MW = 10.0
STUDY_GREEDY_MW = STUDY_TABLE3[4]["mean_power_mw"]
STUDY_HEADROOM_RATIO = STUDY_REFERENCE_MW / STUDY_GREEDY_MW  # 1.0169
# The tables ``paper`` writes by default: the study's literal 10 MW, 9 MW (within what our
# plant makes), and the study's headroom (the same ratio to our greedy case 4, per TI).
DEFAULT_TABLES = ("10mw", "9mw", "headroom")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "paper",
        help="reproduce the study's Table 3 and figures 8-9 on our plant",
        description="Run scenarios paper-case0..4 at TI 5 % and 0 % (wake preset 'study') and "
        "write DIR/table3.json, DIR/table3.md, DIR/total_power.png and DIR/saturation.png, "
        "and the study wake preset's residuals on Table 3 (DIR/wake_calibration.json and .md, "
        "as windfarm-apc calibrate-wakes).",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="override every scenario's duration [s] (for a quick look)",
    )
    parser.add_argument(
        "--reference-mw",
        type=float,
        default=None,
        metavar="MW",
        help="only one table, with this constant reference instead of the default three "
        "(10 MW, 9 MW and the study's headroom)",
    )
    parser.add_argument(
        "--tables",
        default=",".join(DEFAULT_TABLES),
        metavar="LIST",
        help=f"which of the tables {', '.join(DEFAULT_TABLES)} to run (default all; each is "
        "10 runs; headroom alone runs greedy case 4 first for its reference)",
    )
    parser.add_argument(
        "--workers", type=int, default=2, choices=(1, 2), help="worker processes (default 2)"
    )
    parser.add_argument(
        "--no-calibration",
        action="store_true",
        help="skip the wake preset's residuals on Table 3 (about a minute)",
    )
    parser.set_defaults(func=run)


def paper_scenario(
    case: int, ti_pct: int, duration_s: float | None = None, reference_mw: float | None = None
):
    """Scenario ``paper-case<case>-ti<ti>``, optionally shorter or with another reference."""
    from windfarm_apc.base.scenario import load_scenario, parse_scenario

    scenario = load_scenario(f"paper-case{case}-ti{ti_pct}")
    if duration_s is not None:
        scenario = scenario.with_overrides(duration_s=duration_s)
    if reference_mw is not None:
        if not 0.0 <= reference_mw <= 30.0:
            raise ValueError(f"--reference-mw must be in [0, 30] MW, got {reference_mw}")
        data = scenario.model_dump()
        data["reference"] = {"kind": "constant", "power_mw": reference_mw}
        scenario = parse_scenario(data, f"{scenario.name} with --reference-mw")
    return scenario


def table3_entry(
    case: int, ti_pct: int, summary: dict, baseline_mw: float, reference_mw: float = 10.0
) -> dict:
    turbines = summary["turbines"]
    ids = sorted(turbines)
    return {
        "case": case,
        "ti": ti_pct / 100.0,
        "reference_mw": reference_mw,
        "alpha": summary["alpha"] if summary["law"] != "greedy" else None,
        "law": summary["law"],
        "mean_power_mw": summary["mean_power_mw"],
        "change_pct": 100.0 * (summary["mean_power_mw"] / baseline_mw - 1.0),
        "rms_error_mw": summary["rms_error_mw"],
        "mean_thrust_n": [turbines[i]["mean_thrust_n"] for i in ids],
        "saturated_fraction": [turbines[i]["saturated_fraction"] for i in ids],
        "mean_power_per_turbine_mw": [turbines[i]["mean_power_mw"] for i in ids],
        "mean_rotor_wind_speed_m_s": [turbines[i]["mean_rotor_wind_speed_m_s"] for i in ids],
    }


def table3_markdown(
    entries: list[dict], reference_mw: float | str = 10.0, title: str = "Table 3"
) -> str:
    reference = f"{reference_mw:g} MW" if isinstance(reference_mw, float | int) else reference_mw
    lines = [
        f"# {title}: ours beside the study's",
        "",
        f"Ours: constant {reference} reference; the study's: 10 MW. 3 x DTU 10 MW at "
        "5 D, 9 m/s, wake preset `study`, statistics after the warm-up. The study's table gives "
        "one value per case (LES).",
        "",
        "| case | TI | alpha (%) | mean power (MW) ours / study | change ours / study | "
        "RMS error (MW) ours / study | mean thrust (1e5 N) ours | study | saturated (%) ours |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        s = STUDY_TABLE3[e["case"]]
        alpha = " / ".join(f"{100 * a:.1f}" for a in e["alpha"]) if e["alpha"] else "greedy"
        change = f"{e['change_pct']:+.2f} %" if e["case"] else "-"
        study_change = f"{s['change_pct']:+.2f} %" if s["change_pct"] is not None else "-"
        study_rms = (
            f"{s['rms_error_mw']:.2f}" if s["rms_error_mw"] is not None else "(9.85, a typo)"
        )
        thrust = " / ".join(f"{t / 1e5:.2f}" for t in e["mean_thrust_n"])
        study_thrust = " / ".join(f"{t:.2f}" for t in s["mean_thrust_1e5_n"])
        sat = " / ".join(f"{100 * f:.0f}" for f in e["saturated_fraction"])
        lines.append(
            f"| {e['case']} | {100 * e['ti']:.0f} % | {alpha} | {e['mean_power_mw']:.3f} / "
            f"{s['mean_power_mw']:.3f} | {change} / {study_change} | {e['rms_error_mw']:.2f} / "
            f"{study_rms} | {thrust} | {study_thrust} | {sat} |"
        )
    return "\n".join(lines) + "\n"


def saturation_comparison(entries: list[dict]) -> dict:
    """Case 3 against case 2, per TI: the study's claim that alpha favouring the downstream
    turbines (case 3) saturates less than alpha favouring the upstream one (case 2).

    Saturated time = the fraction of the ticks after the warm-up in which a turbine's controller
    reports ``saturated`` (the latch of mode II: pitch at 1 deg, speed below its reference); the
    farm's figure is the mean over T1-T3 (turbine-time saturated), beside each turbine's."""
    out = {}
    for ti in sorted({e["ti"] for e in entries}, reverse=True):
        by_case = {e["case"]: e for e in entries if e["ti"] == ti}
        if 2 not in by_case or 3 not in by_case:
            continue
        per = {c: by_case[c]["saturated_fraction"] for c in (2, 3)}
        mean = {c: sum(per[c]) / len(per[c]) for c in (2, 3)}
        out[f"ti{round(100 * ti)}"] = {
            "case2_per_turbine": per[2],
            "case3_per_turbine": per[3],
            "case2_mean": mean[2],
            "case3_mean": mean[3],
            "case3_saturates_less": mean[3] < mean[2],
        }
    return out


def _run_case(task: tuple) -> tuple:
    from windfarm_apc.tools.simulator import run_in_process

    key, case, ti_pct, duration_s, reference_mw, keep_trace = task
    result = run_in_process(paper_scenario(case, ti_pct, duration_s, reference_mw))
    return key, result.summary, (result.trace if keep_trace else None)


def _run_all(tasks: list[tuple], workers: int, progress) -> dict:
    import multiprocessing

    if workers == 1:
        iterator = map(_run_case, tasks)
        pool = None
    else:
        pool = multiprocessing.get_context("fork").Pool(workers)
        iterator = pool.imap_unordered(_run_case, tasks)
    results = {}
    try:
        for key, summary, table in iterator:
            results[key] = (summary, table)
            progress.print(
                f"{key[0]}: case {key[1]} TI {key[2]} %: {summary['mean_power_mw']:.3f} MW, "
                f"RMS {summary['rms_error_mw']:.3f} MW"
            )
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return results


def run(args: argparse.Namespace) -> int:
    from windfarm_apc.base import trace
    from windfarm_apc.tools.plotting import plt
    from windfarm_apc.tools.progress import Progress

    args.out.mkdir(parents=True, exist_ok=True)
    workers = getattr(args, "workers", 2)
    if args.reference_mw is not None:
        paper_scenario(0, 5, None, args.reference_mw)  # the range check, before any run
        fixed = {"custom": args.reference_mw}
        names = ["custom"]
    else:
        names = [x.strip() for x in getattr(args, "tables", ",".join(DEFAULT_TABLES)).split(",")]
        for name in names:
            if name not in DEFAULT_TABLES:
                raise ValueError(f"--tables: unknown {name!r}; use {', '.join(DEFAULT_TABLES)}")
        names = [n for n in DEFAULT_TABLES if n in names]
        fixed = {n: r for n, r in (("10mw", STUDY_REFERENCE_MW), ("9mw", 9.0)) if n in names}
    # the first table's traces make the figures; the headroom table's its saturation figure
    traced = {names[0], "headroom"}
    first = names[0]
    with Progress("paper") as progress:  # on stderr: runs as they finish
        tasks = [
            ((name, case, ti_pct), case, ti_pct, args.duration, reference, name in traced)
            for name, reference in fixed.items()
            for ti_pct in TURBULENCE_PCT
            for case in CASES
        ]
        if "headroom" in names and not fixed:  # greedy case 4 alone, for the reference
            tasks = [
                (("greedy", 4, ti), 4, ti, args.duration, STUDY_REFERENCE_MW, False)
                for ti in TURBULENCE_PCT
            ]
        progress.step(f"{len(tasks)} runs, {workers} worker(s)")
        results = _run_all(tasks, workers, progress)
        references = {name: {ti: ref for ti in TURBULENCE_PCT} for name, ref in fixed.items()}
        if "headroom" in names:
            # the study's 10 MW is 101.7 % of its greedy 9.834 MW: the same ratio to ours (case
            # 4, greedy, whose power does not depend on the reference), per TI
            greedy_table = next(iter(fixed), "greedy")
            references["headroom"] = {
                ti: round(
                    STUDY_HEADROOM_RATIO * results[(greedy_table, 4, ti)][0]["mean_power_mw"], 3
                )
                for ti in TURBULENCE_PCT
            }
            tasks = [
                (("headroom", c, ti), c, ti, args.duration, references["headroom"][ti], True)
                for ti in TURBULENCE_PCT
                for c in CASES
            ]
            progress.step(f"headroom table: {len(tasks)} runs")
            results.update(_run_all(tasks, workers, progress))

    tables = []
    for name in names:
        entries = []
        for ti_pct in TURBULENCE_PCT:
            baseline = results[(name, 0, ti_pct)][0]["mean_power_mw"]
            reference = references[name][ti_pct]
            entries.extend(
                table3_entry(c, ti_pct, results[(name, c, ti_pct)][0], baseline, reference)
                for c in CASES
            )
        tables.append(
            {
                "name": name,
                "reference_mw": {f"ti{ti}": references[name][ti] for ti in TURBULENCE_PCT},
                "reference_rule": (
                    f"{STUDY_REFERENCE_MW:g} / {STUDY_GREEDY_MW} x our greedy case 4 (per TI)"
                    if name == "headroom"
                    else "constant"
                ),
                "entries": entries,
                "saturation_case3_vs_case2": saturation_comparison(entries),
            }
        )
    (args.out / "table3.json").write_text(json.dumps({"tables": tables}, indent=1))
    parts = []
    for table in tables:
        refs = table["reference_mw"]
        if table["name"] == "headroom":
            label = (
                " and ".join(f"{r:g} MW at TI {k[2:]} %" for k, r in refs.items())
                + f" (the study's 10 / 9.834 = {STUDY_HEADROOM_RATIO:.4f} times our greedy "
                "case 4)"
            )
            title = "Table 3 at the study's headroom"
        else:
            first_ref = next(iter(refs.values()))
            label = f"{first_ref:g} MW"
            title = f"Table 3 at {first_ref:g} MW"
        text = table3_markdown(table["entries"], label, title)
        sat_lines = [
            "",
            "Saturated time, case 3 against case 2 (mean over T1-T3; per turbine):",
            "",
        ]
        for ti_key, c in table["saturation_case3_vs_case2"].items():
            sat_lines.append(
                f"- TI {ti_key[2:]} %: case 2 {100 * c['case2_mean']:.0f} % ("
                + " / ".join(f"{100 * f:.0f}" for f in c["case2_per_turbine"])
                + f"), case 3 {100 * c['case3_mean']:.0f} % ("
                + " / ".join(f"{100 * f:.0f}" for f in c["case3_per_turbine"])
                + f"): case 3 saturates {'less' if c['case3_saturates_less'] else 'not less'}"
            )
        text += "\n".join(sat_lines) + "\n"
        (args.out / f"table3_{table['name']}.md").write_text(text)
        parts.append(text)
    (args.out / "table3.md").write_text("\n".join(parts))
    # the study wake preset's residuals on Table 3 (windfarm-apc calibrate-wakes)
    if not getattr(args, "no_calibration", False):
        from windfarm_apc.tools.commands.calibrate_wakes import write_calibration

        write_calibration(args.out, workers, f"windfarm-apc paper --out {args.out}")

    # Figure 8 of the study: farm power against the reference, per case.
    fig, axes = plt.subplots(len(TURBULENCE_PCT), 1, figsize=(11, 7), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for ax, ti_pct in zip(axes, TURBULENCE_PCT):
        for case in CASES:
            table = results[(first, case, ti_pct)][1]
            ax.plot(
                trace.farm_series(table, "time_s"),
                trace.farm_series(table, "p_gen_w") / 1e6,
                lw=0.9,
                label=f"case {case}",
            )
        table = results[(first, 1, ti_pct)][1]
        ax.plot(
            trace.farm_series(table, "time_s"),
            trace.farm_series(table, "reference_w") / 1e6,
            "k--",
            lw=1,
            label="reference",
        )
        ax.set_ylabel("farm power [MW]")
        ax.set_title(f"TI {ti_pct} %")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=6, fontsize=8, loc="lower right")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(args.out / "total_power.png", dpi=110)
    plt.close(fig)

    # Figure 9: saturation per turbine, closed-loop cases 1-3 at TI 5 % (and at the headroom)
    for name, filename in ((first, "saturation.png"), ("headroom", "saturation_headroom.png")):
        if name in names:
            _saturation_figure(plt, trace, results, name, args.out / filename)
    print(f"wrote {args.out / 'table3.md'}")
    return 0


def _saturation_figure(plt, trace, results: dict, name: str, path: Path) -> None:
    fig, axes = plt.subplots(3, 1, figsize=(11, 7), sharex=True)
    for ax, case in zip(axes, (1, 2, 3)):
        table = results[(name, case, TURBULENCE_PCT[0])][1]
        for row, turbine_id in enumerate(trace.turbine_ids(table)):
            t = trace.turbine_series(table, turbine_id, "time_s")
            sat = trace.turbine_series(table, turbine_id, "saturated").astype(bool)
            ax.fill_between(
                t,
                row + 0.1,
                row + 0.9,
                where=sat,
                step="post",
                lw=0,
                color=f"C{row}",
                label=turbine_id,
            )
        ax.set_yticks([0.5, 1.5, 2.5], trace.turbine_ids(table))
        ax.set_title(f"case {case}: saturated turbines (TI {TURBULENCE_PCT[0]} %, {name})")
        ax.grid(alpha=0.3, axis="x")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
