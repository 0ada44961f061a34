"""The TSO API with FastAPI's TestClient: a real Zenoh session to the test router, and the loop
farm on the other side (``tests.support.LoopFarm``: the real TsoLink / ReferenceManager, fake
turbines) that applies what the API publishes and answers with FarmState, as the farm
controller service does."""

from __future__ import annotations

import json
import logging
import os
import time
import uuid
from datetime import UTC, datetime, timedelta, timezone

import pytest
from fastapi.testclient import TestClient

from tests.support import LoopFarm
from windfarm_apc_services.tso_api.app import create_app
from windfarm_apc_services.tso_api.settings import TsoApiSettings, get_settings

TOKEN = "test-token-" + uuid.uuid4().hex
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CAPACITY_MW = 30.0
TURBINES = ("T1", "T2", "T3")
MAX_BODY_BYTES = 4096


def make_settings(endpoint: str, farm_id: str, **changes) -> TsoApiSettings:
    values = dict(
        farm_id=farm_id,
        zenoh_connect=[endpoint],
        installed_capacity_mw=CAPACITY_MW,
        api_token=TOKEN,
        ack_timeout_s=2.0,
        max_body_bytes=MAX_BODY_BYTES,
        stream_period_s=0.1,
        allowed_hosts=["testserver"],  # TestClient's Host header
    )
    values.update(changes)
    return TsoApiSettings(**values)


@pytest.fixture(scope="module")
def farm_and_client(zenoh_router):
    farm_id = "tsoapi" + uuid.uuid4().hex[:10]
    app = create_app()
    settings = make_settings(zenoh_router.endpoint, farm_id)
    app.dependency_overrides[get_settings] = lambda: settings
    with LoopFarm(zenoh_router.endpoint, farm_id) as farm, TestClient(app) as client:
        deadline = time.monotonic() + 10.0
        while client.get("/v1/farm").status_code != 200:
            assert time.monotonic() < deadline, "the API never saw the farm state"
            time.sleep(0.05)
        yield farm, client


@pytest.fixture
def farm(farm_and_client):
    return farm_and_client[0]


@pytest.fixture
def client(farm_and_client):
    farm, client = farm_and_client
    # each test starts from the scenario's reference: nothing of the TSO's in force
    farm.reset()
    wait_for_reference(client, lambda v: v["reference_source"] == "scenario")
    return client


def published(client) -> dict[str, int]:
    return dict(client.app.state.farm_link.published)


def farm_reference(client) -> tuple[float, str]:
    view = client.get("/v1/farm").json()
    return view["reference_mw"], view["reference_source"]


