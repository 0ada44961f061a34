"""The farm controller service: the study's farm control law over Zenoh.

``python -m services.farm_controller --scenario NAME --clock lockstep|realtime``. On the
``TurbineStatus`` of every turbine for tick k and the reference in force it steps
``FarmController`` and publishes each turbine's ``TurbineDemand`` for tick k+1 (the tick at which
the agents use it) and the ``FarmState`` of tick k. The reference in force comes from the
grid-code functions (``grid_code.ReferenceManager`` behind ``tso_link.TsoLink``): the scenario's
reference series at tick k is the default setpoint; the TSO's commands (setpoints, schedules,
reserve, ramp limits, stop, frequency response, and issue 4's plain ``ReferenceCommand``) arrive
on their keys and the lowest limit wins. ``FarmState`` reports the winner as
``reference_source``, every active source, the frequency in force and the ids of the commands
applied. The live turbines come from a liveliness subscription with history.

At start it publishes the feed-forward demands of tick 0 (``simulator.initial_demands_w``).

- **lockstep**: waits until every agent is live, then per tick waits for every status (a missing
  one is named, exit 1). Exits 0 after the last tick once the plant has left.
- **realtime**: steps tick k as soon as every status of k is in, or, if one is missing, when
  the plant's ``ClockTick`` of a later tick arrives; a missing turbine then counts with its last
  status (a turbine never heard from: 0 W and saturated, so it gets no correction), and the miss
  is counted per turbine. A skipped tick integrates over the ticks it spans (``dt`` override).
  Beyond the scenario's duration the reference series repeats.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from collections.abc import Sequence

from services.farm_controller.tso_link import TsoLink
from windfarm_apc import dtu10mw, protocol
from windfarm_apc.bus import DEFAULT_POLL_S, Bus, run_service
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
    TurbineDemand,
    TurbineStatus,
    TurbineSummary,
)
from windfarm_apc.simulator import build_farm_controller, initial_demands_w, reference_series_w

logger = logging.getLogger("farm_controller")


class FarmControllerNodeSettings(FarmNodeSettings):
    """Farm controller: the farm control law on the turbines' statuses and the reference."""


class FarmControllerNode:
    """The farm controller core, the reference in force and the messages it sends."""

    def __init__(self, scenario, farm_id: str, bus: Bus, live_turbines) -> None:
        self.scenario = scenario
        self.farm_id = farm_id
        self.bus = bus
        self.live_turbines = live_turbines
        self.ids = scenario.turbine_ids
        self.dt_s = scenario.plant.dt_s
        self.farm = build_farm_controller(scenario)
        self.reference = reference_series_w(scenario)
        # the grid-code functions; the scenario's reference is their default setpoint
        self.tso = TsoLink(scenario.n_turbines * dtu10mw.RATED_POWER_W)
        self.last_demands: list[TurbineDemand] = []
        self.last_state: FarmState | None = None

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

    def publish_initial_demands(self) -> None:
        self.publish_demands(0, initial_demands_w(self.scenario, self.scenario_reference_w(0)))

    def step(self, tick: int, statuses: Sequence[TurbineStatus], dt_s: float,
             publish_next: bool = True) -> None:
        """Step on the statuses of tick k (in turbine order); publish demands k+1 and state k."""
        available = [s.available_power_w for s in statuses]
        available_w = math.fsum(available) if all(a is not None for a in available) else None
        decision = self.tso.step(tick * self.dt_s, dt_s, available_w,
                                 scenario_reference_w=self.scenario_reference_w(tick))
        out = self.farm.step(decision.reference_w, [s.p_gen_w for s in statuses],
                             [s.saturated for s in statuses], dt_s)
        if publish_next:
            self.publish_demands(tick + 1, out.p_dem_w)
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
    node.publish_initial_demands()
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
        node.step(tick, [got[t] for t in node.ids], node.dt_s, publish_next=tick + 1 < n_ticks)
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
    node.publish_initial_demands()
    latest: dict[str, TurbineStatus] = {}
    pending: dict[int, dict[str, TurbineStatus]] = {}
    last_stepped = -1
    misses = dict.fromkeys(ids, 0)
    steps = 0

    def step(tick: int) -> None:
        nonlocal last_stepped, steps
        got = pending.get(tick, {})
        statuses = []
        for turbine_id in ids:
            status = got.get(turbine_id)
            if status is None:
                misses[turbine_id] += 1
                status = latest.get(turbine_id) or TurbineStatus(
                    farm_id=node.farm_id, tick=tick, time_s=tick * node.dt_s,
                    turbine_id=turbine_id, p_gen_w=0.0, saturated=True, mode="unknown",
                    p_dem_w=0.0, pitch_deg=0.0, rotor_speed_rad_s=0.0,
                    rotor_speed_reference_rad_s=0.0,
                )
            statuses.append(status)
        span = tick - last_stepped if last_stepped >= 0 else 1
        node.step(tick, statuses, span * node.dt_s)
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
        elif node.tso.handle(message):  # the TSO's commands, heartbeats, frequency
            pass
        elif isinstance(message, TurbineStatus):
            if message.turbine_id not in misses:
                continue
            latest[message.turbine_id] = message
            if message.tick > last_stepped:
                got = pending.setdefault(message.tick, {})
                got.setdefault(message.turbine_id, message)
                if len(got) == len(ids):
                    for earlier in sorted(t for t in pending if t < message.tick):
                        step(earlier)  # older incomplete ticks first, as they were
                    step(message.tick)
        elif isinstance(message, ClockTick):
            if message.tick < last_stepped:
                logger.warning("the clock went back to tick %d: the plant restarted", message.tick)
                last_stepped, pending = -1, {}
                continue
            # Tick k started: every earlier tick still open is over, complete or not.
            for earlier in sorted(t for t in pending if last_stepped < t < message.tick):
                step(earlier)
    return {"ticks": steps, "missing_statuses": misses, "tso_messages": dict(node.tso.counts)}


def run(settings: FarmControllerNodeSettings, stop: threading.Event) -> int:
    scenario = node_scenario(settings)
    farm_id = node_farm_id(settings, scenario)
    with Bus(settings.zenoh_config(), farm_id) as bus:
        bus.subscribe(TurbineStatus)
        TsoLink.subscribe(bus)  # ReferenceCommand and every TSO message
        if settings.clock == "realtime":
            bus.subscribe(ClockTick, protocol.clock_key(farm_id))
        live_turbines = bus.track_liveliness(protocol.alive_turbine_key_all(farm_id))
        plant_alive = bus.track_liveliness(protocol.alive_plant_key(farm_id))
        bus.declare_token(protocol.alive_farm_controller_key(farm_id))
        node = FarmControllerNode(scenario, farm_id, bus, live_turbines)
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
