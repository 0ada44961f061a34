"""Hostile input on every key a service subscribes to, sent for real over Zenoh to the running
farm: each payload is dropped, counted under its reason and logged, and every loop goes on.

One real-time farm (plant, three agents, farm controller, TSO API, telemetry) on the test
router. A test session publishes, on each subscribed key, one payload of each hostile kind:
random bytes, cut-off JSON, JSON that is no message (an array, unknown fields), a wrong type,
NaN / Infinity / -Infinity as JSON tokens, 1e999 (a float overflow), a payload over the size
limit, a message claiming another farm, one claiming another turbine (keys that name one), and
a Zenoh DELETE. Then the farm must still run (states, statuses and clock ticks advance, a
setpoint through the API is applied), the API's live counters and every service's final
counts must show exactly what was sent to it, by reason, and each service's log must name
every reason it met.
"""

from __future__ import annotations

import json
import random
import re
import time
import uuid
from collections import Counter
from collections.abc import Callable

import httpx
import pytest
from conftest import stop_process

from tests.support.messages import example_messages
from windfarm_apc.base import protocol
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.protocol import (
    ClockTick,
    FarmState,
    Message,
    RotorWind,
    SensorReading,
    TurbineDemand,
    TurbineSamples,
    TurbineStatus,
    WindField,
)
from windfarm_apc.base.zenoh_config import free_tcp_port
from windfarm_apc_services.farm_controller.tso_link import TSO_MESSAGE_TYPES

pytestmark = pytest.mark.usefixtures("no_leftover_children")

TURBINES = ("T1", "T2", "T3")  # scenarios/study-realtime.yaml
TOKEN = "hostile-" + uuid.uuid4().hex
AUTH = {"Authorization": f"Bearer {TOKEN}"}
COMMON_FIELDS = {"farm_id", "tick", "time_s", "sent_wall_time_s"}

# The keys under attack: (message class, turbine id or None) -> the services subscribed to it.
TARGETS: dict[tuple[type[Message], str | None], tuple[str, ...]] = {
    (TurbineSamples, "T1"): ("plant", "telemetry"),
    (RotorWind, "T2"): ("agent-T2",),
    (SensorReading, "T2"): ("farm_controller",),  # FC (realtime): offline turbines
    (TurbineDemand, "T3"): ("agent-T3",),
    (TurbineStatus, "T1"): ("farm_controller", "telemetry"),
    **{(cls, None): ("farm_controller",) for cls in TSO_MESSAGE_TYPES},  # reference, TSO, frequency
    (ClockTick, None): ("farm_controller",),
    (FarmState, None): ("tso_api", "telemetry"),
    (WindField, None): ("telemetry",),
}
SERVICES = ("plant", "agent-T1", "agent-T2", "agent-T3", "farm_controller", "tso_api", "telemetry")


# ---------------------------------------------------------------------------- hostile payloads


def _example(cls: type[Message], farm_id: str, turbine_id: str | None) -> Message:
    return next(m for m in example_messages(farm_id, turbine_id or "T1") if type(m) is cls)


def _number_field(data: dict) -> str:
    """A float field of the message (a physical one where there is), to put NaN and co in."""
    floats = [k for k, v in data.items() if isinstance(v, float) and k not in COMMON_FIELDS]
    return floats[0] if floats else "time_s"


def _with_token(data: dict, field: str, token: str) -> bytes:
    return json.dumps({**data, field: "@@"}).replace('"@@"', token).encode()