def wait_for_reference(client, predicate, timeout_s: float = 5.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        view = client.get("/v1/farm").json()
        if predicate(view):
            return view
        assert time.monotonic() < deadline, f"reference never matched; last {view}"
        time.sleep(0.05)


# ---------------------------------------------------------------------------- reading


def test_get_farm_reports_reference_power_and_turbines(client):
    view = client.get("/v1/farm").json()
    for name in (
        "reference_mw",
        "reference_source",
        "power_mw",
        "available_mw",
        "saturated_turbines",
        "live_turbines",
        "turbines",
        "active_sources",
        "winner",
        "time_s",
    ):
        assert name in view, name
    assert view["reference_mw"] == pytest.approx(10.0)
    assert view["reference_source"] == view["winner"] == "scenario"
    assert view["available_mw"] == pytest.approx(24.0)
    assert view["live_turbines"] == 3
    assert view["installed_capacity_mw"] == CAPACITY_MW
    assert [t["id"] for t in view["turbines"]] == list(TURBINES)
    t1 = view["turbines"][0]
    assert set(t1) == {"id", "p_gen_mw", "p_dem_mw", "saturated", "mode", "last_seen_s"}
    assert t1["p_dem_mw"] == pytest.approx(10.0 / 3)
    assert {s["source"]: s["limit_mw"] for s in view["active_sources"]} == pytest.approx(
        {"capacity": 30.0, "scenario": 10.0}
    )


def test_stream_pushes_farm_events_faster_than_1_hz(client):
    started = time.monotonic()
    events = []
    with client.stream("GET", "/v1/farm/stream?limit=3") as response:
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        block: dict[str, str] = {}
        for line in response.iter_lines():
            if line == "":
                if block.get("event") == "farm":
                    events.append(json.loads(block["data"]))
                block = {}
            elif not line.startswith(":") and ":" in line:
                key, _, value = line.partition(":")
                block[key] = value.strip()
    elapsed = time.monotonic() - started
    assert len(events) == 3
    assert all(e["reference_mw"] == pytest.approx(10.0) for e in events)
    assert events[2]["tick"] > events[0]["tick"]
    assert elapsed < 2.0  # 3 events at stream_period_s 0.1 s: well above 1 Hz


def test_healthz_and_metrics(client):
    health = client.get("/healthz")
    assert health.status_code == 200
    assert health.json()["status"] == "ok" and health.json()["farm"] == "live"
    client.post("/v1/setpoints", json={"power_mw": 9.0})  # one auth failure
    text = client.get("/metrics").text
    lines = text.splitlines()
    assert "# TYPE windfarm_apc_api_requests_total counter" in lines
    assert any(
        line.startswith(
            'windfarm_apc_api_requests_total{method="POST",route="/v1/setpoints",status="401"}'
        )
        for line in lines
    )
    reference = [line for line in lines if line.startswith("windfarm_apc_farm_reference_watts{")]
    assert reference and float(reference[0].split()[-1]) == pytest.approx(10e6)
    failures = [line for line in lines if line.startswith("windfarm_apc_api_auth_failures_total ")]
    assert float(failures[0].split()[-1]) >= 1
    assert any(line.startswith('windfarm_apc_turbine_power_watts{turbine="T2"}') for line in lines)


def test_openapi_has_an_example_for_every_request_body(client):
    spec = client.get("/openapi.json").json()
    bodies = 0
    for path, operations in spec["paths"].items():
        for method, operation in operations.items():
            body = operation.get("requestBody")
            if body is None:
                continue
            bodies += 1
            content = body["content"]["application/json"]
            assert content.get("examples"), f"{method.upper()} {path} has no example"
    assert bodies == 7  # setpoints, delta, gradient, stop, schedule, frequency, frequency/response
    assert client.get("/docs").status_code == 200


# ---------------------------------------------------------------------------- writing


def test_setpoint_is_applied_and_the_response_says_what_is_in_force(client, farm):
    response = client.post("/v1/setpoints", json={"power_mw": 8.0}, headers=AUTH)
    assert response.status_code == 200, response.text
    answer = response.json()
    assert answer["applied"] is True
    assert answer["command"]["power_w"] == 8e6 and answer["command"]["function"] == "absolute"
    assert answer["in_force"]["reference_mw"] == pytest.approx(8.0)
    assert answer["in_force"]["reference_source"] == "absolute"
    assert farm_reference(client) == (pytest.approx(8.0), "absolute")
    # above the scenario's 10 MW: a TSO setpoint replaces the scenario's reference
    assert client.post("/v1/setpoints", json={"power_mw": 12.5}, headers=AUTH).json()["in_force"][
        "reference_mw"
    ] == pytest.approx(12.5)


def test_a_window_in_utc_applies_from_its_start_to_its_end(client):
    """start_time / end_time are UTC date-times (here with a +01:00 offset): the farm's grid
    clock (GET /v1/farm grid_time) is UTC, so the window acts at those wall-clock times."""
    view = client.get("/v1/farm").json()
    grid_now = datetime.fromisoformat(view["grid_time"])
    assert abs(grid_now.timestamp() - time.time()) < 2.0  # the farm's clock is the wall's
    plus_one = timezone(timedelta(hours=1))
    start = datetime.now(plus_one) + timedelta(seconds=1.5)
    end = start + timedelta(seconds=2.0)
    body = {"power_mw": 5.0, "start_time": start.isoformat(), "end_time": end.isoformat()}
    response = client.post("/v1/setpoints", headers=AUTH, json=body)
    assert response.status_code == 200, response.text
    assert response.json()["command"]["start_s"] == pytest.approx(start.timestamp())
    assert farm_reference(client)[1] == "scenario"  # waiting for its start
    wait_for_reference(client, lambda v: v["reference_source"] == "absolute")
    assert time.time() >= start.timestamp() - 0.2
    # its end: back towards the scenario's reference at the release gradient
    wait_for_reference(client, lambda v: v["reference_source"] == "release")
    assert time.time() >= end.timestamp() - 0.2


def test_setpoint_with_ramp_moves_at_the_rate(client):
    client.post("/v1/setpoints", json={"power_mw": 10.0}, headers=AUTH)
    # 180 MW/min = 3 MW/s = 0.15 MW per 50 ms tick: 10 -> 7 MW takes 1 s of farm time; the
    # state that confirms the command is the one of the tick that applied it: one step down
    answer = client.post(
        "/v1/setpoints", json={"power_mw": 7.0, "ramp_mw_per_min": 180.0}, headers=AUTH
    ).json()
    assert answer["command"]["ramp_w_per_s"] == pytest.approx(3e6)
    assert answer["in_force"]["reference_mw"] == pytest.approx(9.85)
    view = wait_for_reference(client, lambda v: v["reference_mw"] < 9.0)
    assert view["reference_mw"] > 7.0
    wait_for_reference(client, lambda v: v["reference_mw"] == pytest.approx(7.0), timeout_s=8.0)


def test_delta_constraint_through_the_api(client):
    client.post("/v1/setpoints", json={"power_mw": 25.0}, headers=AUTH)
    answer = client.post("/v1/setpoints/delta", json={"delta_mw": 4.0}, headers=AUTH).json()
    # available 24 MW - 4 MW = 20 MW, below the absolute 25 MW
    assert answer["in_force"]["reference_mw"] == pytest.approx(20.0)
    assert answer["in_force"]["reference_source"] == "delta"
    limits = {s["source"]: s["limit_mw"] for s in answer["in_force"]["active_sources"]}
    assert limits == pytest.approx({"capacity": 30.0, "absolute": 25.0, "delta": 20.0})


def test_gradient_constraint_through_the_api(client):
    client.post("/v1/setpoints/gradient", json={"ramp_up_mw_per_min": 120.0}, headers=AUTH)
    answer = client.post("/v1/setpoints", json={"power_mw": 16.0}, headers=AUTH).json()
    assert answer["in_force"]["reference_source"] == "gradient"
    assert answer["in_force"]["reference_mw"] == pytest.approx(10.1)  # 2 MW/s x 50 ms from 10 MW
    view = wait_for_reference(client, lambda v: v["reference_mw"] > 11.0)
    assert view["reference_source"] == "gradient" and view["reference_mw"] < 16.0


def test_stop_and_release_through_the_api(client):
    answer = client.post("/v1/setpoints/stop", json={"ramp_mw_per_min": 600.0}, headers=AUTH).json()
    assert answer["in_force"]["reference_source"] == "stop"
    wait_for_reference(client, lambda v: v["reference_mw"] == 0.0 and v["power_mw"] == 0.0)
    answer = client.delete("/v1/setpoints/stop", headers=AUTH).json()
    # back towards the 10 MW at the release gradient (10 % of the installed capacity a minute)
    assert answer["in_force"]["reference_source"] == "release"
    assert 0.0 < answer["in_force"]["reference_mw"] < 1.0
    # a stop without a body, no gradient: at once
    answer = client.post("/v1/setpoints/stop", headers=AUTH).json()
    assert answer["in_force"]["reference_mw"] == 0.0


def test_points_schedule_through_the_api(client):
    body = {
        "kind": "points",
        "interpolation": "hold",
        "points": [{"offset_s": 0.0, "power_mw": 6.0}, {"offset_s": 0.5, "power_mw": 4.0}],
    }
    answer = client.post("/v1/schedule", json=body, headers=AUTH).json()
    assert answer["in_force"]["reference_mw"] == pytest.approx(6.0)
    assert answer["in_force"]["reference_source"] == "schedule"
    wait_for_reference(client, lambda v: v["reference_mw"] == pytest.approx(4.0))


def test_regulation_schedule_through_the_api(client):
    body = {
        "kind": "regulation",
        "base_mw": 7.0,
        "capacity_mw": 2.0,
        "signal_period_s": 0.5,
        "signal": [0.5, -1.0, 1.0],
    }
    answer = client.post("/v1/schedule", json=body, headers=AUTH).json()
    assert answer["in_force"]["reference_mw"] == pytest.approx(8.0)  # 7 + 2 * 0.5
    seen = set()
    deadline = time.monotonic() + 5.0
    while len(seen) < 4 and time.monotonic() < deadline:
        seen.add(round(client.get("/v1/farm").json()["reference_mw"], 6))
        time.sleep(0.02)
    assert seen == {8.0, 5.0, 9.0, 7.0}  # 7 + 2 s for s in 0.5, -1, 1; then the base point
    wait_for_reference(client, lambda v: v["reference_mw"] == pytest.approx(7.0))


def test_frequency_lfsm_o_through_the_api(client):
    assert (
        client.post("/v1/frequency", json={"frequency_hz": 50.5}, headers=AUTH).status_code == 200
    )
    # 10 MW * (1 - (50.5 - 50.2) / 50 / 0.05) = 8.8 MW
    view = wait_for_reference(client, lambda v: v["reference_source"] == "lfsm_o")
    assert view["reference_mw"] == pytest.approx(8.8)
    assert view["frequency_hz"] == 50.5
    client.post("/v1/frequency", json={"frequency_hz": 50.0}, headers=AUTH)
    wait_for_reference(client, lambda v: v["reference_source"] == "scenario")


def test_frequency_response_settings_through_the_api(client):
    answer = client.put("/v1/frequency/response", json={"fsm_enabled": True}, headers=AUTH)
    assert answer.status_code == 200 and answer.json()["applied"] is True
    try:
        client.post("/v1/frequency", json={"frequency_hz": 50.11}, headers=AUTH)
        # FSM: -30 MW * (0.11 - 0.01) / 50 / 0.05 = -1.2 MW
        view = wait_for_reference(client, lambda v: v["reference_source"] == "fsm")
        assert view["reference_mw"] == pytest.approx(8.8)
    finally:
        client.put("/v1/frequency/response", json={}, headers=AUTH)
        client.post("/v1/frequency", json={"frequency_hz": 50.0}, headers=AUTH)
    wait_for_reference(client, lambda v: v["reference_source"] == "scenario")


# ---------------------------------------------------------------------------- auth


@pytest.mark.parametrize(
    "headers",
    [
        {},
        {"Authorization": "Bearer wrong"},
        {"Authorization": f"Basic {TOKEN}"},
        {"Authorization": f"Bearer {TOKEN}x"},
        {"Authorization": TOKEN},
    ],
    ids=["none", "wrong", "basic-scheme", "longer", "no-scheme"],
)
def test_writes_without_the_right_token_are_401_and_change_nothing(client, farm, headers, caplog):
    before_published, before_handled = published(client), farm.commands(left_out=())
    before = farm_reference(client)
    caplog.set_level(logging.DEBUG)
    for method, path, body in [
        ("post", "/v1/setpoints", {"power_mw": 3.0}),
        ("delete", "/v1/setpoints", None),
        ("post", "/v1/setpoints/stop", {}),
        ("post", "/v1/schedule", {"kind": "points", "points": [{"offset_s": 0, "power_mw": 1}]}),
        ("post", "/v1/frequency", {"frequency_hz": 51.0}),
        ("put", "/v1/frequency/response", {}),
    ]:
        kwargs = {"headers": headers} if body is None else {"headers": headers, "json": body}
        response = getattr(client, method)(path, **kwargs)
        assert response.status_code == 401, (path, response.text)
        assert response.headers["www-authenticate"] == "Bearer"
    # an unauthenticated bad body is refused for the token, before looking at the body
    assert client.post("/v1/setpoints", json={"power_mw": -1}, headers=headers).status_code == 401
    time.sleep(0.2)
    assert published(client) == before_published
    assert farm.commands(left_out=()) == before_handled
    assert farm_reference(client) == before
    assert TOKEN not in caplog.text


def test_without_a_configured_token_every_write_is_refused(zenoh_router):
    app = create_app()
    settings = make_settings(zenoh_router.endpoint, "tsonotoken", api_token=None)
    app.dependency_overrides[get_settings] = lambda: settings
    with TestClient(app) as client:
        response = client.post(
            "/v1/setpoints", json={"power_mw": 3.0}, headers={"Authorization": "Bearer "}
        )
        assert response.status_code == 401
        assert "no API token" in response.json()["detail"]
        assert published(client) == {}


def test_a_write_nobody_confirms_is_202_and_reading_without_a_farm_is_503(zenoh_router):
    app = create_app()
    settings = make_settings(
        zenoh_router.endpoint, "tsonofarm" + uuid.uuid4().hex[:8], ack_timeout_s=0.2
    )
    app.dependency_overrides[get_settings] = lambda: settings
    with TestClient(app) as client:
        response = client.post("/v1/setpoints", json={"power_mw": 3.0}, headers=AUTH)
        assert response.status_code == 202
        assert response.json()["applied"] is False and response.json()["in_force"] is None
        assert published(client) == {"SetpointCommand": 1}
        assert client.get("/v1/farm").status_code == 503
        assert client.get("/healthz").json()["farm"] == "unknown"


# ---------------------------------------------------------------------------- validation

POINT = {"offset_s": 0.0, "power_mw": 5.0}
BAD_INPUTS = [
    # (id, method, path, raw JSON body, the field the message must name)
    ("nan", "post", "/v1/setpoints", '{"power_mw": NaN}', "power_mw"),
    ("infinity", "post", "/v1/setpoints", '{"power_mw": Infinity}', "power_mw"),
    ("overflow-to-inf", "post", "/v1/setpoints", '{"power_mw": 1e999}', "power_mw"),
    (
        "nan-ramp",
        "post",
        "/v1/setpoints",
        '{"power_mw": 5, "ramp_mw_per_min": NaN}',
        "ramp_mw_per_min",
    ),
    ("negative-power", "post", "/v1/setpoints", '{"power_mw": -1.0}', "power_mw"),
    ("above-capacity", "post", "/v1/setpoints", '{"power_mw": 30.5}', "power_mw"),
    ("unknown-field", "post", "/v1/setpoints", '{"power_mw": 5, "power_kw": 1}', "power_kw"),
    ("missing-field", "post", "/v1/setpoints", '{"ramp_mw_per_min": 5}', "power_mw"),
    ("string-number", "post", "/v1/setpoints", '{"power_mw": "5"}', "power_mw"),
    ("bool-number", "post", "/v1/setpoints", '{"power_mw": true}', "power_mw"),
    (
        "end-before-start",
        "post",
        "/v1/setpoints",
        '{"power_mw": 5, "start_time": "2031-01-01T00:01:40Z", "end_time": "2031-01-01T00:00:50Z"}',
        "end_time",
    ),
    (
        "end-equals-start",
        "post",
        "/v1/setpoints/delta",
        '{"delta_mw": 1, "start_time": "2031-01-01T01:00:00+01:00", "end_time": "2031-01-01T00:00:00Z"}',
        "end_time",
    ),
    (
        "end-in-the-past",
        "post",
        "/v1/setpoints",
        '{"power_mw": 5, "end_time": "2020-01-01T00:00:00Z"}',
        "end_time",
    ),
    (
        "time-without-offset",
        "post",
        "/v1/setpoints",
        '{"power_mw": 5, "start_time": "2031-01-01T00:00:00"}',
        "start_time",
    ),
    (
        "time-not-a-date",
        "post",
        "/v1/setpoints/delta",
        '{"delta_mw": 1, "end_time": "tomorrow"}',
        "end_time",
    ),
    (
        "time-before-the-epoch",
        "post",
        "/v1/schedule",
        '{"kind": "points", "start_time": "1969-12-31T23:00:00Z", '
        '"points": [{"offset_s": 0, "power_mw": 5}]}',
        "start_time",
    ),
    (
        "zero-ramp",
        "post",
        "/v1/setpoints",
        '{"power_mw": 5, "ramp_mw_per_min": 0}',
        "ramp_mw_per_min",
    ),
    ("not-json", "post", "/v1/setpoints", '{"power_mw": 5', "body"),
    ("negative-delta", "post", "/v1/setpoints/delta", '{"delta_mw": -2}', "delta_mw"),
    ("delta-above-capacity", "post", "/v1/setpoints/delta", '{"delta_mw": 31}', "delta_mw"),
    (
        "negative-gradient",
        "post",
        "/v1/setpoints/gradient",
        '{"ramp_up_mw_per_min": -1}',
        "ramp_up_mw_per_min",
    ),
    (
        "gradient-unknown-field",
        "post",
        "/v1/setpoints/gradient",
        '{"ramp_up_mw_per_min": 1, "ramp": 2}',
        "ramp",
    ),
    ("stop-nan", "post", "/v1/setpoints/stop", '{"ramp_mw_per_min": NaN}', "ramp_mw_per_min"),
    ("empty-schedule", "post", "/v1/schedule", '{"kind": "points", "points": []}', "points"),
    (
        "unordered-schedule",
        "post",
        "/v1/schedule",
        json.dumps(
            {
                "kind": "points",
                "points": [POINT, {"offset_s": 60, "power_mw": 6}, {"offset_s": 30, "power_mw": 7}],
            }
        ),
        "points",
    ),
    (
        "repeated-offset",
        "post",
        "/v1/schedule",
        json.dumps({"kind": "points", "points": [POINT, POINT]}),
        "points",
    ),
    (
        "schedule-above-capacity",
        "post",
        "/v1/schedule",
        json.dumps({"kind": "points", "points": [POINT, {"offset_s": 60, "power_mw": 31}]}),
        "points.1.power_mw",
    ),
    (
        "schedule-negative-power",
        "post",
        "/v1/schedule",
        json.dumps({"kind": "points", "points": [{"offset_s": 0, "power_mw": -3}]}),
        "power_mw",
    ),
    ("schedule-unknown-kind", "post", "/v1/schedule", '{"kind": "spline", "points": []}', "kind"),
    (
        "signal-above-one",
        "post",
        "/v1/schedule",
        json.dumps({"kind": "regulation", "base_mw": 7, "capacity_mw": 2, "signal": [0.0, 1.2]}),
        "signal.1",
    ),
    (
        "signal-below-minus-one",
        "post",
        "/v1/schedule",
        json.dumps({"kind": "regulation", "base_mw": 7, "capacity_mw": 2, "signal": [-1.01]}),
        "signal.0",
    ),
    (
        "signal-nan",
        "post",
        "/v1/schedule",
        '{"kind": "regulation", "base_mw": 7, "capacity_mw": 2, "signal": [0.1, NaN]}',
        "signal.1",
    ),
    (
        "empty-signal",
        "post",
        "/v1/schedule",
        json.dumps({"kind": "regulation", "base_mw": 7, "capacity_mw": 2, "signal": []}),
        "signal",
    ),
    (
        "regulation-above-capacity",
        "post",
        "/v1/schedule",
        json.dumps({"kind": "regulation", "base_mw": 29, "capacity_mw": 2, "signal": [0.0]}),
        "base_mw",
    ),
    (
        "regulation-below-zero",
        "post",
        "/v1/schedule",
        json.dumps({"kind": "regulation", "base_mw": 1, "capacity_mw": 2, "signal": [0.0]}),
        "capacity_mw",
    ),
    ("frequency-nan", "post", "/v1/frequency", '{"frequency_hz": NaN}', "frequency_hz"),
    ("frequency-zero", "post", "/v1/frequency", '{"frequency_hz": 0}', "frequency_hz"),
    # what the farm controller refuses as a faulty meter (grid_code.PLAUSIBLE_FREQUENCY_HZ);
    # before, the API answered 200 "sent" for 40-70 Hz
    ("frequency-below-47", "post", "/v1/frequency", '{"frequency_hz": 46.9}', "frequency_hz"),
    ("frequency-above-52", "post", "/v1/frequency", '{"frequency_hz": 52.1}', "frequency_hz"),
    (
        "frequency-unknown-field",
        "post",
        "/v1/frequency",
        '{"frequency_hz": 50, "phase": 1}',
        "phase",
    ),
    ("droop-zero", "put", "/v1/frequency/response", '{"lfsm_o_droop": 0}', "lfsm_o_droop"),
    (
        "deadband-too-wide",
        "put",
        "/v1/frequency/response",
        '{"fsm_deadband_hz": 0.3}',
        "fsm_deadband_hz",
    ),
]


@pytest.mark.parametrize(
    "case, method, path, raw, field", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS]
)
def test_bad_input_is_422_naming_the_field_and_changes_nothing(
    client, farm, case, method, path, raw, field
):
    before_published, before_handled = published(client), farm.commands(left_out=())
    before = farm_reference(client)
    response = getattr(client, method)(
        path, content=raw, headers={**AUTH, "Content-Type": "application/json"}
    )
    assert response.status_code == 422, response.text
    message = response.json()["message"]
    assert field in message, message
    time.sleep(0.1)  # two farm ticks: a command published by mistake would be applied
    assert published(client) == before_published
    assert farm.commands(left_out=()) == before_handled
    assert farm_reference(client) == before == (pytest.approx(10.0), "scenario")


