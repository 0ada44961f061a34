"""The farm controller service: the study's farm control law over Zenoh.

``python -m services.farm_controller --scenario NAME --clock lockstep|realtime``. On the
``TurbineStatus`` of every turbine for tick k (published by the agents on reading k, before
their step) and the reference in force it steps ``FarmController`` and publishes each turbine's
``TurbineDemand`` of tick k, which the agents apply to reading k (the study's one-sample loop,
``windfarm_apc.simulator``), and the ``FarmState`` of tick k. The reference in force comes from the
grid-code functions (``grid_code.ReferenceManager`` behind ``tso_link.TsoLink``): the scenario's
reference series at tick k is the default setpoint; the TSO's commands (setpoints, schedules,
reserve, ramp limits, stop, frequency response, and the plain ``ReferenceCommand``) arrive
on their keys and the lowest limit wins. ``FarmState`` reports the winner as
``reference_source``, every active source, the frequency in force and the ids of the commands
applied. The live turbines come from a liveliness subscription with history.

- **lockstep**: waits until every agent is live, then per tick waits for every status of tick k
  (a missing one is named, exit 1), steps and publishes the demands of tick k. Exits 0 after
  the last tick once the plant has left.
- **realtime**: steps tick k as soon as every status of k expected is in (the turbines alive
  with a recent status), or, if one is missing, when the plant's ``ClockTick`` of a later tick
  arrives; the miss is counted per turbine. Its demands carry tick k: the agents re-step tick k
  on them if they arrive before reading k+1, else use them as the demand in force. A skipped
  tick integrates over the ticks it spans (``dt`` override). Beyond the scenario's duration the reference series repeats. The first
  step waits one tick after the first ``ClockTick``, so that it sees every running agent.

Faults (realtime), each reported in ``FarmState``:

- **The live set.** A turbine is *controlled* while its agent's liveliness token is alive and
  its last status is at most ``--status-max-age-s`` old (a status of tick k is used for a later
  tick only within that age: stale data is never used). The others are *offline*
  (``offline_turbines``): their power is the plant's own measurement of them (``SensorReading``,
  standing in for the farm's meter), they take no correction, their alpha is 0 and the
  controlled turbines share ``r - P_offline``; their demand is their present power (so an agent
  that comes back starts where its turbine is). When the set changes, ``core.bumpless_alpha``
  sets alpha and the integrator so that every demand in force stays as it is, and alpha then
  moves to the nominal shares renormalised over the controlled turbines in ``--alpha-ramp-s``
  (``core.AlphaBlend``). A restarted controller does the same from the agents' statuses (the
  demands they use), so it resumes without a power jump.
- **An incomplete measurement** (a turbine with neither a fresh status nor a fresh plant
  reading): the integrator is frozen (``measurement_complete: false``).
- **The TSO silent** for ``--tso-silence-s``: ``--tso-fallback last`` keeps the reference in
  force, ``default`` applies ``--tso-default-power-w``; ``tso_link`` says which.
- **The last valid reference** (the grid-code functions in force) is kept in ``--state-file``
  (atomic JSON, written when a command changes it and at most once a second while a ramp
  moves it) and put back at start; a corrupt file is reported and ignored.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from services.farm_controller.core import AlphaBlend, bumpless_alpha, target_alpha
from services.farm_controller.grid_code import FallbackSettings
from services.farm_controller.tso_link import TsoLink
from windfarm_apc import dtu10mw, protocol
from windfarm_apc.persistence import StateFileError, read_json_state, write_json_atomic
from windfarm_apc.bus import DEFAULT_POLL_S, Bus, freeze_heap, run_service
from windfarm_apc.networked import (
    RESEND_INTERVAL_S,
    FarmNodeSettings,
    LockstepTimeout,
    emit,
    node_farm_id,
    node_scenario,
    participant_names,
    wait_for_participants,
)
from windfarm_apc.protocol import (
    ClockTick,
    FarmState,
    ReferenceCommand,
    SensorReading,
    TurbineDemand,
    TurbineStatus,
    TurbineSummary,
)
from windfarm_apc.simulator import build_farm_controller, reference_series_w

logger = logging.getLogger("farm_controller")


STATE_FILE_KIND = "farm_controller"
PERSIST_INTERVAL_S = 1.0  # a moving reference (a ramp) is saved at most this often
TRANSITION_SHORTFALL_W = 0.02 * dtu10mw.RATED_POWER_W  # see step_realtime


class FarmControllerNodeSettings(FarmNodeSettings):
    """Farm controller: the farm control law on the turbines' statuses and the reference."""

    status_max_age_s: float = Field(
        1.0, gt=0.0, allow_inf_nan=False,
        description="realtime: a turbine's status older than this is not used; the turbine is "
        "offline until a fresh one arrives",
    )
    alpha_ramp_s: float = Field(
        10.0, ge=0.0, allow_inf_nan=False,
        description="realtime: when turbines leave or join the control loop, alpha moves to its "
        "new shares over this long (after a bumpless switch)",
    )
    tso_silence_s: float | None = Field(
        30.0, gt=0.0, allow_inf_nan=False,
        description="realtime: communication loss after this long without any TSO message "
        "(the API's heartbeat is 1 Hz); None: never",
    )
    tso_fallback: Literal["last", "default"] = Field(
        "last",
        description="on communication loss: keep the last valid reference, or apply "
        "tso_default_power_w",
    )
    tso_default_power_w: float | None = Field(
        None, ge=0.0, allow_inf_nan=False,
        description="the default setpoint [W] of tso_fallback default",
    )
    state_file: Path | None = Field(
        None,
        description="realtime: keep the grid-code functions in force (the last valid reference) "
        "in this JSON file and restore them at start",
    )

    @model_validator(mode="after")
    def _default_needs_a_power(self) -> FarmControllerNodeSettings:
        if self.tso_fallback == "default" and self.tso_default_power_w is None:
            raise ValueError("tso_default_power_w is required with tso_fallback default")
        return self


