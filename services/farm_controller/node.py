"""The farm controller service: the study's farm control law over Zenoh.

``python -m windfarm_apc_services.farm_controller --scenario NAME --clock lockstep|realtime``. On the
``TurbineStatus`` of every turbine for tick k (published by the agents on reading k, before
their step) and the reference in force it steps ``FarmController`` and publishes each turbine's
``TurbineDemand`` of tick k, which the agents apply to reading k (the study's one-sample loop,
``windfarm_apc.tools.simulator``), and the ``FarmState`` of tick k. The reference in force comes from the
grid-code functions (``grid_code.ReferenceManager`` behind ``tso_link.TsoLink``): the scenario's
reference series at tick k is the default setpoint; the TSO's commands (setpoints, schedules,
reserve, ramp limits, stop, frequency response, and the plain ``ReferenceCommand``) arrive
on their keys and the lowest limit wins. ``FarmState`` reports the winner as
``reference_source``, every active source, the frequency in force and the ids of the commands
applied. The live turbines come from a liveliness subscription with history.

- **lockstep**: waits until every agent is live, then per tick waits for every status of tick k
  (a missing one is named, exit 1), steps and publishes the demands of tick k. Exits 0 after
  the last tick once the plant has left. A scenario's scripted faults (``windfarm_apc.base.events``)
  take a turbine's status out (lost agent, frozen status: the farm's measurement of it, sent
  by its agent's process where its turbine runs, is waited for instead) or its token (the live set), and its TSO commands arrive at their tick.
- **realtime**: steps tick k when ``supervisor.FarmSupervisor`` says it is due (every status of
  k expected is in, or the plant's ``ClockTick`` of a later tick arrived). Its demands carry
  tick k: an agent applies the newest it holds at tick k+1's time (its deadline). Beyond the scenario's duration the reference series repeats.
  Its ``FarmState`` k also says the agents' deadline misses (from their statuses) and the
  loop latency of tick k (``loop_report``), so a watcher needs that one message a tick.

Faults (realtime), each reported in ``FarmState``: the live set, joining turbines, stale or
missing statuses and the frozen integrator are the core's (``supervisor``, where they are
described); the node adds:

- **The TSO silent** for ``--tso-silence-s`` (no heartbeat, no command; counted from the TSO's
  first heartbeat, or from the start with ``--tso-supervision start``): ``--tso-fallback last``
  keeps the reference in force, ``default`` applies ``--tso-default-power-w``; ``tso_link``
  says which.
- **The last valid reference** (the grid-code functions in force) is kept in ``--state-file``
  (atomic JSON, written when a command changes it and at most once a second while a ramp
  moves it, with an HMAC of ``--state-key-file``) and put back at start, fail-safe: a stale
  file keeps its limits and rises from them at the release gradient; a file it cannot trust
  (edited, unreadable, foreign) is refused, reported, and the farm starts curtailed (from
  zero at the release gradient). The file is written
  on a thread of its own (``persistence.StateFileWriter``: the newest state wins, one write at
  a time), so a slow or full disk never holds up a tick; a failed write (a full disk, a
  read-only folder) is tried again every second, logged as an error at most once a minute and
  counted in the finished stats (``state_write_failures``); the control goes on.
"""

from __future__ import annotations

import logging
import math
import secrets
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from windfarm_apc.base import protocol
from windfarm_apc.base.bus import DEFAULT_POLL_S, Bus
from windfarm_apc.base.events import ScriptedEvents
from windfarm_apc.base.factories import ticks_per_meter_sample
from windfarm_apc.base.grid_code import FallbackSettings, mw_per_min_to_w_per_s
from windfarm_apc.base.pcc import farm_meter
from windfarm_apc.base.persistence import (
    STATE_KEY_BYTES,
    StateFileError,
    StateFileStale,
    StateFileTampered,
    StateFileWriter,
    load_or_create_key,
    read_json_state,
)
from windfarm_apc.base.protocol import (
    ClockTick,
    FarmState,
    PccMeasurement,
    ReferenceCommand,
    SensorReading,
    TurbineDemand,
    TurbineStatus,
)
from windfarm_apc.base.runtime import (
    FarmNodeSettings,
    FarmServiceLoops,
    LockstepTimeout,
    LockstepWait,
    emit,
    participant_names,
    run_farm_service,
    run_service,
    wait_for_participants,
)
from windfarm_apc_services.farm_controller.factories import build_farm_supervisor
from windfarm_apc_services.farm_controller.loop_report import LoopReport
from windfarm_apc_services.farm_controller.supervisor import FarmStep
from windfarm_apc_services.farm_controller.tso_link import TsoLink

