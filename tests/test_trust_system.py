"""A lying turbine against the running farm, over Zenoh: the operator's limit holds and the farm
says so (``GET /v1/farm``, metrics).

One real-time farm (plant, three agents, farm controller, TSO API) on the test router. With a
6 MW setpoint in force, a session publishes statuses on T1's key claiming -1e12 W (beside T1's
own agent): before, the law asked T2 and T3 for 10 MW each and the farm rose to 9.5 MW, and
``/v1/farm`` showed -999,995 MW with no alarm. Now each lie is refused at the bus, T1 is listed
as implausible, the PCC meter's reading is in the farm's view, and the farm stays at its limit.
"""

from __future__ import annotations

import json
import time
import uuid

import httpx
import pytest

from tests.support.messages import example_messages
from windfarm_apc.base import protocol
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.zenoh_config import free_tcp_port
from windfarm_apc.tools.launch_plan import FARM_SERVICES, LaunchPlan, tso_api_specs

pytestmark = pytest.mark.usefixtures("no_leftover_children")
TURBINES = ("T1", "T2", "T3")  # scenarios/study-realtime.yaml
TOKEN = "trust-" + uuid.uuid4().hex
AUTH = {"Authorization": f"Bearer {TOKEN}"}
LIMIT_MW = 6.0


def _wait(http: httpx.Client, condition, timeout_s: float, what: str) -> dict:
    deadline = time.monotonic() + timeout_s
    view: dict = {}
    while time.monotonic() < deadline:
        response = http.get("/v1/farm")
        if response.status_code == 200:
            view = response.json()
            if condition(view):
                return view
        time.sleep(0.2)
    raise AssertionError(f"{what}: not within {timeout_s} s; last {view}")


def test_a_lying_turbine_is_refused_reported_and_the_limit_holds(
    make_farm, router_endpoint, client_config, farm_id
) -> None:
    port = free_tcp_port()
    plan = LaunchPlan(  # what ``up`` starts, with the API and without the telemetry
        scenario="study-realtime",
        clock="realtime",
        connect=router_endpoint,
        turbine_ids=TURBINES,
        farm_id=farm_id,
        extra_args=("--zenoh-connect-timeout-ms", "5000"),
        api_port=port,
        api_token=TOKEN,
    )
    farm = make_farm(plan, builders=[*FARM_SERVICES, tso_api_specs])
    farm.start_all()

    honest = next(
        m for m in example_messages(farm_id, "T1") if isinstance(m, protocol.TurbineStatus)
    )
    key = protocol.TurbineStatus.key(farm_id, "T1")
    with (
        Bus(client_config(), farm_id) as liar,
        httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as http,
    ):
        _wait(http, lambda v: v["live_turbines"] == 3, 40.0, "the farm running")
        answer = http.post("/v1/setpoints", json={"power_mw": LIMIT_MW}, headers=AUTH)
        assert answer.status_code == 200, answer.text
        view = _wait(
            http,
            lambda v: v["pcc_power_mw"] is not None and abs(v["pcc_power_mw"] - LIMIT_MW) < 0.1,
            40.0,
            "the farm at its limit",
        )
        assert not view["pcc_alarm"] and view["implausible_turbines"] == []
        # 10 s of lies at 20 Hz, each for the tick the farm is at
        highest_mw = 0.0
        lies = 0
        end_s = time.monotonic() + 10.0
        while time.monotonic() < end_s:
            tick = http.get("/v1/farm").json()["tick"]
            data = json.loads(protocol.encode(honest))
            data.update(tick=tick + 1, time_s=(tick + 1) * 0.1, p_gen_w=-1e12)
            liar.put_raw(key, json.dumps(data).encode())
            lies += 1
            view = http.get("/v1/farm").json()
            if view["pcc_power_mw"] is not None:
                highest_mw = max(highest_mw, view["pcc_power_mw"])
            time.sleep(0.05)
        view = http.get("/v1/farm").json()
        metrics = http.get("/metrics").text
    assert highest_mw <= LIMIT_MW + 0.3, highest_mw
    assert view["implausible_turbines"] == ["T1"], view
    assert view["refused_statuses"] >= lies // 2, (view["refused_statuses"], lies)
    assert abs(view["power_mw"] - LIMIT_MW) < 0.3 and view["power_mw"] > 0, view
    assert 'windfarm_apc_turbine_implausible{turbine="T1"} 1.0' in metrics

    codes = farm.stop()
    assert codes == dict.fromkeys(codes, 0), codes
    log = farm.stderr("farm-controller")
    assert "dropped payload on" in log and "p_gen_w" in log
