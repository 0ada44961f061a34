"""The turbine agent service: one turbine's power-tracking controller, and the turbine itself.

``python -m windfarm_apc_services.turbine_agent --turbine-id T1 --scenario NAME --clock lockstep|realtime``.
The agent's process hosts its turbine (``windfarm_apc.base.turbine_io.SimulatedTurbine``: the
rotor, drivetrain and actuators, docs/architecture.md); its controller reads the turbine's
readout and applies its commands through that interface only. Tick k, the study's one-sample
loop (``windfarm_apc.tools.simulator``): the agent publishes its ``TurbineStatus`` k (to the
farm controller: the turbine's generator power, the controller's estimate of its wind and
available power, its saturation latch as its step of tick k-1 left it, and that step's demand
and mode); the farm controller answers with the ``TurbineDemand`` of tick k, and the agent
steps ``PowerTrackingController`` on readout k and that demand, applies the commands and steps
its turbine into tick k+1 on the rotor wind the farm's flow sent (``RotorWind``, a flow step
at a time). At each flow step's boundary it sends the flow its ``TurbineSamples`` (its wake
state, readings and truth of the flow step). The turbine starts where the flow's start message
puts it, and the controller bumplessly from its first readout.

- **lockstep**: tick k publishes status k, waits for demand k, steps; a missing input names the
  plant or the farm controller and the agent exits 1. The last tick's readout (tick n_ticks)
  is answered with a closing status (the controller as the run left it, for the recorder's
  last row); then the agent waits for the plant to leave and exits 0. Scripted faults: a lost
  agent's turbine runs on under its safety layer (``windfarm_apc.base.lost_agents``: its
  commands held, then ``--lost-agent`` after ``--lost-agent-hold-s``), and while its status does
  not reach the farm controller the agent sends the farm's measurement of it (``SensorReading``).
- **realtime**: the agent steps its turbine on the wall clock, on the farm's schedule (tick k at
  the flow's ``start_wall_clock_s + k dt``, absolute, no drift). At tick k+1's time it steps
  the controller on readout k with the newest demand it holds: the farm controller's of tick k
  if it arrived by then, else a deadline miss (counted, the count in each status, logged for
  the first ``MISSED_TICKS_REPORTED``) and the demand in force. A missing wind sample (the
  flow late) is held from the tick before (counted); a stalled process catches up on its held
  commands (counted). A new start message (the flow restarted) restarts the turbine and the
  controller.

Faults (realtime):

- **The demand in force** (``windfarm_apc_services.turbine_agent.demand.DemandInForce``): before the first
  demand a bumpless one (the feed-forward share at tick 0, otherwise the turbine's present
  power); the farm controller's, held for ``--demand-hold-s`` when it falls silent, then
  ``--demand-fallback`` (``last``, ``cap`` at ``--demand-cap-w``, or ``greedy``; never above the
  last limit received, the turbine's share of the farm's reference) until a demand
  arrives; late demands ignored. ``TurbineStatus.demand_source`` says which the last step used.
- **Joining**: an agent joining a running farm (restarted) gets a start message from the flow
  (its turbine in its greedy state at its present mean wind) and its controller starts from its
  first readout.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np
from pydantic import Field, ValidationInfo, field_validator

from windfarm_apc.base import dtu10mw, protocol
from windfarm_apc.base.bus import DEFAULT_POLL_S, Bus
from windfarm_apc.base.events import ScriptedEvents
from windfarm_apc.base.factories import (
    TurbineEstimation,
    build_turbine_controller,
    initial_demands_w,
    joining_turbine_controller,
    reference_series_w,
    status_demand_and_mode,
    ticks_per_flow_step,
    ticks_per_meter_sample,
    turbine_controller_params,
    turbine_rotor_params,
)
from windfarm_apc.base.lost_agents import (
    AGENT_TIMEOUT_S,
    LOST_AGENT_HOLD_S,
    LOST_AGENT_POLICY,
    LostAgents,
)
from windfarm_apc.base.protocol import (
    MAX_TICKS_AHEAD,
    RotorWind,
    SensorReading,
    TurbineDemand,
    TurbineSamples,
    TurbineStatus,
)
from windfarm_apc.base.rotor import RotorState
from windfarm_apc.base.runtime import (
    FarmNodeSettings,
    FarmServiceLoops,
    LockstepWait,
    latency_summary_ms,
    run_farm_service,
    run_service,
)
from windfarm_apc.base.scenario import load_scenario
from windfarm_apc.base.settings import TurbineId
from windfarm_apc.base.turbine_controller import (
    PowerTrackingController,
    TurbineCommands,
    TurbineMeasurements,
)
from windfarm_apc.base.turbine_io import SimulatedTurbine, TurbineReadout
from windfarm_apc_services.turbine_agent.demand import DemandInForce

logger = logging.getLogger("turbine_agent")

MISSED_TICKS_REPORTED = 100  # real time: the first ticks with a deadline miss, in the log

# What the controller reads: its turbine's readout (or, the same fields, a SensorReading)
Reading = TurbineReadout | SensorReading


class TurbineAgentSettings(FarmNodeSettings):
    """Turbine agent: the power-tracking controller of one turbine of the scenario."""

    turbine_id: TurbineId = Field(..., description="id of the turbine this agent controls")
    demand_hold_s: float = Field(
        5.0,
        gt=0.0,
        allow_inf_nan=False,
        description="realtime: hold the last demand this long without a new one, then apply "
        "demand_fallback",
    )
    demand_fallback: Literal["last", "cap", "greedy"] = Field(
        "last",
        description="realtime: after demand_hold_s without a demand: keep the last valid one, "
        "cap it at demand_cap_w, or go greedy (what the wind gives); never above the last "
        "limit the farm controller sent with a demand",
    )
    demand_cap_w: float = Field(
        0.5 * dtu10mw.RATED_POWER_W,
        ge=0.0,
        allow_inf_nan=False,
        description="realtime: the safe cap of demand_fallback cap [W]",
    )
    turbine_controller: Literal["scenario", "study", "rosco"] = Field(
        "scenario",
        description="the turbine's controller: the scenario's turbine_controller.kind, the "
        "study's power-tracking controller, or NREL ROSCO (the rosco extra; docs/rosco.md)",
    )
    lost_agent: Literal["hold", "stop"] = Field(
        LOST_AGENT_POLICY,
        description="scripted faults (lockstep): what the turbine's safety layer does once "
        "its agent is lost (token gone, or no command for agent_timeout_s) for "
        "lost_agent_hold_s: hold the power it made when the agent was lost, or stop",
    )
    agent_timeout_s: float = Field(
        AGENT_TIMEOUT_S,
        gt=0.0,
        allow_inf_nan=False,
        description="scripted faults: the turbine without a command from its agent this long "
        "is offline",
    )
    lost_agent_hold_s: float = Field(
        LOST_AGENT_HOLD_S,
        ge=0.0,
        allow_inf_nan=False,
        description="scripted faults: an offline turbine keeps its last commands this long "
        "before its safety layer applies lost_agent",
    )

    @field_validator("turbine_id")
    @classmethod
    def _in_scenario(cls, value: str, info: ValidationInfo) -> str:
        name = info.data.get("scenario")
        if name is not None:
            ids = load_scenario(name).turbine_ids
            if value not in ids:
                raise ValueError(
                    f"{value!r} is not a turbine of scenario {name!r} ({', '.join(ids)})"
                )
        return value


class TurbineAgent:
    """The controller of one turbine and the messages it answers a reading with.

    Per tick: ``status(reading)`` first (what the farm controller steps on: the reading's power
    and the controller as its last step left it), then ``step(reading, demand)`` (the actuator
    commands for its turbine).
    """

    def __init__(self, scenario, farm_id: str, turbine_id: str) -> None:
        self.scenario = scenario
        self.farm_id = farm_id
        self.turbine_id = turbine_id
        self.index = scenario.turbine_ids.index(turbine_id)
        self.dt_s = scenario.plant.dt_s
        self.controller = None
        # what the agent falls back to if ROSCO fails: the study's controller
        self._study_scenario = scenario.model_copy(
            update={
                "turbine_controller": scenario.turbine_controller.model_copy(
                    update={"kind": "study"}
                )
            }
        )
        self._last_step = None  # (ControllerStatus, demand source) of the last step
        self._initial_demand_w: float | None = None
        # the turbine's own estimate of its wind and available power (no plant's truth)
        self.estimation = TurbineEstimation(self.dt_s)
        # Once now: the first build loads and caches the controller's and the estimator's
        # tables (~12 ms), which the first tick of a real-time run has no time for (ROSCO
        # reads its files per instance; what is once a process is where it takes its rating).
        if scenario.turbine_controller.kind == "study":
            build_turbine_controller(scenario, 1.0, 0.0)
        else:
            from windfarm_apc.base.rosco import rosco_layout

            rosco_layout()
        TurbineEstimation(self.dt_s).update(0, 300.0, 0.0, 1e5)

    def initial_demand_w(self) -> float:
        """This turbine's demand before the farm controller's first, computed once.

        It comes from the run's whole reference series (for a regulation scenario, the PJM
        signal parsed from its CSV): the lockstep loop asks it every tick, so it is cached.
        """
        if self._initial_demand_w is None:
            reference = reference_series_w(self.scenario)
            self._initial_demand_w = float(
                initial_demands_w(self.scenario, float(reference[0]))[self.index]
            )
        return self._initial_demand_w

    def close(self) -> None:
        """Shut the controller down (ROSCO: its final call, its library unloaded)."""
        close = getattr(self.controller, "close", None)
        if close is not None:
            close()
        self.controller = None

    def reset(self) -> None:
        self.close()
        self._last_step = None
        self.estimation.reset()

    def _ensure_controller(self, reading: Reading) -> PowerTrackingController:
        if self.controller is None and reading.tick > 0:
            # joining a running farm: start from the turbine as it is, torque included
            self.controller = joining_turbine_controller(
                self.scenario,
                reading.generator_speed_rad_s,
                reading.pitch_deg,
                reading.generator_torque_n_m,
            )
        elif self.controller is None:  # bumpless start at the plant's operating point
            self.controller = build_turbine_controller(
                self.scenario, reading.generator_speed_rad_s, reading.pitch_deg
            )
        return self.controller

    def _common(self, reading: Reading) -> dict:
        return {
            "farm_id": self.farm_id,
            "tick": reading.tick,
            "time_s": reading.time_s,
            "turbine_id": self.turbine_id,
        }

    def status(
        self,
        reading: Reading,
        p_dem_in_force_w: float,
        demand_source: str | None = None,
        deadline_misses: int | None = None,
    ) -> TurbineStatus:
        """The status of the reading's tick, before the tick's step: the measured power, the
        saturation latch, the demand and mode of the last step (before any step: the demand in
        force), so the farm controller steps on the statuses of the tick it computes for.
        ``deadline_misses``: real time, the agent's count so far (the farm state sums them)."""
        controller = self._ensure_controller(reading)
        last = None
        if self._last_step is not None:
            last, demand_source = self._last_step
        p_dem_w, mode, speed_reference_rad_s = status_demand_and_mode(
            controller, last, p_dem_in_force_w
        )
        wind_m_s, available_w = self.estimation.update(
            reading.tick,
            reading.generator_speed_rad_s,
            reading.pitch_deg,
            reading.generator_torque_n_m,
        )
        return TurbineStatus(
            **self._common(reading),
            p_gen_w=reading.generator_power_w,
            saturated=bool(controller.saturated),
            mode=mode,
            p_dem_w=p_dem_w,
            available_power_w=available_w,
            rotor_wind_speed_m_s=wind_m_s,
            pitch_deg=reading.pitch_deg,
            rotor_speed_rad_s=reading.rotor_speed_rad_s,
            rotor_speed_reference_rad_s=speed_reference_rad_s,
            demand_source=demand_source,
            deadline_misses=deadline_misses,
        )

    def step(
        self, reading: Reading, p_dem_w: float, demand_source: str | None = None
    ) -> TurbineCommands:
        """The controller's step of the reading's tick on ``p_dem_w``: the turbine's commands."""
        self._ensure_controller(reading)
        return self._step(reading, p_dem_w, demand_source)

    def _step(self, reading: Reading, p_dem_w: float, demand_source: str | None) -> TurbineCommands:
        measured = TurbineMeasurements(
            generator_speed_rad_s=reading.generator_speed_rad_s, pitch_deg=reading.pitch_deg
        )
        if isinstance(self.controller, PowerTrackingController):
            commands, status = self.controller.step(measured, p_dem_w, self.dt_s)
        else:  # ROSCO: the torque, and the rating from this reading's own estimate
            wind_m_s, available_w = self.estimation.update(
                reading.tick,
                reading.generator_speed_rad_s,
                reading.pitch_deg,
                reading.generator_torque_n_m,
            )
            commands, status = self.controller.step(
                measured,
                p_dem_w,
                self.dt_s,
                generator_torque_n_m=reading.generator_torque_n_m,
                p_available_w=available_w,
                wind_speed_m_s=wind_m_s,
            )
            if status.fallback:  # the agent's fallback: the study's controller, bumplessly
                logger.error(
                    "ROSCO failed at tick %d (%s): the study's controller takes over",
                    reading.tick,
                    status.message or "no message",
                )
                self.close()
                self.controller = joining_turbine_controller(
                    self._study_scenario,
                    reading.generator_speed_rad_s,
                    reading.pitch_deg,
                    reading.generator_torque_n_m,
                )
                commands, status = self.controller.step(measured, p_dem_w, self.dt_s)
        self._last_step = (status, demand_source)
        return TurbineCommands(
            pitch_deg=float(commands.pitch_deg),
            generator_torque_n_m=float(commands.generator_torque_n_m),
        )


