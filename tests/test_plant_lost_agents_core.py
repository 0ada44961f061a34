"""Unit tests of the plant's lost-agent core (``windfarm_apc.base.lost_agents``), time passed in.

Detection (a token gone vs an agent silent), the hold before the policy, the way back online,
and the ``hold`` / ``stop`` policies driving a real ``PowerTrackingController`` against the
real plant model (the study farm of ``study-realtime``).
"""

from __future__ import annotations

import numpy as np
import pytest

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.factories import build_turbine_controller, turbine_controller_params
from windfarm_apc.base.lost_agents import LostAgentEvent, LostAgents
from windfarm_apc.base.scenario import load_scenario
from windfarm_apc.base.turbine_controller import PowerTrackingController
from windfarm_apc.tools.simulator import measurements
from windfarm_apc_services.plant.factories import build_plant

START_S = 500.0  # any monotonic clock
TIMEOUT_S = 1.0
HOLD_S = 5.0
ALIVE = [True, True, True]
T1_GONE = [False, True, True]


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("study-realtime")


def lost_agents(scenario, policy: str = "hold", **overrides) -> LostAgents:
    options = dict(
        timeout_s=TIMEOUT_S,
        hold_s=HOLD_S,
        controller_params=turbine_controller_params(scenario),
        start_s=START_S,
    )
    return LostAgents(scenario.n_turbines, policy, **{**options, **overrides})


class Farm:
    """The real plant with an agent's controller per turbine, asking ``p_dem_w`` each; the
    lost-agent core steps on the commands before the plant applies them, as in the node."""

    def __init__(self, scenario, lost: LostAgents, p_dem_w: float) -> None:
        self.plant = build_plant(scenario)
        self.dt_s = scenario.plant.dt_s
        self.sensors = self.plant.sensors()
        self.agents = [
            build_turbine_controller(
                scenario, self.sensors.generator_speed_rad_s[i], self.sensors.pitch_deg[i]
            )
            for i in range(scenario.n_turbines)
        ]
        self.lost = lost
        self.p_dem_w = p_dem_w
        self.k = 0  # ticks since the start
        self.now_s = START_S
        self.pitch = np.array(self.sensors.pitch_deg, dtype=float)
        self.torque = np.array(self.sensors.generator_torque_n_m, dtype=float)

    def tick(self, alive=ALIVE, commanding=(True, True, True)) -> None:
        """One tick: the agents that command send theirs, the core steps, the plant steps."""
        self.k += 1
        self.now_s = START_S + self.k * self.dt_s
        for i, agent in enumerate(self.agents):
            if commanding[i]:
                commands, _ = agent.step(measurements(self.sensors, i), self.p_dem_w, self.dt_s)
                self.pitch[i] = commands.pitch_deg
                self.torque[i] = commands.generator_torque_n_m
                self.lost.command_arrived(i, alive[i], self.now_s)
        self.lost.step(self.now_s, self.dt_s, alive, self.sensors, self.pitch, self.torque)
        self.sensors = self.plant.step(self.pitch, self.torque)

    def run(self, seconds: float, **kwargs) -> list[tuple[float, float, float]]:
        """(pitch, torque, power) of T1 after each tick of ``seconds``."""
        trace = []
        for _ in range(round(seconds / self.dt_s)):
            self.tick(**kwargs)
            trace.append(
                (
                    float(self.pitch[0]),
                    float(self.torque[0]),
                    float(self.sensors.generator_power_w[0]),
                )
            )
        return trace


# ---------------------------------------------------------------------------- detection


def test_a_lost_token_takes_a_turbine_offline_at_once(scenario) -> None:
    lost = lost_agents(scenario)
    sensors = build_plant(scenario).sensors()
    pitch, torque = np.full(3, 2.0), np.full(3, 5e4)
    lost.step(START_S + 0.1, 0.1, ALIVE, sensors, pitch, torque)
    assert lost.online == [True] * 3 and lost.pop_events() == []
    lost.command_arrived(0, True, START_S + 0.15)  # a command just now does not keep it online
    lost.step(START_S + 0.2, 0.1, T1_GONE, sensors, pitch, torque)
    assert lost.online == [False, True, True] and lost.went_offline == [1, 0, 0]
    assert lost.pop_events() == [LostAgentEvent("offline", 0, START_S + 0.2, token_lost=True)]
    assert lost.modes == ["holding", "online", "online"]
    lost.step(START_S + 0.3, 0.1, T1_GONE, sensors, pitch, torque)
    assert lost.went_offline == [1, 0, 0] and lost.pop_events() == []  # counted once


