"""Benchmark: the farm controller's CPU per tick at N turbines, without the bus.

The real-time node's work of one tick, piece by piece, on explicit inputs (a row of N turbines,
``launch_plan.row_scenario`` of study-realtime, every agent alive, each turbine's status as the
JSON payload the bus hands over):

- ``decode_statuses``: ``protocol.Decoder.decode`` of the N statuses;
- ``take``: ``FarmSupervisor.take_clock`` and ``take_status`` x N (the last completes the
  tick and steps it: the law, the grid-code functions, the farm's available power once a
  second, the ``FarmState``);
- ``demands``: the N ``TurbineDemand`` built (as ``FarmControllerNode.publish``), stamped
  (``model_copy``) and encoded, and the ``FarmState`` stamped and encoded, as ``Bus.publish``
  does before Zenoh's ``put`` (each key built once, as the bus keeps them).

No ``SensorReading``: the plant's measurement reaches the farm controller only for a turbine
whose agent is gone (``services/farm_controller/node.py``), and here every agent is alive.

Each part is this thread's CPU time (``time.thread_time``: a loaded machine's preemption does
not count). What Zenoh itself costs per message is ``-m windfarm_apc.tools.bench.bus``'s.
Medians and means over the ticks after a warm-up (the mean with the farm's available-power
solve, once a second); writes benchmarks/results/farm_controller.json.

    .venv/bin/python -m windfarm_apc.tools.bench.farm_controller [--sizes 10,30,100] [--ticks 300]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from windfarm_apc.base import protocol  # noqa: E402
from windfarm_apc.base.protocol import TurbineDemand, TurbineStatus  # noqa: E402
from windfarm_apc.base.scenario import load_scenario  # noqa: E402
from windfarm_apc.tools.bench import provenance  # noqa: E402
from windfarm_apc.tools.farm_bench import load  # noqa: E402
from windfarm_apc.tools.launch_plan import row_scenario  # noqa: E402
from windfarm_apc_services.farm_controller.factories import build_farm_supervisor  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "farm_controller.json"
FARM = "farm1"
WARMUP_TICKS = 20


# What one tick of the benchmark includes, written beside the figures.
TICK_INCLUDES = (
    "decode_statuses: protocol.Decoder.decode of the N TurbineStatus payloads; "
    "take: FarmSupervisor.take_clock + take_status x N, the last stepping the tick (live set, "
    "trust, the law, the grid-code functions, the farm's available power once a second, the "
    "FarmState); demands: N TurbineDemand built, stamped and encoded, the FarmState stamped and "
    "encoded (keys built once, as Bus.publish keeps them). Every agent alive, so no "
    "SensorReading (the farm controller receives one only for a turbine whose agent is gone); "
    "Zenoh's own cost per message is not in it (bench bus)"
)


def status_payloads(scenario, tick: int) -> list[tuple[str, bytes]]:
    """The statuses of one tick as (key, JSON bytes), as the bus delivers them: power, wind
    and operating point moving from tick to tick and turbine to turbine, as in a turbulent
    farm (a solve of the farm's available power meets new thrusts each time)."""
    statuses = []
    for i, t in enumerate(scenario.turbine_ids):
        wobble = ((tick + 3 * i) % 11) / 10.0  # 0 .. 1
        status = TurbineStatus(
            farm_id=FARM,
            tick=tick,
            time_s=tick * scenario.plant.dt_s,
            turbine_id=t,
            p_gen_w=3.0e6 + 1e4 * ((tick + i) % 7),
            saturated=False,
            mode="II",
            p_dem_w=3.0e6,
            available_power_w=5.0e6,
            rotor_wind_speed_m_s=8.5 + 0.2 * wobble,
            pitch_deg=0.5 + 0.1 * wobble,
            rotor_speed_rad_s=0.9 + 0.01 * wobble,
            rotor_speed_reference_rad_s=0.95,
            demand_source="farm",
            sent_wall_time_s=time.time(),
        )
        statuses.append((protocol.key_of(status), protocol.encode(status)))
    return statuses


def bench_size(n: int, ticks: int) -> dict:
    scenario = row_scenario(load_scenario("study-realtime"), n)
    core = build_farm_supervisor(scenario, FARM)
    decoder = protocol.Decoder(FARM)
    live = frozenset(scenario.turbine_ids)
    dt_s = scenario.plant.dt_s
    inputs = [status_payloads(scenario, tick) for tick in range(ticks + WARMUP_TICKS + 1)]
    parts: dict[str, list[float]] = {k: [] for k in ("decode_statuses", "take", "demands", "total")}
    keys: dict[tuple[type, str | None], str] = {}  # as Bus.publish: one key per class and turbine

    def encode(message) -> bytes:
        stamped = message.model_copy(update={"sent_wall_time_s": time.time()})
        which = (type(stamped), getattr(stamped, "turbine_id", None))
        if which not in keys:
            keys[which] = protocol.key_of(stamped)
        return protocol.encode(stamped)

    steps = 0
    take_with_solve, take_without = [], []  # the tick's take, with the farm's solve or not
    for tick in range(ticks + WARMUP_TICKS):
        solved_at = core._farm_available[0]  # the tick of the last available-power solve
        t0 = time.thread_time()
        statuses = [decoder.decode(TurbineStatus, k, b) for k, b in inputs[tick]]
        t1 = time.thread_time()
        due = core.take_clock(tick, live, now_utc_s=tick * dt_s)  # the plant's clock tick
        for status in statuses:
            due += core.take_status(status, live)
        t2 = time.thread_time()
        for step in due:
            steps += 1
            for turbine_id, p, limit in zip(
                scenario.turbine_ids, step.demands_w, step.limits_w, strict=True
            ):
                encode(
                    TurbineDemand(
                        farm_id=FARM,
                        tick=step.tick,
                        time_s=step.tick * dt_s,
                        turbine_id=turbine_id,
                        p_dem_w=float(p),
                        limit_w=float(limit),
                    )
                )
            encode(step.state)
        t3 = time.thread_time()
        if tick >= WARMUP_TICKS:
            for name, value in (
                ("decode_statuses", t1 - t0),
                ("take", t2 - t1),
                ("demands", t3 - t2),
                ("total", t3 - t0),
            ):
                parts[name].append(value * 1e3)
            solved = core._farm_available[0] != solved_at
            (take_with_solve if solved else take_without).append((t2 - t1) * 1e3)
    if steps < ticks:  # the first tick only listens
        raise RuntimeError(f"only {steps} of {ticks + WARMUP_TICKS} ticks were stepped")
    return {
        "n": n,
        "ticks": ticks,
        "median_ms": {k: round(statistics.median(v), 3) for k, v in parts.items()},
        "p90_ms": {k: round(sorted(v)[int(0.9 * len(v))], 3) for k, v in parts.items()},
        # the mean counts the farm's available-power solve of one tick in ten (once a second)
        "mean_ms": {k: round(statistics.mean(v), 3) for k, v in parts.items()},
        "max_ms": {k: round(max(v), 3) for k, v in parts.items()},
        "total_us_per_turbine": round(1e3 * statistics.median(parts["total"]) / n, 1),
        # the take of a tick with the farm's available-power solve (once a second) and without
        "take_median_ms": {
            "with_solve": round(statistics.median(take_with_solve), 3) if take_with_solve else None,
            "without": round(statistics.median(take_without), 3),
            "ticks_with_solve": len(take_with_solve),
        },
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="10,30,100")
    parser.add_argument("--ticks", type=int, default=300)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    results = {
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "load_at_start": load(),
        },
        "command": " ".join(provenance.bench_command("farm_controller", None)),
        "tick_includes": TICK_INCLUDES,
        "sizes": [],
    }
    for n in sizes:
        result = bench_size(n, args.ticks)
        results["sizes"].append(result)
        print(f"N={n}: {result['median_ms']} ({result['total_us_per_turbine']} us/turbine)")
    results["machine"]["load_at_end"] = load()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    provenance.record(args.out, provenance.bench_command("farm_controller", None))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
