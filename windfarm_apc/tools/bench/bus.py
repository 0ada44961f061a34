"""Benchmark: one message round trip through a Zenoh router, with Zenoh's default runtime and
with its link reader on the application thread (``ZENOH_RUNTIME``; not used by the services,
see ``windfarm_apc/base/bus.py``).

Three real processes per run: a router (``windfarm-apc router``), the demo echo
service and the ping tool (``windfarm-apc bus demo|ping``). Reports the ping's round
trip (p50, p99) and the CPU the echo service and the router spend per round trip (their CPU time
over the ping's run / round trips), medians over alternating repeats. Writes
benchmarks/results/bus.json. Run: ``.venv/bin/python -m windfarm_apc.tools.bench.bus [--count N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from tests.support import Processes  # noqa: E402
from windfarm_apc.base.zenoh_config import free_tcp_port, wait_for_endpoint  # noqa: E402
from windfarm_apc.tools.bench import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "bus.json"
RUNTIMES = {
    "zenoh_default": "()",
    "rx_on_app_thread": "(rx: (handover: app), app: (worker_threads: 1))",
}


def _cpu_s(process: psutil.Process) -> float:
    times = process.cpu_times()
    return times.user + times.system


def one_run(runtime: str, count: int) -> dict:
    env = {**os.environ, "ZENOH_RUNTIME": runtime}
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    common = ["--zenoh-connect", endpoint]
    tool = [sys.executable, "-m", "windfarm_apc.tools.cli", "bus"]
    # the router and the echo service, their output drained to files (tests/support/processes.py)
    children = Processes(tempfile.mkdtemp(prefix="bench-bus-"))
    try:
        router = children.python_module(
            "windfarm_apc.tools.cli", "router", "--listen", endpoint, env=env, name="router"
        )
        wait_for_endpoint(endpoint, timeout_s=20.0)
        echo = children.python_module(
            "windfarm_apc.tools.cli", "bus", "demo", *common, env=env, name="echo"
        )
        children.reader(echo).wait_for_event("ready", 20.0)
        echo_p, router_p = psutil.Process(echo.pid), psutil.Process(router.pid)
        echo_cpu0, router_cpu0 = _cpu_s(echo_p), _cpu_s(router_p)
        ping = subprocess.run(
            [*tool, "ping", *common, "--count", str(count)],
            env=env,
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=300,
            check=True,
        )
        echo_cpu_s, router_cpu_s = _cpu_s(echo_p) - echo_cpu0, _cpu_s(router_p) - router_cpu0
    finally:
        children.stop_all()
        shutil.rmtree(children.log_dir, ignore_errors=True)
    latency = next(json.loads(line) for line in ping.stdout.splitlines() if '"latency"' in line)
    # The ping's warm-up round trips count in the CPU too (a few percent of ``count``).
    return {
        "round_trip_p50_ms": latency["p50_ms"],
        "round_trip_p99_ms": latency["p99_ms"],
        "echo_cpu_us_per_round_trip": echo_cpu_s / count * 1e6,
        "router_cpu_us_per_round_trip": router_cpu_s / count * 1e6,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--count", type=int, default=3000, help="round trips per run (default 3000)"
    )
    parser.add_argument("--repeats", type=int, default=3, help="runs per runtime (default 3)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    runs: dict[str, list[dict]] = {name: [] for name in RUNTIMES}
    for _ in range(args.repeats):
        for name, runtime in RUNTIMES.items():  # alternate, so drifting load hits both alike
            runs[name].append(one_run(runtime, args.count))
            print(name, runs[name][-1], flush=True)
            time.sleep(0.5)
    medians = {
        name: {key: statistics.median(r[key] for r in results) for key in results[0]}
        for name, results in runs.items()
    }
    base, ours = medians["zenoh_default"], medians["rx_on_app_thread"]
    results = {
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "load_at_end": [round(x, 2) for x in os.getloadavg()],
        },
        "command": " ".join(provenance.bench_command("bus", None)),
        "runtimes": RUNTIMES,
        "count": args.count,
        "median": medians,
        "ratio_rx_on_app_thread_to_default": {key: ours[key] / base[key] for key in base},
        "runs": runs,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    print(json.dumps(results["ratio_rx_on_app_thread_to_default"], indent=1))
    provenance.record(args.out, provenance.bench_command("bus", None))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