logger = logging.getLogger("farm_controller")


STATE_FILE_KIND = "farm_controller"
PERSIST_INTERVAL_S = 1.0  # a moving reference (a ramp) is saved at most this often
STATE_ERROR_LOG_INTERVAL_S = 60.0  # a state file that keeps failing is logged this often
STATE_CLOSE_TIMEOUT_S = 5.0  # at the end the last state write is waited for this long
# A tick whose TSO command changed the functions in force waits this long at most for the
# state to be on disk (a healthy disk takes about a millisecond), so what the farm reports is
# on disk; a slower disk no longer holds up the tick. A ramp's progress is never waited for.
STATE_WAIT_S = 0.05


class FarmControllerNodeSettings(FarmNodeSettings):
    """Farm controller: the farm control law on the turbines' statuses and the reference."""

    status_max_age_s: float = Field(
        1.0,
        gt=0.0,
        allow_inf_nan=False,
        description="realtime: a turbine's status older than this is not used; the turbine is "
        "offline until a fresh one arrives",
    )
    alpha_ramp_s: float = Field(
        10.0,
        ge=0.0,
        allow_inf_nan=False,
        description="realtime: when turbines leave or join the control loop, alpha moves to its "
        "new shares over this long (after a bumpless switch)",
    )
    tso_silence_s: float | None = Field(
        30.0,
        gt=0.0,
        allow_inf_nan=False,
        description="realtime: communication loss after this long without a heartbeat or "
        "command of the TSO; None: never",
    )
    tso_supervision: Literal["heartbeat", "start"] = Field(
        "heartbeat",
        description="realtime: when the TSO's silence starts to count: from its first "
        "heartbeat (POST /v1/heartbeat; a TSO that never sends one is not supervised) or "
        "from the start (a TSO that never makes contact is a lost link too)",
    )
    tso_fallback: Literal["last", "default"] = Field(
        "last",
        description="on communication loss: keep the last valid reference, or apply "
        "tso_default_power_w",
    )
    tso_default_power_w: float | None = Field(
        None,
        ge=0.0,
        allow_inf_nan=False,
        description="the default setpoint [W] of tso_fallback default",
    )
    release_gradient_mw_per_min: float | None = Field(
        None,
        gt=0.0,
        allow_inf_nan=False,
        description="how fast the reference may rise after a stop is released or the TSO "
        "link comes back [MW/min]; None: a tenth of the installed capacity per minute",
    )
    state_max_age_s: float = Field(
        3600.0,
        gt=0.0,
        allow_inf_nan=False,
        description="a state file saved longer ago than this is stale (reported): its limits "
        "are kept, and the reference rises from it only at the release gradient [s]",
    )
    state_file: Path | None = Field(
        None,
        description="realtime: keep the grid-code functions in force (the last valid reference) "
        "in this JSON file and restore them at start",
    )
    state_key_file: Path | None = Field(
        None,
        description="the HMAC key of the state file (made if missing, mode 0600; keep it "
        "beside the certificates); a state file it does not authenticate is refused and the "
        "farm starts curtailed; None: <state_file>.key",
    )

    @model_validator(mode="after")
    def _default_needs_a_power(self) -> FarmControllerNodeSettings:
        if self.tso_fallback == "default" and self.tso_default_power_w is None:
            raise ValueError("tso_default_power_w is required with tso_fallback default")
        return self


