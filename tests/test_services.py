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
from windfarm_apc.base.protocol import ActuatorCommand, FarmState, SensorReading, TurbineDemand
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
        # The farm is running: states of several ticks come out of the whole loop.
        first = receive_until(watcher, lambda m: isinstance(m, FarmState))
        receive_until(watcher, lambda m: isinstance(m, FarmState) and m.tick >= first.tick + 5)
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


def _reading(farm_id: str, tick: int, turbine_id: str = "T2") -> SensorReading:
    return SensorReading(
        farm_id=farm_id,
        tick=tick,
        time_s=tick * 0.1,
        turbine_id=turbine_id,
        rotor_speed_rad_s=0.6,
        generator_speed_rad_s=30.0,
        pitch_deg=0.8,
        generator_torque_n_m=6.9e4,
        generator_power_w=2.07e6,
        thrust_n=4.5e5,
        online=True,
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
    key = protocol.SensorReading.key(farm_id, "T2")
    with Bus(client_config(), farm_id) as tester:
        tester.subscribe(ActuatorCommand, protocol.ActuatorCommand.key(farm_id, "T2"))
        publisher = tester.publisher(key)
        deadline = time.monotonic() + 5.0
        while not publisher.matching_status.matching:  # the agent's subscriber has propagated
            assert time.monotonic() < deadline
            time.sleep(0.01)
        tester.publish(_reading(farm_id, 1))
        first = receive_until(tester, lambda m: m.tick == 1)
        assert first.turbine_id == "T2" and first.generator_torque_n_m > 0.0
        good = protocol.encode(_reading(farm_id, 2))
        hostile = [
            b"\x00\xff not json",  # not_json
            good.replace(b'"tick":2', b'"tick":-2'),  # invalid: tick < 0
            good.replace(b'"pitch_deg":0.8', b'"pitch_deg":NaN'),  # NaN: not_json or invalid
            protocol.encode(_reading(farm_id, 2, turbine_id="T1")),  # wrong_turbine
            b"{" + b" " * (protocol.MAX_PAYLOAD_BYTES + 10) + b"}",  # too_large
        ]
        for payload in hostile:
            tester.put_raw(key, payload)
        tester.publish(_reading(farm_id, 3))
        later = receive_until(tester, lambda m: m.tick == 3)  # still serving
        assert later.turbine_id == "T2"
        # The demand key is subscribed too: a bad demand is dropped the same way.
        tester.put_raw(protocol.TurbineDemand.key(farm_id, "T2"), b'{"p_dem_w": -1}')
        tester.publish(
            TurbineDemand(farm_id=farm_id, tick=4, time_s=0.4, turbine_id="T2", p_dem_w=2e6)
        )
        tester.publish(_reading(farm_id, 4))
        receive_until(tester, lambda m: m.tick == 4)
    agent.send_signal(signal.SIGINT)
    assert agent.wait(5.0) == 0
    finished = processes.reader(agent).wait_for_event("finished", 2.0)
    decoder = finished["decoder"]
    assert decoder["accepted"] == 4  # readings 1, 3, 4 and the demand
    assert decoder["not_json"] + decoder["invalid"] == 4
    assert decoder["not_json"] >= 1 and decoder["invalid"] >= 2
    assert decoder["wrong_turbine"] == 1
    assert decoder["too_large"] == 1
    assert finished["ticks"] == 3
    assert finished["stale_demands"] == 2  # readings 1 and 3 used the feed-forward demand
    assert "dropped payload on " + key in processes.stderr(agent)


def test_the_plant_keeps_stepping_through_hostile_commands(
    processes, router_endpoint, client_config, farm_id
) -> None:
    plant = processes.python_module(
        "windfarm_apc_services.plant",
        *farm_args(router_endpoint, farm_id, "realtime", "--dt-s", "0.05", "--startup-wait-s", "0"),
    )
    processes.reader(plant).wait_for_event("ready", 15.0)
    with Bus(client_config(), farm_id) as tester:
        tester.subscribe(SensorReading, protocol.SensorReading.key(farm_id, "T1"))
        receive_until(tester, lambda m: True)
        key = protocol.ActuatorCommand.key(farm_id, "T1")
        for payload in (b"garbage", json.dumps({"farm_id": farm_id, "tick": 1}).encode()):
            tester.put_raw(key, payload)
        before = receive_until(tester, lambda m: True).tick
        after = receive_until(tester, lambda m: m.tick >= before + 5).tick
    assert after >= before + 5
    plant.send_signal(signal.SIGTERM)
    assert plant.wait(5.0) == 0
    finished = processes.reader(plant).wait_for_event("finished", 2.0)
    assert finished["decoder"]["not_json"] == 1
    assert finished["decoder"]["invalid"] == 1
    # Nobody answered: every tick is a deadline miss of every turbine, and none is waited for.
    misses = finished["deadline_misses"]["per_turbine"]
    assert set(misses) == set(TURBINES)
    assert all(count == finished["ticks"] for count in misses.values())
    # ... and the summary lists them, tick by tick, up to its cap
    from windfarm_apc_services.plant.node import MISSED_TICKS_REPORTED

    listed = [tick for tick, _lateness_ms in finished["missed_ticks"]]
    assert listed == list(range(min(finished["ticks"], MISSED_TICKS_REPORTED)))
