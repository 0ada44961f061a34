"""The plant service: steps the farm plant, publishes every turbine's sensors and the clock.

``python -m windfarm_apc_services.plant --scenario NAME --clock lockstep|realtime``. It applies the latest
``ActuatorCommand`` received from each turbine's agent and measures the loop latency: from the
publish of a turbine's ``SensorReading`` k (its ``sent_wall_time_s``) to the arrival of that
turbine's ``ActuatorCommand`` k; a tick's latency is its slowest turbine's.

- **lockstep** (the plant is the clock): waits until every agent and the farm controller is live,
  then per tick k publishes the readings k and waits for every command k (the agents send their
  statuses k, the farm controller the demands of tick k, the agents their commands k) and steps.
  After the last tick it publishes the closing readings (tick n_ticks: the plant as the run left
  it, as ``run_in_process`` steps after its last tick too) and waits for the agents' closing
  statuses and the farm state of the last tick (see ``windfarm_apc.tools.networked`` for the whole
  protocol). A participant that does not answer within ``--lockstep-timeout-s`` is named and the
  plant exits 1.
- **realtime**: steps every ``dt_s`` of wall time on an absolute schedule (tick k at
  ``t0 + k dt``, no drift) with the newest commands it holds for the tick: an agent answers
  reading k at once with the demand in force, then re-issues commands k when the farm's demand
  of tick k reaches it; the plant takes whichever is newest at the deadline. A turbine whose
  command of tick k is not in when the plant steps tick k is a deadline miss (counted per
  turbine); the plant then holds that turbine's last command. It runs until stopped (or ``--stop-after-ticks``):
  ``FarmPlant`` steps past the scenario's duration because its turbulence series are periodic
  (it wraps around after ``duration_s`` plus the longest Taylor delay) and its wake history is a
  ring buffer, so the scenario's duration is only the period of the turbulence.

**A lost turbine agent** (realtime; ``windfarm_apc_services.plant.lost_agents.LostAgents``): a turbine whose
agent's liveliness token is gone, or that sent no command for ``--agent-timeout-s``, is offline
(its readings say ``online: false``) and holds its last commands; after ``--lost-agent-hold-s``
its local controller takes over and applies ``--lost-agent``: ``hold`` the power it made when
its agent was lost (never more), or ``stop``.
Its agent's first command with the token alive makes it online again.

On exit it prints one JSON line ``{"event": "finished", ...}`` with the tick count, wall time,
deadline misses, overruns, loop latency (p50/p99/max in ms: to a tick's first command, and in
real time also ``loop_latency_newest_ms``, to the newest command of the tick held at the
deadline, i.e. through the farm controller's demand when it made it) and the decoder's counts.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Sequence
from typing import Literal

import numpy as np
from pydantic import Field

from windfarm_apc.base import protocol
from windfarm_apc.base.bus import DEFAULT_POLL_S, Bus
from windfarm_apc.base.events import ScriptedEvents
from windfarm_apc.base.factories import turbine_controller_params
from windfarm_apc.base.pcc import PccMeter, PccReading
from windfarm_apc.base.protocol import (
    ActuatorCommand,
    ClockTick,
    FarmState,
    PccMeasurement,
    SensorReading,
    TurbineStatus,
    WindField,
)
from windfarm_apc.base.runtime import (
    FarmNodeSettings,
    FarmServiceLoops,
    LockstepTimeout,
    LockstepWait,
    latency_summary_ms,
    participant_names,
    run_farm_service,
    run_service,
    wait_for_participants,
)
from windfarm_apc_services.plant.factories import build_plant, plant_truth, sensor_reading
from windfarm_apc_services.plant.lost_agents import (
    AGENT_TIMEOUT_S,
    LOST_AGENT_HOLD_S,
    LOST_AGENT_POLICY,
    LostAgents,
)
from windfarm_apc_services.plant.wind import wind_field_grid

logger = logging.getLogger("plant")

# The hub-height wind field for viewers' maps goes out at most this often (wall time), once a
# tick's commands are in (or at its deadline): ~0.6 ms of work kept off the control loop's path.
WIND_FIELD_INTERVAL_S = 1.0
MISSED_TICKS_REPORTED = 100  # real time: the first ticks with a deadline miss, in the summary


class PlantSettings(FarmNodeSettings):
    """Plant service: steps the farm plant and publishes every turbine's sensor readings."""

    stop_after_ticks: int | None = Field(
        None, gt=0, description="realtime: stop after this many ticks (default: run until stopped)"
    )
    startup_wait_s: float = Field(
        10.0,
        ge=0.0,
        allow_inf_nan=False,
        description="realtime: wait at most this long for every participant to be live before "
        "the first tick (then start anyway)",
    )
    lost_agent: Literal["hold", "stop"] = Field(
        LOST_AGENT_POLICY,
        description="realtime and scripted faults: what a turbine does once its agent is lost "
        "(token gone or no command for agent_timeout_s) for lost_agent_hold_s: its local "
        "controller holds the power it made when the agent was lost (never more), or derates "
        "it to a stop (zero power asked)",
    )
    agent_timeout_s: float = Field(
        AGENT_TIMEOUT_S,
        gt=0.0,
        allow_inf_nan=False,
        description="realtime and scripted faults: a turbine without a command from its agent for this long is "
        "offline (a lost token makes it offline at once)",
    )
    lost_agent_hold_s: float = Field(
        LOST_AGENT_HOLD_S,
        ge=0.0,
        allow_inf_nan=False,
        description="realtime and scripted faults: an offline turbine keeps its last commands "
        "(open loop) this long before its local controller applies lost_agent",
    )


