"""Benchmark: the networked farm (real processes over a Zenoh router on loopback).

Checks the issue's targets and writes benchmarks/results/networked.json:

- lockstep through Zenoh at least 50x faster than real time for the 3-turbine study case
  (``run_networked`` of paper-case3-ti5; the in-process run alongside for the ratio);
- real time (scenarios/study-realtime.yaml) for ``--realtime-duration`` seconds of wall time at
  dt 0.1 s and at dt 0.02 s with no deadline miss;
- loop latency p99 under 5 ms (the plant's sensor publish to the commands' arrival back);
- each agent process under 120 MB resident memory (psutil, sampled every second).

Beside the figures: the CPU each process spends per lockstep tick (``CpuSampler``), and, in real
time, the machine's own stalls (``stall_probe.py`` on every CPU) with each missed tick put down
to one of them or not. ``BENCH_KEEP_LOGS=DIR`` keeps the real-time services' logs in DIR.

Medians over repeats: these machines are shared and noisy, so read medians and ratios, and
look at the load average recorded with the results.

    .venv/bin/python -m windfarm_apc.tools.bench.networked --quick                   # about 4 minutes
    .venv/bin/python -m windfarm_apc.tools.bench.networked --realtime-duration 60    # short real time
    .venv/bin/python -m windfarm_apc.tools.bench.networked                           # 2 x 10 min real time
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from windfarm_apc.base.scenario import load_scenario  # noqa: E402
from windfarm_apc.base.zenoh_config import free_tcp_port, run_router  # noqa: E402
from windfarm_apc.tools import launcher  # noqa: E402
from windfarm_apc.tools.bench import provenance  # noqa: E402
from windfarm_apc.tools.farm_bench import (  # noqa: E402
    CpuSampler,
    StallProbes,
    attribute_misses,
    finished_events,
    load,
)
from windfarm_apc.tools.networked import run_networked  # noqa: E402
from windfarm_apc.tools.simulator import run_in_process  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "networked.json"
TARGETS = {
    "lockstep_real_time_factor_min": 50.0,
    "deadline_misses_max": 0,
    "loop_latency_p99_ms_max": 5.0,
    "agent_rss_mb_max": 120.0,
}


def bench_lockstep(scenario_name: str, duration_s: float, repeats: int) -> dict:
    scenario = load_scenario(scenario_name).with_overrides(duration_s=duration_s)
    runs = []
    for _ in range(repeats):
        local = run_in_process(scenario).summary["run"]
        sampler = CpuSampler()
        remote = run_networked(scenario).summary["run"]
        cpu = sampler.join()
        tick_s = scenario.plant.dt_s / remote["loop_real_time_factor"]  # wall time of one tick
        runs.append(
            {
                # CPU seconds per wall second (agent: the mean of the three); and per tick in ms
                "cpu_fraction": cpu,
                "cpu_ms_per_tick": {
                    name: round(share * tick_s * 1e3, 3) for name, share in cpu.items()
                },
                "load_before": load(),
                "in_process_real_time_factor": local["real_time_factor"],
                "real_time_factor": remote["real_time_factor"],  # process start to end
                "loop_real_time_factor": remote["loop_real_time_factor"],  # tick 0 to the last
                "wall_time_s": remote["wall_time_s"],
            }
        )
        # the CPU floor: the tick's CPU over the machine's CPUs, as if no process ever waited
        # on another; how near the tick loop comes to it
        cpu_tick_ms = runs[-1]["cpu_ms_per_tick"]["total"]
        floor = scenario.plant.dt_s * 1e3 / (cpu_tick_ms / (os.cpu_count() or 1))
        runs[-1]["cpu_floor_real_time_factor"] = round(floor, 2)
        runs[-1]["share_of_cpu_floor"] = round(remote["loop_real_time_factor"] / floor, 3)
        print(
            f"lockstep {duration_s:g} s: x{remote['real_time_factor']:.1f} overall, "
            f"x{remote['loop_real_time_factor']:.1f} loop, in process "
            f"x{local['real_time_factor']:.0f}, CPU floor x{floor:.1f}",
            flush=True,
        )

    def median(key: str) -> float:
        return statistics.median(r[key] for r in runs)

    return {
        "scenario": scenario_name,
        "simulated_s": duration_s,
        "n_turbines": scenario.n_turbines,
        "repeats": repeats,
        "median_real_time_factor": median("real_time_factor"),
        "median_loop_real_time_factor": median("loop_real_time_factor"),
        "median_in_process_real_time_factor": median("in_process_real_time_factor"),
        # (the loop latency is the agents' own, in real time: lockstep has no deadline)
        "median_cpu_floor_real_time_factor": median("cpu_floor_real_time_factor"),
        "median_share_of_cpu_floor": median("share_of_cpu_floor"),
        "median_cpu_ms_per_tick": {
            name: statistics.median(r["cpu_ms_per_tick"].get(name, float("nan")) for r in runs)
            for name in runs[0]["cpu_ms_per_tick"]
        },
        "runs": runs,
    }


def bench_realtime(scenario_name: str, dt_s: float, duration_s: float) -> dict:
    """Run the farm in real time for ``duration_s`` of wall time; the plant's and agents' figures."""
    ticks = int(round(duration_s / dt_s))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    scenario = load_scenario(scenario_name)
    plan = launcher.LaunchPlan(
        scenario=scenario_name,
        clock="realtime",
        connect=endpoint,
        turbine_ids=tuple(scenario.turbine_ids),
        extra_args=("--dt-s", repr(dt_s)),
    )
    specs = launcher.farm_specs(plan)
    specs[0] = launcher.ChildSpec(
        specs[0].name, specs[0].module, specs[0].args + ("--stop-after-ticks", str(ticks))
    )
    rss_mb: dict[str, list[float]] = {}
    cpu_s: dict[str, float] = {}
    load_before = load()
    keep_logs = os.environ.get("BENCH_KEEP_LOGS")  # a folder to keep the services' logs in
    with tempfile.TemporaryDirectory(prefix="bench-networked-") as tmp, run_router(endpoint):
        work = keep_logs or tmp
        probes = StallProbes(Path(work), duration_s + 60.0)
        with probes:
            children = [launcher.Child.start(spec, log_dir=Path(work)) for spec in specs]
            try:
                watched = {c.spec.name: psutil.Process(c.pid) for c in children}
                plant = children[0]
                deadline = time.monotonic() + duration_s + 120.0
                while plant.poll() is None and time.monotonic() < deadline:
                    for name, process in watched.items():
                        try:
                            rss_mb.setdefault(name, []).append(process.memory_info().rss / 1e6)
                            times = process.cpu_times()
                            cpu_s[name] = times.user + times.system
                        except psutil.Error:
                            pass
                    time.sleep(1.0)
            finally:
                codes = launcher.stop_all(children)
        stalls = probes.stalls()
        events = {c.spec.name: finished_events(c.stdout_path) for c in children}
    stats = events["plant"][-1] if events["plant"] else {}
    attributed = attribute_misses(stats, stalls, dt_s)
    agents = {
        name: (evs[-1] if evs else {})
        for name, evs in events.items()
        if name.startswith("turbine-")
    }
    agent_rss = {
        name: max(values) for name, values in rss_mb.items() if name.startswith("turbine-")
    }
    result = {
        "scenario": scenario_name,
        "dt_s": dt_s,
        "wall_s_target": duration_s,
        "load_before": load_before,
        "load_after": load(),
        "exit_codes": codes,
        "ticks": stats.get("ticks"),
        "wall_time_s": stats.get("wall_time_s"),
        "tick_rate_hz": stats.get("tick_rate_hz"),
        "deadline_misses": stats.get("deadline_misses"),
        "missed_ticks": stats.get("missed_ticks"),
        # every wake-up of a 1 ms sleeper pinned to each CPU that came > 15 ms late
        "machine_stalls": stalls,
        "missed_ticks_during_machine_stalls": attributed["explained"],
        "missed_ticks_not_explained": attributed["unexplained"],
        "overruns": stats.get("overruns"),
        "max_lateness_ms": stats.get("max_lateness_ms"),
        "loop_latency_ms": stats.get("loop_latency_ms"),
        "agent_stale_demands": {n: a.get("stale_demands") for n, a in agents.items()},
        "farm_controller_missing_statuses": (
            events["farm-controller"][-1].get("missing_statuses")
            if events["farm-controller"]
            else None
        ),
        "rss_mb_max": {name: round(max(values), 1) for name, values in rss_mb.items()},
        "agent_rss_mb_max": round(max(agent_rss.values()), 1) if agent_rss else None,
        "cpu_fraction": {name: round(cpu / duration_s, 3) for name, cpu in cpu_s.items()},
    }
    print(
        f"machine stalls (> 15 ms, any CPU): {len(stalls)}; missed ticks during them "
        f"{len(attributed['explained'])}, not explained {attributed['unexplained']}",
        flush=True,
    )
    print(
        f"realtime dt {dt_s:g} s, {duration_s:g} s: {result['ticks']} ticks at "
        f"{result['tick_rate_hz']:.2f} Hz, misses {result['deadline_misses']}, latency "
        f"{result['loop_latency_ms']}, agent RSS max {result['agent_rss_mb_max']} MB",
        flush=True,
    )
    return result


def verdict(results: dict) -> dict:
    checks = {}
    lockstep = results.get("lockstep")
    if lockstep:
        checks["lockstep_50x"] = (
            lockstep["median_real_time_factor"] >= TARGETS["lockstep_real_time_factor_min"]
        )
        checks["lockstep_50x_loop_only"] = (
            lockstep["median_loop_real_time_factor"] >= TARGETS["lockstep_real_time_factor_min"]
        )
    for run in results.get("realtime", []):
        tag = f"dt_{run['dt_s']:g}"
        total = (run["deadline_misses"] or {}).get("total")
        checks[f"realtime_{tag}_no_deadline_miss"] = total == TARGETS["deadline_misses_max"]
        p99 = (run["loop_latency_ms"] or {}).get("p99")
        checks[f"realtime_{tag}_latency_p99_under_5_ms"] = (
            p99 is not None and p99 < TARGETS["loop_latency_p99_ms_max"]
        )
        checks[f"realtime_{tag}_agent_rss_under_120_mb"] = (
            run["agent_rss_mb_max"] is not None
            and run["agent_rss_mb_max"] < TARGETS["agent_rss_mb_max"]
        )
    return checks


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help="short version: 60 s simulated x 2 in lockstep, 60 s per real-time run",
    )
    parser.add_argument("--lockstep-scenario", default="paper-case3-ti5")
    parser.add_argument(
        "--lockstep-duration",
        type=float,
        default=None,
        metavar="S",
        help="simulated seconds per lockstep run (default 300; quick 60)",
    )
    parser.add_argument(
        "--lockstep-repeats",
        type=int,
        default=None,
        metavar="N",
        help="lockstep runs (default 3; quick 2)",
    )
    parser.add_argument("--realtime-scenario", default="study-realtime")
    parser.add_argument(
        "--realtime-duration",
        type=float,
        default=None,
        metavar="S",
        help="wall seconds per real-time run (default 600; quick 60)",
    )
    parser.add_argument(
        "--dt",
        type=float,
        nargs="+",
        default=[0.1, 0.02],
        metavar="S",
        help="real-time steps to run (default 0.1 0.02)",
    )
    parser.add_argument("--skip-lockstep", action="store_true")
    parser.add_argument("--skip-realtime", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    lockstep_s = args.lockstep_duration or (60.0 if args.quick else 300.0)
    repeats = args.lockstep_repeats or (2 if args.quick else 3)
    realtime_s = args.realtime_duration or (60.0 if args.quick else 600.0)

    results: dict = {
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "machine": platform.machine(),
            "load_at_start": load(),
        },
        "targets": TARGETS,
        "command": " ".join(provenance.bench_command("networked", None)),
    }
    if not args.skip_lockstep:
        results["lockstep"] = bench_lockstep(args.lockstep_scenario, lockstep_s, repeats)
    if not args.skip_realtime:
        results["realtime"] = [
            bench_realtime(args.realtime_scenario, dt, realtime_s) for dt in args.dt
        ]
    results["machine"]["load_at_end"] = load()
    results["checks"] = verdict(results)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    print(json.dumps(results["checks"], indent=1))
    provenance.record(args.out, provenance.bench_command("networked", None))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
