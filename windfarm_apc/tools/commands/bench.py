"""``windfarm-apc bench``: benchmarks, one sub-subcommand each.

Each benchmark lives in its own module under ``windfarm_apc/tools/commands`` (``bench_<name>.py``)
and exposes ``register(subparsers)`` like a top-level command; the first is ``control``
(``bench_control``: the farm's control laws beside peer laws), then ``estimation``
(``bench_estimation``: the turbines' wind-speed estimator against the plant's truth), then
``estimation-cost`` (``bench_estimation_cost``: the control figures, estimated vs an oracle), then
``scale`` (``bench_scale``: the networked farm in real time at N turbines).
"""

from __future__ import annotations

import importlib

BENCH_MODULES = ["bench_control", "bench_estimation", "bench_estimation_cost", "bench_scale"]


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "bench",
        help="benchmarks (control: the farm's laws beside peer laws; estimation: the turbines' "
        "wind-speed estimator; estimation-cost: control with estimates vs an oracle; scale: the networked farm in real time at N turbines)",
        description="Benchmarks of the farm; each writes its results to the folder given.",
    )
    bench_subparsers = parser.add_subparsers(
        dest="bench_command", metavar="BENCHMARK", required=True
    )
    for name in BENCH_MODULES:
        importlib.import_module(f"windfarm_apc.tools.commands.{name}").register(bench_subparsers)