class PlantNode:
    """The plant core and the messages it sends; the loops below do the waiting."""

    def __init__(self, scenario, farm_id: str, bus: Bus, clock: str) -> None:
        self.scenario = scenario
        self.farm_id = farm_id
        self.bus = bus
        self.clock = clock
        self.ids = scenario.turbine_ids
        self.index = {t: i for i, t in enumerate(self.ids)}
        self.dt_s = scenario.plant.dt_s
        self.plant = build_plant(scenario)
        self.sensors = self.plant.sensors()
        self.tick = 0
        # the grid meter at the point of common coupling: the farm's export, its latency late
        self.pcc_meter = PccMeter(self.dt_s)
        self.pcc_reading = self._meter()
        self.sent_s: list[float] = [0.0] * len(self.ids)  # wall stamps of this tick's readings
        self.latencies_s: list[float] = []  # to each tick's first command (slowest turbine)
        self.newest_latencies_s: list[float] = []  # real time: to the newest command held
        self._field_axes = wind_field_grid(
            self.plant.x_m, self.plant.y_m, self.plant.rotor_diameter_m
        )
        self._field_grid = np.meshgrid(*self._field_axes)
        self._field_sent_s = -np.inf
        self.n_wind_fields = 0
        self.lost_agents: LostAgents | None = None  # realtime: which turbines are online

    @property
    def online(self) -> list[bool]:
        """Per turbine: its agent in control (always, but for the lost agents in real time)."""
        if self.lost_agents is None:
            return [True] * len(self.ids)
        return self.lost_agents.online

    def readings(self) -> list[SensorReading]:
        time_s = self.tick * self.dt_s
        online = self.online
        return [
            sensor_reading(self.farm_id, self.tick, time_s, turbine_id, self.sensors, i, online[i])
            for i, turbine_id in enumerate(self.ids)
        ]

    def _meter(self) -> PccReading | None:
        return self.pcc_meter.measure(self.tick, self.sensors.generator_power_w)

    def publish_tick(self, readings: Sequence[SensorReading] | None = None) -> None:
        """Publish this tick's readings (stamping each), its PCC meter reading, its ground
        truth (for the records) and its ClockTick."""
        for i, reading in enumerate(readings or self.readings()):
            sent = self.bus.publish(reading)
            self.sent_s[i] = sent.sent_wall_time_s
        if self.pcc_reading is not None:
            self.bus.publish(
                PccMeasurement(
                    farm_id=self.farm_id,
                    tick=self.tick,
                    time_s=self.tick * self.dt_s,
                    measured_tick=self.pcc_reading.measured_tick,
                    export_power_w=self.pcc_reading.export_power_w,
                    source="plant-pcc-meter",
                )
            )
        self.bus.publish(
            plant_truth(self.farm_id, self.tick, self.tick * self.dt_s, self.ids, self.plant)
        )
        self.bus.publish(
            ClockTick(
                farm_id=self.farm_id,
                tick=self.tick,
                time_s=self.tick * self.dt_s,
                dt_s=self.dt_s,
                clock=self.clock,
            )
        )

    def publish_wind_field(self) -> bool:
        """Publish the hub-height wind field if ``WIND_FIELD_INTERVAL_S`` has passed."""
        now_s = time.monotonic()
        if now_s - self._field_sent_s < WIND_FIELD_INTERVAL_S:
            return False
        self._field_sent_s = now_s
        x_axis, y_axis = self._field_axes
        self.bus.publish(
            WindField.from_grid(
                farm_id=self.farm_id,
                tick=self.tick,
                time_s=self.tick * self.dt_s,
                x_m=x_axis,
                y_m=y_axis,
                speed_m_s=self.plant.wind_field(*self._field_grid),
                wind_direction_deg=self.plant.wind_direction_deg,
                turbine_ids=self.ids,
                turbine_x_m=self.plant.x_m,
                turbine_y_m=self.plant.y_m,
            )
        )
        self.n_wind_fields += 1
        return True

    def step(self, pitch_deg: np.ndarray, torque_n_m: np.ndarray) -> None:
        self.sensors = self.plant.step(pitch_deg, torque_n_m)
        self.tick += 1
        self.pcc_reading = self._meter()