def _clip_demand_w(p_w: float) -> float:
    return min(max(float(p_w), 0.0), dtu10mw.RATED_POWER_W)


class FarmControllerNode:
    """The farm controller core, the reference in force and the messages it sends."""

    def __init__(self, scenario, farm_id: str, bus: Bus, live_turbines,
                 settings: FarmControllerNodeSettings | None = None) -> None:
        self.scenario = scenario
        self.farm_id = farm_id
        self.bus = bus
        self.live_turbines = live_turbines
        self.ids = scenario.turbine_ids
        self.dt_s = scenario.plant.dt_s
        self.farm = build_farm_controller(scenario)
        self.reference = reference_series_w(scenario)
        fallback = None
        if settings is not None and settings.clock == "realtime":
            fallback = FallbackSettings(silence_s=settings.tso_silence_s,
                                        mode=settings.tso_fallback,
                                        default_power_w=settings.tso_default_power_w)
        # the grid-code functions; the scenario's reference is their default setpoint
        self.tso = TsoLink(scenario.n_turbines * dtu10mw.RATED_POWER_W, fallback=fallback)
        self.last_demands: list[TurbineDemand] = []
        self.last_state: FarmState | None = None
        # realtime fault handling (see the module docstring)
        self.max_age_ticks = (settings.status_max_age_s if settings else 1.0) / self.dt_s
        self.alpha_ramp_s = settings.alpha_ramp_s if settings else 10.0
        self.nominal_alpha = self.farm.alpha
        self.blend = AlphaBlend(self.nominal_alpha)
        self.controlled: tuple[bool, ...] | None = None
        self.joining: set[str] = set()  # rejoined, not yet at their shares and demands
        self.latest_status: dict[str, TurbineStatus] = {}
        self.readings: dict[str, dict[int, SensorReading]] = {t: {} for t in self.ids}
        self.n_live_set_changes = 0
        self.frozen_ticks = 0
        self.state_file = settings.state_file if settings is not None else None
        self._persisted: dict | None = None
        self._persisted_s = -math.inf

    def take_reference(self, command: ReferenceCommand) -> None:
        logger.info("reference %.6g W from %s", command.reference_w, command.source)
        self.tso.handle(command)

    def scenario_reference_w(self, tick: int) -> float:
        return float(self.reference[tick % self.reference.size])

    def publish_demands(self, tick: int, demands_w: Sequence[float]) -> None:
        self.last_demands = [
            TurbineDemand(farm_id=self.farm_id, tick=tick, time_s=tick * self.dt_s,
                          turbine_id=turbine_id, p_dem_w=float(p))
            for turbine_id, p in zip(self.ids, demands_w)
        ]
        self.resend_demands()

    def resend_demands(self) -> None:
        for demand in self.last_demands:
            self.bus.publish(demand)

    def step(self, tick: int, statuses: Sequence[TurbineStatus], dt_s: float) -> None:
        """Step on the statuses of tick k (in turbine order); publish demands k and state k."""
        available = [s.available_power_w for s in statuses]
        available_w = math.fsum(available) if all(a is not None for a in available) else None
        decision = self.tso.step(tick * self.dt_s, dt_s, available_w,
                                 scenario_reference_w=self.scenario_reference_w(tick))
        out = self.farm.step(decision.reference_w, [s.p_gen_w for s in statuses],
                             [s.saturated for s in statuses], dt_s, available_w=available)
        self.publish_demands(tick, out.p_dem_w)  # the agents wait on these: before the state
        self.last_state = self.bus.publish(FarmState(
            farm_id=self.farm_id, tick=tick, time_s=tick * self.dt_s,
            **self.tso.farm_state_fields(decision),
            total_power_w=out.p_farm_w,
            available_power_w=available_w,
            error_w=out.error_w,
            integrator_w=out.integrator_w,
            n_saturated=out.n_saturated,
            live_turbines=tuple(sorted(self.live_turbines.turbine_ids())),
            turbines=tuple(
                TurbineSummary(turbine_id=s.turbine_id, p_gen_w=s.p_gen_w, p_dem_w=s.p_dem_w,
                               saturated=s.saturated, mode=s.mode, last_seen_s=s.time_s)
                for s in statuses
            ),
        ))


    # -- realtime: the live set, stale data, the last valid reference

    def take_reading(self, reading: SensorReading) -> None:
        """Keep the plant's recent readings (its measurement of offline turbines)."""
        kept = self.readings.get(reading.turbine_id)
        if kept is None:
            return
        kept[reading.tick] = reading
        if len(kept) > 2 * self.max_age_ticks + 4:
            del kept[min(kept)]

    def forget_ticks(self) -> None:
        """The plant restarted (ticks went back): older statuses and readings mean nothing."""
        self.latest_status.clear()
        for kept in self.readings.values():
            kept.clear()

    def fresh(self, message_tick: int, tick: int) -> bool:
        return tick - message_tick <= self.max_age_ticks + 1e-9

    def expected(self, tick: int) -> set[str]:
        """The turbines whose status of ``tick`` is waited for: alive, and heard from lately."""
        live = self.live_turbines.turbine_ids()
        return {t for t, s in self.latest_status.items() if t in live and self.fresh(s.tick, tick)}

    def _reading_near(self, turbine_id: str, tick: int) -> SensorReading | None:
        kept = self.readings.get(turbine_id, {})
        if tick in kept:
            return kept[tick]
        older = [k for k in kept if k <= tick]
        if not older:
            return None
        reading = kept[max(older)]
        return reading if self.fresh(reading.tick, tick) else None

    def step_realtime(self, tick: int, got: dict[str, TurbineStatus], dt_s: float) -> None:
        """Step tick k on the statuses of k received (``got``), the latest fresh ones of the
        others and the plant's readings of the offline ones; publish demands k and state k."""
        live = self.live_turbines.turbine_ids()
        n = len(self.ids)
        p_w, saturated, controlled, known, available = [], [], [], [], []
        statuses: list[TurbineStatus | None] = []
        for turbine_id in self.ids:
            status = got.get(turbine_id)
            if status is None:
                latest = self.latest_status.get(turbine_id)
                if latest is not None and latest.tick <= tick and self.fresh(latest.tick, tick):
                    status = latest
            statuses.append(status)
            reading = self._reading_near(turbine_id, tick)
            if status is not None and turbine_id in live:
                controlled.append(True)
                p_w.append(status.p_gen_w)
                saturated.append(status.saturated)
                known.append(True)
                available.append(status.available_power_w)
                continue
            controlled.append(False)
            saturated.append(True)  # out of the loop: no correction
            if reading is not None:
                p_w.append(reading.generator_power_w)
                known.append(True)
                available.append(reading.available_power_w)
            elif status is not None:  # token just lost, status still fresh
                p_w.append(status.p_gen_w)
                known.append(True)
                available.append(status.available_power_w)
            else:
                last = self.latest_status.get(turbine_id)
                p_w.append(last.p_gen_w if last is not None else 0.0)
                known.append(False)
                available.append(None)
        complete = all(known)
        if not complete:
            self.frozen_ticks += 1
        available_w = math.fsum(available) if all(a is not None for a in available) else None
        decision = self.tso.step(tick * self.dt_s, dt_s, available_w,
                                 scenario_reference_w=self.scenario_reference_w(tick))
        self.persist()  # before the state goes out: what the farm reports is on disk
        reference_w = decision.reference_w
        offline_w = math.fsum(p for p, c in zip(p_w, controlled) if not c)
        reference_controlled_w = max(reference_w - offline_w, 0.0)
        controlled_t = tuple(controlled)
        changed = controlled_t != self.controlled
        if changed:
            # A turbine that rejoins takes no correction (it counts as saturated) while alpha
            # moves to its shares and until it makes its demand: one spinning up after a stop
            # is slow, and the integrator hands its shortfall to the others (the law would
            # reset u if no turbine were saturated). Then alpha is set bumplessly again.
            if self.controlled is not None:
                self.joining |= {t for i, t in enumerate(self.ids)
                                 if controlled[i] and not self.controlled[i]}
            self.joining -= {t for i, t in enumerate(self.ids) if not controlled[i]}
            if self.joining >= {t for i, t in enumerate(self.ids) if controlled[i]}:
                self.joining.clear()  # all back at once (a router restart): nobody to hand to
        joined = False
        for i, turbine_id in enumerate(self.ids):
            if turbine_id not in self.joining:
                continue
            status = statuses[i]
            if (not changed and not self.blend.active
                    and status.p_gen_w >= status.p_dem_w - TRANSITION_SHORTFALL_W):
                self.joining.discard(turbine_id)
                joined = True
            else:
                saturated[i] = True
        if changed or joined:
            self._switch_live_set(controlled_t, statuses, p_w, saturated, reference_controlled_w)
        self.farm.set_alpha(self.blend.advance(dt_s))
        out = self.farm.step(
            reference_controlled_w,
            [p if c else 0.0 for p, c in zip(p_w, controlled)],
            saturated, dt_s, freeze_integrator=not complete, available_w=available,
            new_status=[t in got for t in self.ids])
        demands_w = [out.p_dem_w[i] if controlled[i] else _clip_demand_w(p_w[i]) for i in range(n)]
        self.publish_demands(tick, demands_w)
        total_w = math.fsum(p_w)
        summaries = []
        for i, turbine_id in enumerate(self.ids):
            status = statuses[i] or self.latest_status.get(turbine_id)
            summaries.append(TurbineSummary(
                turbine_id=turbine_id, p_gen_w=p_w[i], p_dem_w=demands_w[i] if not controlled[i]
                else (status.p_dem_w if status is not None else demands_w[i]),
                saturated=bool(controlled[i] and saturated[i]),
                mode=(status.mode if controlled[i] and status is not None else "offline"),
                last_seen_s=status.time_s if status is not None else 0.0,
                online=controlled[i]))
        self.last_state = self.bus.publish(FarmState(
            farm_id=self.farm_id, tick=tick, time_s=tick * self.dt_s,
            **self.tso.farm_state_fields(decision),
            total_power_w=total_w,
            available_power_w=available_w,
            error_w=reference_w - total_w,
            integrator_w=out.integrator_w,
            n_saturated=sum(1 for c, s in zip(controlled, saturated) if c and s),
            live_turbines=tuple(sorted(live)),
            turbines=tuple(summaries),
            offline_turbines=tuple(t for t, c in zip(self.ids, controlled) if not c),
            measurement_complete=complete,
            integrator_mode=out.integrator_mode,
            alpha=tuple(max(a, 0.0) for a in self.farm.alpha),
        ))

    def _switch_live_set(self, controlled, statuses, p_w, saturated, reference_w) -> None:
        """Turbines left or joined the loop: keep every demand in force, then ramp alpha."""
        before = self.controlled
        self.controlled = controlled
        self.n_live_set_changes += 1
        in_force = {d.turbine_id: d.p_dem_w for d in self.last_demands}
        demands_w = []
        for i, turbine_id in enumerate(self.ids):
            if turbine_id in in_force:
                demands_w.append(in_force[turbine_id])
            elif statuses[i] is not None:  # a restarted controller: what the agent uses
                demands_w.append(statuses[i].p_dem_w)
            else:
                demands_w.append(_clip_demand_w(p_w[i]))
        target = target_alpha(self.nominal_alpha, controlled)
        solved = None
        if self.farm.params.law == "closed_loop":
            solved = bumpless_alpha(demands_w, saturated, controlled, reference_w,
                                    self.farm.integrator_w)
        if solved is None:
            self.blend.start(self.farm.alpha if before is not None else target, target,
                             self.alpha_ramp_s if before is not None else 0.0)
        else:
            start, integrator_w = solved
            self.farm.reset(integrator_w)
            self.blend.start(start, target, self.alpha_ramp_s)
        offline = [t for t, c in zip(self.ids, controlled) if not c]
        logger.warning("live set: controlling %s%s%s; alpha -> %s over %g s",
                       ", ".join(t for t, c in zip(self.ids, controlled) if c) or "none",
                       f" (offline: {', '.join(offline)})" if offline else "",
                       f" (joining: {', '.join(sorted(self.joining))})" if self.joining else "",
                       ", ".join(f"{a:.3f}" for a in target), self.alpha_ramp_s)

    def restore_state(self) -> None:
        """Put the last valid reference back from the state file (a bad file: reported, ignored)."""
        if self.state_file is None:
            return
        try:
            data = read_json_state(self.state_file, STATE_FILE_KIND)
            if data is None:
                logger.info("no state file %s yet: starting from the scenario", self.state_file)
                return
            if data.get("farm_id") != self.farm_id:
                raise StateFileError(f"{self.state_file}: farm {data.get('farm_id')!r}, "
                                     f"not {self.farm_id!r}")
            self.tso.restore(data.get("tso"))
        except (StateFileError, ValueError, TypeError) as error:
            logger.error("state file ignored: %s", error)
            emit("state_file_ignored", path=str(self.state_file), reason=str(error)[:500])
            return
        self._persisted = data.get("tso")
        logger.warning("restored the reference in force from %s (last %s W, %s)", self.state_file,
                       data["tso"].get("reference_w"), data["tso"].get("reference_source"))
        emit("state_restored", path=str(self.state_file),
             reference_w=data["tso"].get("reference_w"),
             reference_source=data["tso"].get("reference_source"))

    def persist(self, force: bool = False) -> None:
        """Save the grid-code state if it changed: at once after a command or a change of the
        source in force, else at most once every ``PERSIST_INTERVAL_S`` (a ramp moving the
        reference); ``force``: now, if it changed at all."""
        if self.state_file is None:
            return
        now_s = time.monotonic()
        snapshot = self.tso.snapshot()
        if snapshot == self._persisted:
            self.tso.functions_changed = False
            return
        at_once = (force or self.tso.functions_changed or self._persisted is None
                   or snapshot["reference_source"] != self._persisted.get("reference_source"))
        if not at_once and now_s - self._persisted_s < PERSIST_INTERVAL_S:
            return
        try:
            write_json_atomic(self.state_file, STATE_FILE_KIND,
                              {"farm_id": self.farm_id, "tso": snapshot})
        except (OSError, ValueError) as error:  # a full disk must not stop the control loop
            logger.error("cannot save the state file %s: %s", self.state_file, error)
        self._persisted, self._persisted_s = snapshot, now_s
        self.tso.functions_changed = False


