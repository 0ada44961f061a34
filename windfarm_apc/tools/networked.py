"""``run_networked``: a scenario through the real services as separate processes over a Zenoh
router on loopback, recording the same trace as the in-process simulator.

The services (``python -m windfarm_apc_services.plant``, the farm's flow; ``...turbine_agent``,
each hosting its turbine; ``...farm_controller``) each load the same scenario and build their cores with the same factories
as ``windfarm_apc.tools.simulator``, so a lockstep run through Zenoh computes exactly what
``run_in_process`` computes; the lockstep protocol they follow is described in
``windfarm_apc.base.runtime``.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from windfarm_apc.base.events import ScriptedEvents
from windfarm_apc.base.runtime import DEFAULT_LOCKSTEP_TIMEOUT_S, scenario_yaml
from windfarm_apc.base.scenario import Scenario

__all__ = [
    "NetworkedRunError",
    "expected_messages",
    "read_json_events",
    "run_networked",
    "trace_from_messages",
]

# ---------------------------------------------------------------------------- run_networked


class NetworkedRunError(RuntimeError):
    """A networked run failed; the message quotes what the failing services said."""


def _error_lines(path: Path, limit: int = 5) -> list[str]:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return []
    errors = [line for line in lines if " ERROR " in line or "error:" in line]
    return (errors or lines)[-limit:]


def read_json_events(path: Path) -> list[dict]:
    """The JSON event lines a service printed (its stdout file)."""
    events = []
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return events
    for line in text.splitlines():
        if line.startswith("{"):
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                pass
    return events


def run_networked(
    scenario: Scenario,
    *,
    lockstep_timeout_s: float = DEFAULT_LOCKSTEP_TIMEOUT_S,
    python: str = sys.executable,
    log_dir: Path | None = None,
    extra_args: Sequence[str] = (),
    trace_dir: Path | None = None,
):
    """Run ``scenario`` through the real services, in lockstep, over a Zenoh router on loopback.

    The router runs inside this process on a free port; the plant, one agent per turbine and
    the farm controller run as child processes (``python -m services.<name>``). A recorder
    session here subscribes to the sensors, statuses and farm states before any child starts and
    builds the trace with ``trace.turbine_row`` / ``trace.farm_row`` from the message values, as
    ``simulator.turbine_trace_row`` / ``farm_trace_row`` do from the cores' values. Returns a
    ``simulator.SimulationResult``; ``summary["run"]`` adds the wall time, the real-time factor
    and the flow's steps. Raises :class:`NetworkedRunError` naming the
    failing service (e.g. the turbine that did not answer) if the run fails; every child is
    stopped (terminate, wait, kill) whatever happens. ``log_dir`` keeps the children's output
    (default: a temporary folder, removed). ``trace_dir``: keep the trace on disk while the run
    goes (``trace_dir/trace.parts/``, flushed every second by ``recording.BusTraceRecorder``), so
    a crash loses at most the last second; a finished run leaves ``trace_dir/trace.parquet``.
    """
    from windfarm_apc.base.bus import Bus
    from windfarm_apc.base.metrics import summarise
    from windfarm_apc.base.protocol import FarmState, PlantTruth, TurbineSamples, TurbineStatus
    from windfarm_apc.base.zenoh_config import free_tcp_port, run_router, zenoh_config
    from windfarm_apc.tools import launcher
    from windfarm_apc.tools.simulator import SimulationResult

    ids = scenario.turbine_ids
    farm_id = scenario.farm_id
    own_log_dir = log_dir is None
    work = Path(tempfile.mkdtemp(prefix="windfarm-networked-")) if own_log_dir else Path(log_dir)
    work.mkdir(parents=True, exist_ok=True)
    scenario_path = work / "scenario.yaml"
    scenario_path.write_text(scenario_yaml(scenario))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    plan = launcher.LaunchPlan(
        scenario=str(scenario_path),
        clock="lockstep",
        connect=endpoint,
        turbine_ids=tuple(ids),
        farm_id=farm_id,
        lockstep_timeout_s=lockstep_timeout_s,
        extra_args=tuple(extra_args),
    )
    specs = launcher.farm_specs(plan)
    expected = expected_messages(scenario)
    children: list[launcher.Child] = []
    drain = None
    try:
        with run_router(endpoint):
            config = zenoh_config("client", connect=[endpoint], connect_timeout_ms=10_000)
            with Bus(config, farm_id, queue_capacity=expected + 1000, pull=True) as recorder:
                # Subscribed before any service starts: the recorder misses nothing. Zenoh's
                # ring channels hold the samples (no Python on the router's thread); decoding
                # waits for the end of the run, or the trace drain below. In the order the loop
                # publishes them (the plant's truth, the turbines' samples, the statuses, the
                # farm state):
                # a pull bus drains the newest subscription first, so a farm state it takes
                # never leaves behind what came before it. PlantTruth subscribed last was drained
                # first: a truth that came while the farm states drained waited for the next
                # drain, the farm state two ticks on could make its tick overdue, and the trace
                # parts held that tick without its truth. (The parts still rely on the router
                # delivering a status before the farm state two ticks on: Zenoh keeps the order
                # of one publisher, not across publishers; on a loaded machine test_recording's
                # killed networked run still sees it about 1 run in 8.)
                recorder.subscribe(PlantTruth)
                recorder.subscribe(TurbineSamples)
                recorder.subscribe(TurbineStatus)
                recorder.subscribe(FarmState)
                if trace_dir is not None:
                    from windfarm_apc_services.telemetry.recording import (
                        BusTraceRecorder,
                        ChunkedTraceWriter,
                    )

                    drain = BusTraceRecorder(recorder, ChunkedTraceWriter(trace_dir, fresh=True))
                wall_start = time.perf_counter()
                for spec in specs:
                    children.append(launcher.Child.start(spec, log_dir=work, python=python))
                failed = _wait_for_children(children, lockstep_timeout_s)
                wall_s = time.perf_counter() - wall_start
                if failed:
                    raise NetworkedRunError(_failure_message(failed, children))
                # Everything was published before the plant finished; let the last samples land.
                deadline = time.monotonic() + 5.0
                messages = drain.stop() if drain is not None else []
                while time.monotonic() < deadline:
                    messages.extend(recorder.receive_all())
                    if len(messages) >= expected:
                        break
                    time.sleep(0.01)
                rejected = recorder.decoder.counts()
                overflows = recorder.n_queue_overflows
    finally:
        if drain is not None:
            drain.stop()
        for child in children:
            child.stop()
    plant_child = next(c for c in children if c.spec.name == "plant")
    plant_events = read_json_events(plant_child.stdout_path)
    plant_stats = next((e for e in reversed(plant_events) if e.get("event") == "finished"), {})
    if own_log_dir:
        shutil.rmtree(work, ignore_errors=True)

    table = trace_from_messages(
        scenario, messages, note=f"decoder {rejected}, queue overflows {overflows}"
    )
    if drain is not None:
        drain.writer.finish(table)
    summary = summarise(table, scenario)
    loop_wall_s = plant_stats.get("loop_wall_time_s")
    summary["run"] = {
        "mode": "networked-lockstep",
        "wall_time_s": wall_s,
        "real_time_factor": scenario.duration_s / wall_s if wall_s > 0 else None,
        "loop_wall_time_s": loop_wall_s,
        "loop_real_time_factor": (scenario.duration_s / loop_wall_s) if loop_wall_s else None,
        "flow_steps": plant_stats.get("flow_steps"),
        "processes": {c.spec.name: c.pid for c in children},
        "recorder": {"decoder": rejected, "queue_overflows": overflows},
    }
    return SimulationResult(scenario=scenario, trace=table, summary=summary)


def expected_messages(scenario: Scenario) -> int:
    """How many messages a recorder of a lockstep run of ``scenario`` gets: each turbine's
    samples (one per meter period, and the closing ones), the statuses up to the closing tick
    (fewer of a scripted lost agent), a farm state per tick and the plant's truth of every
    tick, the closing one too."""
    from windfarm_apc.base.factories import ticks_per_meter_sample

    ids, n, n_ticks = scenario.turbine_ids, scenario.n_turbines, scenario.n_ticks
    events = ScriptedEvents(scenario)
    silent = (
        sum(not events.publishes_status(t, k) for t in ids for k in range(n_ticks + 1))
        if events.any
        else 0
    )
    every = ticks_per_meter_sample(scenario)
    batches = len({*range(every, n_ticks + 1, every), n_ticks})
    return (n_ticks + 1) * n - silent + n * batches + n_ticks + (n_ticks + 1)


def trace_from_messages(scenario: Scenario, messages: Sequence[Any], *, note: str = ""):
    """The trace of a lockstep run of ``scenario`` from what a recorder received (the turbines'
    samples, statuses, farm states, the plant's truth; duplicates keep the first), built with
    ``trace.turbine_row`` / ``trace.farm_row`` as the simulator builds it from the cores'
    values. :class:`NetworkedRunError` if a tick lacks a message (``note`` is appended)."""
    from windfarm_apc.base import trace
    from windfarm_apc.base.protocol import (
        FarmState,
        PlantTruth,
        SensorReading,
        TurbineSamples,
        TurbineStatus,
    )

    ids, n_ticks = scenario.turbine_ids, scenario.n_ticks
    events = ScriptedEvents(scenario)
    sensors: dict[tuple[int, str], Any] = {}
    statuses: dict[tuple[int, str], Any] = {}
    states: dict[int, Any] = {}
    truths: dict[int, Any] = {}
    for message in messages:
        if isinstance(message, PlantTruth):
            truths.setdefault(message.tick, message)
        elif isinstance(message, TurbineSamples):
            for reading in message.readings():
                sensors.setdefault((reading.tick, reading.turbine_id), reading)
        elif isinstance(message, SensorReading):
            sensors.setdefault((message.tick, message.turbine_id), message)
        elif isinstance(message, TurbineStatus):
            statuses.setdefault((message.tick, message.turbine_id), message)
        elif isinstance(message, FarmState):
            states.setdefault(message.tick, message)
    missing = [
        tick
        for tick in range(n_ticks)
        if tick not in states
        or tick not in truths
        or any(
            (tick, t) not in sensors
            or ((tick + 1, t) not in statuses and not events.agent_lost(t, tick))
            for t in ids
        )
    ]
    if missing:
        raise NetworkedRunError(
            f"the recorder missed messages of {len(missing)} ticks (first {missing[:5]}); {note}"
        )

    dt_s = scenario.plant.dt_s
    rows = trace.TraceBuffer()
    for tick in range(n_ticks):
        time_s = tick * dt_s
        tick_sensors = [sensors[(tick, t)] for t in ids]
        truth = truths[tick].by_turbine()
        greedy_farm_power_w = truths[tick].greedy_farm_power_w
        state = states[tick]
        applied_w = []  # the demand each controller used (the farm's, for a lost agent)
        for i, (turbine_id, reading) in enumerate(zip(ids, tick_sensors)):
            if events.agent_lost(turbine_id, tick):
                p_dem_w, saturated, mode = state.turbines[i].p_dem_w, False, "offline"
            else:  # the controller as tick k left it: its status of tick k+1
                status = statuses[(tick + 1, turbine_id)]
                p_dem_w, saturated, mode = status.p_dem_w, status.saturated, status.mode
            applied_w.append(p_dem_w)
            own = statuses.get((tick, turbine_id))  # its status of tick k: its estimates
            rows.append(
                trace.turbine_row(
                    tick,
                    time_s,
                    turbine_id,
                    p_dem_w=p_dem_w,
                    p_gen_w=reading.generator_power_w,
                    saturated=saturated,
                    mode=mode,
                    pitch_deg=reading.pitch_deg,
                    rotor_speed_rad_s=reading.rotor_speed_rad_s,
                    rotor_wind_speed_m_s=truth[turbine_id][0],
                    generator_torque_n_m=reading.generator_torque_n_m,
                    thrust_n=reading.thrust_n,
                    available_power_w=truth[turbine_id][1],
                    rotor_wind_speed_est_m_s=own.rotor_wind_speed_m_s if own else None,
                    available_power_est_w=own.available_power_w if own else None,
                )
            )
        rows.append(
            trace.farm_row(
                tick,
                time_s,
                reference_w=state.reference_w,
                total_p_dem_w=math.fsum(applied_w),
                total_p_gen_w=state.total_power_w,
                total_available_power_w=math.fsum(truth[t][1] for t in ids),
                total_thrust_n=math.fsum(r.thrust_n for r in tick_sensors),
                error_w=state.error_w,
                integrator_w=state.integrator_w,
                n_saturated=state.n_saturated,
                available_power_est_w=state.available_power_w,
                greedy_farm_power_w=greedy_farm_power_w,
            )
        )
    return rows.table()


def _wait_for_children(children, lockstep_timeout_s: float) -> list:
    """Wait until every child has exited; the ones that failed (non-zero exit)."""
    first_failure_s = None
    while True:
        codes = [child.poll() for child in children]
        failed = [c for c, code in zip(children, codes) if code not in (None, 0)]
        if all(code is not None for code in codes):
            return failed
        if failed:
            # The others notice within their own timeouts; do not wait longer than that.
            first_failure_s = first_failure_s or time.monotonic()
            if time.monotonic() - first_failure_s > 2 * lockstep_timeout_s + 5.0:
                return failed
        time.sleep(0.02)


def _failure_message(failed, children) -> str:
    parts = []
    for child in sorted(failed, key=lambda c: c.spec.name != "plant"):
        events = read_json_events(child.stdout_path)
        said = "; ".join(e.get("reason", "") for e in events if e.get("event") == "failed")
        said = said or " | ".join(_error_lines(child.stderr_path))
        parts.append(f"{child.spec.name} exited with {child.poll()}: {said}")
    return "networked run failed: " + " / ".join(parts)
