"""The networked farm: what the three farm services share, and ``run_networked``.

The services (``python -m services.plant``, ``services.turbine_agent``, ``services.farm_controller``)
each load the same scenario and build their cores with the factories of
``windfarm_apc.simulator``, so a lockstep run through Zenoh computes exactly what
``run_in_process`` computes. This module holds their common settings (:class:`FarmNodeSettings`),
the scenario they resolve from them, a few helpers for their loops, and :func:`run_networked`,
which runs a scenario through the real services as separate processes over a Zenoh router on
loopback and records the same trace as the in-process simulator.

The lockstep protocol (the plant is the clock; the simulator's tick contract):

- plant: waits until every agent and the farm controller is live (liveliness tokens), then for
  each tick k publishes every turbine's ``SensorReading`` k and a ``ClockTick`` k, waits for every
  agent's ``ActuatorCommand`` k and steps. After the last tick it publishes the closing readings
  (tick n_ticks), waits for every agent's closing status and the farm controller's ``FarmState``
  of the last tick, then exits 0.
- turbine agent: for each tick k waits for its ``SensorReading`` k, publishes ``TurbineStatus`` k
  (the reading's power, its controller's saturation latch as step k-1 left it), waits for its
  ``TurbineDemand`` k, steps its controller and publishes ``ActuatorCommand`` k. It answers the
  closing reading with a closing status only.
- farm controller: waits until every agent is live, then for each tick k waits for every
  ``TurbineStatus`` k, steps and publishes the demands of tick k and ``FarmState`` k.

So within tick k: readings k -> statuses k -> demands k -> commands k -> the plant steps, the
study's one-sample loop of ``simulator.run_in_process``. A status describes the controller as
its last step left it, so the trace's controller columns of tick k (demand used, saturated,
mode) come from the statuses of tick k+1; the closing statuses give the last tick's.

Whoever waits longer than ``lockstep_timeout_s`` for a participant names it (turbine ids, "farm
controller", "plant") and exits 1. A waiting participant re-publishes its last outputs every
``RESEND_INTERVAL_S`` (consumers keep the first message of a tick and drop copies), so a message
lost while Zenoh declarations were still propagating at start-up cannot stall the run. Agents and
the farm controller exit 0 once they have done the last tick and the plant has left.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import Field, ValidationError, field_validator, model_validator

from windfarm_apc import protocol
from windfarm_apc.events import ScriptedEvents
from windfarm_apc.scenario import Scenario, load_scenario
from windfarm_apc.settings import FarmId, ServiceSettings

__all__ = [
    "CLOCKS",
    "DEFAULT_SCENARIO",
    "RESEND_INTERVAL_S",
    "FarmNodeSettings",
    "LockstepTimeout",
    "NetworkedRunError",
    "apply_overrides",
    "emit",
    "latency_summary_ms",
    "node_farm_id",
    "node_scenario",
    "participant_names",
    "read_json_events",
    "run_networked",
    "scenario_yaml",
]

CLOCKS = ("lockstep", "realtime")
DEFAULT_SCENARIO = "study-realtime"
DEFAULT_LOCKSTEP_TIMEOUT_S = 10.0
# A lockstep participant waiting longer than this re-publishes its last outputs (see above).
RESEND_INTERVAL_S = 0.5
REPO_ROOT = Path(__file__).resolve().parent.parent


# ---------------------------------------------------------------------------- settings


def apply_overrides(
    scenario: Scenario,
    *,
    duration_s: float | None = None,
    seed: int | None = None,
    dt_s: float | None = None,
) -> Scenario:
    """The scenario with command-line overrides applied (and validated again)."""
    scenario = scenario.with_overrides(duration_s=duration_s, seed=seed)
    if dt_s is not None and dt_s != scenario.plant.dt_s:
        data = scenario.model_dump()
        data["plant"]["dt_s"] = dt_s
        scenario = Scenario.model_validate(data)
    return scenario


class FarmNodeSettings(ServiceSettings):
    """Settings every farm service shares: the scenario, its overrides and the clock."""

    farm_id: FarmId | None = Field(
        None, description="farm id, the <farm> chunk of every key (default: the scenario's farm_id)"
    )
    scenario: str = Field(
        DEFAULT_SCENARIO,
        description="scenario name (a file of scenarios/) or path to a scenario YAML; every "
        "service of a farm must load the same one",
    )
    duration: float | None = Field(
        None, gt=0.0, allow_inf_nan=False,
        description="override the scenario's duration [s] (lockstep: the run's length)",
    )
    seed: int | None = Field(None, ge=0, description="override the scenario's turbulence seed")
    dt_s: float | None = Field(
        None, gt=0.0, allow_inf_nan=False,
        description="override the scenario's time step [s] (give every service the same)",
    )
    clock: Literal["lockstep", "realtime"] = Field(
        "realtime",
        description="lockstep: the plant is the clock and everyone waits for everyone; "
        "realtime: the plant steps every dt of wall time",
    )
    lockstep_timeout_s: float = Field(
        DEFAULT_LOCKSTEP_TIMEOUT_S, gt=0.0, allow_inf_nan=False,
        description="lockstep: fail, naming who did not answer, after waiting this long",
    )

    @field_validator("scenario")
    @classmethod
    def _scenario_loads(cls, value: str) -> str:
        load_scenario(value)  # ValueError naming the file and the problem
        return value

    @model_validator(mode="after")
    def _overrides_fit(self) -> FarmNodeSettings:
        try:
            node_scenario(self)
        except ValidationError as error:
            problems = "; ".join(
                f"{'.'.join(str(p) for p in item['loc']) or 'scenario'}: {item['msg']}"
                for item in error.errors(include_url=False)
            )
            raise ValueError(f"duration / seed / dt_s do not fit the scenario: {problems}") from None
        return self


def node_scenario(settings: FarmNodeSettings) -> Scenario:
    """The scenario a service runs: the file with the settings' overrides applied."""
    return apply_overrides(
        load_scenario(settings.scenario),
        duration_s=settings.duration,
        seed=settings.seed,
        dt_s=settings.dt_s,
    )


