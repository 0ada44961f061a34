"""The TSO link's silence is the TSO's, not the API process's: the real API (FastAPI's
TestClient, a real Zenoh session to the test router) in front of the loop farm
(``tests.support.LoopFarm``: the real ``TsoLink`` / ``ReferenceManager``) with a
communication-loss fallback that starts at the TSO's first heartbeat."""

from __future__ import annotations

import time
import uuid

import pytest
from fastapi.testclient import TestClient

from tests.support import LoopFarm
from windfarm_apc.base.grid_code import FallbackSettings
from windfarm_apc.base.quantities import MW
from windfarm_apc_services.tso_api.app import create_app
from windfarm_apc_services.tso_api.settings import TsoApiSettings, get_settings

TOKEN = "link-token-" + uuid.uuid4().hex
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SILENCE_S = 1.0  # farm time; the loop farm's clock runs a little slower than the wall
DEFAULT_MW = 4.0


@pytest.fixture
def farm_and_client(zenoh_router):
    farm_id = "tsolink" + uuid.uuid4().hex[:10]
    app = create_app()
    settings = TsoApiSettings(
        farm_id=farm_id,
        zenoh_connect=[zenoh_router.endpoint],
        installed_capacity_mw=30.0,
        api_token=TOKEN,
        ack_timeout_s=2.0,
        allowed_hosts=["testserver"],
    )
    app.dependency_overrides[get_settings] = lambda: settings
    fallback = FallbackSettings(
        silence_s=SILENCE_S,
        mode="default",
        default_power_w=DEFAULT_MW * MW,
        supervision="heartbeat",
    )
    with (
        LoopFarm(zenoh_router.endpoint, farm_id, fallback=fallback) as farm,
        TestClient(app) as client,
    ):
        deadline = time.monotonic() + 10.0
        while client.get("/v1/farm").status_code != 200:
            assert time.monotonic() < deadline, "the API never saw the farm state"
            time.sleep(0.05)
        yield farm, client


def farm_view_when(client, predicate, timeout_s: float, what: str) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        view = client.get("/v1/farm").json()
        if predicate(view):
            return view
        assert time.monotonic() < deadline, f"{what}: never; last {view}"
        time.sleep(0.05)


def test_the_api_alive_but_the_tso_silent_is_a_lost_link(farm_and_client) -> None:
    farm, client = farm_and_client
    # the API runs, the TSO has sent nothing: unsupervised, no fallback however long
    time.sleep(3 * SILENCE_S)
    view = client.get("/v1/farm").json()
    assert view["tso_link"] == "unsupervised" and view["reference_source"] == "scenario"

    assert client.post("/v1/heartbeat").status_code == 401  # the TSO's, so the write token
    response = client.post("/v1/heartbeat", headers=AUTH)
    assert response.status_code == 200 and response.json()["sent"] is True
    farm_view_when(client, lambda v: v["tso_link"] == "ok", 5.0, "supervised after a heartbeat")
    assert client.post("/v1/setpoints", headers=AUTH, json={"power_mw": 6.0}).status_code == 200

    # the TSO keeps its link alive: no fallback over several silences
    t_end = time.monotonic() + 4 * SILENCE_S
    while time.monotonic() < t_end:
        assert client.post("/v1/heartbeat", headers=AUTH).status_code == 200
        view = client.get("/v1/farm").json()
        assert view["tso_link"] == "ok" and view["reference_mw"] == pytest.approx(6.0), view
        time.sleep(0.2)

    # the TSO goes silent while the API process stays up: the fallback after the silence
    t_silent = time.monotonic()
    view = farm_view_when(
        client, lambda v: v["tso_link"] == "fallback-default", 10.0, "the fallback"
    )
    assert view["reference_mw"] == pytest.approx(DEFAULT_MW)
    assert time.monotonic() - t_silent >= 0.8 * SILENCE_S  # not before the silence
    assert client.app.state.farm_link.is_open  # the API was alive all along

    # a heartbeat again ends it (the reference then rises at the release gradient)
    assert client.post("/v1/heartbeat", headers=AUTH).status_code == 200
    farm_view_when(client, lambda v: v["tso_link"] == "ok", 5.0, "contact again")