def _lockstep(node: FarmControllerNode, settings, plant_alive, stop) -> dict:
    timeout_s = settings.lockstep_timeout_s
    names = participant_names(node.farm_id, node.ids, farm_controller=False)
    # Twice the plant's wait: when someone is missing at start, the plant names them first.
    missing = wait_for_participants(node.live_turbines, names, 2 * timeout_s, stop)
    if stop.is_set():
        return {"interrupted": True, "ticks": 0}
    if missing:
        raise LockstepTimeout("waiting for the turbine agents to be live at start", missing,
                              2 * timeout_s)
    n_ticks = node.scenario.n_ticks
    pending: dict[int, dict[str, TurbineStatus]] = {}
    plant_seen = False
    for tick in range(n_ticks):
        wait_s = 2 * timeout_s if tick == 0 else timeout_s
        deadline_s = time.monotonic() + wait_s
        resend_s = time.monotonic() + RESEND_INTERVAL_S
        while len(pending.get(tick, ())) < len(node.ids):
            message = node.bus.receive(timeout_s=DEFAULT_POLL_S)
            if stop.is_set():
                return {"interrupted": True, "ticks": tick}
            if isinstance(message, TurbineStatus):
                if message.tick >= tick and message.turbine_id in node.ids:
                    pending.setdefault(message.tick, {}).setdefault(message.turbine_id, message)
                    continue
            elif isinstance(message, ReferenceCommand):
                node.take_reference(message)
            elif message is not None:
                node.tso.handle(message)  # the TSO's commands, heartbeats, frequency
            plant_up = bool(plant_alive.alive())
            plant_seen = plant_seen or plant_up
            if plant_seen and not plant_up:
                raise LockstepTimeout(f"the plant left before tick {tick}", ["plant"], timeout_s)
            now_s = time.monotonic()
            if now_s > deadline_s:
                got = pending.get(tick, {})
                raise LockstepTimeout(f"waiting for the statuses of tick {tick}",
                                      [f"turbine {t}" for t in node.ids if t not in got], wait_s)
            if now_s > resend_s:  # a demand lost while declarations propagated
                node.resend_demands()
                resend_s = now_s + RESEND_INTERVAL_S
        got = pending.pop(tick)
        node.step(tick, [got[t] for t in node.ids], node.dt_s)
    # The plant leaves once it has the last farm state: re-send it until then.
    deadline_s = time.monotonic() + 2 * timeout_s
    resend_s = time.monotonic() + RESEND_INTERVAL_S
    while plant_alive.alive() and not stop.is_set() and time.monotonic() < deadline_s:
        message = node.bus.receive(timeout_s=DEFAULT_POLL_S)
        if isinstance(message, ReferenceCommand):
            node.take_reference(message)
        elif message is not None:
            node.tso.handle(message)
        if time.monotonic() > resend_s and node.last_state is not None:
            node.bus.publish(node.last_state)
            resend_s = time.monotonic() + RESEND_INTERVAL_S
    return {"ticks": n_ticks}


