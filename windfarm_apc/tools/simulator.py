"""The in-process simulator: plant, one turbine controller per turbine, and the farm controller.

A scenario becomes cores through the factories the networked services call too
(``windfarm_apc.base.factories`` and each service's ``factories`` module), so a lockstep run
through Zenoh runs exactly the same arithmetic.

Tick order (the lockstep contract, see README "Two clocks"), the study's one-sample loop: the
demand a turbine applies at tick k is computed from the statuses of tick k.

1. the plant's sensor readings of tick k are known (the plant stepped with tick k-1's commands);
2. farm phase: each turbine's status of tick k is its measured power and its saturation flag as
   its controller left it at tick k-1 (not saturated at tick 0); the farm controller steps on
   the reference at t_k and these statuses, giving the demands of tick k;
3. turbine phase: each turbine controller steps on its readings and its demand of tick k,
   giving its actuator commands of tick k;
4. the plant steps with the commands of tick k, giving the readings of tick k+1.

So ``P_gen[k+1]`` answers ``P_dem[k]`` (the torque law tracks in one sample), as the study's
deadbeat gain ``K_I = 1/(N dt)`` assumes.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from windfarm_apc.base import trace
from windfarm_apc.base.events import ScriptedEvents
from windfarm_apc.base.factories import (
    TurbineEstimation,
    build_turbine_controller,
    initial_demands_w,
    joining_turbine_controller,
    status_demand_and_mode,
    ticks_per_meter_sample,
    turbine_controller_params,
)
from windfarm_apc.base.lost_agents import (
    AGENT_TIMEOUT_S,
    LOST_AGENT_HOLD_S,
    LOST_AGENT_POLICY,
    LostAgents,
)
from windfarm_apc.base.metrics import summarise
from windfarm_apc.base.pcc import farm_meter
from windfarm_apc.base.scenario import Scenario
from windfarm_apc.base.turbine_controller import (
    ControllerStatus,
    PowerTrackingController,
    TurbineCommands,
    TurbineMeasurements,
)
from windfarm_apc_services.farm_controller.factories import build_farm_supervisor
from windfarm_apc_services.plant.factories import (
    build_plant,
    greedy_farm_power_now_w,
    sensor_reading,
)
from windfarm_apc_services.plant.farm import FarmSensors


def measurements(sensors: FarmSensors, i: int) -> TurbineMeasurements:
    return TurbineMeasurements(
        generator_speed_rad_s=float(sensors.generator_speed_rad_s[i]),
        pitch_deg=float(sensors.pitch_deg[i]),
    )


def turbine_trace_row(
    tick: int,
    time_s: float,
    turbine_id: str,
    sensors: FarmSensors,
    i: int,
    status: ControllerStatus,
    estimate: tuple[float, float] | None,
) -> tuple:
    """``estimate``: the (wind, available power) its agent's status of tick k carried (None:
    no status of tick k)."""
    return _turbine_row(
        tick,
        time_s,
        turbine_id,
        sensors,
        i,
        float(status.p_dem_w),
        bool(status.saturated),
        status.mode,
        estimate,
    )


def offline_turbine_trace_row(
    tick: int,
    time_s: float,
    turbine_id: str,
    sensors: FarmSensors,
    i: int,
    p_dem_w: float,
    estimate: tuple[float, float] | None,
) -> tuple:
    """The row of a turbine without an agent: mode ``offline``, the demand the farm sent it."""
    return _turbine_row(
        tick, time_s, turbine_id, sensors, i, float(p_dem_w), False, "offline", estimate
    )


def _turbine_row(
    tick: int,
    time_s: float,
    turbine_id: str,
    sensors: FarmSensors,
    i: int,
    p_dem_w: float,
    saturated: bool,
    mode: str,
    estimate: tuple[float, float] | None,
) -> tuple:
    wind_est_m_s, available_est_w = estimate if estimate is not None else (None, None)
    return trace.turbine_row(
        tick,
        time_s,
        turbine_id,
        p_dem_w=p_dem_w,
        p_gen_w=float(sensors.generator_power_w[i]),
        saturated=saturated,
        mode=mode,
        pitch_deg=float(sensors.pitch_deg[i]),
        rotor_speed_rad_s=float(sensors.rotor_speed_rad_s[i]),
        rotor_wind_speed_m_s=float(sensors.rotor_wind_speed_m_s[i]),
        generator_torque_n_m=float(sensors.generator_torque_n_m[i]),
        thrust_n=float(sensors.thrust_n[i]),
        available_power_w=float(sensors.available_power_w[i]),
        rotor_wind_speed_est_m_s=wind_est_m_s,
        available_power_est_w=available_est_w,
    )


# where the controllers' wind and available power come from (``run_in_process``)
AVAILABLE_POWER_SOURCES = ("estimated", "oracle")


@dataclass
class SimulationResult:
    scenario: Scenario
    trace: trace.pa.Table
    summary: dict


def run_in_process(
    scenario: Scenario,
    *,
    recorder=None,
    farm_controller=None,
    progress=None,
    available_power: str = "estimated",
    tamper_statuses=None,
) -> SimulationResult:
    """Run the scenario in this process; returns the trace and its summary.

    ``farm_controller``: a farm law other than the scenario's (an object with
    ``FarmController.step``'s signature and output), e.g. a peer's law in the control benchmark.

    ``recorder`` (e.g. a ``recording.ChunkedTraceWriter``) gets each tick's rows as soon as
    the tick is done (``recorder.add_tick(rows)``), so a crash keeps the ticks run so far;
    finishing it is the caller's job.

    ``progress(time_s, duration_s)`` (e.g. ``windfarm_apc.tools.progress.Progress.simulated``)
    is called after each tick with the simulated time done so far; the caller decides what to
    show and how often.

    ``available_power``: ``"estimated"`` (the farm as it runs, networked too: each agent's
    estimate, the farm controller's wake solve on them) or ``"oracle"``, a reference run for
    what estimating costs (``bench estimation-cost``): each status carries the plant's true
    rotor wind and available power, and the farm controller gets the plant's greedy farm power
    of the tick (``greedy_farm_power_now_w``) in place of its wake solve, sampled and lagged as
    that would be. Only here: no networked service can run an oracle. The trace's estimate
    columns record what the statuses carried (so the truth, in an oracle run).

    ``tamper_statuses(tick, statuses) -> statuses`` (None: none) stands between the agents and
    the farm controller, as a faulty or hostile agent would: what it returns is what the farm
    controller gets (the trust tests: a turbine that lies, falls silent or replays).
    """
    if available_power not in AVAILABLE_POWER_SOURCES:
        raise ValueError(
            f"available_power must be one of {', '.join(AVAILABLE_POWER_SOURCES)}, "
            f"got {available_power!r}"
        )
    oracle = available_power == "oracle"
    dt_s = scenario.plant.dt_s
    ids = scenario.turbine_ids
    wall_start = time.perf_counter()

    plant = build_plant(scenario)
    sensors = plant.sensors()
    controllers = [
        build_turbine_controller(
            scenario, float(sensors.generator_speed_rad_s[i]), float(sensors.pitch_deg[i])
        )
        for i in range(scenario.n_turbines)
    ]
    # the grid meter at the point of common coupling, sampled as the farm's flow can (it
    # learns the turbines' powers from their samples, every plant.pcc_meter_dt_s)
    pcc_meter = farm_meter(dt_s, ticks_per_meter_sample(scenario))
    farm = build_farm_supervisor(
        scenario,
        scenario.farm_id,
        farm=farm_controller,
        on_law_error="raise",  # in process, a failing law is an error that names it
        # the truth of the tick the farm steps (the plant is at that tick while it does)
        farm_available_w=(lambda tick: greedy_farm_power_now_w(plant)) if oracle else None,
    )
    events = ScriptedEvents(scenario)
    # the plant's handling of lost agents, on farm time (scripted faults only)
    lost_agents = None
    if events.any:
        lost_agents = LostAgents(
            scenario.n_turbines,
            LOST_AGENT_POLICY,
            timeout_s=AGENT_TIMEOUT_S,
            hold_s=LOST_AGENT_HOLD_S,
            controller_params=turbine_controller_params(scenario),
            start_s=0.0,
        )
    # each agent's estimate of its wind and available power, from its readings
    estimations = [TurbineEstimation(dt_s) for _ in ids]
    # before a turbine's first step its status carries the demand in force (tick 0's share)
    last_steps: list[ControllerStatus | None] = [None] * scenario.n_turbines
    in_force_w = initial_demands_w(scenario, farm.scenario_reference_w(0))

    rows = trace.TraceBuffer()
    # the commands a turbine holds before its agent's first one: its initial operating point
    pitch_cmd = sensors.pitch_deg.astype(float).copy()
    torque_cmd = sensors.generator_torque_n_m.astype(float).copy()
    for tick in range(scenario.n_ticks):
        time_s = tick * dt_s
        first_row = len(rows.rows)
        live = events.live(ids, tick)  # their liveliness tokens
        running = [not events.agent_lost(t, tick) for t in ids]  # heard and hearing
        for i, turbine_id in enumerate(ids):
            if events.agent_back(turbine_id, tick):  # a fresh agent joins the running farm
                _close_controller(controllers[i])
                controllers[i] = joining_turbine_controller(
                    scenario,
                    sensors.generator_speed_rad_s[i],
                    sensors.pitch_deg[i],
                    sensors.generator_torque_n_m[i],
                )
                last_steps[i] = None
                in_force_w[i] = float(sensors.generator_power_w[i])
                estimations[i].reset()
        # every agent estimates on every reading it gets (a lost one too: in lockstep its
        # process runs on; back, it starts again); the oracle run knows instead
        if oracle:
            estimates = [
                (float(sensors.rotor_wind_speed_m_s[i]), float(sensors.available_power_w[i]))
                for i in range(scenario.n_turbines)
            ]
        else:
            estimates = [
                estimations[i].update(
                    tick,
                    float(sensors.generator_speed_rad_s[i]),
                    float(sensors.pitch_deg[i]),
                    float(sensors.generator_torque_n_m[i]),
                )
                for i in range(scenario.n_turbines)
            ]
        for command in events.commands(tick):
            farm.tso.handle(command)
        if lost_agents is not None:  # the plant's readings: the farm's measure of offline ones
            for i in range(scenario.n_turbines):
                farm.take_reading(
                    sensor_reading(
                        scenario.farm_id,
                        tick,
                        time_s,
                        ids[i],
                        sensors,
                        i,
                        lost_agents.online[i],
                        validate=False,
                    )
                )
        metered = pcc_meter.measure(tick, sensors.generator_power_w)
        if metered is not None:
            farm.take_pcc(metered.measured_tick, metered.export_power_w)
        # farm phase: the statuses of tick k (measured power, saturation as latched) -> P_dem[k]
        got = {
            ids[i]: turbine_status(
                tick,
                time_s,
                ids[i],
                sensors,
                i,
                controllers[i],
                last_steps[i],
                in_force_w[i],
                estimates[i],
            )
            for i in range(scenario.n_turbines)
            if events.status_reaches_farm(ids[i], tick)
        }
        if tamper_statuses is not None:
            got = tamper_statuses(tick, got)
        step = farm.step(tick, got, live)
        # turbine phase: each controller applies its demand of tick k to the readings of tick k
        for i, controller in enumerate(controllers):
            if not running[i]:
                continue
            commands: TurbineCommands
            if isinstance(controller, PowerTrackingController):
                commands, status = controller.step(
                    measurements(sensors, i), step.demands_w[i], dt_s
                )
            else:  # ROSCO (windfarm_apc.base.rosco): the torque and the agent's own estimate
                commands, status = controller.step(
                    measurements(sensors, i),
                    step.demands_w[i],
                    dt_s,
                    generator_torque_n_m=float(sensors.generator_torque_n_m[i]),
                    p_available_w=estimates[i][1],
                    wind_speed_m_s=estimates[i][0],
                )
                if status.fallback:
                    raise RuntimeError(
                        f"ROSCO failed for {ids[i]} at tick {tick}: {status.message}"
                    )
            pitch_cmd[i] = commands.pitch_deg
            torque_cmd[i] = commands.generator_torque_n_m
            last_steps[i] = status
            if lost_agents is not None:
                lost_agents.command_arrived(i, True, time_s)
        if lost_agents is not None:
            lost_agents.step(time_s, dt_s, [t in live for t in ids], sensors, pitch_cmd, torque_cmd)
        applied_w = []  # the demand each turbine's controller used (the farm's, if offline)
        for i, turbine_id in enumerate(ids):
            # the estimate the trace records: the one its status of tick k carried, if it sent one
            recorded = estimates[i] if events.publishes_status(turbine_id, tick) else None
            if running[i]:
                rows.append(
                    turbine_trace_row(tick, time_s, turbine_id, sensors, i, last_steps[i], recorded)
                )
                applied_w.append(float(last_steps[i].p_dem_w))
            else:
                applied_w.append(step.state.turbines[i].p_dem_w)
                rows.append(
                    offline_turbine_trace_row(
                        tick, time_s, turbine_id, sensors, i, applied_w[-1], recorded
                    )
                )
        rows.append(
            farm_trace_row(
                tick, time_s, sensors, step.state, applied_w, greedy_farm_power_now_w(plant)
            )
        )
        if recorder is not None:
            recorder.add_tick(rows.rows[first_row:])
        sensors = plant.step(pitch_cmd, torque_cmd)
        if progress is not None:
            progress((tick + 1) * dt_s, scenario.duration_s)

    for controller in controllers:
        _close_controller(controller)
    wall_s = time.perf_counter() - wall_start
    table = rows.table()
    summary = summarise(table, scenario)
    summary["run"] = {
        "mode": "in-process",
        "available_power": available_power,
        "wall_time_s": wall_s,
        "real_time_factor": scenario.duration_s / wall_s if wall_s > 0 else None,
    }
    return SimulationResult(scenario=scenario, trace=table, summary=summary)


def _close_controller(controller) -> None:
    """ROSCO's final call and its library unloaded (the study's controller has nothing to)."""
    close = getattr(controller, "close", None)
    if close is not None:
        close()


@dataclass(frozen=True, slots=True)
class InProcessStatus:
    """A turbine's status in process: the fields of ``protocol.TurbineStatus`` the farm
    controller's core reads (a pydantic message per turbine and tick would cost a third of the
    run)."""

    tick: int
    time_s: float
    turbine_id: str
    p_gen_w: float
    saturated: bool
    mode: str
    p_dem_w: float
    available_power_w: float  # the agent's estimates (TurbineEstimation)
    rotor_wind_speed_m_s: float
    pitch_deg: float
    rotor_speed_rad_s: float


def turbine_status(
    tick: int,
    time_s: float,
    turbine_id: str,
    sensors: FarmSensors,
    i: int,
    controller: PowerTrackingController,
    last_step: ControllerStatus | None,
    in_force_w: float,
    estimate: tuple[float, float],
) -> InProcessStatus:
    """Turbine i's status of tick k, as its agent publishes it before the tick's step: the
    measured power, the saturation latch, the demand and mode of its last step (before any
    step: the demand in force), and its ``estimate`` (wind, available power) of tick k."""
    p_dem_w, mode, _ = status_demand_and_mode(controller, last_step, in_force_w)
    return InProcessStatus(
        tick=tick,
        time_s=time_s,
        turbine_id=turbine_id,
        p_gen_w=float(sensors.generator_power_w[i]),
        saturated=bool(controller.saturated),
        mode=mode,
        p_dem_w=p_dem_w,
        available_power_w=estimate[1],
        rotor_wind_speed_m_s=estimate[0],
        pitch_deg=float(sensors.pitch_deg[i]),
        rotor_speed_rad_s=float(sensors.rotor_speed_rad_s[i]),
    )


def farm_trace_row(
    tick: int,
    time_s: float,
    sensors: FarmSensors,
    state,
    p_dem_w: list[float],
    greedy_farm_power_w: float | None,
) -> tuple:
    """The farm row of tick k: the reference and the totals the farm controller acted on
    (``state``: the ``FarmState`` of tick k, its available power the farm controller's
    estimate; ``p_dem_w``: the demands the turbines applied), the plant's truths beside."""
    return trace.farm_row(
        tick,
        time_s,
        reference_w=state.reference_w,
        total_p_dem_w=math.fsum(p_dem_w),
        total_p_gen_w=state.total_power_w,
        total_available_power_w=math.fsum(sensors.available_power_w.tolist()),
        total_thrust_n=math.fsum(sensors.thrust_n.tolist()),
        error_w=state.error_w,
        integrator_w=state.integrator_w,
        n_saturated=state.n_saturated,
        available_power_est_w=state.available_power_w,
        greedy_farm_power_w=greedy_farm_power_w,
    )
