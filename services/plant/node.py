"""The plant service: the farm's flow (turbulence and wakes at ``plant.flow_dt_s``).

``python -m windfarm_apc_services.plant --scenario NAME --clock lockstep|realtime``. Each
turbine's rotor, drivetrain and actuators run in its agent's process
(``windfarm_apc.base.turbine_io``); this service is the flow between them
(``windfarm_apc_services.plant.flow``, docs/architecture.md). Once per flow step it takes each
turbine's samples (``TurbineSamples``: its wake state, readings and truth of the flow step),
computes the coming flow step's winds and sends each turbine its own (``RotorWind``, one
message), the plant's truth of those ticks (``PlantTruth``) and the PCC meter's reading of the
boundary (``pcc.farm_meter``). At the start every turbine gets a start message: its state at
tick 0 (the farm as if it had always run so) and its first winds.

- **lockstep**: waits until every agent and the farm controller is live, sends the start
  messages, then at each flow step's boundary waits for every turbine's samples up to it
  (re-sending the last winds while it waits) and advances. The run ends with the farm
  controller's state of the last tick and every agent's closing status (see
  ``windfarm_apc.tools.networked``). A participant that does not answer within
  ``--lockstep-timeout-s`` is named and the plant exits 1.
- **realtime**: the farm's clock: tick k at ``start_wall_clock_s + k dt`` (absolute, no
  drift; the start messages carry it, the agents step their turbines on it), a ``ClockTick``
  each tick. Half a flow step after a boundary it advances with the samples it has: a live
  turbine's missing wake state is held (counted, ``late_samples``). A turbine whose agent's
  liveliness token goes is **tripped**: its wake state is 0 from then on (its wake decays as
  it travels), its power 0 (the meter), and each tick its ``SensorReading`` says
  ``online: false`` with no power (the farm's measurement of it); its agent back, its turbine
  starts again from its greedy state at its present mean wind. It runs until stopped (or
  ``--stop-after-ticks``): the turbulence series are periodic and the wake history a ring.

On exit it prints one JSON line ``{"event": "finished", ...}`` with the tick count, wall time,
flow steps, overruns, trips and late samples, and the decoder's counts. Deadline misses are
the agents' (each counts its own).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Sequence

import numpy as np
from pydantic import Field

from windfarm_apc.base import protocol
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.events import ScriptedEvents
from windfarm_apc.base.factories import ticks_per_meter_sample
from windfarm_apc.base.pcc import farm_meter
from windfarm_apc.base.protocol import (
    ClockTick,
    FarmState,
    PccMeasurement,
    PlantTruth,
    RotorWind,
    SensorReading,
    TurbineSamples,
    TurbineStatus,
    WindField,
)
from windfarm_apc.base.runtime import (
    FarmNodeSettings,
    FarmServiceLoops,
    LockstepTimeout,
    LockstepWait,
    participant_names,
    run_farm_service,
    run_service,
    wait_for_participants,
)
from windfarm_apc_services.plant.factories import build_plant, plant_truth_of
from windfarm_apc_services.plant.farm import greedy_initial_state
from windfarm_apc_services.plant.flow import FlowWindow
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


class FlowNode:
    """The farm's flow and the messages it sends; the loops below do the waiting.

    ``plant``: the scenario's ``FarmPlant``, for the initial state of every turbine (the farm
    as if it had always run so) and its flow (``FarmFlow``); its rotors are never stepped here:
    each turbine's are in its agent's process."""

    def __init__(self, scenario, farm_id: str, bus: Bus, clock: str) -> None:
        self.scenario = scenario
        self.farm_id = farm_id
        self.bus = bus
        self.clock = clock
        self.ids = scenario.turbine_ids
        self.index = {t: i for i, t in enumerate(self.ids)}
        self.dt_s = scenario.plant.dt_s
        self.plant = build_plant(scenario)
        self.flow = self.plant.flow
        self.k_flow = self.flow.ticks_per_step
        self.tick = 0
        n = len(self.ids)
        # each turbine's generator power of the ticks the flow has heard (for the meter)
        self.powers: dict[int, np.ndarray] = {0: self.plant.sensors().generator_power_w.copy()}
        self.every = ticks_per_meter_sample(scenario)  # the turbines' samples and the meter
        self.meter = farm_meter(self.dt_s, self.every)
        self.tripped = [False] * n  # real time: its agent's process is gone
        self.silent = [False] * n  # real time: its samples stopped (its process stalled)
        s0 = self.plant.sensors()
        # per turbine: its newest reading heard (rotor speed, pitch, torque, power, thrust)
        self.last_heard = [
            (
                float(s0.rotor_speed_rad_s[i]),
                float(s0.pitch_deg[i]),
                float(s0.generator_torque_n_m[i]),
                float(s0.generator_power_w[i]),
                float(s0.thrust_n[i]),
            )
            for i in range(n)
        ]
        self.trips = [0] * n
        # real time: the tick its turbine last (re)started at; samples of ticks before it are
        # of the turbine as it was before it tripped (a resumed agent catching up): not taken
        self.joined_at = [0] * n
        self.late_samples = [0] * n  # real time: flow steps with a wake state held
        self.held = [False] * n  # real time: its wake state held in the flow step under way
        self.last_winds: list[RotorWind] = []  # the last flow step sent (re-sent in lockstep)
        self._field_axes = wind_field_grid(
            self.plant.x_m, self.plant.y_m, self.plant.rotor_diameter_m
        )
        self._field_grid = np.meshgrid(*self._field_axes)
        self._field_sent_s = -np.inf
        self.n_wind_fields = 0
        self.n_flow_steps = 0

    # --- the flow's messages ---
    def start_message(self, i: int, start_wall_clock_s: float | None = None) -> RotorWind:
        """Turbine i's start at tick 0: its initial state and its winds from tick 0 on."""
        s = self.plant.sensors()
        winds = [float(s.rotor_wind_speed_m_s[i])]
        for step in sorted(self.flow._windows):
            winds.extend(float(v) for v in self.flow.window(step).rotor_wind_speed_m_s[:, i])
        return RotorWind(
            farm_id=self.farm_id,
            tick=0,
            time_s=0.0,
            turbine_id=self.ids[i],
            rotor_wind_speed_m_s=tuple(winds),
            rotor_speed_rad_s=float(s.rotor_speed_rad_s[i]),
            pitch_deg=float(s.pitch_deg[i]),
            generator_torque_n_m=float(s.generator_torque_n_m[i]),
            start_wall_clock_s=start_wall_clock_s,
        )

    def join_message(self, i: int, tick: int, start_wall_clock_s: float) -> RotorWind:
        """Turbine i joining the running farm at ``tick`` (its agent restarted): its rotor
        spinning at its greedy speed and pitch at its mean wind of that tick with no generator
        torque (it comes back on line at no power: the farm controller raises it from there),
        and its winds from then on."""
        winds, mean = [], None
        last = max(self.flow._windows)
        end = self.flow.window(last).first_tick + self.k_flow
        for t in range(tick, end):
            wind, mean_t, _ = self.flow.inflow_at(t)
            mean = mean_t[i] if mean is None else mean
            winds.append(float(wind[i]))
        state = greedy_initial_state(self.plant.curve, np.array([mean]), self.plant.rotor_params)
        return RotorWind(
            farm_id=self.farm_id,
            tick=tick,
            time_s=tick * self.dt_s,
            turbine_id=self.ids[i],
            rotor_wind_speed_m_s=tuple(winds),
            rotor_speed_rad_s=float(state.rotor_speed_rad_s[0]),
            pitch_deg=float(state.pitch_deg[0]),
            generator_torque_n_m=0.0,
            start_wall_clock_s=start_wall_clock_s,
        )

    def window_messages(self, window: FlowWindow) -> list[RotorWind]:
        return [
            RotorWind(
                farm_id=self.farm_id,
                tick=window.first_tick,
                time_s=window.first_tick * self.dt_s,
                turbine_id=turbine_id,
                rotor_wind_speed_m_s=tuple(float(v) for v in window.rotor_wind_speed_m_s[:, i]),
            )
            for i, turbine_id in enumerate(self.ids)
        ]

    def truths(self, first_tick: int, last_tick: int) -> list[PlantTruth]:
        """The plant's truth of each computed tick in ``[first_tick, last_tick]``."""
        return [
            plant_truth_of(
                self.farm_id, t, t * self.dt_s, self.ids, self.plant, *self.flow.inflow_at(t)[:2]
            )
            for t in range(first_tick, last_tick + 1)
        ]

    def take_samples(self, message: TurbineSamples) -> None:
        i = self.index.get(message.turbine_id)
        if i is None or self.tripped[i] or message.tick < self.joined_at[i]:
            return
        try:
            self.flow.take_wake_state(i, message.tick, message.ct)
        except ValueError as error:  # a gap: the flow held its state meanwhile (real time)
            logger.warning("turbine %s: %s", message.turbine_id, error)
            return
        for k, power_w in enumerate(message.generator_power_w):
            self.power_row(message.tick + k)[i] = power_w
        self.last_heard[i] = (
            message.rotor_speed_rad_s[-1],
            message.pitch_deg[-1],
            message.generator_torque_n_m[-1],
            message.generator_power_w[-1],
            message.thrust_n[-1],
        )
        if self.silent[i]:
            self.silent[i] = False
            logger.warning("turbine %s: its samples again", message.turbine_id)

    def power_row(self, tick: int) -> np.ndarray:
        row = self.powers.get(tick)
        if row is None:
            previous = self.powers.get(tick - 1)
            row = self.powers[tick] = (
                previous.copy() if previous is not None else np.zeros(len(self.ids))
            )
            for old in [k for k in self.powers if k < tick - 4 * self.k_flow]:
                del self.powers[old]
        return row

    def hold_wake_state(self, i: int, up_to_tick: int, ct: float | None = None) -> None:
        """Turbine i's wake state up to ``up_to_tick`` where it did not report: its last one
        held (late), or ``ct`` (a tripped turbine: 0, its wake decays as it travels)."""
        newest = int(self.flow._reported[i])
        if newest >= up_to_tick:
            return
        if ct is None:
            ct = float(self.flow._history_ct[(newest % self.flow._history_len) * len(self.ids) + i])
            self.held[i] = True
        self.flow.take_wake_state(i, newest + 1, [ct] * (up_to_tick - newest))
        power = 0.0 if self.tripped[i] else None
        for t in range(newest + 1, up_to_tick + 1):
            if power is not None:
                self.power_row(t)[i] = power

    def meter_reading(self, tick: int) -> PccMeasurement | None:
        """The PCC meter's reading of ``tick`` (a flow step's boundary, its powers in)."""
        reading = self.meter.measure(tick, self.power_row(tick))
        if reading is None:
            return None
        return PccMeasurement(
            farm_id=self.farm_id,
            tick=tick,
            time_s=tick * self.dt_s,
            measured_tick=reading.measured_tick,
            export_power_w=reading.export_power_w,
            source="plant-pcc-meter",
        )

    def publish_meter(self, tick: int) -> None:
        meter = self.meter_reading(tick)
        if meter is not None:
            self.bus.publish(meter)

    def advance(self, last_tick: int | None = None) -> FlowWindow:
        """The next flow step: its winds to every turbine, its truths (up to ``last_tick``)."""
        window = self.flow.advance()
        self.n_flow_steps += 1
        self.last_winds = self.window_messages(window)
        for i, message in enumerate(self.last_winds):
            if not self.tripped[i]:
                self.bus.publish(message)
        last = window.first_tick + window.n_ticks - 1
        for truth in self.truths(
            window.first_tick, last if last_tick is None else min(last, last_tick)
        ):
            self.bus.publish(truth)
        return window

    def offline_reading(self, i: int, tick: int) -> SensorReading:
        """The farm's measurement of turbine i while its agent is gone (tripped: no power)
        or silent (its newest reading heard)."""
        if self.tripped[i]:
            speed, pitch, torque, power, thrust = (
                0.0,
                float(self.plant.rotor_params.max_pitch_deg),
                0.0,
                0.0,
                0.0,
            )
        else:
            speed, pitch, torque, power, thrust = self.last_heard[i]
        return SensorReading(
            farm_id=self.farm_id,
            tick=tick,
            time_s=tick * self.dt_s,
            turbine_id=self.ids[i],
            rotor_speed_rad_s=speed,
            generator_speed_rad_s=speed * self.plant.rotor_params.gearbox_ratio,
            pitch_deg=pitch,
            generator_torque_n_m=torque,
            generator_power_w=power,
            thrust_n=thrust,
            online=False,
        )

    def publish_clock(self, tick: int) -> None:
        self.bus.publish(
            ClockTick(
                farm_id=self.farm_id,
                tick=tick,
                time_s=tick * self.dt_s,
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
        tick = self.flow.known_tick
        self.bus.publish(
            WindField.from_grid(
                farm_id=self.farm_id,
                tick=tick,
                time_s=tick * self.dt_s,
                x_m=x_axis,
                y_m=y_axis,
                speed_m_s=self.flow.wind_field(*self._field_grid),
                wind_direction_deg=self.plant.wind_direction_deg,
                turbine_ids=self.ids,
                turbine_x_m=self.plant.x_m,
                turbine_y_m=self.plant.y_m,
            )
        )
        self.n_wind_fields += 1
        return True


def _lockstep(node: FlowNode, settings: PlantSettings, alive, stop: threading.Event) -> dict:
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
    n_ticks = scenario.n_ticks
    k_flow = node.k_flow
    logger.info(
        "lockstep: every participant is live; %d ticks of %g s, the flow every %d",
        n_ticks,
        node.dt_s,
        k_flow,
    )
    events = ScriptedEvents(scenario, node.farm_id)
    wait = LockstepWait(node.bus, stop, timeout_s)
    last_state_tick = -1
    closed: set[str] = set()

    def take(message) -> None:
        nonlocal last_state_tick
        if isinstance(message, TurbineSamples):
            node.take_samples(message)
        elif isinstance(message, FarmState):
            last_state_tick = max(last_state_tick, message.tick)
        elif isinstance(message, TurbineStatus) and message.tick == n_ticks:
            closed.add(message.turbine_id)

    def participants_left() -> None:
        gone = [names[k] for k in names if k not in alive.alive()]
        if gone:
            raise LockstepTimeout(f"participants left at tick {node.tick}", gone, timeout_s)

    starts = [node.start_message(i) for i in range(len(node.ids))]

    def resend() -> None:
        for message in starts if node.n_flow_steps == 0 else node.last_winds:
            node.bus.publish(message)

    loop_start_s = time.perf_counter()
    node.publish_meter(0)
    for message in starts:
        node.bus.publish(message)
    last_computed = max(node.flow._windows) * k_flow + k_flow
    for truth in node.truths(0, min(last_computed, n_ticks)):
        node.bus.publish(truth)
    every = node.every
    boundary = every  # a meter sample's tick (every flow step's boundary is one)
    subscribed = False
    while boundary <= n_ticks:
        node.tick = boundary
        if not subscribed and boundary + k_flow >= n_ticks:
            # The last flow steps: the closing farm state and statuses end the run. Subscribing
            # late keeps the per-tick ones off this process; their senders re-send them until
            # the plant leaves.
            node.bus.subscribe(FarmState, protocol.FarmState.key(node.farm_id))
            node.bus.subscribe(TurbineStatus, protocol.TurbineStatus.key_all(node.farm_id))
            subscribed = True
        if not wait.until(
            lambda boundary=boundary: node.flow.ready(boundary),
            take,
            what=f"waiting for the samples up to tick {boundary}",
            missing=lambda boundary=boundary: [
                f"turbine {t}" for i, t in enumerate(node.ids) if node.flow._reported[i] < boundary
            ],
            resend=resend,
            check=participants_left,
        ):
            return {"interrupted": True, "ticks": boundary}
        node.publish_meter(boundary)
        if boundary % k_flow == 0:
            window_first = node.flow.window(max(node.flow._windows)).first_tick + k_flow
            if window_first <= n_ticks:
                node.advance(last_tick=n_ticks)
            node.publish_wind_field()
        boundary += every
    if not subscribed:
        node.bus.subscribe(FarmState, protocol.FarmState.key(node.farm_id))
        node.bus.subscribe(TurbineStatus, protocol.TurbineStatus.key_all(node.farm_id))
    loop_wall_s = time.perf_counter() - loop_start_s
    last_tick = n_ticks - 1
    closing = {t for t in node.ids if not events.agent_lost(t, n_ticks)}
    if not wait.until(
        lambda: last_state_tick >= last_tick and closing <= closed,
        take,
        what=f"waiting for the end of the run (tick {last_tick})",
        missing=lambda: (
            ([] if last_state_tick >= last_tick else ["farm controller"])
            + [f"turbine {t}" for t in sorted(closing - closed)]
        ),
    ):
        return {"interrupted": True, "ticks": n_ticks}
    node.tick = n_ticks
    return {
        "ticks": n_ticks,
        "flow_steps": node.n_flow_steps,
        "loop_wall_time_s": loop_wall_s,
        "real_time_factor": n_ticks * node.dt_s / loop_wall_s if loop_wall_s > 0 else None,
    }


# real time: the farm's tick 0 is this long after the start messages go out, and longer for a
# bigger farm: every agent decodes its start and builds its turbine in that time, every one on
# the same two CPUs (at N = 100 a fixed 0.5 s left all of them late for their first ticks)
START_MARGIN_S = 0.5
START_MARGIN_PER_TURBINE_S = 0.01


def start_margin_s(n_turbines: int) -> float:
    """Wall time [s] between the flow's start messages and the farm's tick 0."""
    return START_MARGIN_S + START_MARGIN_PER_TURBINE_S * n_turbines


def _realtime(node: FlowNode, settings: PlantSettings, alive, stop: threading.Event) -> dict:
    names = participant_names(node.farm_id, node.ids)
    missing = wait_for_participants(alive, names, settings.startup_wait_s, stop)
    if stop.is_set():
        return {"interrupted": True, "ticks": 0}
    if missing:
        logger.warning("realtime: starting without %s", ", ".join(missing))
    n = len(node.ids)
    k_flow = node.k_flow
    dt_s = node.dt_s
    alive_keys = [protocol.alive_turbine_key(node.farm_id, t) for t in node.ids]
    margin_s = start_margin_s(n)
    start_wall_clock_s = time.time() + margin_s
    t0_s = time.monotonic() + margin_s
    for i in range(n):
        node.bus.publish(node.start_message(i, start_wall_clock_s))
    last_computed = max(node.flow._windows) * k_flow + k_flow
    for truth in node.truths(0, last_computed):
        node.bus.publish(truth)
    was_alive = [key in alive.alive() for key in alive_keys]
    overruns = 0
    max_lateness_s = 0.0
    every = node.every
    node.publish_meter(0)
    next_meter = every
    tick = 0
    while not stop.is_set():
        due_s = t0_s + tick * dt_s
        remaining_s = due_s - time.monotonic()
        if remaining_s > 0.0 and stop.wait(remaining_s):
            break
        lateness_s = time.monotonic() - due_s
        max_lateness_s = max(max_lateness_s, lateness_s)
        if lateness_s > dt_s:
            overruns += 1
        for message in node.bus.receive_all():
            if isinstance(message, TurbineSamples):
                node.take_samples(message)
        node.tick = tick
        node.publish_clock(tick)
        live = alive.alive()
        for i, key in enumerate(alive_keys):
            up = key in live
            if was_alive[i] and not up and not node.tripped[i]:
                node.tripped[i] = True
                node.trips[i] += 1
                logger.warning(
                    "turbine %s: its agent is gone: the turbine trips, its wake decays",
                    node.ids[i],
                )
            elif up and not was_alive[i] and (node.tripped[i] or tick > 0):
                # an agent (re)joins the running farm: its turbine starts again next tick
                node.hold_wake_state(i, tick, 0.0 if node.tripped[i] else None)
                node.tripped[i] = False
                node.joined_at[i] = tick + 1
                node.bus.publish(node.join_message(i, tick + 1, start_wall_clock_s))
                logger.warning("turbine %s: its agent is back, the turbine starts", node.ids[i])
            was_alive[i] = up
            if node.tripped[i]:
                node.hold_wake_state(i, tick, 0.0)
                node.bus.publish(node.offline_reading(i, tick))
        while next_meter < tick:  # a meter sample: once every turbine's is in, or a period on
            if not node.flow.ready(next_meter):
                if tick < next_meter + every:
                    break
                for i in range(n):
                    if node.flow._reported[i] < next_meter:
                        if not node.tripped[i] and not node.silent[i]:
                            node.silent[i] = True
                            logger.warning(
                                "turbine %s: no samples for tick %d: measured as last heard",
                                node.ids[i],
                                next_meter,
                            )
                        node.hold_wake_state(i, next_meter, 0.0 if node.tripped[i] else None)
            node.publish_meter(next_meter)
            next_meter += every
        for i in range(n):
            if node.silent[i] and not node.tripped[i]:
                node.bus.publish(node.offline_reading(i, tick))
        boundary = node.flow.known_tick + k_flow
        if tick >= boundary + k_flow // 2:  # the flow step's deadline for the wake states
            for i in range(n):
                if node.flow._reported[i] < boundary:
                    node.hold_wake_state(i, boundary, 0.0 if node.tripped[i] else None)
                # held at a meter sample or now: this flow step went on without its samples
                node.late_samples[i] += node.held[i] and not node.tripped[i]
                node.held[i] = False
            node.advance()
            node.publish_wind_field()
        tick += 1
        if settings.stop_after_ticks is not None and tick >= settings.stop_after_ticks:
            break
    wall_s = max(time.monotonic() - t0_s, 0.0)  # from tick 0's time
    return {
        "ticks": tick,
        "wall_time_s": wall_s,
        "tick_rate_hz": tick / wall_s if wall_s > 0 else None,
        "start_wall_clock_s": start_wall_clock_s,
        "flow_steps": node.n_flow_steps,
        "overruns": overruns,
        "max_lateness_ms": max_lateness_s * 1e3,
        "trips": dict(zip(node.ids, node.trips)),
        "late_samples": dict(zip(node.ids, node.late_samples)),
    }


def run(settings: PlantSettings, stop: threading.Event) -> int:
    def start(bus: Bus, scenario, farm_id: str) -> FarmServiceLoops:
        bus.subscribe(TurbineSamples)
        alive = bus.track_liveliness(protocol.alive_key_all(farm_id))
        bus.declare_publishers(
            *(protocol.RotorWind.key(farm_id, t) for t in scenario.turbine_ids),
            *(protocol.SensorReading.key(farm_id, t) for t in scenario.turbine_ids),
            protocol.ClockTick.key(farm_id),
            protocol.PccMeasurement.key(farm_id),
            protocol.WindField.key(farm_id),
            protocol.PlantTruth.key(farm_id),
        )
        node = FlowNode(scenario, farm_id, bus, settings.clock)
        return FarmServiceLoops(
            token_key=protocol.alive_plant_key(farm_id),
            lockstep=lambda stop: _lockstep(node, settings, alive, stop),
            realtime=lambda stop: _realtime(node, settings, alive, stop),
            ready={"turbines": node.ids, "dt_s": node.dt_s, "flow_dt_s": node.flow.flow_dt_s},
            progress=lambda: {"ticks": node.tick},
            summary=lambda: {"dt_s": node.dt_s, "flow_dt_s": node.flow.flow_dt_s},
        )

    return run_farm_service("plant", settings, stop, start)


def main(argv: Sequence[str] | None = None) -> int:
    return run_service(
        "plant", PlantSettings, run, argv, prog="python -m windfarm_apc_services.plant"
    )


if __name__ == "__main__":
    sys.exit(main())
