"""``windfarm-apc derate-scan``: the study's farm with T1 derated, T2 and T3 greedy."""

from __future__ import annotations

import argparse
import json
import shlex
import time
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "derate-scan",
        help="farm power with T1 derated and T2, T3 greedy (steady and dynamic)",
        description="Derate the study farm's first turbine to 3 / 4 / 4.9 MW and 30-100 % of "
        "its greedy power, the others greedy, and compare the farm's total power with greedy "
        "operation: the steady wake solve and the time mean of a simulated run. Writes "
        "DIR/derate_scan.json and DIR/derate_scan.md.",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="simulated seconds per dynamic run (default: the scenario's 1200 s, mean after 300 s)",
    )
    parser.add_argument("--seed", type=int, default=1, help="turbulence seed (default 1)")
    parser.add_argument(
        "--demands-mw",
        default=None,
        metavar="LIST",
        help="comma-separated T1 demands [MW] instead of the default scan",
    )
    parser.add_argument(
        "--workers", type=int, default=2, choices=(1, 2), help="worker processes (default 2)"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from windfarm_apc.tools.derate_scan import derate_scan, derate_scan_markdown

    demands_w = None
    if args.demands_mw:
        demands_w = [float(x) * 1e6 for x in args.demands_mw.split(",") if x.strip()]
    if args.duration is not None and args.duration <= 300.0:
        raise ValueError(f"--duration must exceed the 300 s warm-up, got {args.duration}")
    argv = ["derate-scan", "--out", str(args.out)]
    if args.duration is not None:
        argv += ["--duration", f"{args.duration:g}"]
    if args.seed != 1:
        argv += ["--seed", str(args.seed)]
    if args.demands_mw:
        argv += ["--demands-mw", args.demands_mw]
    command = "windfarm-apc " + " ".join(shlex.quote(a) for a in argv)
    started = time.perf_counter()
    result = derate_scan(demands_w, args.duration, args.seed, args.workers)
    result["command"] = command
    result["wall_s"] = time.perf_counter() - started
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "derate_scan.json").write_text(json.dumps(result, indent=1))
    text = derate_scan_markdown(result, command)
    (args.out / "derate_scan.md").write_text(text)
    print(text)
    print(f"wrote {args.out / 'derate_scan.json'} ({result['wall_s']:.0f} s)")
    return 0