class AgentTurbine:
    """The agent's turbine: its ``SimulatedTurbine`` (built from the flow's start message), the
    flow's winds it is fed, and its samples for the flow and the records."""

    def __init__(self, agent: TurbineAgent) -> None:
        self.agent = agent
        self.params = turbine_rotor_params(agent.scenario)
        self.turbine: SimulatedTurbine | None = None
        self.started_tick: int | None = None
        self.start_wall_clock_s: float | None = None
        self.restarts = 0  # start messages after the first (the flow restarted, or rejoined)
        self.refused_ahead = 0
        self.max_ahead = 2 * ticks_per_flow_step(agent.scenario) + MAX_TICKS_AHEAD + 1

    def take(self, message: RotorWind) -> bool:
        """The flow's wind (a start message builds the turbine anew); True if it (re)started.
        A message of a tick further ahead of the turbine than the flow ever sends (two flow
        steps and the bus's bound) is refused and counted: it would latch the turbine."""
        if self.turbine is not None and message.tick > self.turbine.tick + self.max_ahead:
            self.refused_ahead += 1
            return False
        if message.is_start:
            if self.turbine is not None and message.tick == self.started_tick:
                return False  # a copy of the start in force
            if self.turbine is not None:
                self.restarts += 1
            self.turbine = SimulatedTurbine(
                RotorState(
                    message.rotor_speed_rad_s, message.pitch_deg, message.generator_torque_n_m
                ),
                message.rotor_wind_speed_m_s[0],
                dt_s=self.agent.dt_s,
                tick=message.tick,
                params=self.params,
            )
            self.turbine.take_rotor_wind(message.tick + 1, message.rotor_wind_speed_m_s[1:])
            self.started_tick = message.tick
            self.start_wall_clock_s = message.start_wall_clock_s
            return True
        if self.turbine is not None:
            self.turbine.take_rotor_wind(message.tick, message.rotor_wind_speed_m_s)
        return False

    def samples(self, online: bool = True) -> TurbineSamples:
        """Its ticks since the last samples (wake state, readings, truth), for the flow."""
        record = self.turbine.pop_samples()
        agent = self.agent
        return TurbineSamples(
            farm_id=agent.farm_id,
            tick=record.first_tick,
            time_s=record.first_tick * agent.dt_s,
            turbine_id=agent.turbine_id,
            ct=record.ct,
            rotor_wind_speed_m_s=record.rotor_wind_speed_m_s,
            thrust_n=record.thrust_n,
            generator_power_w=record.generator_power_w,
            rotor_speed_rad_s=record.rotor_speed_rad_s,
            pitch_deg=record.pitch_deg,
            generator_torque_n_m=record.generator_torque_n_m,
            dt_s=agent.dt_s,
            online=online,
        )

    def sensor_reading(self, online: bool) -> SensorReading:
        """The farm's measurement of this turbine now (sent while its status cannot reach the
        farm controller: its agent lost, its link cut)."""
        r = self.turbine.readout()
        wind, thrust, _ = self.turbine.truth
        return SensorReading(
            farm_id=self.agent.farm_id,
            tick=r.tick,
            time_s=r.time_s,
            turbine_id=self.agent.turbine_id,
            rotor_speed_rad_s=r.rotor_speed_rad_s,
            generator_speed_rad_s=r.generator_speed_rad_s,
            pitch_deg=r.pitch_deg,
            generator_torque_n_m=r.generator_torque_n_m,
            generator_power_w=r.generator_power_w,
            thrust_n=thrust,
            online=online,
        )