def _lockstep(node: PlantNode, settings: PlantSettings, alive, stop: threading.Event) -> dict:
    scenario = node.scenario
    timeout_s = settings.lockstep_timeout_s
    names = participant_names(node.farm_id, node.ids)
    missing = wait_for_participants(alive, names, timeout_s, stop)
    if stop.is_set():
        return {"interrupted": True}
    if missing:
        raise LockstepTimeout(
            "waiting for the participants to be live at start", missing, timeout_s
        )
    logger.info(
        "lockstep: every participant is live; %d ticks of %g s", scenario.n_ticks, node.dt_s
    )
    n = len(node.ids)
    # the commands a turbine holds before its agent's first one: its initial operating point
    pitch = node.sensors.pitch_deg.astype(float).copy()
    torque = node.sensors.generator_torque_n_m.astype(float).copy()
    # scripted faults (the scenario's events): lost agents on farm time, as run_in_process does
    events = ScriptedEvents(scenario, node.farm_id)
    lost = None
    if events.any:
        lost = node.lost_agents = LostAgents(
            n,
            settings.lost_agent,
            timeout_s=settings.agent_timeout_s,
            hold_s=settings.lost_agent_hold_s,
            controller_params=turbine_controller_params(scenario),
            start_s=0.0,
        )
    wait = LockstepWait(node.bus, stop, timeout_s)
    last_state_tick = -1
    arrived_s: dict[int, float] = {}
    commanding: list[int] = []
    tick = 0

    def take(message) -> None:
        nonlocal last_state_tick
        if isinstance(message, ActuatorCommand):
            i = node.index.get(message.turbine_id)
            if i is not None and message.tick == tick and i not in arrived_s and i in commanding:
                arrived_s[i] = time.time()
                pitch[i] = message.pitch_deg
                torque[i] = message.generator_torque_n_m
        elif isinstance(message, FarmState):
            last_state_tick = max(last_state_tick, message.tick)
        elif isinstance(message, TurbineStatus) and message.tick == scenario.n_ticks:
            # only a closing status: the last tick's own ones arrive while its commands are
            # awaited, and counting them let the plant leave before its closing readings
            # reached every agent
            closed.add(message.turbine_id)

    def participants_left() -> None:
        gone = [names[k] for k in names if k not in alive.alive()]
        if gone:
            raise LockstepTimeout(f"participants left at tick {tick}", gone, timeout_s)

    loop_start_s = time.perf_counter()
    closed: set[str] = set()
    for tick in range(scenario.n_ticks):
        commanding[:] = [i for i, t in enumerate(node.ids) if not events.agent_lost(t, tick)]
        if tick == scenario.n_ticks - 1:
            # Only the last farm state and the closing statuses end the run; subscribing late
            # keeps the per-tick ones off this (critical-path) process. They cannot be
            # published before the readings below, and their senders re-send them until the
            # plant leaves.
            node.bus.subscribe(FarmState, protocol.FarmState.key(node.farm_id))
            node.bus.subscribe(TurbineStatus, protocol.TurbineStatus.key_all(node.farm_id))
        readings = node.readings()
        node.publish_tick(readings)
        arrived_s.clear()
        # a reading lost while declarations propagated is re-sent
        if not wait.until(
            lambda: len(arrived_s) >= len(commanding),
            take,
            what=f"waiting for the actuator commands of tick {tick}",
            missing=lambda: [f"turbine {node.ids[i]}" for i in commanding if i not in arrived_s],
            resend=lambda readings=readings: node.publish_tick(readings),
            check=participants_left,
        ):
            return {"interrupted": True, "ticks": tick}
        if arrived_s:
            node.latencies_s.append(max(arrived_s[i] - node.sent_s[i] for i in arrived_s))
        if lost is not None:
            time_s = tick * node.dt_s
            for i in commanding:
                lost.command_arrived(i, True, time_s)
            lost.step(
                time_s,
                node.dt_s,
                [events.token_alive(t, tick) for t in node.ids],
                node.sensors,
                pitch,
                torque,
            )
            _log_lost_agent_events(lost, node.ids)
        node.publish_wind_field()
        node.step(pitch, torque)
    loop_wall_s = time.perf_counter() - loop_start_s
    # The run ends with the farm controller's state of the last tick and every agent's closing
    # status (its answer to the closing readings, which the recorder needs).
    last_tick = scenario.n_ticks - 1
    readings = node.readings()
    node.publish_tick(readings)
    closing = {t for t in node.ids if not events.agent_lost(t, node.tick)}

    def resend_closing() -> None:
        if not closing <= closed:
            node.publish_tick(readings)

    if not wait.until(
        lambda: last_state_tick >= last_tick and closing <= closed,
        take,
        what=f"waiting for the end of the run (tick {last_tick})",
        missing=lambda: (
            ([] if last_state_tick >= last_tick else ["farm controller"])
            + [f"turbine {t}" for t in sorted(closing - closed)]
        ),
        resend=resend_closing,
    ):
        return {"interrupted": True, "ticks": scenario.n_ticks}
    return {
        "ticks": scenario.n_ticks,
        "loop_wall_time_s": loop_wall_s,
        "real_time_factor": scenario.n_ticks * node.dt_s / loop_wall_s if loop_wall_s > 0 else None,
        "deadline_misses": {"total": 0, "per_turbine": {t: 0 for t in node.ids}},
    }