def test_a_silent_agent_goes_offline_after_the_timeout_and_the_start_counts_as_a_command(
    scenario,
) -> None:
    lost = lost_agents(scenario)
    sensors = build_plant(scenario).sensors()
    pitch, torque = np.full(3, 2.0), np.full(3, 5e4)
    lost.command_arrived(1, True, START_S + 0.5)
    lost.command_arrived(2, True, START_S + 0.9)
    # no command from T1 since the start: exactly the timeout is not yet silence
    lost.step(START_S + TIMEOUT_S, 0.1, ALIVE, sensors, pitch, torque)
    assert lost.online == [True] * 3
    lost.step(START_S + TIMEOUT_S + 0.01, 0.1, ALIVE, sensors, pitch, torque)
    assert lost.online == [False, True, True]
    assert lost.pop_events() == [
        LostAgentEvent("offline", 0, START_S + TIMEOUT_S + 0.01, token_lost=False)
    ]
    lost.step(START_S + 1.6, 0.1, ALIVE, sensors, pitch, torque)  # T2 silent since 0.5 s
    assert lost.online == [False, False, True] and lost.went_offline == [1, 1, 0]


def test_the_turbine_comes_back_online_on_its_agents_first_command_with_a_live_token(
    scenario,
) -> None:
    lost = lost_agents(scenario, "stop", hold_s=0.0)
    sensors = build_plant(scenario).sensors()
    pitch = np.array(sensors.pitch_deg, dtype=float)
    torque = np.array(sensors.generator_torque_n_m, dtype=float)
    lost.step(START_S + 0.1, 0.1, T1_GONE, sensors, pitch, torque)
    assert lost.modes[0] == "local"  # no hold: the policy at once
    first_local = lost.local[0]
    lost.pop_events()
    lost.command_arrived(0, False, START_S + 0.2)  # a command, but no token: still offline
    assert lost.online[0] is False and lost.modes[0] == "local" and lost.pop_events() == []
    lost.command_arrived(0, True, START_S + 0.3)
    assert lost.online == [True] * 3 and lost.modes == ["online"] * 3
    assert lost.local[0] is None  # the local controller is dropped
    assert lost.pop_events() == [LostAgentEvent("online", 0, START_S + 0.3)]
    # online: the agent's commands are applied as they are
    pitch[0], torque[0] = 3.0, 6e4
    lost.step(START_S + 0.4, 0.1, ALIVE, sensors, pitch, torque)
    assert (pitch[0], torque[0]) == (3.0, 6e4)
    # lost again: counted again, and a new local controller starts from the turbine as it is
    lost.step(START_S + 0.5, 0.1, T1_GONE, sensors, pitch, torque)
    assert lost.went_offline == [2, 0, 0]
    assert isinstance(lost.local[0], PowerTrackingController) and lost.local[0] is not first_local
    assert [e.kind for e in lost.pop_events()] == ["offline", "local"]


def test_bad_arguments_name_the_field(scenario) -> None:
    with pytest.raises(ValueError, match="'hold', 'stop'"):
        lost_agents(scenario, "coast")
    with pytest.raises(ValueError, match="timeout_s"):
        lost_agents(scenario, timeout_s=0.0)
    with pytest.raises(ValueError, match="hold_s"):
        lost_agents(scenario, hold_s=-1.0)
    lost = lost_agents(scenario)
    with pytest.raises(ValueError, match="agent_alive"):
        lost.step(
            START_S, 0.1, [True, True], build_plant(scenario).sensors(), np.zeros(3), np.zeros(3)
        )


# ---------------------------------------------------------------------------- policies


