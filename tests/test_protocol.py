"""The message protocol: key layout, strict models, exact JSON round trip, hostile payloads."""

from __future__ import annotations

import json
import logging
import math
import re
import struct
from pathlib import Path

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from tests.support.messages import example_messages
from windfarm_apc.base import protocol
from windfarm_apc.base.protocol import (
    MESSAGE_TYPES,
    ClockTick,
    Decoder,
    ReferenceCommand,
    RotorWind,
    SensorReading,
    TurbineDemand,
)

FARM = "farm1"
REPO_ROOT = Path(__file__).resolve().parents[1]


def test_every_message_type_has_a_sample() -> None:
    assert [type(m) for m in example_messages(FARM)] == list(MESSAGE_TYPES)


# ---------------------------------------------------------------------------- keys


def test_key_layout() -> None:
    assert protocol.SensorReading.key(FARM, "T1") == "windfarm/farm1/plant/turbine/T1/sensors"
    assert protocol.SensorReading.key_all(FARM) == "windfarm/farm1/plant/turbine/*/sensors"
    assert protocol.RotorWind.key(FARM, "T2") == "windfarm/farm1/plant/turbine/T2/rotor_wind"
    assert protocol.TurbineSamples.key(FARM, "T2") == "windfarm/farm1/telemetry/turbine/T2/samples"
    assert protocol.TurbineStatus.key(FARM, "T3") == "windfarm/farm1/turbine/T3/status"
    assert protocol.TurbineStatus.key_all(FARM) == "windfarm/farm1/turbine/*/status"
    assert protocol.TurbineDemand.key(FARM, "T3") == "windfarm/farm1/turbine/T3/demand"
    assert protocol.TurbineDemand.key_all(FARM) == "windfarm/farm1/turbine/*/demand"
    assert protocol.ReferenceCommand.key(FARM) == "windfarm/farm1/reference"
    assert protocol.FarmState.key(FARM) == "windfarm/farm1/farm/state"
    assert protocol.ClockTick.key(FARM) == "windfarm/farm1/clock"
    assert protocol.alive_turbine_key(FARM, "T1") == "windfarm/farm1/alive/turbine/T1"
    assert protocol.alive_turbine_key_all(FARM) == "windfarm/farm1/alive/turbine/*"
    assert protocol.alive_farm_controller_key(FARM) == "windfarm/farm1/alive/farm_controller"
    assert protocol.alive_plant_key(FARM) == "windfarm/farm1/alive/plant"
    assert protocol.alive_key_all(FARM) == "windfarm/farm1/alive/**"
    assert protocol.farm_key_all(FARM) == "windfarm/farm1/**"


@pytest.mark.parametrize("message", example_messages(FARM), ids=lambda m: type(m).__name__)
def test_key_of_message_is_a_valid_key_matched_by_its_subscription(message) -> None:
    key = protocol.key_of(message)
    cls = type(message)
    assert not key.startswith("/")
    assert zenoh.KeyExpr(key)  # a canonical Zenoh key expression
    assert zenoh.KeyExpr(protocol.subscription_key(cls, FARM)).includes(key)
    assert zenoh.KeyExpr(protocol.farm_key_all(FARM)).includes(key)
    assert not zenoh.KeyExpr(protocol.farm_key_all("farm2")).intersects(key)
    fields = protocol.parse_key(cls, key)
    assert fields == (FARM, getattr(message, "turbine_id", None))
    # a key of every other message type is not a key of this one
    for other in MESSAGE_TYPES:
        if other is not cls:
            assert protocol.parse_key(other, key) is None


def test_subscription_keys_of_different_types_do_not_overlap() -> None:
    for cls in MESSAGE_TYPES:
        for other in MESSAGE_TYPES:
            if other is not cls:
                overlap = zenoh.KeyExpr(protocol.subscription_key(cls, FARM)).intersects(
                    protocol.subscription_key(other, FARM)
                )
                assert not overlap, (cls.__name__, other.__name__)