class FarmControllerNode:
    """The farm controller's messages around its pure core (``supervisor.FarmSupervisor``):
    what it receives goes to the core, what the core decides goes out, and the grid-code
    functions in force go to the state file."""

    def __init__(
        self,
        scenario,
        farm_id: str,
        bus: Bus,
        live_turbines,
        settings: FarmControllerNodeSettings | None = None,
    ) -> None:
        self.scenario = scenario
        self.farm_id = farm_id
        self.bus = bus
        self.live_turbines = live_turbines
        self.ids = scenario.turbine_ids
        self.dt_s = scenario.plant.dt_s
        fallback = None
        if settings is not None and settings.clock == "realtime":
            fallback = FallbackSettings(
                silence_s=settings.tso_silence_s,
                mode=settings.tso_fallback,
                default_power_w=settings.tso_default_power_w,
                supervision=settings.tso_supervision,
            )
        self.core = build_farm_supervisor(
            scenario,
            farm_id,
            status_max_age_s=settings.status_max_age_s if settings else 1.0,
            alpha_ramp_s=settings.alpha_ramp_s if settings else 10.0,
            fallback=fallback,
            release_gradient_w_per_s=(
                mw_per_min_to_w_per_s(settings.release_gradient_mw_per_min)
                if settings and settings.release_gradient_mw_per_min
                else None
            ),
        )
        self.tso = self.core.tso
        # a status the bus refuses (outside the protocol's bounds) is reported as implausible
        bus.decoder.on_reject = self._rejected
        self.last_demands: list[TurbineDemand] = []
        self.last_state: FarmState | None = None
        # real time: the agents' misses and the loop's latency, in each farm state (watchers
        # read that one message, not every status and demand); lockstep has no deadlines
        self.loop_report = (
            LoopReport() if settings is not None and settings.clock == "realtime" else None
        )
        self._id_set = frozenset(self.ids)
        self.state_file = settings.state_file if settings is not None else None
        self.state_max_age_s = settings.state_max_age_s if settings is not None else 3600.0
        self._persisted: dict | None = None
        self._persisted_s = -math.inf
        self.clock = time.monotonic  # when to save and to report (injectable for tests)
        self.state_writer = (
            StateFileWriter(
                self.state_file,
                STATE_FILE_KIND,
                retry_s=PERSIST_INTERVAL_S,
                on_done=self._state_written,
                key=self._state_key(settings),
            )
            if self.state_file is not None
            else None
        )
        self._state_failures_unreported = 0
        self._state_error_logged_s = -math.inf
        self._state_failing = False

    def _rejected(self, reason: str, key: str, detail: str) -> None:
        fields = protocol.parse_key(TurbineStatus, key)
        if fields is not None and fields.turbine_id is not None:
            tick = max(self.core.clock_tick or 0, self.core.last_stepped, 0)
            self.core.note_refused_status(fields.turbine_id, tick, f"{reason}: {detail}")

    def take_reference(self, command: ReferenceCommand) -> None:
        logger.info("reference %.6g W from %s", command.reference_w, command.source)
        self.tso.handle(command)

    def live(self) -> frozenset[str]:
        return frozenset(self.live_turbines.turbine_ids())

    def take_status(self, status: TurbineStatus) -> None:
        """A status of real time, for the loop's report (the core steps on it separately)."""
        if self.loop_report is not None and status.turbine_id in self._id_set:
            self.loop_report.status(
                status.turbine_id, status.tick, status.sent_wall_time_s, status.deadline_misses
            )

    def publish(self, step: FarmStep) -> None:
        """Demands of the step's tick, then its farm state (the agents wait on the demands); in
        real time the state says the agents' misses and the latency of this tick's loop."""
        self.persist()  # before the state goes out: what it reports is on disk (a healthy disk)
        self.last_demands = [
            TurbineDemand(
                farm_id=self.farm_id,
                tick=step.tick,
                time_s=step.tick * self.dt_s,
                turbine_id=turbine_id,
                p_dem_w=float(p),
                limit_w=float(limit),
            )
            for turbine_id, p, limit in zip(self.ids, step.demands_w, step.limits_w, strict=True)
        ]
        sent = self.resend_demands()
        state = step.state
        if self.loop_report is not None:
            report = self.loop_report.answered(
                step.tick, {d.turbine_id: d.sent_wall_time_s for d in sent}
            )
            state = state.model_copy(update=report.as_update())
        self.last_state = self.bus.publish(state)

    def resend_demands(self) -> list[TurbineDemand]:
        """Publish the last demands again; returns them as sent (stamped)."""
        return [self.bus.publish(demand) for demand in self.last_demands]

    def _state_key(self, settings) -> bytes:
        """The state file's HMAC key (``persistence.load_or_create_key``; a key file that is
        not a private key stops the start with the reason). One that cannot be made (its
        folder unwritable, like the state file's then) is reported and replaced by one for
        this run only: the control goes on, and its state is refused after a restart."""
        path = getattr(settings, "state_key_file", None) or Path(f"{self.state_file}.key")
        try:
            return load_or_create_key(path)
        except OSError as error:
            logger.error("cannot make the state key %s: %s", path, error)
            emit("state_key_unavailable", path=str(path), reason=str(error)[:500])
            return secrets.token_bytes(STATE_KEY_BYTES)

    def restore_state(self) -> None:
        """Put the last valid reference back from the state file, fail-safe: a stale file keeps
        its limits and rises from them only at the release gradient; a file that cannot be
        trusted (edited, foreign, unreadable) is refused, reported, and the farm starts
        curtailed (from zero at the release gradient)."""
        if self.state_file is None:
            return
        stale = None
        try:
            try:
                data = read_json_state(
                    self.state_file,
                    STATE_FILE_KIND,
                    max_age_s=self.state_max_age_s,
                    key=self.state_writer.key,
                )
            except StateFileStale as error:
                data, stale = error.data, error
            if data is None:
                logger.info("no state file %s yet: starting from the scenario", self.state_file)
                return
            if data.get("farm_id") != self.farm_id:
                raise StateFileError(
                    f"{self.state_file}: farm {data.get('farm_id')!r}, not {self.farm_id!r}"
                )
            self.tso.restore(data.get("tso"), stale=stale is not None)
        except (StateFileError, ValueError, TypeError) as error:
            self.tso.start_curtailed()
            logger.error(
                "state file refused, not trusted: %s; the farm starts curtailed and rises at "
                "the release gradient",
                error,
            )
            emit(
                "state_file_refused",
                path=str(self.state_file),
                reason=str(error)[:500],
                tampered=isinstance(error, StateFileTampered),
            )
            return
        if stale is not None:
            logger.warning(
                "state file stale: %s; its limits are kept, the reference rises from them only "
                "at the release gradient",
                stale,
            )
            emit("state_file_stale", path=str(self.state_file), reason=str(stale)[:500])
        self._persisted = data.get("tso")
        logger.warning(
            "restored the reference in force from %s (last %s W, %s)",
            self.state_file,
            data["tso"].get("reference_w"),
            data["tso"].get("reference_source"),
        )
        emit(
            "state_restored",
            path=str(self.state_file),
            reference_w=data["tso"].get("reference_w"),
            reference_source=data["tso"].get("reference_source"),
        )

    def persist(self, force: bool = False) -> None:
        """Save the grid-code state if it changed: at once after a command or a change of the
        source in force, else at most once every ``PERSIST_INTERVAL_S`` (a ramp moving the
        reference); ``force``: now, if it changed at all, and wait for the write (the end
        of a run). The write itself goes to the state writer's thread: a tick waits for it
        ``STATE_WAIT_S`` at most, and only after a command."""
        if self.state_writer is None:
            return
        now_s = self.clock()
        snapshot = self.tso.snapshot()
        if snapshot == self._persisted:
            self.tso.functions_changed = False
            if force:
                self.state_writer.flush(STATE_CLOSE_TIMEOUT_S)
            return
        at_once = (
            force
            or self.tso.functions_changed
            or self._persisted is None
            or snapshot["reference_source"] != self._persisted.get("reference_source")
        )
        if not at_once and now_s - self._persisted_s < PERSIST_INTERVAL_S:
            return
        self.state_writer.submit({"farm_id": self.farm_id, "tso": snapshot})
        self._persisted, self._persisted_s = snapshot, now_s  # handed over; failures: retried
        self.tso.functions_changed = False
        if force or at_once:
            self.state_writer.flush(STATE_CLOSE_TIMEOUT_S if force else STATE_WAIT_S)

    def _state_written(self, error: Exception | None) -> None:
        """The state writer's report of one write (on its thread). A failure is logged at most
        once every ``STATE_ERROR_LOG_INTERVAL_S``, with the failures since the last report."""
        if error is None:
            if self._state_failing:
                logger.warning(
                    "the state file %s is written again (after %d failed writes)",
                    self.state_file,
                    self._state_failures_unreported,
                )
                emit("state_file_written_again", path=str(self.state_file))
            else:
                logger.debug("state file %s saved", self.state_file)
            self._state_failing = False
            self._state_failures_unreported = 0
            return
        self._state_failing = True
        self._state_failures_unreported += 1
        now_s = self.clock()
        if now_s - self._state_error_logged_s < STATE_ERROR_LOG_INTERVAL_S:
            return
        logger.error(
            "cannot save the state file %s: %s (%d writes failed since the last report; the "
            "control goes on, the write is tried again every %.0f s)",
            self.state_file,
            error,
            self._state_failures_unreported,
            PERSIST_INTERVAL_S,
        )
        emit(
            "state_write_failed",
            path=str(self.state_file),
            reason=str(error)[:500],
            failures=self._state_failures_unreported,
        )
        self._state_error_logged_s = now_s
        self._state_failures_unreported = 0

    def close_state(self) -> None:
        """Wait (a while) for the last state write and end the writer's thread."""
        if self.state_writer is not None and not self.state_writer.close(STATE_CLOSE_TIMEOUT_S):
            logger.error(
                "the state file %s was still being written after %.0f s",
                self.state_file,
                STATE_CLOSE_TIMEOUT_S,
            )

    def state_counts(self) -> dict[str, int | str | None]:
        """The state file's writes for the finished stats."""
        writer = self.state_writer
        if writer is None:
            return {}
        return {
            "state_writes": writer.n_written,
            "state_write_failures": writer.n_failed,
            "state_writes_superseded": writer.n_superseded,
            "state_last_error": writer.last_error,
        }