def hostile_payloads(
    cls: type[Message], farm_id: str, turbine_id: str | None, rng: random.Random
) -> list[tuple[str, bytes | None, str]]:
    """``(kind, payload, reason the decoder must give)``; payload None is a Zenoh DELETE."""
    good_message = _example(cls, farm_id, turbine_id)
    good = protocol.encode(good_message)
    data = json.loads(good)
    field = _number_field(data)
    payloads = [
        ("random bytes", b"\xff" + bytes(rng.randrange(256) for _ in range(300)), "not_json"),
        ("cut-off JSON", good[: len(good) // 2], "not_json"),
        ("JSON array", b"[1, 2, 3]", "invalid"),
        ("unknown fields", json.dumps({"hello": "world", "tick": 1}).encode(), "invalid"),
        ("wrong type", json.dumps({**data, "tick": str(data["tick"])}).encode(), "invalid"),
        ("NaN token", _with_token(data, field, "NaN"), "invalid"),
        ("Infinity token", _with_token(data, field, "Infinity"), "invalid"),
        ("-Infinity token", _with_token(data, field, "-Infinity"), "invalid"),
        ("1e999", _with_token(data, field, "1e999"), "invalid"),
        ("over the size limit", good[:-1] + b" " * protocol.MAX_PAYLOAD_BYTES + b"}", "too_large"),
        (
            "another farm",
            protocol.encode(good_message.model_copy(update={"farm_id": "intruder"})),
            "wrong_farm",
        ),
        ("DELETE", None, "delete"),
    ]
    if turbine_id is not None:
        other = next(t for t in TURBINES if t != turbine_id)
        payloads.append(
            (
                "another turbine",
                protocol.encode(good_message.model_copy(update={"turbine_id": other})),
                "wrong_turbine",
            )
        )
    return payloads


def test_the_hostile_payloads_are_what_they_claim() -> None:
    """Each payload, given to a Decoder, is rejected for the reason the system test expects."""
    rng = random.Random(7)
    for cls, turbine_id in TARGETS:
        decoder = protocol.Decoder("farmx", log_interval_s=1e9)
        key = protocol.message_key(cls, "farmx", turbine_id)
        for kind, payload, reason in hostile_payloads(cls, "farmx", turbine_id, rng):
            if payload is None:
                continue  # a DELETE is the Bus's to count
            before = decoder.rejected[reason]
            assert decoder.decode(cls, key, payload) is None, (cls.__name__, kind)
            assert decoder.rejected[reason] == before + 1, (cls.__name__, kind, decoder.counts())
        assert (
            decoder.decode(cls, key, protocol.encode(_example(cls, "farmx", turbine_id)))
            is not None
        )


# ---------------------------------------------------------------------------- the farm


class Watch:
    """Latest tick seen per stream (farm state, each turbine's status, the clock)."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.ticks: dict[str, int] = {}
        self.last_state: FarmState | None = None

    def drain(self) -> None:
        for message in self.bus.receive_all():
            name = type(message).__name__
            if isinstance(message, TurbineStatus):
                name = f"status {message.turbine_id}"
            elif isinstance(message, FarmState):
                self.last_state = message
            self.ticks[name] = max(self.ticks.get(name, -1), message.tick)

    def wait(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            self.drain()
            if predicate():
                return
            assert time.monotonic() < deadline, (
                f"{what}: not within {timeout_s} s; ticks {self.ticks}"
            )
            time.sleep(0.05)


STREAMS = ("FarmState", "ClockTick", *(f"status {t}" for t in TURBINES))


def _metric_counts(text: str) -> dict[str, int]:
    pattern = r'^windfarm_apc_api_bus_payloads_total\{outcome="([a-z_]+)"\} ([0-9.e+]+)$'
    return {m.group(1): int(float(m.group(2))) for m in re.finditer(pattern, text, re.MULTILINE)}


def test_every_service_drops_counts_and_logs_hostile_input_and_keeps_its_loop(
    processes, router_endpoint, client_config, farm_id, tmp_path
) -> None:
    common = [
        "--zenoh-connect",
        router_endpoint,
        "--farm-id",
        farm_id,
        "--zenoh-connect-timeout-ms",
        "5000",
    ]
    farm = [*common, "--clock", "realtime"]
    port = free_tcp_port()
    # stdout and stderr (the log) of each to files (tests/support/processes.py)
    started = {"plant": processes.python_module("windfarm_apc_services.plant", *farm, name="plant")}
    for turbine_id in TURBINES:
        started[f"agent-{turbine_id}"] = processes.python_module(
            "windfarm_apc_services.turbine_agent",
            *farm,
            "--turbine-id",
            turbine_id,
            name=f"agent-{turbine_id}",
        )
    started["farm_controller"] = processes.python_module(
        "windfarm_apc_services.farm_controller", *farm, name="farm_controller"
    )
    started["tso_api"] = processes.python_module(
        "windfarm_apc_services.tso_api",
        *common,
        "--scenario",
        "study-realtime",
        "--api-port",
        str(port),
        "--ack-timeout-s",
        "3",
        env={"WINDFARM_APC_API_TOKEN": TOKEN},
        name="tso_api",
    )
    started["telemetry"] = processes.python_module(
        "windfarm_apc_services.telemetry",
        *common,
        "--viewer",
        "none",
        "--no-trace",
        name="telemetry",
    )
    for process in started.values():
        processes.reader(process).wait_for_event("ready", 30.0)

    rng = random.Random(2024)
    expected: dict[str, Counter[str]] = {name: Counter() for name in SERVICES}
    with (
        Bus(client_config(), farm_id) as tester,
        httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as http,
    ):
        for cls in (FarmState, ClockTick, TurbineStatus):
            tester.subscribe(cls)
        watch = Watch(tester)
        watch.wait(
            lambda: (
                all(watch.ticks.get(s, -1) >= 10 for s in STREAMS)
                and len(watch.last_state.live_turbines) == 3
            ),
            40.0,
            "the farm running",
        )
        # every subscriber has propagated: each key's publisher sees its subscribers
        publishers = {}
        for cls, turbine_id in TARGETS:
            key = protocol.message_key(cls, farm_id, turbine_id)
            publishers[key] = tester.publisher(key)
        deadline = time.monotonic() + 10.0
        while not all(p.matching_status.matching for p in publishers.values()):
            assert time.monotonic() < deadline, "a service's subscriber never propagated"
            time.sleep(0.02)
        api_before = _metric_counts(http.get("/metrics").text)
        before = dict(watch.ticks)

        for (cls, turbine_id), subscribers in TARGETS.items():
            key = protocol.message_key(cls, farm_id, turbine_id)
            for _kind, payload, reason in hostile_payloads(cls, farm_id, turbine_id, rng):
                if payload is None:
                    publishers[key].delete()
                else:
                    tester.put_raw(key, payload)
                for name in subscribers:
                    expected[name][reason] += 1

        # every loop goes on: 2 s more of farm states, clock ticks and each turbine's statuses
        watch.wait(
            lambda: all(watch.ticks.get(s, -1) >= before[s] + 20 for s in STREAMS),
            20.0,
            "the farm after the hostile input",
        )
        assert len(watch.last_state.live_turbines) == 3
        # valid messages are still accepted: a setpoint goes API -> farm controller -> FarmState
        answer = http.post("/v1/setpoints", json={"power_mw": 7.0}, headers=AUTH)
        assert answer.status_code == 200 and answer.json()["applied"] is True, answer.text
        view = http.get("/v1/farm").json()
        assert view["reference_source"] == "absolute" and view["tick"] > before["FarmState"]
        api_after = _metric_counts(http.get("/metrics").text)
    # the API's live counters: exactly the hostile farm states, by reason
    api_delta = {
        k: api_after.get(k, 0) - api_before.get(k, 0) for k in api_after if k != "accepted"
    }
    assert {k: v for k, v in api_delta.items() if v} == dict(expected["tso_api"])
    assert api_after["accepted"] > api_before["accepted"]

    codes = {name: stop_process(process) for name, process in started.items()}
    assert all(code == 0 for code in codes.values()), codes
    for name, process in started.items():
        reader = processes.reader(process)
        reader.join()
        events = [json.loads(line) for line in reader.lines if line.startswith("{")]
        if name == "tso_api":
            continue  # counted live above
        final = next(e for e in events if e["event"] in ("finished", "stopped"))
        counts = final["bus"] if name == "telemetry" else final["decoder"]
        rejected = {
            k: v for k, v in counts.items() if k not in ("accepted", "queue_overflows") and v
        }
        assert rejected == dict(expected[name]), name
        assert counts["accepted"] > 0, name
        log = processes.stderr(process)
        for reason in expected[name]:
            assert re.search(rf"dropped payload on windfarm/{farm_id}/\S+: {reason}\b", log), (
                name,
                reason,
            )
    assert not expected["agent-T1"]  # the control: nothing was sent to T1's keys