class _Readings(NamedTuple):
    """One turbine's readout as ``LostAgents.step`` reads a bank's (a sequence per field)."""

    generator_speed_rad_s: tuple[float]
    pitch_deg: tuple[float]
    generator_torque_n_m: tuple[float]
    generator_power_w: tuple[float]

    @classmethod
    def of(cls, r: TurbineReadout) -> _Readings:
        return cls(
            (r.generator_speed_rad_s,),
            (r.pitch_deg,),
            (r.generator_torque_n_m,),
            (r.generator_power_w,),
        )


def _lockstep(agent: TurbineAgent, bus: Bus, settings, plant_alive, stop) -> dict:
    """Per tick k: its turbine's readout k -> status k -> demand k -> commands k -> its
    turbine steps into k+1 on the flow's wind. At each meter period's tick (and at the end)
    its samples go out before its status. After the last tick the closing status: the
    controller as the run left it, which the recorder needs for the last tick's row."""
    scenario = agent.scenario
    n_ticks = scenario.n_ticks
    dt_s = agent.dt_s
    every = ticks_per_meter_sample(scenario)  # its samples to the flow (and the meter)
    events = ScriptedEvents(scenario, agent.farm_id)
    wait = LockstepWait(bus, stop, settings.lockstep_timeout_s, plant_alive)
    hw = AgentTurbine(agent)
    demands: dict[int, TurbineDemand] = {}
    latencies_s: list[float] = []  # status k sent -> the farm controller's demand k sent
    last: list = []  # the outputs someone may still be waiting for, re-sent while we wait

    def take(message) -> None:
        if isinstance(message, RotorWind):
            hw.take(message)
        elif isinstance(message, TurbineDemand):
            demands.setdefault(message.tick, message)

    def resend() -> None:
        for message in last:
            bus.publish(message)

    # The flow's start (every participant live): the turbine's state and its first winds.
    if not wait.until(
        lambda: hw.turbine is not None,
        take,
        what="waiting for the flow's start",
        missing=lambda: ["plant"],
        wait_s=2 * settings.lockstep_timeout_s,
    ):
        return {"interrupted": True, "ticks": 0}
    turbine = hw.turbine
    # scripted faults: the turbine's safety layer when its agent is lost, on farm time
    lost = None
    if events.any:
        lost = LostAgents(
            1,
            settings.lost_agent,
            timeout_s=settings.agent_timeout_s,
            hold_s=settings.lost_agent_hold_s,
            controller_params=turbine_controller_params(scenario),
            start_s=0.0,
        )
    first = turbine.readout()
    pitch = np.array([first.pitch_deg])  # the commands it holds before its agent's first
    torque = np.array([first.generator_torque_n_m])
    turbine_id = agent.turbine_id
    for tick in range(n_ticks + 1):
        reading = turbine.readout()
        online = lost is None or lost.online[0]
        last = []
        if tick == n_ticks or (tick > 0 and tick % every == 0):
            last.append(bus.publish(hw.samples(online)))
        if not events.status_reaches_farm(turbine_id, tick) or not events.token_alive(
            turbine_id, tick
        ):  # the farm's measurement of a turbine whose status does not reach it
            last.append(bus.publish(hw.sensor_reading(online)))
        running = not events.agent_lost(turbine_id, tick)
        if not running:  # a scripted fault: this agent is gone, its turbine runs on
            if events.publishes_status(turbine_id, tick):  # its last words, for the record
                bus.publish(agent.status(reading, agent.initial_demand_w(), "initial"))
        else:
            in_force_w = agent.initial_demand_w()
            if events.agent_back(turbine_id, tick):  # a fresh agent joins the running farm
                agent.reset()
                in_force_w = reading.generator_power_w
            status = bus.publish(agent.status(reading, in_force_w, "initial"))
            last.append(status)
        if tick == n_ticks:
            break  # the closing status: nothing left to step
        if running:
            for old in [k for k in demands if k < tick]:  # copies of ticks already done
                del demands[old]
            if not wait.until(
                lambda tick=tick: tick in demands,
                take,
                what=f"waiting for the inputs of tick {tick}",
                missing=lambda: ["farm controller"],
                resend=resend,
                tick=tick,
            ):
                return {"interrupted": True, "ticks": tick}
            demand = demands.pop(tick)
            latencies_s.append(demand.sent_wall_time_s - status.sent_wall_time_s)
            commands = agent.step(reading, demand.p_dem_w, "farm")
            pitch[0], torque[0] = commands.pitch_deg, commands.generator_torque_n_m
            if lost is not None:
                lost.command_arrived(0, True, tick * dt_s)
        if lost is not None:
            lost.step(
                tick * dt_s,
                dt_s,
                [events.token_alive(turbine_id, tick)],
                _Readings.of(reading),
                pitch,
                torque,
            )
        turbine.apply(TurbineCommands(float(pitch[0]), float(torque[0])))
        if not turbine.has_rotor_wind(tick + 1) and not wait.until(
            lambda tick=tick: turbine.has_rotor_wind(tick + 1),
            take,
            what=f"waiting for the rotor wind of tick {tick + 1}",
            missing=lambda: ["plant"],
            resend=resend,
            tick=tick,
        ):
            return {"interrupted": True, "ticks": tick}
        turbine.step(dt_s)
    # Done: stay until the plant has what it needs and leaves (re-sending if it still waits).
    wait.linger(take, resend)
    # its status k sent -> the farm controller's demand k sent (the farm's part of the loop)
    return {"ticks": n_ticks, "loop_latency_ms": latency_summary_ms(latencies_s)}


