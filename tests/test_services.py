"""The three farm services as real processes over a real router on loopback: clean exit on
SIGINT/SIGTERM while they run, settings that fail at start, hostile payloads.

Every test uses its own farm id on the session's router and leaves no process behind.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from tests.support import Farm
from windfarm_apc.base import protocol
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.protocol import (
    ClockTick,
    FarmState,
    RotorWind,
    TurbineDemand,
    TurbineStatus,
)
from windfarm_apc.tools.launcher import LaunchPlan

pytestmark = pytest.mark.usefixtures("no_leftover_children")

PYTHON = sys.executable
TURBINES = ("T1", "T2", "T3")  # scenarios/study-realtime.yaml


def farm_args(endpoint: str, farm_id: str, clock: str, *extra: str) -> list[str]:
    return [
        "--zenoh-connect",
        endpoint,
        "--farm-id",
        farm_id,
        "--clock",
        clock,
        "--zenoh-connect-timeout-ms",
        "5000",
        *extra,
    ]


def start_farm(make_farm, endpoint: str, farm_id: str, clock: str, *extra: str) -> Farm:
    """Plant, three agents and the farm controller of study-realtime, from the launcher's plan;
    waits for each "ready"."""
    plan = LaunchPlan(
        scenario="study-realtime",
        clock=clock,
        connect=endpoint,
        turbine_ids=TURBINES,
        farm_id=farm_id,
        extra_args=("--zenoh-connect-timeout-ms", "5000", *extra),
    )
    farm = make_farm(plan)
    farm.start_all(timeout_s=15.0)
    return farm


def receive_until(bus: Bus, predicate, timeout_s: float = 10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        message = bus.receive(timeout_s=0.05)
        if message is not None and predicate(message):
            return message
    raise AssertionError("expected message not received")


# ---------------------------------------------------------------------------- shutdown


@pytest.mark.parametrize(
    ("clock", "signum"),
    [("realtime", signal.SIGINT), ("realtime", signal.SIGTERM), ("lockstep", signal.SIGTERM)],
    ids=["realtime-SIGINT", "realtime-SIGTERM", "lockstep-SIGTERM"],
)
def test_every_service_exits_0_within_5_s_of_a_signal_while_running(
    make_farm, router_endpoint, client_config, farm_id, clock, signum
) -> None:
    extra = ["--dt-s", "0.05"] if clock == "realtime" else ["--duration", "3000"]
    with Bus(client_config(), farm_id) as watcher:
        watcher.subscribe(FarmState)
        farm = start_farm(make_farm, router_endpoint, farm_id, clock, *extra)
        # The farm is running: states of more than a flow step (the plant hears the turbines'
        # samples once per flow step) come out of the whole loop.
        first = receive_until(watcher, lambda m: isinstance(m, FarmState))
        receive_until(watcher, lambda m: isinstance(m, FarmState) and m.tick >= first.tick + 25)
    signalled_s = time.monotonic()
    for child in farm.children.values():
        child.process.send_signal(signum)
    for name, child in farm.children.items():
        try:
            code = child.process.wait(max(0.1, signalled_s + 5.0 - time.monotonic()))
        except subprocess.TimeoutExpired:
            code = None
        assert code == 0, f"{name} exited with {code} (None: still running 5 s after the signal)"
    assert time.monotonic() - signalled_s < 5.0
    for name in farm.children:
        finished = farm.reader(name).wait_for_event("finished", 2.0)
        assert finished["decoder"]["accepted"] > 0, name
        assert signal.Signals(signum).name in farm.stderr(name), name


# ---------------------------------------------------------------------------- settings


WRONG_SETTINGS = [  # (module, args, env, the field the message must name)
    ("windfarm_apc_services.plant", ["--lockstep-timeout-s", "-1"], {}, "lockstep_timeout_s"),
    ("windfarm_apc_services.plant", ["--scenario", "no-such-scenario"], {}, "scenario"),
    (
        "windfarm_apc_services.plant",
        [],
        {"WINDFARM_APC_STOP_AFTER_TICKS": "zero"},
        "stop_after_ticks",
    ),
    ("windfarm_apc_services.turbine_agent", ["--turbine-id", "T9"], {}, "turbine_id"),
    ("windfarm_apc_services.turbine_agent", [], {}, "turbine_id"),  # required
    (
        "windfarm_apc_services.turbine_agent",
        ["--turbine-id", "T1"],
        {"WINDFARM_APC_CLOCK": "sometimes"},
        "clock",
    ),
    ("windfarm_apc_services.farm_controller", ["--dt-s", "0"], {}, "dt_s"),
    (
        "windfarm_apc_services.farm_controller",
        [],
        {"WINDFARM_APC_ZENOH_CONNECT": "nowhere"},
        "zenoh_connect",
    ),
    (
        "windfarm_apc_services.farm_controller",
        ["--duration", "0.01"],
        {},
        "duration",
    ),  # shorter than dt
]


def test_a_wrong_flag_or_env_value_fails_at_start_with_code_2_naming_the_field() -> None:
    import os

    runs = [  # started together: each is a Python start-up, nothing more
        subprocess.Popen(
            [PYTHON, "-m", module, *args],
            env={**os.environ, **env},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for module, args, env, _field in WRONG_SETTINGS
    ]
    for (module, args, env, field), process in zip(WRONG_SETTINGS, runs):
        _out, err = process.communicate(timeout=60)
        assert process.returncode == 2, (module, args, env, err)
        assert "invalid settings" in err and field in err, (module, args, env, err)


# ---------------------------------------------------------------------------- hostile payloads


def _winds(
    farm_id: str, tick: int, n: int, turbine_id: str = "T2", start_wall_clock_s=None
) -> RotorWind:
    """The flow's winds of ``n`` ticks from ``tick`` (a start message with a wall clock)."""
    start = (
        {}
        if start_wall_clock_s is None
        else dict(
            rotor_speed_rad_s=0.6,
            pitch_deg=0.8,
            generator_torque_n_m=6.9e4,
            start_wall_clock_s=start_wall_clock_s,
        )
    )
    return RotorWind(
        farm_id=farm_id,
        tick=tick,
        time_s=tick * 0.1,
        turbine_id=turbine_id,
        rotor_wind_speed_m_s=(7.0,) * n,
        **start,
    )