def test_ids_from_keys() -> None:
    assert protocol.turbine_id_from_key("windfarm/farm1/plant/turbine/T7/sensors") == "T7"
    assert protocol.turbine_id_from_key("windfarm/farm1/turbine/WT_10/status") == "WT_10"
    assert protocol.turbine_id_from_key("windfarm/farm1/alive/turbine/T2") == "T2"
    assert (
        protocol.turbine_id_from_key("windfarm/turbine/turbine/T2/demand") == "T2"
    )  # farm named turbine
    assert protocol.turbine_id_from_key("windfarm/farm1/farm/state") is None
    assert protocol.turbine_id_from_key("windfarm/farm1/alive/farm_controller") is None
    assert protocol.turbine_id_from_key("other/farm1/turbine/T1/status") is None
    assert protocol.farm_id_from_key("windfarm/f-2/clock") == "f-2"
    assert protocol.farm_id_from_key("windfarm") is None


@pytest.mark.parametrize("bad_id", ["", "a/b", "*", "T$1", "T?", "T#", "with space", "é", "x" * 65])
def test_bad_ids_are_refused_by_every_builder(bad_id: str) -> None:
    with pytest.raises(ValueError, match="turbine_id"):
        protocol.SensorReading.key(FARM, bad_id)
    with pytest.raises(ValueError, match="turbine_id"):
        protocol.alive_turbine_key(FARM, bad_id)
    with pytest.raises(ValueError, match="farm_id"):
        protocol.ReferenceCommand.key(bad_id)
    with pytest.raises(ValueError, match="farm_id"):
        protocol.alive_key_all(bad_id)
    with pytest.raises(ValidationError):
        TurbineDemand(farm_id=FARM, tick=0, time_s=0.0, turbine_id=bad_id, p_dem_w=1.0)
    with pytest.raises(ValidationError):
        TurbineDemand(farm_id=bad_id, tick=0, time_s=0.0, turbine_id="T1", p_dem_w=1.0)


def test_message_key_wants_a_turbine_id_exactly_when_the_layout_has_one() -> None:
    with pytest.raises(ValueError, match="turbine_id is required"):
        protocol.message_key(SensorReading, FARM)
    with pytest.raises(ValueError, match="no turbine_id"):
        protocol.message_key(ClockTick, FARM, "T1")


def test_no_key_string_is_typed_outside_the_protocol_module() -> None:
    """Every key is built by protocol.py: no other module writes a 'windfarm/...' literal."""
    pattern = re.compile(r"""(?<![\w])[fbr]*["']windfarm/""")
    offenders = []
    for folder in ("windfarm_apc", "services"):
        for path in sorted((REPO_ROOT / folder).rglob("*.py")):
            if path.name == "protocol.py" and path.parent.name == "windfarm_apc":
                continue
            for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
                if pattern.search(line):
                    offenders.append(f"{path.relative_to(REPO_ROOT)}:{number}: {line.strip()}")
    assert not offenders, "key strings typed outside protocol.py:\n" + "\n".join(offenders)


# ---------------------------------------------------------------------------- models


def test_models_are_strict_and_frozen() -> None:
    demand = TurbineDemand(farm_id=FARM, tick=1, time_s=0.1, turbine_id="T1", p_dem_w=1.0)
    with pytest.raises(ValidationError):
        demand.p_dem_w = 2.0  # frozen
    with pytest.raises(ValidationError, match="extra"):
        TurbineDemand(farm_id=FARM, tick=1, time_s=0.1, turbine_id="T1", p_dem_w=1.0, ramp_w_s=5.0)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValidationError, match="finite"):
            TurbineDemand(farm_id=FARM, tick=1, time_s=0.1, turbine_id="T1", p_dem_w=bad)
        with pytest.raises(ValidationError, match="finite"):
            RotorWind(
                farm_id=FARM, tick=1, time_s=0.1, turbine_id="T1", rotor_wind_speed_m_s=(bad,)
            )
    with pytest.raises(ValidationError, match="greater than or equal"):
        TurbineDemand(farm_id=FARM, tick=-1, time_s=0.1, turbine_id="T1", p_dem_w=1.0)
    with pytest.raises(ValidationError, match="greater than or equal"):
        ReferenceCommand(farm_id=FARM, tick=0, time_s=0.0, reference_w=-1.0, source="x")
    with pytest.raises(ValidationError, match="greater than 0"):
        ClockTick(farm_id=FARM, tick=0, time_s=0.0, dt_s=0.0, clock="lockstep")
    with pytest.raises(ValidationError):
        ClockTick(farm_id=FARM, tick=0, time_s=0.0, dt_s=0.1, clock="wallclock")
    with pytest.raises(ValidationError):
        ReferenceCommand(farm_id=FARM, tick=0, time_s=0.0, reference_w=1.0, source="")