def _realtime(node: FarmControllerNode, stop) -> dict:
    ids = node.ids
    pending: dict[int, dict[str, TurbineStatus]] = {}
    last_stepped = -1
    first_clock_tick: int | None = None
    misses = dict.fromkeys(ids, 0)
    steps = 0

    def step(tick: int) -> None:
        nonlocal last_stepped, steps
        got = pending.get(tick, {})
        for turbine_id in node.expected(tick):
            if turbine_id not in got:
                misses[turbine_id] += 1
        span = tick - last_stepped if last_stepped >= 0 else 1
        node.step_realtime(tick, got, span * node.dt_s)
        last_stepped = tick
        steps += 1
        for old in [t for t in pending if t <= tick]:
            del pending[old]

    while not stop.is_set():
        message = node.bus.receive(timeout_s=DEFAULT_POLL_S)
        if message is None:
            continue
        if isinstance(message, ReferenceCommand):
            node.take_reference(message)
            node.persist()
        elif node.tso.handle(message):  # the TSO's commands, heartbeats, frequency
            node.persist()
        elif isinstance(message, SensorReading):
            node.take_reading(message)
        elif isinstance(message, TurbineStatus):
            if message.turbine_id not in misses:
                continue
            previous = node.latest_status.get(message.turbine_id)
            if previous is None or message.tick >= previous.tick:
                node.latest_status[message.turbine_id] = message
            if message.tick > last_stepped:
                got = pending.setdefault(message.tick, {})
                got.setdefault(message.turbine_id, message)
                if last_stepped >= 0 and node.expected(message.tick) <= set(got):
                    for earlier in sorted(t for t in pending if t < message.tick):
                        step(earlier)  # older incomplete ticks first, as they were
                    step(message.tick)
        elif isinstance(message, ClockTick):
            if message.tick < last_stepped or (first_clock_tick is not None
                                                and message.tick < first_clock_tick):
                logger.warning("the clock went back to tick %d: the plant restarted", message.tick)
                last_stepped, pending, first_clock_tick = -1, {}, message.tick
                node.forget_ticks()
                continue
            if first_clock_tick is None:
                first_clock_tick = message.tick  # listen one tick before the first step
                continue
            if last_stepped < 0:  # the first step: the tick just over, nothing older
                for old in [t for t in pending if t < message.tick - 1]:
                    del pending[old]
            # Tick k started: every earlier tick still open is over, complete or not.
            for earlier in sorted(t for t in pending if last_stepped < t < message.tick):
                step(earlier)
            if last_stepped < message.tick - 1:  # a tick nobody reported: the farm still runs
                step(message.tick - 1)
    node.persist(force=True)
    return {"ticks": steps, "missing_statuses": misses, "tso_messages": dict(node.tso.counts),
            "live_set_changes": node.n_live_set_changes, "frozen_ticks": node.frozen_ticks}