def test_a_frequency_faster_than_any_grid_is_422_and_pending_functions_are_shown(client, farm):
    """The API refuses what the farm controller would (the same rule,
    grid_code.check_frequency_reading) and GET /v1/farm shows the functions waiting for their
    start. Before: 200 "sent" for a jump the farm controller drops, and no pending list."""
    assert client.post("/v1/frequency", json={"frequency_hz": 50.0}, headers=AUTH).is_success
    before = published(client)
    response = client.post("/v1/frequency", json={"frequency_hz": 47.2}, headers=AUTH)
    assert response.status_code == 422, response.text  # 2.8 Hz within 0.1 s
    assert "frequency_hz" in response.json()["message"]
    assert "faster than any grid" in response.json()["message"]
    assert published(client) == before
    start = datetime.now(UTC) + timedelta(hours=1)
    end = start + timedelta(minutes=30)
    body = {"power_mw": 3.0, "start_time": start.isoformat(), "end_time": end.isoformat()}
    assert client.post("/v1/setpoints", headers=AUTH, json=body).status_code == 200
    view = wait_for_reference(client, lambda v: v.get("pending"))
    assert view["reference_source"] == "scenario"  # it waits
    [pending] = view["pending"]
    assert (pending["function"], pending["power_mw"]) == ("absolute", 3.0)
    assert datetime.fromisoformat(pending["start_time"]).timestamp() == pytest.approx(
        start.timestamp(), abs=1e-3
    )
    assert datetime.fromisoformat(pending["end_time"]).timestamp() == pytest.approx(
        end.timestamp(), abs=1e-3
    )


