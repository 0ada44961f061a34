"""``windfarm-apc simulate``: run one scenario and write its summary and trace."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0.0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def layout_spec(text: str):
    """``--layout``: a ``LayoutSpec`` (``windfarm_apc.base.layouts``); a CSV file is read here,
    so a bad one is an error of the flag."""
    from windfarm_apc.base.layouts import parse_layout_spec, read_layout_csv

    try:
        spec = parse_layout_spec(text)
        if spec.path is not None:
            read_layout_csv(spec.path)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return spec


LAYOUT_HELP = (
    "replace the scenario's turbines by a layout: grid:RxC (R rows of C turbines, the rows west "
    "to east along +x, stacked south to north), staggered:RxC (every second row shifted by half "
    "a spacing), row:N (N turbines downwind of each other along the inflow) or a CSV file "
    "(header x_m,y_m [m], optional id); ids T1..TN row after row, alpha uniform unless it fits"
)
SPACING_HELP = (
    "spacing of a named layout in rotor diameters (default: 7 for grid and staggered, 5 for a row)"
)


def non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="run a scenario (in process, or through the networked services)",
        description="Run SCENARIO (a name from scenarios/ or a YAML path) and write "
        "DIR/summary.json and DIR/trace.parquet. While it runs, the trace is kept in "
        "DIR/trace.parts/ (flushed every second), so a crash loses at most the last second. "
        "--duration, --seed and --law override the file.",
    )
    parser.add_argument("scenario", metavar="SCENARIO")
    parser.add_argument(
        "--duration", type=positive_float, metavar="S", help="simulated duration [s]"
    )
    parser.add_argument("--seed", type=non_negative_int, metavar="N", help="turbulence seed")
    parser.add_argument(
        "--law",
        metavar="NAME",
        help="the farm law instead of the scenario's: built-in (closed_loop_aw, closed_loop, ...), "
        "an installed entry point of the group windfarm_apc.farm_laws, or module:Class "
        "(docs/writing-a-farm-law.md)",
    )
    parser.add_argument("--layout", type=layout_spec, metavar="SPEC", help=LAYOUT_HELP)
    parser.add_argument(
        "--spacing-d", type=positive_float, metavar="D", dest="spacing_d", help=SPACING_HELP
    )
    parser.add_argument(
        "--networked",
        action="store_true",
        help="run the real services as separate processes over a Zenoh router "
        "on loopback, in lockstep",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from windfarm_apc.base.scenario import load_scenario
    from windfarm_apc.tools.progress import Progress
    from windfarm_apc_services.telemetry.recording import ChunkedTraceWriter

    scenario = load_scenario(args.scenario)
    spacing_d = getattr(args, "spacing_d", None)
    if getattr(args, "layout", None) is not None:  # the layout up --layout would run
        from windfarm_apc.tools.launch_plan import layout_scenario

        scenario = layout_scenario(scenario, args.layout, spacing_d)
    elif spacing_d is not None:
        raise ValueError("--spacing-d applies to --layout, which is not given")
    scenario = scenario.with_overrides(
        duration_s=args.duration, seed=args.seed, law=getattr(args, "law", None)
    )
    # on stderr, for a long scenario: simulated time / duration (in process), or the wall time
    with Progress("simulate") as progress:
        if args.networked:
            from windfarm_apc.tools.networked import run_networked

            progress.step(f"{scenario.name}, {scenario.duration_s:g} s through the services")
            result = run_networked(scenario, trace_dir=args.out)  # DIR/trace.parquet
        else:
            from windfarm_apc.tools.simulator import run_in_process

            progress.step(scenario.name)
            recorder = ChunkedTraceWriter(args.out, fresh=True)  # a new run replaces the old
            result = run_in_process(scenario, recorder=recorder, progress=progress.simulated)
            recorder.finish()  # DIR/trace.parquet from the parts, which it removes
    (args.out / "summary.json").write_text(json.dumps(result.summary, indent=1))
    s = result.summary
    print(
        f"{scenario.name}: mean power {s['mean_power_mw']:.3f} MW (reference "
        f"{s['mean_reference_mw']:.3f}), RMS error {s['rms_error_mw']:.3f} MW, "
        f"real-time factor {s['run']['real_time_factor']:.0f}; wrote {args.out}"
    )
    return 0