@pytest.mark.parametrize("policy", ["hold", "stop"])
def test_an_offline_turbine_holds_its_commands_for_the_hold_time_then_its_policy(
    scenario, policy
) -> None:
    hold_s = 5.05  # between two ticks: no rounding of the clock decides
    farm = Farm(scenario, lost_agents(scenario, policy, hold_s=hold_s), p_dem_w=3e6)
    farm.run(40.0)  # every agent tracking 3 MW
    assert farm.lost.online == [True] * 3 and farm.lost.pop_events() == []
    held = (float(farm.pitch[0]), float(farm.torque[0]))
    lost_s = farm.now_s + farm.dt_s
    within = farm.run(5.1, alive=T1_GONE, commanding=(False, True, True))  # offline 0 .. 5.0 s
    assert [(p, q) for p, q, _ in within] == [held] * len(within)  # its last commands
    assert farm.lost.online == [False, True, True]
    assert farm.lost.modes[0] == "holding"
    events = farm.lost.pop_events()
    assert events == [LostAgentEvent("offline", 0, pytest.approx(lost_s), token_lost=True)]
    farm.tick(alive=T1_GONE, commanding=(False, True, True))  # the hold time is over
    # whatever the policy, never open loop beyond the hold time: the local controller's turn
    assert farm.lost.modes[0] == "local"
    (event,) = farm.lost.pop_events()
    assert (event.kind, event.turbine) == ("local", 0)
    assert event.time_s - lost_s == pytest.approx(5.1)
    # the other turbines are never touched
    assert farm.lost.online[1:] == [True, True] and farm.lost.went_offline == [1, 0, 0]


def test_stop_derates_to_zero_power_at_the_turbines_rate_limits(scenario) -> None:
    params = turbine_controller_params(scenario)
    farm = Farm(scenario, lost_agents(scenario, "stop", hold_s=1.0), p_dem_w=3e6)
    farm.run(40.0)
    p_before = float(farm.sensors.generator_power_w[0])
    assert p_before == pytest.approx(3e6, rel=0.05)
    held = (float(farm.pitch[0]), float(farm.torque[0]))
    trace = farm.run(40.0, alive=T1_GONE, commanding=(False, True, True))
    pitch = np.array([held[0]] + [p for p, _, _ in trace])
    torque = np.array([held[1]] + [q for _, q, _ in trace])
    power = np.array([w for _, _, w in trace])
    dt_s = farm.dt_s
    # bumpless from the held commands, and never faster than the rate limits
    assert np.max(np.abs(np.diff(torque))) <= params.max_torque_rate_n_m_s * dt_s * (1 + 1e-9)
    assert np.max(np.abs(np.diff(pitch))) <= params.max_pitch_rate_deg_s * dt_s * (1 + 1e-9)
    # at the torque rate limit the torque alone needs this long to reach zero: no faster stop
    torque_limited_s = held[1] / params.max_torque_rate_n_m_s
    assert power[round(0.5 * torque_limited_s / dt_s)] > 0.2 * p_before
    assert power[-1] < 0.05 * p_before  # down to (about) zero
    assert np.all(power[-50:] < 0.05 * p_before)  # and staying there
    assert farm.lost.online[0] is False


def test_hold_keeps_the_power_made_when_lost_never_more(scenario) -> None:
    """A derated turbine whose agent is lost stays derated (the farm's limit held when it was
    lost), in closed loop: not at the greedy power the wind would give."""
    farm = Farm(scenario, lost_agents(scenario, "hold", hold_s=1.0), p_dem_w=2e6)
    farm.run(40.0)  # T1 (upstream) derated to 2 MW
    available_w = float(farm.sensors.available_power_w[0])
    assert available_w > 4e6
    p_lost_w = float(farm.sensors.generator_power_w[0])
    assert p_lost_w == pytest.approx(2e6, rel=0.05)
    trace = farm.run(60.0, alive=T1_GONE, commanding=(False, True, True))
    assert farm.lost.modes[0] == "local"
    assert farm.lost.power_when_lost_w[0] == pytest.approx(p_lost_w, rel=0.01)
    power = np.array([w for _, _, w in trace])
    assert np.mean(power[-100:]) == pytest.approx(p_lost_w, rel=0.03)  # the last 10 s
    # never more than it made when lost (a tracking ripple of the turbine's tolerance aside)
    assert np.max(power) <= p_lost_w + 0.005 * dtu10mw.RATED_POWER_W