def demand_in_force(
    settings: TurbineAgentSettings, agent: TurbineAgent, start_s: float
) -> DemandInForce:
    """The agent's demand in force as its settings ask, started at ``start_s``."""
    return DemandInForce(
        hold_s=settings.demand_hold_s,
        fallback=settings.demand_fallback,
        cap_w=settings.demand_cap_w,
        start_w=agent.initial_demand_w(),
        start_s=start_s,
        rated_w=dtu10mw.RATED_POWER_W,
    )


def _log_demand_events(demand: DemandInForce) -> None:
    for event in demand.pop_events():
        if event.kind == "fallback":
            logger.warning("no demand for %.3g s: fallback %s", demand.hold_s, demand.fallback)
        else:
            logger.warning(
                "demand %.0f W from the farm controller again: fallback over", event.p_dem_w
            )


def _realtime(agent: TurbineAgent, bus: Bus, settings: TurbineAgentSettings, stop) -> dict:
    """The agent steps its turbine on the wall clock: tick k at the farm's
    ``start_wall_clock_s + k dt`` (absolute, no drift). At tick k+1's time it steps the
    controller on readout k with the newest demand it holds (the farm controller's demand of
    tick k, if in: else a deadline miss, and the demand in force), steps its turbine into
    k+1 on the flow's wind and publishes status k+1 (and, at a flow step's boundary, its
    samples). One wake-up per tick."""
    scenario = agent.scenario
    dt_s = agent.dt_s
    every = ticks_per_meter_sample(scenario)  # its samples to the flow (and the meter)
    hw = AgentTurbine(agent)
    demand = demand_in_force(settings, agent, time.monotonic())
    misses = steps = late_winds = overruns = skipped = restarts = published = 0
    max_lateness_s = 0.0
    missed_ticks: list[tuple[int, float]] = []  # (tick, the agent's lateness [ms]), the first
    status_sent_s: dict[int, float] = {}  # tick -> its status's send stamp
    latencies_s: list[float] = []  # status k sent -> the farm controller's demand k sent

    def take(message) -> bool:
        """True if the turbine (re)started."""
        if isinstance(message, TurbineDemand):
            tick = hw.turbine.tick if hw.turbine is not None else None
            demand.take(message.tick, message.p_dem_w, time.monotonic(), tick, message.limit_w)
            _log_demand_events(demand)
            sent_s = status_sent_s.pop(message.tick, None)
            if sent_s is not None:
                latencies_s.append(message.sent_wall_time_s - sent_s)
        elif isinstance(message, RotorWind):
            return hw.take(message)
        return False

    def drain() -> bool:
        started = False
        for message in bus.receive_all():
            started = take(message) or started
        return started

    # the flow's start message: the turbine's state, its first winds and the farm's schedule
    while not stop.is_set() and hw.turbine is None:
        message = bus.receive(timeout_s=DEFAULT_POLL_S)
        if message is not None:
            take(message)
    if stop.is_set():
        return {"ticks": 0}

    def begin() -> tuple[float, int]:
        """(monotonic time of tick 0, the tick the turbine starts at) of the start in force."""
        wall_s = hw.start_wall_clock_s if hw.start_wall_clock_s is not None else time.time()
        return time.monotonic() - (time.time() - wall_s), hw.turbine.tick

    t0_s, _ = begin()
    samples_sent_at = -1  # the tick its last samples ended at
    while not stop.is_set():
        turbine = hw.turbine
        reading = turbine.readout()
        tick = reading.tick
        p_dem_w, source = demand.for_reading(tick, reading.generator_power_w, time.monotonic())
        status = agent.status(reading, p_dem_w, source, deadline_misses=misses)
        status_sent_s[tick] = bus.publish(status).sent_wall_time_s
        published += 1
        for old in [k for k in status_sent_s if k < tick - 50]:
            del status_sent_s[old]
        if tick > 0 and tick % every == 0 and tick != samples_sent_at:
            bus.publish(hw.samples())
            published += 1
            samples_sent_at = tick
        due_s = t0_s + (tick + 1) * dt_s
        remaining_s = due_s - time.monotonic()
        if remaining_s > 0.0:
            stop.wait(remaining_s)
            if stop.is_set():
                break
        if drain():  # the flow restarted or this turbine rejoined: a fresh start
            logger.warning("the flow started this turbine again at tick %d", hw.turbine.tick)
            agent.reset()
            demand.forget_tick()
            t0_s, _ = begin()
            samples_sent_at = -1
            restarts += 1
            continue
        lateness_s = time.monotonic() - due_s
        max_lateness_s = max(max_lateness_s, lateness_s)
        p_dem_w, source = demand.for_reading(tick, reading.generator_power_w, time.monotonic())
        _log_demand_events(demand)
        if source != "farm":
            misses += 1  # the farm controller's demand of tick k was not in by its deadline
            if misses <= MISSED_TICKS_REPORTED:
                missed_ticks.append((tick, round(lateness_s * 1e3, 2)))
                logger.warning(
                    "tick %d: deadline missed by %s (its demand not in, the agent %.1f ms late)",
                    tick,
                    agent.turbine_id,
                    lateness_s * 1e3,
                )
        commands = agent.step(reading, p_dem_w, source)
        turbine.apply(commands)
        if not turbine.has_rotor_wind(tick + 1):
            late_winds += 1
            turbine.hold_rotor_wind(tick + 1)
        turbine.step(dt_s)
        steps += 1
        if lateness_s > dt_s:  # stalled: the turbine catches up on its held commands
            overruns += 1
            while time.monotonic() - (t0_s + (turbine.tick + 1) * dt_s) > dt_s:
                if not turbine.has_rotor_wind(turbine.tick + 1):
                    turbine.hold_rotor_wind(turbine.tick + 1)
                turbine.step(dt_s)
                skipped += 1
                if turbine.tick % every == 0:
                    bus.publish(hw.samples())
                    published += 1
                    samples_sent_at = turbine.tick  # not again at the loop's next readout
    return {
        "ticks": steps,
        "deadline_misses": misses,
        "missed_ticks": missed_ticks,
        "loop_latency_ms": latency_summary_ms(latencies_s),
        "messages_published": published,
        "late_rotor_winds": late_winds,
        "overruns": overruns,
        "ticks_caught_up": skipped,
        "max_lateness_ms": max_lateness_s * 1e3,
        "restarts": restarts,
        "demand_fallbacks": demand.fallbacks,
        "late_demands": demand.late,
        "demands_ahead_rejected": demand.ahead,
        "rotor_winds_ahead_rejected": hw.refused_ahead,
    }