def _log_lost_agent_events(lost: LostAgents, ids: Sequence[str]) -> None:
    for event in lost.pop_events():
        turbine_id = ids[event.turbine]
        if event.kind == "offline":
            why = "token gone" if event.token_lost else f"no command for {lost.timeout_s:g} s"
            logger.warning(
                "turbine %s: agent lost (%s), offline: holding its commands, then %s after %g s",
                turbine_id,
                why,
                lost.policy,
                lost.hold_s,
            )
        elif event.kind == "local":
            logger.warning(
                "turbine %s: still offline, its local controller goes %s", turbine_id, lost.policy
            )
        else:
            logger.warning("turbine %s: its agent is back, online again", turbine_id)


def _realtime(node: PlantNode, settings: PlantSettings, alive, stop: threading.Event) -> dict:
    names = participant_names(node.farm_id, node.ids)
    missing = wait_for_participants(alive, names, settings.startup_wait_s, stop)
    if stop.is_set():
        return {"interrupted": True, "ticks": 0}
    if missing:
        logger.warning("realtime: starting without %s", ", ".join(missing))
    n = len(node.ids)
    # Hold the plant's own operating point until a turbine's first command arrives.
    pitch = np.array(node.sensors.pitch_deg, dtype=float)
    torque = np.array(node.sensors.generator_torque_n_m, dtype=float)
    applied_tick = [-1] * n
    rejected_ahead = [0] * n  # commands of a tick too far ahead of the plant's
    misses = [0] * n
    missed_ticks: list[tuple[int, float]] = []  # (tick, plant's lateness [ms]), the first ones
    lost = LostAgents(
        n,
        settings.lost_agent,
        timeout_s=settings.agent_timeout_s,
        hold_s=settings.lost_agent_hold_s,
        controller_params=turbine_controller_params(node.scenario),
        start_s=time.monotonic(),
    )
    node.lost_agents = lost
    alive_keys = [protocol.alive_turbine_key(node.farm_id, t) for t in node.ids]
    overruns = 0
    max_lateness_s = 0.0
    dt_s = node.dt_s
    completed = 0
    start_s = time.monotonic()
    start_wall_clock_s = time.time()  # tick k is due at this + (k + 1) dt
    wall_start_s = time.perf_counter()
    node.publish_tick()
    while True:
        tick = node.tick
        due_s = start_s + (tick + 1) * dt_s  # absolute schedule: no drift
        arrived = [False] * n
        arrived_s = [0.0] * n
        newest_s = [0.0] * n  # the arrival of the newest command of the tick (re-issued ones)

        # (defined per tick, used within it: the tick's own lists are bound)
        def take(
            message, tick=tick, arrived=arrived, arrived_s=arrived_s, newest_s=newest_s
        ) -> None:
            if isinstance(message, ActuatorCommand):
                i = node.index.get(message.turbine_id)
                if i is None or message.tick < applied_tick[i]:
                    return
                if protocol.tick_too_far_ahead(message.tick, tick):
                    rejected_ahead[i] += 1  # it would hold this turbine's commands for good
                    return
                applied_tick[i] = message.tick
                pitch[i] = message.pitch_deg
                torque[i] = message.generator_torque_n_m
                lost.command_arrived(i, alive_keys[i] in alive.alive(), time.monotonic())
                _log_lost_agent_events(lost, node.ids)
                if message.tick == tick:
                    newest_s[i] = time.time()
                    if not arrived[i]:
                        arrived[i] = True
                        arrived_s[i] = newest_s[i]

        field_sent = False
        while not stop.is_set():
            remaining_s = due_s - time.monotonic()
            if remaining_s <= 0.0:
                break
            take(node.bus.receive(timeout_s=min(remaining_s, DEFAULT_POLL_S)))
            if not field_sent and all(arrived):  # in the slack before the deadline
                node.publish_wind_field()
                field_sent = True
        if stop.is_set():
            break
        if not field_sent:
            node.publish_wind_field()
        for message in node.bus.receive_all():  # whatever landed up to now is in time
            take(message)
        lateness_s = time.monotonic() - due_s
        max_lateness_s = max(max_lateness_s, lateness_s)
        if lateness_s > dt_s:
            overruns += 1
        for i in range(n):
            if not arrived[i]:
                misses[i] += 1
        if not all(arrived) and len(missed_ticks) < MISSED_TICKS_REPORTED:
            missed_ticks.append((tick, round(lateness_s * 1e3, 2)))
            logger.warning(
                "tick %d: deadline missed by %s (the plant %.1f ms late)",
                tick,
                ", ".join(t for t, a in zip(node.ids, arrived) if not a),
                lateness_s * 1e3,
            )
        if all(arrived):
            node.latencies_s.append(max(arrived_s[i] - node.sent_s[i] for i in range(n)))
            node.newest_latencies_s.append(max(newest_s[i] - node.sent_s[i] for i in range(n)))
        completed = tick + 1
        if settings.stop_after_ticks is not None and completed >= settings.stop_after_ticks:
            break
        live = alive.alive()
        lost.step(
            time.monotonic(), dt_s, [key in live for key in alive_keys], node.sensors, pitch, torque
        )
        _log_lost_agent_events(lost, node.ids)
        node.step(pitch, torque)
        node.publish_tick()
    wall_s = time.perf_counter() - wall_start_s
    ticks = completed  # ticks whose deadline has passed
    return {
        "ticks": ticks,
        "wall_time_s": wall_s,
        "tick_rate_hz": ticks / wall_s if wall_s > 0 else None,
        "deadline_misses": {"total": sum(misses), "per_turbine": dict(zip(node.ids, misses))},
        "missed_ticks": missed_ticks,
        "start_wall_clock_s": start_wall_clock_s,
        "overruns": overruns,
        "max_lateness_ms": max_lateness_s * 1e3,
        "lost_agent": settings.lost_agent,
        "went_offline": dict(zip(node.ids, lost.went_offline)),
        "commands_ahead_rejected": dict(zip(node.ids, rejected_ahead)),
        "loop_latency_newest_ms": latency_summary_ms(node.newest_latencies_s),
    }


