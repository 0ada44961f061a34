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


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "paper",
        help="reproduce the study's Table 3 and figures 8-9 on our plant",
        description="Run scenarios paper-case0..4 at TI 5 %% and 0 %% (wake preset 'study') and "
        "write DIR/table3.json, DIR/table3.md, DIR/total_power.png and DIR/saturation.png.",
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
        help="replace the study's constant 10 MW reference (e.g. 9 MW, within "
        "what our plant can make)",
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


def table3_entry(case: int, ti_pct: int, summary: dict, baseline_mw: float) -> dict:
    turbines = summary["turbines"]
    ids = sorted(turbines)
    return {
        "case": case,
        "ti": ti_pct / 100.0,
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


def table3_markdown(entries: list[dict], reference_mw: float = 10.0) -> str:
    lines = [
        "# Table 3: ours beside the study's",
        "",
        f"Ours: constant {reference_mw:g} MW reference; the study's: 10 MW. 3 x DTU 10 MW at "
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


def run(args: argparse.Namespace) -> int:
    from windfarm_apc.base import trace
    from windfarm_apc.tools.plotting import plt
    from windfarm_apc.tools.progress import Progress
    from windfarm_apc.tools.simulator import run_in_process

    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    runs = [(case, ti_pct) for ti_pct in TURBULENCE_PCT for case in CASES]
    with Progress("paper") as progress:  # on stderr: "case 3/10 ..., 120/600 s simulated"
        for n, (case, ti_pct) in enumerate(runs, 1):
            scenario = paper_scenario(case, ti_pct, args.duration, args.reference_mw)
            progress.step(f"case {n}/{len(runs)} (case {case}, TI {ti_pct} %)")
            result = run_in_process(scenario, progress=progress.simulated)
            results[(case, ti_pct)] = result
            progress.print(
                f"case {case} TI {ti_pct} %: {result.summary['mean_power_mw']:.3f} MW, "
                f"RMS {result.summary['rms_error_mw']:.3f} MW"
            )

    entries = []
    for ti_pct in TURBULENCE_PCT:
        baseline = results[(0, ti_pct)].summary["mean_power_mw"]
        entries.extend(
            table3_entry(c, ti_pct, results[(c, ti_pct)].summary, baseline) for c in CASES
        )
    (args.out / "table3.json").write_text(json.dumps(entries, indent=1))
    reference_mw = args.reference_mw if args.reference_mw is not None else 10.0
    (args.out / "table3.md").write_text(table3_markdown(entries, reference_mw))

    # Figure 8 of the study: farm power against the reference, per case.
    fig, axes = plt.subplots(len(TURBULENCE_PCT), 1, figsize=(11, 7), sharex=True)
    for ax, ti_pct in zip(axes, TURBULENCE_PCT):
        for case in CASES:
            table = results[(case, ti_pct)].trace
            ax.plot(
                trace.farm_series(table, "time_s"),
                trace.farm_series(table, "p_gen_w") / 1e6,
                lw=0.9,
                label=f"case {case}",
            )
        table = results[(1, ti_pct)].trace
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

    # Figure 9: saturation per turbine, closed-loop cases 1-3 at TI 5 %.
    fig, axes = plt.subplots(3, 1, figsize=(11, 7), sharex=True)
    for ax, case in zip(axes, (1, 2, 3)):
        table = results[(case, TURBULENCE_PCT[0])].trace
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
        ax.set_title(f"case {case}: saturated turbines (TI {TURBULENCE_PCT[0]} %)")
        ax.grid(alpha=0.3, axis="x")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(args.out / "saturation.png", dpi=110)
    plt.close(fig)
    print(f"wrote {args.out / 'table3.md'}")
    return 0
