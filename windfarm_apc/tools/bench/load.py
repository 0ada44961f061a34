"""Benchmark: the real-time farm under API load.

While the study's farm runs in real time at dt 0.1 s (router, plant, three agents, farm
controller and the TSO API, every service its own process, all on 127.0.0.1), for
``--duration`` seconds (default 60):

- ``--rate`` setpoint posts per second (default 100, on a fixed schedule, each on its own
  request, sent in order with strictly increasing ``power_mw``);
- ``--readers`` concurrent readers of ``/v1/farm/stream`` (default 50).

Reported (``benchmarks/results/load.json``): the control loop's deadline misses (the agents'
``finished`` events, for the whole run, and a watcher's count per phase: the farm controller's
demand of tick k to a turbine seen after the plant's clock tick k+1, the agent's deadline), the
posts' latency (p50/p99/max) and status
codes, the stream readers' event counts and largest gaps, and whether the last accepted
setpoint is the one in force: every accepted post published once (none lost), the farm state's
reference following the commands in the order the API published them (none reordered), and
the final reference equal to the last command's.

    .venv/bin/python -m windfarm_apc.tools.bench.load                 # 60 s of load, about 1.5 min
    .venv/bin/python -m windfarm_apc.tools.bench.load --quick         # 15 s of load
"""

from __future__ import annotations

import argparse
import asyncio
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
import psutil

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from tests.support import BusWatcher  # noqa: E402
from windfarm_apc.base.protocol import ClockTick, FarmState, SetpointCommand, TurbineDemand  # noqa: E402
from windfarm_apc.base.scenario import load_scenario  # noqa: E402
from windfarm_apc.base.zenoh_config import free_tcp_port, run_router  # noqa: E402
from windfarm_apc.tools import launcher  # noqa: E402
from windfarm_apc.tools.bench import provenance  # noqa: E402
from windfarm_apc.tools.farm_bench import agents_deadline_misses  # noqa: E402
from windfarm_apc.tools.networked import read_json_events  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "load.json"
SCENARIO = "study-realtime"
BASE_MW = 5.0  # the first setpoint; each next one is STEP_MW higher (all below 9 MW)
BASELINE_S = 10.0  # the farm runs this long without load first (its misses counted apart)
TAIL_S = 3.0


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def nearest_rank(values: list[float], q: float) -> float | None:
    ordered = sorted(values)
    if not ordered:
        return None
    return ordered[max(1, math.ceil(q / 100.0 * len(ordered))) - 1]


class Watcher(BusWatcher):
    """Every clock tick, turbine demand, setpoint command and farm state, stamped on arrival."""

    def __init__(self, endpoint: str, farm_id: str) -> None:
        super().__init__(endpoint, farm_id, (ClockTick, TurbineDemand, SetpointCommand, FarmState))

    @property
    def setpoints(self) -> list[SetpointCommand]:
        with self.lock:
            return [c for _, c in self.commands]

    def misses(self, start_s: float, end_s: float, turbines: tuple[str, ...]) -> dict:
        """Ticks k whose clock tick k+1 was seen in [start_s, end_s), and the turbines whose
        demand of tick k came after it (or never): the agent steps on the demand it holds at
        tick k+1."""
        clock_s: dict[int, float] = {}
        demands_s: dict[int, dict[str, float]] = {}
        with self.lock:
            for arrival_s, tick in self.ticks:
                clock_s.setdefault(tick.tick, arrival_s)
            for arrival_s, demand in self.demands:
                demands_s.setdefault(demand.tick, {}).setdefault(demand.turbine_id, arrival_s)
        ticks = misses = 0
        for tick, next_s in sorted((k - 1, s) for k, s in clock_s.items()):
            if not (start_s <= next_s < end_s) or tick not in clock_s:
                continue
            ticks += 1
            got = demands_s.get(tick, {})
            misses += sum(1 for t in turbines if got.get(t, math.inf) > next_s)
        return {"ticks": ticks, "turbine_misses": misses}


async def post_setpoints(
    url: str, token: str, rate_hz: float, duration_s: float, step_mw: float
) -> list[dict]:
    """Post ``rate_hz`` increasing setpoints per second on a fixed schedule; one record each."""
    records: list[dict] = []
    limits = httpx.Limits(max_connections=400, max_keepalive_connections=400)
    headers = {"Authorization": f"Bearer {token}"}
    async with httpx.AsyncClient(
        base_url=url, timeout=30.0, limits=limits, headers=headers
    ) as http:

        async def one(index: int) -> None:
            power_mw = round(BASE_MW + index * step_mw, 6)
            sent_s = time.monotonic()
            try:
                response = await http.post("/v1/setpoints", json={"power_mw": power_mw})
                body = response.json() if response.status_code in (200, 202) else {}
                records.append(
                    {
                        "index": index,
                        "power_mw": power_mw,
                        "status": response.status_code,
                        "latency_s": time.monotonic() - sent_s,
                        "command_id": body.get("command_id"),
                        "applied": body.get("applied"),
                    }
                )
            except httpx.HTTPError as error:
                records.append(
                    {
                        "index": index,
                        "power_mw": power_mw,
                        "status": None,
                        "latency_s": time.monotonic() - sent_s,
                        "error": repr(error),
                    }
                )

        tasks = []
        start_s = time.monotonic()
        for index in range(int(round(rate_hz * duration_s))):
            await asyncio.sleep(max(0.0, start_s + index / rate_hz - time.monotonic()))
            tasks.append(asyncio.create_task(one(index)))
        await asyncio.gather(*tasks)
    return records


