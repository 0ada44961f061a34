"""The ``windfarm-apc`` console command.

Each subcommand lives in its own module under ``windfarm_apc/tools/commands`` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable taking the
parsed arguments and returning the exit code. A command with ``--out`` that wrote a stored
result (under ``benchmarks/results/``) leaves its provenance beside it
(``windfarm_apc/tools/bench/provenance.py``).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

# Module names under windfarm_apc.tools.commands, in the order --help lists them.
COMMAND_MODULES = [
    "power_curve",
    "step_test",
    "steady_farm",
    "simulate",
    "paper",
    "derate_scan",
    "calibrate_wakes",
    "score",
    "report",
    "up",
    "bench",
    "operations",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="windfarm-apc",
        description="Active power control for wind farms: simulate, run and study the farm.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(f"windfarm_apc.tools.commands.{name}").register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    from windfarm_apc.tools.commands import operations

    if argv and argv[0] in operations.TOOLS:  # parses its own arguments
        return operations.run_tool(argv[0], argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = int(args.func(args) or 0)
    except ValueError as error:  # bad input found after parsing: name it, no traceback
        print(f"windfarm-apc {args.command}: error: {error}", file=sys.stderr)
        return 2
    out = getattr(args, "out", None)
    if code == 0 and out is not None:  # a stored result remembers what made it
        from windfarm_apc.tools.bench import provenance

        provenance.record(Path(out), ["windfarm-apc", *argv])
    return code


if __name__ == "__main__":
    sys.exit(main())