def _lockstep(node: FarmControllerNode, settings, plant_alive, stop) -> dict:
    timeout_s = settings.lockstep_timeout_s
    names = participant_names(node.farm_id, node.ids, farm_controller=False)
    # Twice the plant's wait: when someone is missing at start, the plant names them first.
    missing = wait_for_participants(node.live_turbines, names, 2 * timeout_s, stop)
    if stop.is_set():
        return {"interrupted": True, "ticks": 0}
    if missing:
        raise LockstepTimeout(
            "waiting for the turbine agents to be live at start", missing, 2 * timeout_s
        )
    n_ticks = node.scenario.n_ticks
    events = ScriptedEvents(node.scenario, node.farm_id)
    wait = LockstepWait(node.bus, stop, timeout_s, plant_alive)
    pending: dict[int, dict[str, TurbineStatus]] = {}
    readings: dict[int, dict[str, SensorReading]] = {}
    # the PCC meter's reading published with tick k's sensors (none before its latency)
    metered: dict[int, PccMeasurement] = {}
    pcc_meter = farm_meter(node.dt_s, ticks_per_meter_sample(node.scenario))  # when it reports

    def take(message) -> None:
        if isinstance(message, PccMeasurement):
            metered.setdefault(message.tick, message)
        elif isinstance(message, TurbineStatus):
            if message.turbine_id in node.ids and events.status_reaches_farm(
                message.turbine_id, message.tick
            ):
                pending.setdefault(message.tick, {}).setdefault(message.turbine_id, message)
        elif isinstance(message, SensorReading):
            readings.setdefault(message.tick, {})[message.turbine_id] = message
        else:
            take_tso(message)

    def take_tso(message) -> None:
        if isinstance(message, ReferenceCommand):
            node.take_reference(message)
        elif not isinstance(message, (TurbineStatus, SensorReading, PccMeasurement)):
            node.tso.handle(message)  # the TSO's commands, heartbeats, frequency

    for tick in range(n_ticks):
        for done in [k for k in (*pending, *readings, *metered) if k < tick]:  # ticks done
            pending.pop(done, None)
            readings.pop(done, None)
            metered.pop(done, None)
        # a scripted fault: the statuses that reach the farm, the plant's readings in their stead
        waited = [t for t in node.ids if events.status_reaches_farm(t, tick)]
        # the farm's measurement of a turbine whose status cannot reach it (or whose token is
        # gone): its agent's process sends it (windfarm_apc_services.turbine_agent)
        live_now = events.live(node.ids, tick)
        measured = [t for t in node.ids if t not in waited or t not in live_now]

        def arrived(tick=tick, waited=waited, measured=measured) -> bool:
            return (
                len(pending.get(tick, ())) >= len(waited)
                and all(t in readings.get(tick, {}) for t in measured)
                and (not pcc_meter.due(tick) or tick in metered)
            )

        def late(tick=tick, waited=waited, measured=measured) -> list[str]:
            got = pending.get(tick, {})
            unmetered = pcc_meter.due(tick) and tick not in metered
            return [f"turbine {t}" for t in waited if t not in got] + (
                ["plant"] if measured or unmetered else []
            )

        # a demand lost while declarations propagated is re-sent
        if not wait.until(
            arrived,
            take,
            what=f"waiting for the statuses of tick {tick}",
            missing=late,
            resend=node.resend_demands,
            tick=tick,
            wait_s=2 * timeout_s if tick == 0 else timeout_s,
        ):
            return {"interrupted": True, "ticks": tick}
        for reading in readings.pop(tick, {}).values():
            node.core.take_reading(reading)
        if tick in metered:
            meter = metered.pop(tick)
            node.core.take_pcc(meter.measured_tick, meter.export_power_w)
        for command in events.commands(tick):
            node.tso.handle(command)
        node.publish(node.core.step(tick, pending.pop(tick, {}), events.live(node.ids, tick)))

    def resend_state() -> None:
        if node.last_state is not None:
            node.bus.publish(node.last_state)

    # The plant leaves once it has the last farm state: re-send it until then.
    wait.linger(take_tso, resend_state)
    return {"ticks": n_ticks}