def _closing(agent: TurbineAgent, loop):
    """The loop, then the agent's controller shut down however the loop ends."""

    def run_loop(stop):
        try:
            return loop(stop)
        finally:
            agent.close()

    return run_loop


def run(settings: TurbineAgentSettings, stop: threading.Event) -> int:
    turbine_id = settings.turbine_id

    def start(bus: Bus, scenario, farm_id: str) -> FarmServiceLoops:
        if settings.turbine_controller != "scenario":
            scenario = scenario.model_copy(
                update={
                    "turbine_controller": scenario.turbine_controller.model_copy(
                        update={"kind": settings.turbine_controller}
                    )
                }
            )
        agent = TurbineAgent(scenario, farm_id, turbine_id)
        bus.subscribe(RotorWind, protocol.RotorWind.key(farm_id, turbine_id))
        bus.subscribe(TurbineDemand, protocol.TurbineDemand.key(farm_id, turbine_id))
        plant_alive = bus.track_liveliness(protocol.alive_plant_key(farm_id))
        bus.declare_publishers(
            protocol.TurbineStatus.key(farm_id, turbine_id),
            protocol.TurbineSamples.key(farm_id, turbine_id),
            protocol.SensorReading.key(farm_id, turbine_id),
        )
        return FarmServiceLoops(
            token_key=protocol.alive_turbine_key(farm_id, turbine_id),  # after the subscribers
            lockstep=_closing(
                agent, lambda stop: _lockstep(agent, bus, settings, plant_alive, stop)
            ),
            realtime=_closing(agent, lambda stop: _realtime(agent, bus, settings, stop)),
            identity={"turbine_id": turbine_id},
        )

    return run_farm_service("turbine_agent", settings, stop, start)


def main(argv: Sequence[str] | None = None) -> int:
    return run_service(
        "turbine_agent",
        TurbineAgentSettings,
        run,
        argv,
        prog="python -m windfarm_apc_services.turbine_agent",
    )


if __name__ == "__main__":
    sys.exit(main())