def test_one_waiting_setpoint_too_many_is_422_not_sent(client, farm):
    """The farm controller keeps at most grid_code.MAX_WAITING_PER_KIND functions of a kind
    waiting; the API refuses one more (422 naming start_time) instead of sending what the farm
    would drop (before: 200 or 202, and the farm counted it refused)."""
    from windfarm_apc.base.grid_code import MAX_WAITING_PER_KIND

    first = datetime.now(UTC) + timedelta(hours=1)
    for k in range(MAX_WAITING_PER_KIND):
        start = (first + timedelta(minutes=k)).isoformat()
        body = {"power_mw": 1.0 + k % 5, "start_time": start}
        assert client.post("/v1/setpoints", headers=AUTH, json=body).is_success
    wait_for_reference(client, lambda v: len(v["pending"]) == MAX_WAITING_PER_KIND)
    before = published(client)
    later = (first + timedelta(hours=2)).isoformat()
    response = client.post(
        "/v1/setpoints", headers=AUTH, json={"power_mw": 2.0, "start_time": later}
    )
    assert response.status_code == 422, response.text
    assert "start_time" in response.json()["message"]
    assert f"at most {MAX_WAITING_PER_KIND}" in response.json()["message"]
    assert published(client) == before
    # one with the start of a waiting one replaces it: still accepted
    same = {"power_mw": 2.0, "start_time": first.isoformat()}
    assert client.post("/v1/setpoints", headers=AUTH, json=same).is_success