def _realtime(node: FarmControllerNode, stop) -> dict:
    core = node.core
    steps = 0
    while not stop.is_set():
        message = node.bus.receive(timeout_s=DEFAULT_POLL_S)
        if message is None:
            continue
        if isinstance(message, ReferenceCommand):
            node.take_reference(message)
            node.persist()
        elif isinstance(message, PccMeasurement):
            core.take_pcc(message.measured_tick, message.export_power_w)
        elif node.tso.handle(message):  # the TSO's commands, heartbeats, frequency
            node.persist()
        elif isinstance(message, SensorReading):
            core.take_reading(message)
        elif isinstance(message, (TurbineStatus, ClockTick)):
            if isinstance(message, TurbineStatus):
                node.take_status(message)
                due = core.take_status(message, node.live())
            else:  # grid time is UTC in real time: the wall clock anchors it
                due = core.take_clock(message.tick, node.live(), now_utc_s=time.time())
            for step in due:
                node.publish(step)
                steps += 1
    node.persist(force=True)
    counters = core.counters
    return {
        "ticks": steps,
        "missing_statuses": counters.missing_statuses,
        "tso_messages": dict(node.tso.counts),
        "frequency_readings_rejected": node.tso.manager.rejected_frequency_readings,
        "live_set_changes": counters.live_set_changes,
        "frozen_ticks": counters.frozen_ticks,
        "ticks_ahead_rejected": counters.ticks_ahead_rejected,
        "statuses_refused": core.plausibility.refused,
        "pcc_alarms": core.pcc.alarms,
    }


