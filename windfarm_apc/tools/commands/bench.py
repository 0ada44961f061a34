"""``windfarm-apc bench``: benchmarks, one sub-subcommand each, a thin wrapper.

Each benchmark lives in its own module under ``windfarm_apc/tools/bench`` and exposes
``register(subparsers)`` like a top-level command: ``control`` (``bench/control.py``: the farm's
control laws beside peer laws), ``estimation`` (``bench/estimation.py``: the turbines' wind-speed
estimator against the plant's truth), ``estimation-cost`` (``bench/estimation_cost.py``: the
control figures, estimated vs an oracle) and ``scale`` (``bench/scale.py``: the networked farm in
real time at N turbines).
"""

from __future__ import annotations

from windfarm_apc.tools.bench import CLI_BENCHMARKS, benchmark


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
    for name in CLI_BENCHMARKS:
        benchmark(name).register(bench_subparsers)