async def read_stream(url: str, duration_s: float) -> dict:
    """One reader of /v1/farm/stream for ``duration_s``: events and the largest gap."""
    events = 0
    gaps: list[float] = []
    last_s = None
    error = None
    try:
        async with httpx.AsyncClient(base_url=url, timeout=httpx.Timeout(10.0, read=30.0)) as http:
            async with http.stream("GET", "/v1/farm/stream") as response:
                end_s = time.monotonic() + duration_s
                async for line in response.aiter_lines():
                    if line.startswith("event: farm"):
                        now_s = time.monotonic()
                        if last_s is not None:
                            gaps.append(now_s - last_s)
                        last_s = now_s
                        events += 1
                    if time.monotonic() >= end_s:
                        break
    except httpx.HTTPError as err:
        error = repr(err)
    return {"events": events, "max_gap_s": max(gaps) if gaps else None, "error": error}


async def run_load(
    url: str, token: str, rate_hz: float, duration_s: float, readers: int, step_mw: float
) -> tuple[list[dict], list[dict]]:
    streams = [asyncio.create_task(read_stream(url, duration_s)) for _ in range(readers)]
    await asyncio.sleep(0.5)  # the readers are connected before the posts start
    posts = await post_setpoints(url, token, rate_hz, duration_s, step_mw)
    return posts, await asyncio.gather(*streams)


