"""The turbine agent service: one turbine's power-tracking controller over Zenoh.

``python -m windfarm_apc_services.turbine_agent --turbine-id T1 --scenario NAME --clock lockstep|realtime``.
Tick k, the study's one-sample loop (``windfarm_apc.tools.simulator``): on its turbine's
``SensorReading`` k the agent publishes its ``TurbineStatus`` k (to the farm controller: the
reading's generator power and available power, the controller's saturation latch as its step
of tick k-1 left it, and that step's demand and mode); the farm controller answers with the
``TurbineDemand`` of tick k, and the agent steps ``PowerTrackingController`` on reading k and
that demand and publishes the ``ActuatorCommand`` k (to the plant). The controller is built, as
in ``run_in_process``, from the first reading it gets (at start the plant's initial sensors), so
it starts bumplessly at the plant's operating point.

- **lockstep**: tick k waits for reading k, publishes status k, waits for demand k, then steps
  and publishes commands k; a missing input names the plant or the farm controller and the
  agent exits 1. The plant's closing reading (tick n_ticks, after the last step) is answered
  with a closing status (the controller as the run left it, for the recorder's last row); then
  the agent waits for the plant to leave and exits 0.
- **realtime**: a turbine is never without commands: on reading k the agent publishes status k,
  steps at once with the demand in force (the last one received, usually tick k-1's) and
  publishes commands k. When the demand of tick k arrives before reading k+1, it re-steps tick
  k from the controller state it had before that tick's first step (``snapshot`` / ``restore``)
  and re-issues commands k; the plant applies the newest it holds at its deadline. A tick that
  never got its own demand is counted as stale. Readings queued behind a newer one are skipped
  (counted). A reading whose tick is before the last one means the plant restarted: the
  controller is rebuilt from it.

Faults (realtime):

- **The demand in force** (``windfarm_apc_services.turbine_agent.demand.DemandInForce``): before the first
  demand a bumpless one (the feed-forward share at tick 0, otherwise the turbine's present
  power); the farm controller's, held for ``--demand-hold-s`` when it falls silent, then
  ``--demand-fallback`` (``last``, ``cap`` at ``--demand-cap-w``, or ``greedy``; never above the
  last limit received, the turbine's share of the farm's reference) until a demand
  arrives; late demands ignored. ``TurbineStatus.demand_source`` says which the last step used.
- **Joining**: the controller of an agent joining a running farm (restarted, or back from a
  partition) starts from the reading (speed, pitch and torque). A gap of more than
  ``--rejoin-gap-s`` in the readings (the link was down) restarts it the same way, and, if no
  demand came since the gap, resets the demand in force (a bumpless one again).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Sequence
from typing import Literal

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
)
from windfarm_apc.base.protocol import ActuatorCommand, SensorReading, TurbineDemand, TurbineStatus
from windfarm_apc.base.runtime import (
    FarmNodeSettings,
    FarmServiceLoops,
    LockstepWait,
    run_farm_service,
    run_service,
)
from windfarm_apc.base.scenario import load_scenario
from windfarm_apc.base.settings import TurbineId
from windfarm_apc.base.turbine_controller import PowerTrackingController, TurbineMeasurements
from windfarm_apc_services.turbine_agent.demand import DemandInForce

logger = logging.getLogger("turbine_agent")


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
    rejoin_gap_s: float = Field(
        1.0,
        gt=0.0,
        allow_inf_nan=False,
        description="realtime: a gap this long between readings (a cut link) restarts the "
        "controller bumplessly from the next reading",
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
    commands); ``restep(demand)`` redoes the tick's step from the state before it.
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
        self._before_step = None  # (reading, controller snapshot) of this tick's first step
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
        self._before_step = None
        self.estimation.reset()

    def _ensure_controller(self, reading: SensorReading) -> PowerTrackingController:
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

    def _common(self, reading: SensorReading) -> dict:
        return {
            "farm_id": self.farm_id,
            "tick": reading.tick,
            "time_s": reading.time_s,
            "turbine_id": self.turbine_id,
        }

    def status(
        self, reading: SensorReading, p_dem_in_force_w: float, demand_source: str | None = None
    ) -> TurbineStatus:
        """The status of the reading's tick, before the tick's step: the measured power, the
        saturation latch, the demand and mode of the last step (before any step: the demand in
        force), so the farm controller steps on the statuses of the tick it computes for."""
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
        )

    def step(
        self, reading: SensorReading, p_dem_w: float, demand_source: str | None = None
    ) -> ActuatorCommand:
        """The first step of the reading's tick (its state kept for ``restep``)."""
        controller = self._ensure_controller(reading)
        self._before_step = (reading, controller.snapshot())
        return self._step(reading, p_dem_w, demand_source)

    @property
    def stepped_reading(self) -> SensorReading | None:
        """The reading of the last tick stepped."""
        return self._before_step[0] if self._before_step is not None else None

    def restep(self, p_dem_w: float, demand_source: str | None = None) -> ActuatorCommand:
        """Redo the last tick's step with another demand, from the state before it."""
        reading, state = self._before_step
        self.controller.restore(state)
        return self._step(reading, p_dem_w, demand_source)

    def _step(
        self, reading: SensorReading, p_dem_w: float, demand_source: str | None
    ) -> ActuatorCommand:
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
                self._before_step = (reading, self.controller.snapshot())
                commands, status = self.controller.step(measured, p_dem_w, self.dt_s)
        self._last_step = (status, demand_source)
        return ActuatorCommand(
            **self._common(reading),
            pitch_deg=float(commands.pitch_deg),
            generator_torque_n_m=float(commands.generator_torque_n_m),
        )


