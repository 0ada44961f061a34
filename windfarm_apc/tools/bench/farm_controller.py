"""Benchmark: the farm controller's CPU per tick at N turbines, without the bus.

The real-time node's work of one tick, piece by piece, on explicit inputs (a row of N turbines,
``launch_plan.row_scenario`` of study-realtime, each turbine's status and the plant's reading
as the JSON payloads the bus hands over):

- ``decode_statuses`` / ``decode_readings``: ``protocol.Decoder.decode`` of the N statuses and
  the N readings (the node subscribes to the readings for the offline turbines);
- ``take``: ``FarmSupervisor.take_reading`` x N, ``take_status`` x N (the last completes the
  tick and steps it: the law, the grid-code functions, the farm's available power once a
  second, the ``FarmState``);
- ``demands``: the N ``TurbineDemand`` built, stamped (``model_copy``) and encoded, and the
  ``FarmState`` stamped and encoded, as ``Bus.publish`` does before Zenoh's ``put``.

Each part is this thread's CPU time (``time.thread_time``: a loaded machine's
preemption does not count). What Zenoh itself costs per message is ``-m windfarm_apc.tools.bench.bus``'s. Medians and means over the
ticks after a warm-up (the mean with the farm's available-power solve, once a second); writes benchmarks/results/farm_controller.json.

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
from windfarm_apc.base.protocol import SensorReading, TurbineDemand, TurbineStatus  # noqa: E402
from windfarm_apc.base.scenario import load_scenario  # noqa: E402
from windfarm_apc.tools.bench import provenance  # noqa: E402
from windfarm_apc.tools.farm_bench import load  # noqa: E402
from windfarm_apc.tools.launch_plan import row_scenario  # noqa: E402
from windfarm_apc_services.farm_controller.factories import build_farm_supervisor  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "farm_controller.json"
FARM = "farm1"
WARMUP_TICKS = 20


def payloads(scenario, tick: int) -> tuple[list[tuple[str, bytes]], list[tuple[str, bytes]]]:
    """The statuses and readings of one tick as (key, JSON bytes), as the bus delivers them."""
    statuses, readings = [], []
    for i, t in enumerate(scenario.turbine_ids):
        p_w = 3.0e6 + 1e4 * ((tick + i) % 7)
        status = TurbineStatus(
            farm_id=FARM,
            tick=tick,
            time_s=tick * scenario.plant.dt_s,
            turbine_id=t,
            p_gen_w=p_w,
            saturated=False,
            mode="II",
            p_dem_w=3.0e6,
            available_power_w=5.0e6,
            rotor_wind_speed_m_s=8.5,
            pitch_deg=0.5,
            rotor_speed_rad_s=0.9,
            rotor_speed_reference_rad_s=0.95,
            demand_source="farm",
            sent_wall_time_s=time.time(),
        )
        reading = SensorReading(
            farm_id=FARM,
            tick=tick,
            time_s=tick * scenario.plant.dt_s,
            turbine_id=t,
            rotor_speed_rad_s=0.9,
            generator_speed_rad_s=45.0,
            pitch_deg=0.5,
            generator_torque_n_m=7e4,
            generator_power_w=p_w,
            thrust_n=5e5,
            online=True,
            sent_wall_time_s=time.time(),
        )
        statuses.append((protocol.key_of(status), protocol.encode(status)))
        readings.append((protocol.key_of(reading), protocol.encode(reading)))
    return statuses, readings


def bench_size(n: int, ticks: int) -> dict:
    scenario = row_scenario(load_scenario("study-realtime"), n)
    core = build_farm_supervisor(scenario, FARM)
    decoder = protocol.Decoder(FARM)
    live = frozenset(scenario.turbine_ids)
    dt_s = scenario.plant.dt_s
    inputs = [payloads(scenario, tick) for tick in range(ticks + WARMUP_TICKS + 1)]
    parts: dict[str, list[float]] = {
        k: [] for k in ("decode_statuses", "decode_readings", "take", "demands", "total")
    }
    steps = 0
    for tick in range(ticks + WARMUP_TICKS):
        statuses_raw, readings_raw = inputs[tick]
        t0 = time.thread_time()
        statuses = [decoder.decode(TurbineStatus, k, b) for k, b in statuses_raw]
        t1 = time.thread_time()
        readings = [decoder.decode(SensorReading, k, b) for k, b in readings_raw]
        t2 = time.thread_time()
        due = core.take_clock(tick, live, now_utc_s=tick * dt_s)  # the plant's clock tick
        for reading in readings:
            core.take_reading(reading)
        for status in statuses:
            due += core.take_status(status, live)
        t3 = time.thread_time()
        for step in due:
            steps += 1
            for turbine_id, p, limit in zip(
                scenario.turbine_ids, step.demands_w, step.limits_w, strict=True
            ):
                demand = TurbineDemand(
                    farm_id=FARM,
                    tick=step.tick,
                    time_s=step.tick * dt_s,
                    turbine_id=turbine_id,
                    p_dem_w=float(p),
                    limit_w=float(limit),
                )
                stamped = demand.model_copy(update={"sent_wall_time_s": time.time()})
                protocol.key_of(stamped), protocol.encode(stamped)
            state = step.state.model_copy(update={"sent_wall_time_s": time.time()})
            protocol.key_of(state), protocol.encode(state)
        t4 = time.thread_time()
        if tick >= WARMUP_TICKS:
            for name, value in (
                ("decode_statuses", t1 - t0),
                ("decode_readings", t2 - t1),
                ("take", t3 - t2),
                ("demands", t4 - t3),
                ("total", t4 - t0),
            ):
                parts[name].append(value * 1e3)
    if steps < ticks:  # the first tick only listens
        raise RuntimeError(f"only {steps} of {ticks + WARMUP_TICKS} ticks were stepped")
    return {
        "n": n,
        "ticks": ticks,
        "median_ms": {k: round(statistics.median(v), 3) for k, v in parts.items()},
        "p90_ms": {k: round(sorted(v)[int(0.9 * len(v))], 3) for k, v in parts.items()},
        # the mean counts the farm's available-power solve of one tick in ten (once a second)
        "mean_ms": {k: round(statistics.mean(v), 3) for k, v in parts.items()},
        "total_us_per_turbine": round(1e3 * statistics.median(parts["total"]) / n, 1),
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
