"""How long does this machine stop running us? A sleeper pinned to one CPU wakes every 1 ms and
reports each wake-up that came more than ``--threshold-ms`` late, as JSON lines
``{"cpu": N, "end_wall_s": T, "gap_ms": G}`` on stdout (the stall ended at wall time T).

``windfarm_apc/tools/bench/networked.py`` and ``windfarm-apc bench scale`` run one per CPU beside the
real-time farm (``windfarm_apc.tools.farm_bench.StallProbes``), to tell the deadline misses the
machine caused (every CPU stopped at once) from those the farm caused. Stand-alone:
``python -m windfarm_apc.tools.stall_probe --cpu 0 --duration 300``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cpu", type=int, required=True, help="the CPU to pin this sleeper to")
    parser.add_argument("--duration", type=float, required=True, help="seconds to watch")
    parser.add_argument(
        "--threshold-ms",
        type=float,
        default=15.0,
        help="report wake-ups later than this (default 15 ms)",
    )
    args = parser.parse_args()
    if args.cpu not in os.sched_getaffinity(0):
        parser.error(
            f"--cpu {args.cpu} is not one of this process's CPUs {sorted(os.sched_getaffinity(0))}"
        )
    if args.duration <= 0 or args.threshold_ms <= 0:
        parser.error("--duration and --threshold-ms must be positive")
    os.sched_setaffinity(0, {args.cpu})
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    threshold_s = args.threshold_ms / 1e3
    end_s = time.monotonic() + args.duration
    last_s = time.monotonic()
    while last_s < end_s:
        time.sleep(0.001)
        now_s = time.monotonic()
        if now_s - last_s > threshold_s:
            print(
                json.dumps(
                    {
                        "cpu": args.cpu,
                        "end_wall_s": time.time(),
                        "gap_ms": round((now_s - last_s) * 1e3, 1),
                    }
                ),
                flush=True,
            )
        last_s = now_s
    return 0


if __name__ == "__main__":
    sys.exit(main())