def _with_state_file(node: FarmControllerNode, loop):
    """The loop, then the end of the state writer (its last write waited for) and its counts
    in the loop's stats."""

    def run_loop(stop) -> dict:
        try:
            stats = loop(stop)
        finally:
            node.close_state()
        return {**stats, **node.state_counts()}

    return run_loop


def run(settings: FarmControllerNodeSettings, stop: threading.Event) -> int:
    def start(bus: Bus, scenario, farm_id: str) -> FarmServiceLoops:
        bus.subscribe(TurbineStatus)
        bus.subscribe(PccMeasurement, protocol.PccMeasurement.key(farm_id))
        TsoLink.subscribe(bus)  # ReferenceCommand and every TSO message
        if settings.clock == "realtime":
            bus.subscribe(ClockTick, protocol.ClockTick.key(farm_id))
        if settings.clock == "realtime" or scenario.events:
            bus.subscribe(SensorReading)  # the plant's measurement of offline turbines
        live_turbines = bus.track_liveliness(protocol.alive_turbine_key_all(farm_id))
        plant_alive = bus.track_liveliness(protocol.alive_plant_key(farm_id))
        node = FarmControllerNode(scenario, farm_id, bus, live_turbines, settings)
        if settings.clock == "realtime":
            node.restore_state()
        bus.declare_publishers(
            *(protocol.TurbineDemand.key(farm_id, t) for t in node.ids),
            protocol.FarmState.key(farm_id),
        )
        return FarmServiceLoops(
            token_key=protocol.alive_farm_controller_key(farm_id),
            lockstep=_with_state_file(
                node, lambda stop: _lockstep(node, settings, plant_alive, stop)
            ),
            realtime=_with_state_file(node, lambda stop: _realtime(node, stop)),
            ready={"turbines": node.ids},
        )

    return run_farm_service("farm_controller", settings, stop, start)


def main(argv: Sequence[str] | None = None) -> int:
    return run_service(
        "farm_controller",
        FarmControllerNodeSettings,
        run,
        argv,
        prog="python -m windfarm_apc_services.farm_controller",
    )


if __name__ == "__main__":
    sys.exit(main())
