"""Benchmark: a real-time soak of the study's farm (default 30 minutes).

The farm of ``windfarm-apc up`` (scenarios/study-realtime.yaml at dt 0.1 s) with every service
its own process on 127.0.0.1: a Zenoh router (``windfarm-apc router``), the
plant, three turbine agents, the farm controller, the TSO API and the telemetry (trace kept,
``--viewer none``: a rerun viewer buffers what it is sent by design). For ``--duration``
seconds it samples every process's resident memory (psutil RSS), open file descriptors and
threads every ``--sample-s``, and a watcher on the bus checks every tick's control messages.

Reported (``benchmarks/results/soak.json``, rewritten every minute while it runs, ``complete``
true at the end):

- memory per process: first and last RSS and the growth, as the least-squares slope over the
  samples after the warm-up (``max(60 s, 10 %)``) in MB/h and %/h of the RSS at its start;
- deadline misses (the agents' ``finished`` events, whole run) and the watcher's count;
- dropped control messages: ticks whose statuses, demands or farm state never reached
  the watcher, queue overflows and decoder rejections of every service, the farm controller's
  missing statuses, the ticks each agent caught up after a stall.

    .venv/bin/python -m windfarm_apc.tools.bench.soak                    # 30 minutes
    .venv/bin/python -m windfarm_apc.tools.bench.soak --duration 180     # 3 minutes
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import secrets
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from tests.support import BusWatcher, Farm, router_spec  # noqa: E402
from windfarm_apc.base.protocol import ClockTick, FarmState, TurbineDemand, TurbineStatus  # noqa: E402
from windfarm_apc.base.scenario import load_scenario  # noqa: E402
from windfarm_apc.base.zenoh_config import free_tcp_port  # noqa: E402
from windfarm_apc.tools import launcher  # noqa: E402
from windfarm_apc.tools.bench import provenance  # noqa: E402
from windfarm_apc.tools.farm_bench import agents_deadline_misses  # noqa: E402
from windfarm_apc.tools.networked import read_json_events  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "soak.json"
SCENARIO = "study-realtime"
WRITE_EVERY_S = 60.0


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


class TickWatcher(BusWatcher):
    """Per tick: which control messages of the loop reached this session, and when.

    A tick k is complete when the clock tick k, every turbine's status k, every turbine's
    demand k and the farm state k arrived; a demand k seen after clock tick k+1 (the agent's
    deadline: it steps on the demand it holds then) is a (watched) deadline miss. Only these per-tick marks are kept, not the messages: the
    soak runs for half an hour.
    """

    def __init__(self, endpoint: str, farm_id: str, turbines: tuple[str, ...]) -> None:
        super().__init__(endpoint, farm_id, (ClockTick, TurbineStatus, TurbineDemand, FarmState))
        self.turbines = turbines
        self.clock_s: dict[int, float] = {}
        self.status_turbines: dict[int, set[str]] = {}
        self.demands_s: dict[int, dict[str, float]] = {}
        self.state_ticks: set[int] = set()

    def on_message(self, arrival_s: float, message) -> None:
        if isinstance(message, ClockTick):
            self.clock_s.setdefault(message.tick, arrival_s)
        elif isinstance(message, TurbineStatus):
            self.status_turbines.setdefault(message.tick, set()).add(message.turbine_id)
        elif isinstance(message, TurbineDemand):
            self.demands_s.setdefault(message.tick, {}).setdefault(message.turbine_id, arrival_s)
        elif isinstance(message, FarmState):
            self.state_ticks.add(message.tick)

    def summary(self, first_tick: int, last_tick: int) -> dict:
        """Ticks first_tick .. last_tick (those with a successor clock tick seen)."""
        n = len(self.turbines)
        with self.lock:
            ticks = [k for k in range(first_tick, last_tick + 1) if k + 1 in self.clock_s]
            no_clock = sum(1 for k in range(first_tick, last_tick + 1) if k not in self.clock_s)
            missing_statuses = sum(n - len(self.status_turbines.get(k, set())) for k in ticks)
            missing_demands = sum(n - len(self.demands_s.get(k, {})) for k in ticks)
            missing_states = sum(1 for k in ticks if k not in self.state_ticks)
            late = sum(
                1
                for k in ticks
                for t in self.turbines
                if self.demands_s.get(k, {}).get(t, math.inf) > self.clock_s[k + 1]
            )
        return {
            "ticks": len(ticks),
            "clock_ticks_missing": no_clock,
            "statuses_missing": missing_statuses,
            "demands_missing": missing_demands,
            "farm_states_missing": missing_states,
            "demands_after_the_next_tick": late,
        }


def growth(times_s: list[float], rss_mb: list[float], warmup_s: float) -> dict:
    """RSS growth after the warm-up: least-squares slope (MB/h, %/h) and first/last values."""
    t = np.asarray(times_s)
    y = np.asarray(rss_mb)
    keep = t >= warmup_s
    result = {
        "first_mb": round(float(y[0]), 1),
        "last_mb": round(float(y[-1]), 1),
        "max_mb": round(float(y.max()), 1),
        "samples": int(y.size),
    }
    if keep.sum() >= 3:
        slope_mb_s = float(np.polyfit(t[keep], y[keep], 1)[0])
        start_mb = float(y[keep][0])
        result.update(
            {
                "after_warmup_first_mb": round(start_mb, 1),
                "growth_mb": round(float(y[keep][-1] - start_mb), 2),
                "slope_mb_per_h": round(slope_mb_s * 3600.0, 2),
                "slope_percent_per_h": round(100.0 * slope_mb_s * 3600.0 / start_mb, 2),
            }
        )
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="seconds of soak (default 1800; --quick 180)",
    )
    parser.add_argument("--quick", action="store_true", help="3 minutes")
    parser.add_argument(
        "--sample-s",
        type=float,
        default=None,
        metavar="S",
        help="memory sampling period (default 10; 5 under 10 minutes)",
    )
    parser.add_argument("--dt", type=float, default=0.1, help="the farm's time step [s]")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    duration_s = args.duration or (180.0 if args.quick else 1800.0)
    sample_s = args.sample_s or (5.0 if duration_s < 600 else 10.0)
    warmup_s = max(60.0, 0.1 * duration_s)
    scenario = load_scenario(SCENARIO)
    turbines = tuple(scenario.turbine_ids)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    api_port = free_tcp_port()
    results: dict = {
        "complete": False,
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "machine": platform.machine(),
            "load_at_start": load(),
        },
        "command": " ".join(provenance.bench_command("soak", None)),
        "settings": {
            "scenario": SCENARIO,
            "dt_s": args.dt,
            "duration_s": duration_s,
            "sample_s": sample_s,
            "warmup_s": warmup_s,
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)

    def write() -> None:
        tmp = args.out.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(results, indent=1))
        tmp.replace(args.out)

    samples: dict[str, dict[str, list]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-soak-") as work:
        work_path = Path(work)
        plan = launcher.LaunchPlan(
            scenario=SCENARIO,
            clock="realtime",
            connect=endpoint,
            turbine_ids=turbines,
            extra_args=("--dt-s", repr(args.dt)),
            api_port=api_port,
            api_token=secrets.token_urlsafe(24),
            telemetry_args=("--viewer", "none", "--run-dir", str(work_path / "run")),
        )
        # the router (its own process), then every service of `up`; output to files in work_path
        farm = Farm(plan, work_path, builders=launcher.SERVICES, router=router_spec(endpoint))
        try:
            farm.start_router()
            with TickWatcher(endpoint, scenario.farm_id, turbines) as watcher:
                farm.start_all(timeout_s=60.0)
                children = list(farm.children.values())
                watched = {
                    "router": psutil.Process(farm.router.pid),
                    **{c.spec.name: psutil.Process(c.pid) for c in children},
                }
                url = f"http://127.0.0.1:{api_port}"
                with httpx.Client(base_url=url, timeout=5.0) as http:
                    deadline = time.monotonic() + 60.0
                    while True:
                        try:
                            view = http.get("/v1/farm")
                            if view.status_code == 200 and view.json()["live_turbines"] == len(
                                turbines
                            ):
                                break
                        except httpx.HTTPError:
                            pass
                        if time.monotonic() > deadline:
                            raise RuntimeError("the farm did not come up within 60 s")
                        time.sleep(0.2)
                    first_tick = view.json()["tick"] + 1
                    print(
                        f"farm up at tick {first_tick}; soaking {duration_s:g} s, a sample every "
                        f"{sample_s:g} s",
                        flush=True,
                    )
                    start_s = time.monotonic()
                    next_write_s = start_s + WRITE_EVERY_S
                    api_failures = 0
                    while True:
                        now_s = time.monotonic()
                        for name, process in watched.items():
                            entry = samples.setdefault(
                                name, {"t_s": [], "rss_mb": [], "fds": [], "threads": []}
                            )
                            try:
                                with process.oneshot():
                                    entry["rss_mb"].append(process.memory_info().rss / 1e6)
                                    entry["fds"].append(process.num_fds())
                                    entry["threads"].append(process.num_threads())
                                entry["t_s"].append(now_s - start_s)
                            except psutil.Error:
                                pass
                        try:
                            if http.get("/healthz").status_code != 200:
                                api_failures += 1
                        except httpx.HTTPError:
                            api_failures += 1
                        if now_s - start_s >= duration_s:
                            break
                        if now_s >= next_write_s:
                            results["elapsed_s"] = round(now_s - start_s, 1)
                            results["memory"] = {
                                n: growth(s["t_s"], s["rss_mb"], warmup_s)
                                for n, s in samples.items()
                                if s["rss_mb"]
                            }
                            write()
                            next_write_s += WRITE_EVERY_S
                            print(
                                f"{now_s - start_s:.0f} s: RSS MB "
                                + ", ".join(
                                    f"{n} {s['rss_mb'][-1]:.0f}" for n, s in samples.items()
                                ),
                                flush=True,
                            )
                        time.sleep(
                            max(
                                0.0,
                                start_s
                                + len(samples["plant"]["t_s"]) * sample_s
                                - time.monotonic(),
                            )
                        )
                    last_tick = http.get("/v1/farm").json()["tick"] - 1
                codes = farm.stop(router=False)
                time.sleep(0.5)  # the last messages reach the watcher
                bus = watcher.summary(first_tick, last_tick)
        finally:
            farm.stop()
        events = {c.spec.name: read_json_events(c.stdout_path) for c in farm.children.values()}
        trace_parts = (
            len(list((work_path / "run").glob("trace.parts/*")))
            if (work_path / "run").exists()
            else 0
        )
    finished = {
        name: next((e for e in reversed(evs) if e.get("event") in ("finished", "stopped")), {})
        for name, evs in events.items()
    }
    plant = finished.get("plant", {})
    controller = finished.get("farm-controller", {})
    agents_misses = agents_deadline_misses(finished)

    def decoder_rejects(event: dict) -> int | None:
        counts = event.get("decoder") or event.get("bus")
        if counts is None:
            return None
        return sum(v for k, v in counts.items() if k not in ("accepted", "queue_overflows"))

    results.update(
        {
            "complete": True,
            "elapsed_s": duration_s,
            "exit_codes": {"router": farm.router.process.returncode, **codes},
            "memory": {
                n: growth(s["t_s"], s["rss_mb"], warmup_s)
                for n, s in samples.items()
                if s["rss_mb"]
            },
            "fds": {
                n: {"first": s["fds"][0], "last": s["fds"][-1], "max": max(s["fds"])}
                for n, s in samples.items()
                if s["fds"]
            },
            "threads": {
                n: {"first": s["threads"][0], "last": s["threads"][-1], "max": max(s["threads"])}
                for n, s in samples.items()
                if s["threads"]
            },
            "control_loop": {
                "plant_ticks": plant.get("ticks"),
                "agents_deadline_misses": agents_misses,
                "plant_overruns": plant.get("overruns"),
                "plant_max_lateness_ms": plant.get("max_lateness_ms"),
                "plant_loop_latency_ms": plant.get("loop_latency_ms"),
                "watched": bus,
            },
            "dropped": {
                "queue_overflows": {
                    n: e.get("queue_overflows", (e.get("bus") or {}).get("queue_overflows"))
                    for n, e in finished.items()
                },
                "decoder_rejects": {n: decoder_rejects(e) for n, e in finished.items()},
                "farm_controller_missing_statuses": controller.get("missing_statuses"),
                "agent_ticks_caught_up": {
                    n: e.get("ticks_caught_up")
                    for n, e in finished.items()
                    if n.startswith("turbine-")
                },
                "telemetry_late_messages": finished.get("telemetry", {}).get("late_messages"),
            },
            "api_health_failures": api_failures,
            "telemetry_trace_parts": trace_parts,
            "samples": {
                n: {k: [round(v, 2) for v in vs] for k, vs in s.items()} for n, s in samples.items()
            },
        }
    )
    results["machine"]["load_at_end"] = load()
    memory = results["memory"]
    results["checks"] = {
        "every_service_exited_0": all(code == 0 for code in results["exit_codes"].values()),
        "no_deadline_miss": agents_misses["total"] == 0,
        "no_dropped_control_message": (
            bus["statuses_missing"]
            == bus["demands_missing"]
            == bus["farm_states_missing"]
            == bus["clock_ticks_missing"]
            == 0
        ),
        "no_queue_overflow": all(not v for v in results["dropped"]["queue_overflows"].values()),
        # flat: under 5 %/h growth after the warm-up, or under 5 MB in all
        "memory_flat": all(
            m.get("slope_percent_per_h", 0.0) < 5.0 or m.get("growth_mb", 0.0) < 5.0
            for m in memory.values()
        ),
    }
    write()
    print(
        json.dumps(
            {k: results[k] for k in ("memory", "control_loop", "dropped", "checks")}, indent=1
        )
    )
    provenance.record(args.out, provenance.bench_command("soak", None))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