def _lockstep(agent: TurbineAgent, bus: Bus, settings, plant_alive, stop) -> dict:
    """Per tick k: reading k -> status k -> demand k -> commands k. After the last tick the
    plant's closing reading (tick n_ticks) is answered with a closing status: the controller as
    the run left it, which the recorder needs for the last tick's row."""
    n_ticks = agent.scenario.n_ticks
    events = ScriptedEvents(agent.scenario, agent.farm_id)
    wait = LockstepWait(bus, stop, settings.lockstep_timeout_s, plant_alive)
    readings: dict[int, SensorReading] = {}
    demands: dict[int, TurbineDemand] = {}
    last: list = []  # the outputs someone may still be waiting for, re-sent while we wait

    def take(message) -> None:
        if isinstance(message, SensorReading):
            readings.setdefault(message.tick, message)
        elif isinstance(message, TurbineDemand):
            demands.setdefault(message.tick, message)

    def resend() -> None:
        for message in last:
            bus.publish(message)

    def wait_for(tick: int, inbox: dict, who: str, wait_s: float):
        for old in [k for k in inbox if k < tick]:  # copies of ticks already done
            del inbox[old]
        if not wait.until(
            lambda: tick in inbox,
            take,
            what=f"waiting for the inputs of tick {tick}",
            missing=lambda: [who],
            resend=resend,
            tick=tick,
            wait_s=wait_s,
        ):
            return None
        return inbox.pop(tick)

    for tick in range(n_ticks + 1):
        # Tick 0 also covers the plant's and the farm controller's waits for everyone at start.
        wait_s = 2 * settings.lockstep_timeout_s if tick == 0 else settings.lockstep_timeout_s
        reading = wait_for(tick, readings, "plant", wait_s)
        if reading is None:
            return {"interrupted": True, "ticks": tick}
        if events.agent_lost(agent.turbine_id, tick):  # a scripted fault: this agent is gone
            last = []
            if events.publishes_status(agent.turbine_id, tick):  # its last words, for the record
                bus.publish(agent.status(reading, agent.initial_demand_w(), "initial"))
            continue
        in_force_w = agent.initial_demand_w()
        if events.agent_back(agent.turbine_id, tick):  # a fresh agent joins the running farm
            agent.reset()
            in_force_w = reading.generator_power_w
        last = [bus.publish(agent.status(reading, in_force_w, "initial"))]
        if tick == n_ticks:
            break  # the closing status: nothing left to step
        demand = wait_for(tick, demands, "farm controller", wait_s)
        if demand is None:
            return {"interrupted": True, "ticks": tick}
        last = [bus.publish(agent.step(reading, demand.p_dem_w, "farm"))]
    # Done: stay until the plant has what it needs and leaves (re-sending if it still waits).
    wait.linger(lambda message: None, resend)
    return {"ticks": n_ticks}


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
    """On reading k: status k at once, then commands k with the demand in force (a turbine is
    never without commands); the farm's demand of tick k, arriving before reading k+1, re-steps
    tick k from the state before its first step and re-issues commands k."""
    demand = demand_in_force(settings, agent, time.monotonic())
    last_tick = None
    last_reading_s = None
    answered = True  # the last tick stepped has had its own demand from the farm
    stale = skipped = restarts = rejoins = steps = resteps = 0
    while not stop.is_set():
        first = bus.receive(timeout_s=DEFAULT_POLL_S)
        if first is None:
            continue
        reading = None
        new_demand = False
        for message in [first, *bus.receive_all()]:
            if isinstance(message, TurbineDemand):
                taken = demand.take(
                    message.tick, message.p_dem_w, time.monotonic(), last_tick, message.limit_w
                )
                _log_demand_events(demand)
                new_demand = taken or new_demand
            elif isinstance(message, SensorReading):
                if reading is not None:
                    skipped += 1
                reading = message
        if reading is None or (last_tick is not None and reading.tick == last_tick):
            # no new tick (a copy of the reading at most): the demand of the tick stepped?
            if new_demand and not answered and last_tick is not None and demand.tick == last_tick:
                stepped = agent.stepped_reading
                p_dem_w, source = demand.for_reading(
                    stepped.tick, stepped.generator_power_w, time.monotonic()
                )
                _log_demand_events(demand)
                bus.publish(agent.restep(p_dem_w, source))
                answered = True
                resteps += 1
            continue
        now_s = time.monotonic()
        if not answered:
            stale += 1  # the tick just over ran on a held or fallback demand
        if last_tick is not None and reading.tick < last_tick:
            logger.warning(
                "tick went back from %d to %d: the plant restarted", last_tick, reading.tick
            )
            agent.reset()
            demand.forget_tick()
            restarts += 1
        elif last_reading_s is not None and now_s - last_reading_s > settings.rejoin_gap_s:
            logger.warning(
                "no reading for %.2f s (ticks %d -> %d): rejoining from the present "
                "operating point",
                now_s - last_reading_s,
                last_tick,
                reading.tick,
            )
            agent.reset()
            if demand.tick < reading.tick - 1:  # no demand since the gap: hold the present power
                demand.reset(now_s)
            rejoins += 1
        last_reading_s = now_s
        p_dem_w, source = demand.for_reading(
            reading.tick, reading.generator_power_w, time.monotonic()
        )
        _log_demand_events(demand)
        bus.publish(agent.status(reading, p_dem_w, source))  # the farm controller's input first
        bus.publish(agent.step(reading, p_dem_w, source))
        answered = source == "farm"  # a demand of this very tick already in (e.g. re-sent)
        last_tick = reading.tick
        steps += 1
    if not answered:
        stale += 1
    return {
        "ticks": steps,
        "stale_demands": stale,
        "resteps": resteps,
        "skipped_readings": skipped,
        "plant_restarts": restarts,
        "rejoins": rejoins,
        "demand_fallbacks": demand.fallbacks,
        "late_demands": demand.late,
        "demands_ahead_rejected": demand.ahead,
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
        bus.subscribe(SensorReading, protocol.SensorReading.key(farm_id, turbine_id))
        bus.subscribe(TurbineDemand, protocol.TurbineDemand.key(farm_id, turbine_id))
        plant_alive = bus.track_liveliness(protocol.alive_plant_key(farm_id))
        bus.declare_publishers(
            protocol.ActuatorCommand.key(farm_id, turbine_id),
            protocol.TurbineStatus.key(farm_id, turbine_id),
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