def test_a_body_over_the_size_limit_is_413_and_changes_nothing(client, farm):
    before_published = published(client)
    points = [{"offset_s": float(i), "power_mw": 5.0} for i in range(200)]
    raw = json.dumps({"kind": "points", "points": points})
    assert len(raw) > MAX_BODY_BYTES
    response = client.post(
        "/v1/schedule", content=raw, headers={**AUTH, "Content-Type": "application/json"}
    )
    assert response.status_code == 413

    # the same without Content-Length (chunked): counted while it streams in
    def chunks():
        for i in range(0, len(raw), 1000):
            yield raw[i : i + 1000].encode()

    response = client.post(
        "/v1/schedule", content=chunks(), headers={**AUTH, "Content-Type": "application/json"}
    )
    assert response.status_code == 413
    assert published(client) == before_published


def test_every_numeric_body_field_refuses_nan():
    """No request field lets a NaN through: the models forbid inf/NaN everywhere."""
    from windfarm_apc_services.tso_api import schemas

    models = [
        schemas.AbsoluteSetpointRequest,
        schemas.DeltaRequest,
        schemas.GradientRequest,
        schemas.StopRequest,
        schemas.SchedulePoint,
        schemas.RegulationScheduleRequest,
        schemas.FrequencyRequest,
        schemas.FrequencyResponseRequest,
    ]
    for model in models:
        assert model.model_config["allow_inf_nan"] is False, model.__name__
        assert model.model_config["extra"] == "forbid", model.__name__


@pytest.mark.parametrize("token", ["hunter2-hunter2", "q" * 23])
def test_a_short_api_token_is_refused_at_start_naming_the_rule(token):
    """The service exits with a message naming the rule, and never prints the token."""
    import subprocess
    import sys

    env = {**os.environ, "WINDFARM_APC_API_TOKEN": token}
    result = subprocess.run(
        [sys.executable, "-m", "windfarm_apc_services.tso_api", "--scenario", "study-realtime"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "at least 24 are needed" in result.stderr
    assert token not in result.stderr + result.stdout


def test_up_refuses_a_short_token_before_starting_anything(monkeypatch):
    from windfarm_apc.tools.launcher import run_up

    monkeypatch.setenv("WINDFARM_APC_API_TOKEN", "short")
    with pytest.raises(ValueError, match="WINDFARM_APC_API_TOKEN: .* at least 24"):
        run_up(viewer="none")