@pytest.mark.parametrize("message", example_messages(FARM), ids=lambda m: type(m).__name__)
def test_encode_decode_round_trip(message) -> None:
    payload = protocol.encode(message)
    assert isinstance(payload, bytes)
    assert json.loads(payload)["farm_id"] == FARM
    assert protocol.decode(type(message), payload) == message


def _bits(value: float) -> bytes:
    return struct.pack("<d", value)


finite = st.floats(allow_nan=False, allow_infinity=False)
non_negative = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(
    rotor=finite,
    pitch=finite,
    torque=finite,
    power=finite,
    tick=st.integers(min_value=0, max_value=2**53),
    time_s=non_negative,
)
def test_floats_round_trip_bit_for_bit(rotor, pitch, torque, power, tick, time_s) -> None:
    reading = SensorReading(
        farm_id=FARM,
        tick=tick,
        time_s=time_s,
        sent_wall_time_s=1.7e9 + time_s % 1.0,
        turbine_id="T1",
        rotor_speed_rad_s=rotor,
        generator_speed_rad_s=-rotor,
        pitch_deg=pitch,
        generator_torque_n_m=torque,
        generator_power_w=power,
        thrust_n=power / 3.0,
        online=bool(tick % 2),
    )
    back = protocol.decode(SensorReading, protocol.encode(reading))
    assert back == reading
    for name, value in reading.model_dump().items():
        if isinstance(value, float):
            assert _bits(getattr(back, name)) == _bits(value), name  # -0.0 and the last bit too


# ---------------------------------------------------------------------------- decoder


def _demand_payload(**changes) -> bytes:
    fields = {
        "farm_id": FARM,
        "tick": 4,
        "time_s": 0.4,
        "sent_wall_time_s": 1.0,
        "turbine_id": "T1",
        "p_dem_w": 3e6,
    }
    fields.update(changes)
    return json.dumps(fields).encode()


HOSTILE = [
    # (name, key, payload, expected reason)
    ("random bytes", protocol.TurbineDemand.key(FARM, "T1"), bytes(range(256)) * 3, "not_json"),
    ("empty", protocol.TurbineDemand.key(FARM, "T1"), b"", "not_json"),
    ("truncated json", protocol.TurbineDemand.key(FARM, "T1"), _demand_payload()[:-5], "not_json"),
    ("json array", protocol.TurbineDemand.key(FARM, "T1"), b"[1, 2, 3]", "invalid"),
    (
        "string for float",
        protocol.TurbineDemand.key(FARM, "T1"),
        _demand_payload(p_dem_w="3e6"),
        "invalid",
    ),
    (
        "bool for float",
        protocol.TurbineDemand.key(FARM, "T1"),
        _demand_payload(p_dem_w=True),
        "invalid",
    ),
    ("float for int", protocol.TurbineDemand.key(FARM, "T1"), _demand_payload(tick=4.0), "invalid"),
    ("NaN", protocol.TurbineDemand.key(FARM, "T1"), _demand_payload(p_dem_w=math.nan), "invalid"),
    (
        "Infinity",
        protocol.TurbineDemand.key(FARM, "T1"),
        _demand_payload(p_dem_w=math.inf),
        "invalid",
    ),
    (
        "overflow to inf",
        protocol.TurbineDemand.key(FARM, "T1"),
        _demand_payload().replace(b"3000000.0", b"1e999"),
        "invalid",
    ),
    (
        "negative demand",
        protocol.TurbineDemand.key(FARM, "T1"),
        _demand_payload(p_dem_w=-1.0),
        "invalid",
    ),
    (
        "missing field",
        protocol.TurbineDemand.key(FARM, "T1"),
        json.dumps({"farm_id": FARM, "tick": 1}).encode(),
        "invalid",
    ),
    ("extra field", protocol.TurbineDemand.key(FARM, "T1"), _demand_payload(evil=1), "invalid"),
    (
        "huge",
        protocol.TurbineDemand.key(FARM, "T1"),
        b" " * (protocol.MAX_PAYLOAD_BYTES + 1),
        "too_large",
    ),
    (
        "payload of another farm",
        protocol.TurbineDemand.key(FARM, "T1"),
        _demand_payload(farm_id="farm2"),
        "wrong_farm",
    ),
    (
        "key of another farm",
        protocol.TurbineDemand.key("farm2", "T1"),
        _demand_payload(),
        "wrong_farm",
    ),
    (
        "another turbine's id",
        protocol.TurbineDemand.key(FARM, "T2"),
        _demand_payload(turbine_id="T1"),
        "wrong_turbine",
    ),
    ("status key", protocol.TurbineStatus.key(FARM, "T1"), _demand_payload(), "wrong_key"),
    ("wildcard key", protocol.TurbineDemand.key_all(FARM), _demand_payload(), "wrong_key"),
]


