"""How long does this machine stop running us? A sleeper pinned to one CPU wakes every 1 ms and
reports each wake-up that came more than ``--threshold-ms`` late, as JSON lines
``{"cpu": N, "end_wall_s": T, "gap_ms": G}`` on stdout (the stall ended at wall time T).

``windfarm_apc/tools/bench/networked.py`` and ``windfarm-apc bench scale`` run one per CPU beside the
real-time farm (``windfarm_apc.tools.farm_bench.StallProbes``), to tell the deadline misses the
machine caused (every CPU stopped at once) from those the farm caused. Stand-alone:
``python -m windfarm_apc.tools.stall_probe --cpu 0 --duration 300``.

It runs at real-time priority (``SCHED_FIFO``) where the system allows it (root, or
``CAP_SYS_NICE``): otherwise a busy machine delays its wake-ups too, and a farm that fills both
CPUs looks like a stalling machine (a 100-turbine run at normal priority reported 1,030
"stalls" of up to 500 ms, every deadline miss "explained"). It only sleeps, so the priority
costs the farm nothing. Without it, it says so on stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time

REALTIME_PRIORITY = 10  # SCHED_FIFO 1-99: above every normal process, below the kernel's own


def take_realtime_priority() -> bool:
    """Run this process at ``SCHED_FIFO`` priority; False where it is not allowed."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
    except (AttributeError, OSError):
        return False
    return True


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
    if not take_realtime_priority():
        print(
            "stall probe: no real-time priority here: a busy CPU delays it like a stall",
            file=sys.stderr,
            flush=True,
        )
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
