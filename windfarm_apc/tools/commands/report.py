"""``windfarm-apc report``: metrics, figures and a rerun recording of a run's trace."""

from __future__ import annotations

import argparse
from pathlib import Path

from windfarm_apc.base.quantities import finite_arg


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "report",
        help="metrics, the study's figures and a .rrd of a run's trace",
        description="Read TRACE (a trace.parquet, or a run folder, also of a run that crashed: "
        "its trace.parts/ are read) and write DIR/metrics.json (mean power, RMS tracking "
        "error, per-turbine mean thrust and saturated fraction, trace completeness, the PJM "
        "score if the reference is a regulation signal), DIR/farm_power.png, "
        "DIR/turbine_power.png, DIR/saturation.png and DIR/trace.rrd (open with `rerun "
        "DIR/trace.rrd`).",
    )
    parser.add_argument("trace", type=Path, metavar="TRACE")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--scenario",
        metavar="SCENARIO",
        help="the run's scenario (name or YAML path): warm-up, layout for the "
        "map, regulation base and capacity; default: from DIR/summary.json "
        "beside the trace, if any",
    )
    parser.add_argument(
        "--warmup",
        type=finite_arg,
        metavar="S",
        help="seconds left out of the statistics (default: the scenario's, else 0)",
    )
    parser.add_argument(
        "--pjm",
        choices=("auto", "on", "off"),
        default="auto",
        help="PJM score: auto = when the reference is a regulation signal "
        "(from the scenario, or detected); on = required; off = never",
    )
    parser.add_argument(
        "--base-mw",
        type=finite_arg,
        metavar="MW",
        help="regulation base point (with --capacity-mw; overrides detection)",
    )
    parser.add_argument(
        "--capacity-mw",
        type=finite_arg,
        metavar="MW",
        help="regulation capacity R (with --base-mw)",
    )
    parser.add_argument("--no-rrd", action="store_true", help="skip the .rrd recording")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from windfarm_apc.tools.report import write_report

    metrics = write_report(
        args.trace,
        args.out,
        scenario=args.scenario,
        warmup_s=args.warmup,
        pjm=args.pjm,
        base_mw=args.base_mw,
        capacity_mw=args.capacity_mw,
        rrd=not args.no_rrd,
    )
    check = metrics["trace_check"]
    line = (
        f"{metrics['n_ticks']} ticks: mean power {metrics['mean_power_mw']:.3f} MW "
        f"(reference {metrics['mean_reference_mw']:.3f}), RMS error "
        f"{metrics['rms_error_mw']:.3f} MW"
    )
    pjm = metrics.get("pjm")
    if pjm and "composite" in pjm:
        line += f", PJM composite {pjm['composite']:.3f}"
    if not check["complete"]:
        line += (
            f"; trace incomplete: {check['n_missing_ticks']} ticks, "
            f"{check['n_missing_turbine_rows']} turbine rows missing"
        )
    print(f"{line}; wrote {args.out}")
    return 0