@pytest.mark.parametrize("name,key,payload,reason", HOSTILE, ids=[h[0] for h in HOSTILE])
def test_decoder_rejects_and_counts_hostile_payloads(name, key, payload, reason) -> None:
    decoder = Decoder(FARM)
    assert decoder.decode(TurbineDemand, key, payload) is None
    assert decoder.rejected == {reason: 1}
    assert decoder.accepted == 0
    good = decoder.decode(TurbineDemand, protocol.TurbineDemand.key(FARM, "T1"), _demand_payload())
    assert good is not None and good.p_dem_w == 3e6 and decoder.accepted == 1


def test_decoder_counts_every_hostile_payload_by_reason() -> None:
    decoder = Decoder(FARM)
    for _name, key, payload, _reason in HOSTILE:
        decoder.decode(TurbineDemand, key, payload)
    expected: dict[str, int] = {}
    for *_rest, reason in HOSTILE:
        expected[reason] = expected.get(reason, 0) + 1
    assert dict(decoder.rejected) == expected
    assert decoder.n_rejected == len(HOSTILE)
    assert decoder.counts()["accepted"] == 0


def test_decoder_never_raises_on_odd_input_types() -> None:
    decoder = Decoder(FARM)
    key = protocol.TurbineDemand.key(FARM, "T1")
    for payload in (None, 12, object(), [1, 2], "\udcff"):
        assert decoder.decode(TurbineDemand, key, payload) is None
    assert decoder.n_rejected == 5
    # str and memoryview payloads that are valid decode fine
    assert decoder.decode(TurbineDemand, key, _demand_payload().decode()) is not None
    assert decoder.decode(TurbineDemand, key, memoryview(_demand_payload())) is not None


@settings(max_examples=200, deadline=None)
@given(payload=st.binary(max_size=512))
def test_decoder_never_raises_on_random_bytes(payload: bytes) -> None:
    decoder = Decoder(FARM)
    result = decoder.decode(SensorReading, protocol.SensorReading.key(FARM, "T1"), payload)
    assert result is None
    assert decoder.n_rejected == 1


def test_decoder_logs_with_the_key_and_rate_limits(caplog) -> None:
    now = [100.0]
    decoder = Decoder(
        FARM, log_interval_s=5.0, clock=lambda: now[0], log=logging.getLogger("t.decoder")
    )
    key = protocol.TurbineDemand.key(FARM, "T1")
    with caplog.at_level(logging.WARNING, logger="t.decoder"):
        for _ in range(10):
            decoder.decode(TurbineDemand, key, b"garbage")
        assert len(caplog.records) == 1
        assert (
            key in caplog.records[0].getMessage() and "not_json" in caplog.records[0].getMessage()
        )
        decoder.decode(
            TurbineDemand, protocol.TurbineDemand.key(FARM, "T2"), _demand_payload()
        )  # another reason: logged
        assert len(caplog.records) == 2
        now[0] += 5.0
        decoder.decode(TurbineDemand, key, b"garbage")
        assert len(caplog.records) == 3
        assert "9 more 'not_json' dropped" in caplog.records[2].getMessage()
    assert decoder.rejected == {"not_json": 11, "wrong_turbine": 1}


def test_decoder_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="farm_id"):
        Decoder("bad/farm")
    with pytest.raises(ValueError, match="max_payload_bytes"):
        Decoder(FARM, max_payload_bytes=0)
    with pytest.raises(ValueError, match="reason"):
        Decoder(FARM).reject("bogus", "k")