def test_an_agent_drops_and_counts_invalid_payloads_and_keeps_running(
    processes, router_endpoint, client_config, farm_id
) -> None:
    agent = processes.python_module(
        "windfarm_apc_services.turbine_agent",
        *farm_args(router_endpoint, farm_id, "realtime"),
        "--turbine-id",
        "T2",
    )
    processes.reader(agent).wait_for_event("ready", 15.0)
    key = protocol.RotorWind.key(farm_id, "T2")
    with Bus(client_config(), farm_id) as tester:
        tester.subscribe(TurbineStatus, protocol.TurbineStatus.key(farm_id, "T2"))
        publisher = tester.publisher(key)
        deadline = time.monotonic() + 5.0
        while not publisher.matching_status.matching:  # the agent's subscriber has propagated
            assert time.monotonic() < deadline
            time.sleep(0.01)
        # the flow's start: the turbine at tick 0, 20 ticks of wind, tick 0 now
        tester.publish(_winds(farm_id, 0, 21, start_wall_clock_s=time.time()))
        first = receive_until(tester, lambda m: m.tick >= 1)
        assert first.turbine_id == "T2" and first.p_gen_w > 0.0
        good = protocol.encode(_winds(farm_id, 21, 10))
        hostile = [
            b"\x00\xff not json",  # not_json
            good.replace(b'"tick":21', b'"tick":-2'),  # invalid: tick < 0
            good.replace(b"7.0,", b"NaN,", 1),  # NaN: not_json or invalid
            protocol.encode(_winds(farm_id, 21, 10, turbine_id="T1")),  # wrong_turbine
            b"{" + b" " * (protocol.MAX_PAYLOAD_BYTES + 10) + b"}",  # too_large
        ]
        for payload in hostile:
            tester.put_raw(key, payload)
        tester.publish(_winds(farm_id, 21, 10))
        # The demand key is subscribed too: a bad demand is dropped the same way.
        tester.put_raw(protocol.TurbineDemand.key(farm_id, "T2"), b'{"p_dem_w": -1}')
        later = receive_until(tester, lambda m: m.tick >= 25)  # still stepping its turbine
        tester.publish(
            TurbineDemand(
                farm_id=farm_id, tick=later.tick, time_s=later.time_s, turbine_id="T2", p_dem_w=2e6
            )
        )
        receive_until(tester, lambda m: m.tick >= later.tick + 2)
    agent.send_signal(signal.SIGINT)
    assert agent.wait(5.0) == 0
    finished = processes.reader(agent).wait_for_event("finished", 2.0)
    decoder = finished["decoder"]
    assert decoder["accepted"] == 3  # the start, the later winds and the demand
    assert decoder["not_json"] + decoder["invalid"] == 4
    assert decoder["not_json"] >= 1 and decoder["invalid"] >= 2
    assert decoder["wrong_turbine"] == 1
    assert decoder["too_large"] == 1
    assert finished["ticks"] >= 27
    # every tick but the one the demand came for stepped on the demand in force
    assert finished["deadline_misses"] == finished["ticks"] - 1
    assert "dropped payload on " + key in processes.stderr(agent)


def test_the_plant_keeps_stepping_through_hostile_samples(
    processes, router_endpoint, client_config, farm_id
) -> None:
    plant = processes.python_module(
        "windfarm_apc_services.plant",
        *farm_args(router_endpoint, farm_id, "realtime", "--dt-s", "0.05", "--startup-wait-s", "0"),
    )
    processes.reader(plant).wait_for_event("ready", 15.0)
    with Bus(client_config(), farm_id) as tester:
        tester.subscribe(ClockTick, protocol.ClockTick.key(farm_id))
        receive_until(tester, lambda m: True)
        key = protocol.TurbineSamples.key(farm_id, "T1")
        for payload in (b"garbage", json.dumps({"farm_id": farm_id, "tick": 1}).encode()):
            tester.put_raw(key, payload)
        before = receive_until(tester, lambda m: True).tick
        after = receive_until(tester, lambda m: m.tick >= before + 75).tick
    assert after >= before + 75
    plant.send_signal(signal.SIGTERM)
    assert plant.wait(5.0) == 0
    finished = processes.reader(plant).wait_for_event("finished", 2.0)
    assert finished["decoder"]["not_json"] == 1
    assert finished["decoder"]["invalid"] == 1
    # Nobody sent samples: each flow step went on with every turbine's wake state held
    steps = finished["flow_steps"]
    assert steps >= 2
    assert finished["late_samples"] == dict.fromkeys(TURBINES, steps)