def order_checks(posts: list[dict], watcher: Watcher, final: dict) -> dict:
    """None lost, none reordered, the last accepted one in force."""
    accepted = [p for p in posts if p["status"] in (200, 202)]
    accepted_ids = {p["command_id"] for p in accepted}
    on_bus = [
        c for c in watcher.setpoints if c.command_id in accepted_ids and c.function == "absolute"
    ]
    bus_ids = [c.command_id for c in on_bus]
    position = {c.command_id: i for i, c in enumerate(on_bus)}
    # the farm's view: each state's newest applied id must not go back in the bus order
    seen_positions = []
    reference_matches = 0
    for _, state in watcher.states:
        ids = [i for i in state.applied_command_ids if i in position]
        if not ids:
            continue
        newest = max(position[i] for i in ids)
        seen_positions.append(newest)
        if state.reference_source == "absolute" and state.reference_w == on_bus[newest].power_w:
            reference_matches += 1
    went_back = sum(1 for a, b in zip(seen_positions, seen_positions[1:]) if b < a)
    values = [c.power_w for c in on_bus]
    last = on_bus[-1] if on_bus else None
    return {
        "posts": len(posts),
        "accepted": len(accepted),
        "published_once_each": len(bus_ids) == len(set(bus_ids)) == len(accepted_ids),
        "lost": len(accepted_ids - set(bus_ids)),
        "published_out_of_post_order": sum(1 for a, b in zip(values, values[1:]) if b <= a),
        "farm_state_went_back": went_back,
        "farm_states_with_the_newest_reference": reference_matches,
        "farm_states_with_applied_setpoints": len(seen_positions),
        "last_accepted_power_mw": None if last is None else last.power_w / 1e6,
        "last_posted_power_mw": max((p["power_mw"] for p in accepted), default=None),
        "final_reference_mw": final.get("reference_mw"),
        "final_reference_source": final.get("reference_source"),
        "last_accepted_in_force": (
            last is not None
            and final.get("reference_source") == "absolute"
            and abs(final.get("reference_mw", -1) * 1e6 - last.power_w) < 1e-3
        ),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="seconds of load (default 60; --quick 15)",
    )
    parser.add_argument("--rate", type=float, default=100.0, help="setpoint posts per second")
    parser.add_argument(
        "--readers", type=int, default=50, help="concurrent /v1/farm/stream readers"
    )
    parser.add_argument("--dt", type=float, default=0.1, help="the farm's time step [s]")
    parser.add_argument("--quick", action="store_true", help="15 s of load")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    duration_s = args.duration or (15.0 if args.quick else 60.0)
    n_posts = int(round(args.rate * duration_s))
    step_mw = 3.0 / max(n_posts, 1)  # 5 MW -> 8 MW over the run: within the farm's reach
    scenario = load_scenario(SCENARIO)
    turbines = tuple(scenario.turbine_ids)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    api_port = free_tcp_port()
    url = f"http://127.0.0.1:{api_port}"
    token = secrets.token_urlsafe(24)
    plan = launcher.LaunchPlan(
        scenario=SCENARIO,
        clock="realtime",
        connect=endpoint,
        turbine_ids=turbines,
        extra_args=("--dt-s", repr(args.dt)),
        api_port=api_port,
        api_token=token,
    )
    specs = launcher.farm_specs(plan, launcher.SERVICES)
    # the API's defaults (8 stream clients, 32 requests in flight) are below this load: raise
    # them for the run (the children take them from the environment)
    os.environ["WINDFARM_APC_MAX_STREAM_CLIENTS"] = str(args.readers + 8)
    os.environ["WINDFARM_APC_MAX_CONCURRENT_REQUESTS"] = str(args.readers + 64)
    results: dict = {
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "machine": platform.machine(),
            "load_at_start": load(),
        },
        "command": " ".join(provenance.bench_command("load", None)),
        "settings": {
            "scenario": SCENARIO,
            "dt_s": args.dt,
            "duration_s": duration_s,
            "rate_hz": args.rate,
            "readers": args.readers,
            "baseline_s": BASELINE_S,
        },
    }
    rss_mb: dict[str, float] = {}
    with (
        tempfile.TemporaryDirectory(prefix="bench-load-") as work,
        run_router(endpoint),
        Watcher(endpoint, scenario.farm_id) as watcher,
    ):
        children = [launcher.Child.start(spec, log_dir=Path(work)) for spec in specs]
        try:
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
                print(f"farm up; {BASELINE_S:g} s without load", flush=True)
                baseline_start_s = time.monotonic()
                time.sleep(BASELINE_S)
                load_start_s = time.monotonic()
                print(
                    f"load: {args.rate:g} posts/s and {args.readers} stream readers for "
                    f"{duration_s:g} s",
                    flush=True,
                )
                posts, streams = asyncio.run(
                    run_load(url, token, args.rate, duration_s, args.readers, step_mw)
                )
                load_end_s = time.monotonic()
                time.sleep(TAIL_S)
                final = http.get("/v1/farm").json()
                for child in children:
                    try:
                        rss_mb[child.spec.name] = round(
                            psutil.Process(child.pid).memory_info().rss / 1e6, 1
                        )
                    except psutil.Error:
                        pass
        finally:
            codes = launcher.stop_all(children)
        events = {c.spec.name: read_json_events(c.stdout_path) for c in children}
        misses_baseline = watcher.misses(baseline_start_s, load_start_s, turbines)
        misses_load = watcher.misses(load_start_s, load_end_s + 0.2, turbines)
        checks = order_checks(posts, watcher, final)
    finished = {
        name: next((e for e in reversed(evs) if e.get("event") == "finished"), {})
        for name, evs in events.items()
    }
    plant = finished.get("plant", {})
    controller = finished.get("farm-controller", {})
    agents_misses = agents_deadline_misses(finished)
    checks["applied_by_the_farm_controller"] = (controller.get("tso_messages") or {}).get(
        "SetpointCommand"
    )
    latencies = [p["latency_s"] for p in posts if p["status"] is not None]
    statuses: dict[str, int] = {}
    for p in posts:
        statuses[str(p["status"])] = statuses.get(str(p["status"]), 0) + 1
    results.update(
        {
            "exit_codes": codes,
            "control_loop": {
                "plant_ticks": plant.get("ticks"),
                "agents_deadline_misses_whole_run": agents_misses,
                "plant_overruns": plant.get("overruns"),
                "plant_max_lateness_ms": plant.get("max_lateness_ms"),
                "plant_loop_latency_ms": plant.get("loop_latency_ms"),
                "watched_misses_before_load": misses_baseline,
                "watched_misses_during_load": misses_load,
                "farm_controller_missing_statuses": controller.get("missing_statuses"),
            },
            "api": {
                "post_statuses": statuses,
                "post_latency_ms": {
                    "p50": round(nearest_rank(latencies, 50) * 1e3, 1),
                    "p99": round(nearest_rank(latencies, 99) * 1e3, 1),
                    "max": round(max(latencies) * 1e3, 1),
                }
                if latencies
                else None,
                "confirmed_applied": sum(1 for p in posts if p.get("applied")),
                "achieved_post_rate_hz": round(len(posts) / duration_s, 1),
                "stream_readers": len(streams),
                "stream_events_per_reader": {
                    "min": min(s["events"] for s in streams),
                    "max": max(s["events"] for s in streams),
                }
                if streams
                else None,
                "stream_max_gap_s": max((s["max_gap_s"] or 0.0) for s in streams)
                if streams
                else None,
                "stream_errors": sum(1 for s in streams if s["error"]),
            },
            "setpoints": checks,
            "rss_mb_at_end": rss_mb,
        }
    )
    results["machine"]["load_at_end"] = load()
    results["checks"] = {
        "no_deadline_miss_during_load": misses_load["turbine_misses"] == 0,
        "no_deadline_miss_whole_run": agents_misses["total"] == 0,
        "no_post_failed": statuses.keys() <= {"200", "202"},
        "none_lost": checks["lost"] == 0 and checks["published_once_each"],
        "none_reordered": checks["farm_state_went_back"] == 0,
        "last_accepted_in_force": checks["last_accepted_in_force"],
        "every_reader_served": all(s["error"] is None and s["events"] > 0 for s in streams),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    print(
        json.dumps(
            {k: results[k] for k in ("control_loop", "api", "setpoints", "checks")}, indent=1
        )
    )
    provenance.record(args.out, provenance.bench_command("load", None))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