def run(settings: FarmControllerNodeSettings, stop: threading.Event) -> int:
    scenario = node_scenario(settings)
    farm_id = node_farm_id(settings, scenario)
    with Bus(settings.zenoh_config(), farm_id) as bus:
        bus.subscribe(TurbineStatus)
        TsoLink.subscribe(bus)  # ReferenceCommand and every TSO message
        if settings.clock == "realtime":
            bus.subscribe(ClockTick, protocol.clock_key(farm_id))
            bus.subscribe(SensorReading)  # the plant's measurement of offline turbines
        live_turbines = bus.track_liveliness(protocol.alive_turbine_key_all(farm_id))
        plant_alive = bus.track_liveliness(protocol.alive_plant_key(farm_id))
        node = FarmControllerNode(scenario, farm_id, bus, live_turbines, settings)
        if settings.clock == "realtime":
            node.restore_state()
        bus.declare_publishers(*(protocol.demand_key(farm_id, t) for t in node.ids),
                               protocol.farm_state_key(farm_id))
        bus.declare_token(protocol.alive_farm_controller_key(farm_id))
        freeze_heap()  # start-up done: no full collection stalls the loop
        emit("ready", role="farm_controller", farm_id=farm_id, clock=settings.clock,
             pid=os.getpid(), turbines=node.ids)
        code = 0
        try:
            if settings.clock == "lockstep":
                stats = _lockstep(node, settings, plant_alive, stop)
            else:
                stats = _realtime(node, stop)
        except LockstepTimeout as error:
            logger.error("%s", error)
            emit("failed", reason=str(error), missing=error.missing)
            stats, code = {}, 1
        stats.update(decoder=bus.decoder.counts(), queue_overflows=bus.n_queue_overflows)
    logger.info("farm controller finished: %s", stats)
    emit("finished", **stats)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("farm_controller", FarmControllerNodeSettings, run, argv,
                       prog="python -m services.farm_controller")


if __name__ == "__main__":
    sys.exit(main())