def node_farm_id(settings: FarmNodeSettings, scenario: Scenario) -> str:
    return settings.farm_id if settings.farm_id is not None else scenario.farm_id


def scenario_yaml(scenario: Scenario) -> str:
    """The scenario as a YAML file that ``load_scenario`` reads back to an equal scenario."""
    return yaml.safe_dump(scenario.model_dump(mode="json"), sort_keys=False)


# ---------------------------------------------------------------------------- loop helpers


class LockstepTimeout(RuntimeError):
    """A lockstep participant did not answer in time; ``missing`` names who."""

    def __init__(self, what: str, missing: Sequence[str], timeout_s: float) -> None:
        self.missing = list(missing)
        self.timeout_s = timeout_s
        super().__init__(
            f"lockstep: {what}: no answer within {timeout_s:g} s from {', '.join(self.missing)}"
        )


def participant_names(farm_id: str, turbine_ids: Iterable[str], *, farm_controller: bool = True,
                      plant: bool = False) -> dict[str, str]:
    """Liveliness key -> the name a timeout message uses ("turbine T2", "farm controller")."""
    names = {protocol.alive_turbine_key(farm_id, t): f"turbine {t}" for t in turbine_ids}
    if farm_controller:
        names[protocol.alive_farm_controller_key(farm_id)] = "farm controller"
    if plant:
        names[protocol.alive_plant_key(farm_id)] = "plant"
    return names


def wait_for_participants(tracker, names: Mapping[str, str], timeout_s: float,
                          stop: threading.Event) -> list[str]:
    """Wait until every key of ``names`` is alive; the names of those still missing."""
    tracker.wait_until(lambda alive: set(names) <= alive, timeout_s, stop)
    alive = tracker.alive()
    return [name for key, name in names.items() if key not in alive]


def emit(event: str, **fields: Any) -> None:
    """One JSON line on stdout, for the process that started the service.

    One ``write`` of the whole line: services sharing a pipe (``up``) never interleave lines.
    """
    sys.stdout.write(json.dumps({"event": event, **fields}) + "\n")
    sys.stdout.flush()


def _nearest_rank(sorted_values: Sequence[float], q: float) -> float:
    rank = max(1, math.ceil(q / 100.0 * len(sorted_values)))
    return sorted_values[rank - 1]