def run(settings: PlantSettings, stop: threading.Event) -> int:
    def start(bus: Bus, scenario, farm_id: str) -> FarmServiceLoops:
        bus.subscribe(ActuatorCommand)
        alive = bus.track_liveliness(protocol.alive_key_all(farm_id))
        bus.declare_publishers(
            *(protocol.SensorReading.key(farm_id, t) for t in scenario.turbine_ids),
            protocol.ClockTick.key(farm_id),
            protocol.PccMeasurement.key(farm_id),
            protocol.WindField.key(farm_id),
            protocol.PlantTruth.key(farm_id),
        )
        node = PlantNode(scenario, farm_id, bus, settings.clock)
        return FarmServiceLoops(
            token_key=protocol.alive_plant_key(farm_id),
            lockstep=lambda stop: _lockstep(node, settings, alive, stop),
            realtime=lambda stop: _realtime(node, settings, alive, stop),
            ready={"turbines": node.ids, "dt_s": node.dt_s},
            progress=lambda: {"ticks": node.tick},
            summary=lambda: {
                "dt_s": node.dt_s,
                "loop_latency_ms": latency_summary_ms(node.latencies_s),
            },
        )

    return run_farm_service("plant", settings, stop, start)


def main(argv: Sequence[str] | None = None) -> int:
    return run_service(
        "plant", PlantSettings, run, argv, prog="python -m windfarm_apc_services.plant"
    )


if __name__ == "__main__":
    sys.exit(main())