def latency_summary_ms(latencies_s: Iterable[float]) -> dict[str, float | int | None]:
    """p50, p99 (nearest rank) and max of latencies given in seconds, in milliseconds."""
    ordered = sorted(latencies_s)
    if not ordered:
        return {"count": 0, "p50": None, "p99": None, "max": None}
    return {
        "count": len(ordered),
        "p50": _nearest_rank(ordered, 50) * 1e3,
        "p99": _nearest_rank(ordered, 99) * 1e3,
        "max": ordered[-1] * 1e3,
    }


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
    ``simulator.SimulationResult``; ``summary["run"]`` adds the wall time, the real-time factor,
    the plant's loop latency and its deadline misses. Raises :class:`NetworkedRunError` naming the
    failing service (e.g. the turbine that did not answer) if the run fails; every child is
    stopped (terminate, wait, kill) whatever happens. ``log_dir`` keeps the children's output
    (default: a temporary folder, removed). ``trace_dir``: keep the trace on disk while the run
    goes (``trace_dir/trace.parts/``, flushed every second by ``recording.BusTraceRecorder``), so
    a crash loses at most the last second; a finished run leaves ``trace_dir/trace.parquet``.
    """
    from windfarm_apc import launcher, trace
    from windfarm_apc.bus import Bus, free_tcp_port, run_router, zenoh_config
    from windfarm_apc.metrics import summarise
    from windfarm_apc.protocol import FarmState, SensorReading, TurbineStatus
    from windfarm_apc.simulator import SimulationResult

    ids = scenario.turbine_ids
    n = scenario.n_turbines
    n_ticks = scenario.n_ticks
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
    # readings and statuses up to the closing tick (fewer of a scripted lost agent), farm states
    events = ScriptedEvents(scenario)
    silent = sum(not events.publishes_status(t, k) for t in ids for k in range(n_ticks + 1)
                 ) if events.any else 0
    expected = (n_ticks + 1) * 2 * n - silent + n_ticks
    children: list[launcher.Child] = []
    drain = None
    try:
        with run_router(endpoint):
            config = zenoh_config("client", connect=[endpoint], connect_timeout_ms=10_000)
            with Bus(config, farm_id, queue_capacity=expected + 1000, pull=True) as recorder:
                # Subscribed before any service starts: the recorder misses nothing. Zenoh's
                # ring channels hold the samples (no Python on the router's thread); decoding
                # waits for the end of the run, or the trace drain below.
                recorder.subscribe(SensorReading)
                recorder.subscribe(TurbineStatus)
                recorder.subscribe(FarmState)
                if trace_dir is not None:
                    from windfarm_apc.recording import BusTraceRecorder, ChunkedTraceWriter

                    drain = BusTraceRecorder(recorder, ChunkedTraceWriter(trace_dir))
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

    sensors: dict[tuple[int, str], Any] = {}
    statuses: dict[tuple[int, str], Any] = {}
    states: dict[int, Any] = {}
    for message in messages:
        if isinstance(message, SensorReading):
            sensors.setdefault((message.tick, message.turbine_id), message)
        elif isinstance(message, TurbineStatus):
            statuses.setdefault((message.tick, message.turbine_id), message)
        elif isinstance(message, FarmState):
            states.setdefault(message.tick, message)
    missing = [
        tick for tick in range(n_ticks)
        if tick not in states
        or any((tick, t) not in sensors
               or ((tick + 1, t) not in statuses and not events.agent_lost(t, tick)) for t in ids)
    ]
    if missing:
        raise NetworkedRunError(
            f"the recorder missed messages of {len(missing)} ticks (first {missing[:5]}); "
            f"decoder {rejected}, queue overflows {overflows}"
        )

    dt_s = scenario.plant.dt_s
    rows = trace.TraceBuffer()
    for tick in range(n_ticks):
        time_s = tick * dt_s
        tick_sensors = [sensors[(tick, t)] for t in ids]
        state = states[tick]
        applied_w = []  # the demand each controller used (the farm's, for a lost agent)
        for i, (turbine_id, reading) in enumerate(zip(ids, tick_sensors)):
            if events.agent_lost(turbine_id, tick):
                p_dem_w, saturated, mode = state.turbines[i].p_dem_w, False, "offline"
            else:  # the controller as tick k left it: its status of tick k+1
                status = statuses[(tick + 1, turbine_id)]
                p_dem_w, saturated, mode = status.p_dem_w, status.saturated, status.mode
            applied_w.append(p_dem_w)
            rows.append(trace.turbine_row(
                tick, time_s, turbine_id,
                p_dem_w=p_dem_w,
                p_gen_w=reading.generator_power_w,
                saturated=saturated,
                mode=mode,
                pitch_deg=reading.pitch_deg,
                rotor_speed_rad_s=reading.rotor_speed_rad_s,
                rotor_wind_speed_m_s=reading.rotor_wind_speed_m_s,
                generator_torque_n_m=reading.generator_torque_n_m,
                thrust_n=reading.thrust_n,
                available_power_w=reading.available_power_w,
            ))
        rows.append(trace.farm_row(
            tick, time_s,
            reference_w=state.reference_w,
            total_p_dem_w=math.fsum(applied_w),
            total_p_gen_w=state.total_power_w,
            total_available_power_w=math.fsum(r.available_power_w for r in tick_sensors),
            total_thrust_n=math.fsum(r.thrust_n for r in tick_sensors),
            error_w=state.error_w,
            integrator_w=state.integrator_w,
            n_saturated=state.n_saturated,
        ))
    table = rows.table()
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
        "loop_latency_ms": plant_stats.get("loop_latency_ms"),
        "deadline_misses": plant_stats.get("deadline_misses"),
        "processes": {c.spec.name: c.pid for c in children},
        "recorder": {"decoder": rejected, "queue_overflows": overflows},
    }
    return SimulationResult(scenario=scenario, trace=table, summary=summary)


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


if __name__ == "__main__":  # pragma: no cover - a quick manual check
    from windfarm_apc.scenario import load_scenario as _load

    result = run_networked(_load(sys.argv[1]).with_overrides(duration_s=float(sys.argv[2])))
    print(json.dumps(result.summary["run"], indent=1))
