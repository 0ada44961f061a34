"""The TSO API with the real farm: router, plant, three turbine agents and the farm controller
as processes in real time, and the API under uvicorn on a free port. Every grid-code function
goes through HTTP -> Zenoh -> farm controller -> turbine demands; the HTTP-to-demand latency
is measured (print it with ``pytest -s``)."""

from __future__ import annotations

import json
import math
import os
import random
import re
import signal
import statistics
import subprocess
import sys
import threading
import time
import uuid

import httpx
import pytest
from conftest import REPO_ROOT

from tests.support import BusWatcher, Farm
from windfarm_apc.base.protocol import FarmState, SetpointCommand, TurbineDemand
from windfarm_apc.base.zenoh_config import free_tcp_port
from windfarm_apc.tools.launcher import SERVICES, LaunchPlan
from windfarm_apc_services.farm_controller.laws.params import DEFAULT_DEMAND_RAMP_DOWN_W_S

TURBINES = ("T1", "T2", "T3")  # scenarios/study-realtime.yaml
ALPHA = (1 / 6, 1 / 3, 1 / 2)
SCENARIO_MW = 9.0  # its constant reference
DT_S = 0.1
TOKEN = "sys-" + uuid.uuid4().hex
AUTH = {"Authorization": f"Bearer {TOKEN}"}
# HTTP -> demands: the command waits at most one control period for the next tick, plus
# transport (loopback Zenoh, a few ms) and the HTTP request itself; generous for a shared CI box
LATENCY_BOUND_S = DT_S + 0.15
N_LATENCY_SAMPLES = 20
SETTLED_W = 0.3e6  # the farm's power this close to its reference: at rest


class LiveFarm:
    def __init__(self, farm_id: str, url: str, http: httpx.Client, watcher: BusWatcher) -> None:
        self.farm_id = farm_id
        self.url = url
        self.http = http
        self.watcher = watcher

    def write(self, method: str, path: str, body: dict | None = None) -> dict:
        kwargs = {"headers": AUTH} if body is None else {"headers": AUTH, "json": body}
        response = self.http.request(method, path, **kwargs)
        assert response.status_code == 200, response.text
        return response.json()

    def reset(self) -> None:
        for path in (
            "/v1/setpoints",
            "/v1/setpoints/delta",
            "/v1/setpoints/gradient",
            "/v1/setpoints/stop",
            "/v1/schedule",
        ):
            self.write("DELETE", path)
        self.write("PUT", "/v1/frequency/response", {})
        self.write("POST", "/v1/frequency", {"frequency_hz": 50.0})


def watcher(endpoint: str, farm_id: str) -> BusWatcher:
    """Every FarmState, TurbineDemand and SetpointCommand of the farm, stamped with the wall
    time of arrival (the latencies compare it with the messages' ``sent_wall_time_s``)."""
    return BusWatcher(
        endpoint,
        farm_id,
        (FarmState, TurbineDemand, SetpointCommand),
        clock=time.time,
        connect_timeout_ms=5000,
    )


def live_farm_plan(endpoint: str, farm_id: str, api_port: int) -> tuple[LaunchPlan, dict]:
    """What ``up`` would start for this farm (with the API), and the test's own arguments."""
    plan = LaunchPlan(
        scenario="study-realtime",
        clock="realtime",
        connect=endpoint,
        turbine_ids=TURBINES,
        farm_id=farm_id,
        extra_args=("--zenoh-connect-timeout-ms", "5000"),
        api_port=api_port,
        api_token=TOKEN,
        # a release at 10 MW/s: the tests after a stop see the farm back within a second
        farm_controller_args=("--release-gradient-mw-per-min", "600"),
    )
    extra = {
        "tso-api": (
            "--zenoh-connect-timeout-ms",
            "5000",
            "--ack-timeout-s",
            "3",
            "--stream-period-s",
            "0.2",
        )
    }
    return plan, extra


def assert_no_log_holds(secret: str, logs: dict[str, str]) -> None:
    """``secret`` in none of the children's log files (read after they exited)."""
    assert logs, "no log file to look at"
    leaked = sorted(name for name, text in logs.items() if secret in text)
    assert not leaked, f"the API token is in {leaked}"


@pytest.fixture(scope="module")
def live_farm(zenoh_router, tmp_path_factory):
    farm_id = "tsosys" + uuid.uuid4().hex[:10]
    port = free_tcp_port()
    plan, extra = live_farm_plan(zenoh_router.endpoint, farm_id, port)
    farm = Farm(
        plan, tmp_path_factory.mktemp("tso-system-logs"), builders=SERVICES, extra_args=extra
    )
    try:
        farm.start_all()
        url = f"http://127.0.0.1:{port}"
        with (
            httpx.Client(base_url=url, timeout=10.0) as http,
            watcher(zenoh_router.endpoint, farm_id) as watch,
        ):
            deadline = time.monotonic() + 30.0
            while True:
                response = http.get("/v1/farm")
                if response.status_code == 200 and response.json()["live_turbines"] == 3:
                    break
                assert time.monotonic() < deadline, f"the farm never came up: {response.text}"
                time.sleep(0.1)
            yield LiveFarm(farm_id, url, http, watch)
    finally:
        codes = farm.stop()
    assert codes == dict.fromkeys(codes, 0), f"exit codes {codes}"
    logs = farm.logs()
    # not vacuous: the API's log holds the requests made (uvicorn's access log; the fixture's
    # own GET /v1/farm at least)
    assert "GET /v1/farm" in logs["tso-api.err"], sorted(logs)
    assert_no_log_holds(TOKEN, logs)


@pytest.fixture
def farm(live_farm) -> LiveFarm:
    live_farm.reset()
    live_farm.watcher.wait_state(lambda s: s.reference_source == "scenario")
    return live_farm


# ---------------------------------------------------------------------------- latency


def test_a_posted_setpoint_reaches_the_turbine_demands_within_one_period(farm):
    w = farm.watcher
    sent_latencies, received_latencies, http_s, to_bus, bus_to_demand, state_sent = (
        [],
        [],
        [],
        [],
        [],
        [],
    )
    phase = random.Random(5)
    for k in range(N_LATENCY_SAMPLES + 1):
        # each step from a farm at its reference: a step that comes while the turbines are still
        # ramping towards the last one moves the demands by less than the step (a turbine above
        # its new target is sent what it makes next tick on its way down, not the target)
        w.wait_state(lambda s: abs(s.total_power_w - s.reference_w) < SETTLED_W, timeout_s=20.0)
        # posts at random phases of the control period (right after a step they would wait
        # for almost a whole period, right before one hardly at all)
        time.sleep(phase.uniform(0.0, DT_S))
        # well inside what the turbines can make (T3, the most waked, makes about 2.6 MW): near
        # it a saturated turbine keeps its share and the demands move by less than the step
        target_mw = 4.0 if k % 2 == 0 else 5.0
        reference_before_w = w.latest().reference_w
        started = time.time()
        answer = farm.write("POST", "/v1/setpoints", {"power_mw": target_mw})
        http_s.append(time.time() - started)
        assert answer["applied"] is True
        assert answer["in_force"]["reference_mw"] == pytest.approx(target_mw)
        state = w.state_applying(answer["command_id"])
        assert state.reference_w == target_mw * 1e6 and state.reference_source == "absolute"
        # the demands computed in the same step carry the state's tick (applied at that tick)
        got = w.demands_at(state.tick, 3)
        before = w.demands_at(state.tick - 1, 3)
        change_w = sum(got[t][1].p_dem_w for t in TURBINES) - sum(
            before[t][1].p_dem_w for t in TURBINES
        )
        step_w = target_mw * 1e6 - reference_before_w
        assert math.copysign(1.0, change_w) == math.copysign(1.0, step_w)
        # half the step, or down at least the tick's demand ramp of every turbine (the law
        # lets no demand fall faster: docs/farm-control.md, "Fatigue")
        moved_w = 0.5 * abs(step_w)
        if step_w < 0.0:
            moved_w = min(moved_w, len(TURBINES) * DEFAULT_DEMAND_RAMP_DOWN_W_S * DT_S)
        assert abs(change_w) >= moved_w - 1.0
        if k == 0:
            continue  # the first declares the API's publisher: not a steady-state sample
        command = w.command(answer["command_id"])[1]
        to_bus.append(command.sent_wall_time_s - started)
        bus_to_demand.append(
            max(got[t][1].sent_wall_time_s for t in TURBINES) - command.sent_wall_time_s
        )
        state_sent.append(state.sent_wall_time_s - command.sent_wall_time_s)
        sent_latencies.append(max(got[t][1].sent_wall_time_s for t in TURBINES) - started)
        received_latencies.append(max(got[t][0] for t in TURBINES) - started)
    report = {
        "http_post_to_demand_published_ms": {
            "median": statistics.median(sent_latencies) * 1e3,
            "max": max(sent_latencies) * 1e3,
        },
        "http_post_to_demand_received_ms": {
            "median": statistics.median(received_latencies) * 1e3,
            "p90": sorted(received_latencies)[int(0.9 * len(received_latencies))] * 1e3,
            "max": max(received_latencies) * 1e3,
        },
        "http_round_trip_with_confirmation_ms": {
            "median": statistics.median(http_s) * 1e3,
            "max": max(http_s) * 1e3,
        },
        "http_to_command_on_bus_ms": {
            "median": statistics.median(to_bus) * 1e3,
            "max": max(to_bus) * 1e3,
        },
        "command_on_bus_to_demand_published_ms": {
            "median": statistics.median(bus_to_demand) * 1e3,
            "max": max(bus_to_demand) * 1e3,
        },
        "command_to_state_ms": sorted(round(x * 1e3) for x in state_sent),
        "control_period_ms": DT_S * 1e3,
        "samples": len(sent_latencies),
    }
    print("\nTSO API latency:", json.dumps(report))
    # within one control period plus transport: the median, and all but a rare scheduling hiccup
    # of a shared machine
    assert statistics.median(received_latencies) < LATENCY_BOUND_S, report
    assert sorted(received_latencies)[int(0.9 * len(received_latencies))] < LATENCY_BOUND_S, report


# ---------------------------------------------------------------------------- the functions


def test_absolute_setpoint_the_farm_power_follows(farm):
    # 4.5 MW: every turbine's share (alpha r = 0.75 / 1.5 / 2.25 MW) is below what it can make
    farm.write("POST", "/v1/setpoints", {"power_mw": 4.5})
    # settled: the farm on the setpoint and the turbines at their shares (the default law puts
    # the total on the setpoint first and moves the shares at the turbines' own ramp rates)
    _, state = farm.watcher.settled_after(
        time.time(),
        lambda s: (
            abs(s.total_power_w - 4.5e6) < 0.25e6
            and s.reference_w == 4.5e6
            and all(t.p_gen_w <= t.p_dem_w + 0.2e6 for t in s.turbines)
        ),
        hold_s=1.0,
    )
    assert state.reference_source == "absolute"
    view = farm.http.get("/v1/farm").json()
    assert view["reference_mw"] == 4.5 and view["winner"] == "absolute"
    assert view["power_mw"] == pytest.approx(4.5, abs=0.4)
    # a saturated turbine makes less than its demand; none makes more
    assert all(t["p_gen_mw"] <= t["p_dem_mw"] + 0.2 for t in view["turbines"])


def test_absolute_setpoint_with_ramp(farm):
    answer = farm.write("POST", "/v1/setpoints", {"power_mw": 5.0, "ramp_mw_per_min": 60.0})
    first = farm.watcher.state_applying(answer["command_id"])
    later = farm.watcher.wait_state(lambda s: s.tick >= first.tick + 10)
    # 1 MW/s: 0.1 MW per tick from 9 MW
    assert first.reference_w == pytest.approx(8.9e6)
    assert later.reference_w == pytest.approx(first.reference_w - (later.tick - first.tick) * 0.1e6)
    farm.watcher.wait_state(lambda s: s.reference_w == 5e6, timeout_s=10.0)


def test_delta_constraint_keeps_a_reserve_below_the_available_power(farm):
    farm.write("POST", "/v1/setpoints", {"power_mw": 30.0})
    answer = farm.write("POST", "/v1/setpoints/delta", {"delta_mw": 4.0})
    state = farm.watcher.state_applying(answer["command_id"])
    assert state.available_power_w is not None, "the farm reports no available power"
    assert state.reference_source == "delta"
    assert state.reference_w == pytest.approx(state.available_power_w - 4e6)
    limits = {s.source: s.limit_w for s in state.active_sources}
    assert set(limits) == {"capacity", "absolute", "delta"}


def test_gradient_constraint_limits_the_reference_rate(farm):
    farm.write("POST", "/v1/setpoints/gradient", {"ramp_up_mw_per_min": 30.0})
    answer = farm.write("POST", "/v1/setpoints", {"power_mw": 4.0})
    first = farm.watcher.state_applying(answer["command_id"])
    later = farm.watcher.wait_state(lambda s: s.tick >= first.tick + 10)
    # 0.5 MW/s down (down defaults to up): 0.05 MW per tick
    assert first.reference_source == "gradient"
    assert first.reference_w == pytest.approx(8.95e6)
    assert later.reference_w == pytest.approx(
        first.reference_w - (later.tick - first.tick) * 0.05e6
    )


def test_stop_ramps_the_demands_to_zero_and_release_restores(farm):
    answer = farm.write("POST", "/v1/setpoints/stop", {"ramp_mw_per_min": 600.0})  # 10 MW/s
    assert answer["in_force"]["reference_source"] == "stop"
    state = farm.watcher.wait_state(lambda s: s.reference_w == 0.0, timeout_s=5.0)
    w = farm.watcher
    demands = w.demands_at(state.tick + 2, 3)
    assert all(demands[t][1].p_dem_w == 0.0 for t in TURBINES)
    answer = farm.write("DELETE", "/v1/setpoints/stop")
    # back towards the scenario's reference at the release gradient (here 10 MW/s, 1 MW a tick)
    assert answer["in_force"]["reference_source"] == "release"
    assert 0.0 < answer["in_force"]["reference_mw"] <= 1.0 + 1e-9
    back = farm.watcher.wait_state(lambda s: s.reference_w == SCENARIO_MW * 1e6)
    with farm.watcher.lock:
        rise = [s.reference_w for _, s in farm.watcher.states if state.tick <= s.tick <= back.tick]
    assert max(b - a for a, b in zip(rise, rise[1:])) <= 1e6 + 1.0


def test_deleting_a_limit_returns_at_the_release_gradient_not_at_once(farm):
    """DELETE /v1/setpoints of a 6 MW limit: the reference goes back to the scenario's 9 MW at
    the release gradient (here 10 MW/s, 1 MW a tick), as after a stop; before, it jumped."""
    farm.write("POST", "/v1/setpoints", {"power_mw": 6.0})
    held = farm.watcher.wait_state(lambda s: s.reference_w == 6e6, timeout_s=5.0)
    answer = farm.write("DELETE", "/v1/setpoints")
    assert answer["in_force"]["reference_source"] == "release"
    assert 6.0 < answer["in_force"]["reference_mw"] <= 7.0 + 1e-9
    back = farm.watcher.wait_state(lambda s: s.reference_w == SCENARIO_MW * 1e6)
    with farm.watcher.lock:
        rise = [s.reference_w for _, s in farm.watcher.states if held.tick <= s.tick <= back.tick]
    assert max(b - a for a, b in zip(rise, rise[1:])) <= 1e6 + 1.0
    assert back.reference_source == "scenario"  # the release over


def test_points_schedule(farm):
    body = {
        "kind": "points",
        "interpolation": "hold",
        "points": [{"offset_s": 0.0, "power_mw": 6.5}, {"offset_s": 1.0, "power_mw": 7.5}],
    }
    answer = farm.write("POST", "/v1/schedule", body)
    first = farm.watcher.state_applying(answer["command_id"])
    assert (first.reference_w, first.reference_source) == (6.5e6, "schedule")
    later = farm.watcher.wait_state(lambda s: s.tick >= first.tick + 10)
    assert later.reference_w == 7.5e6  # 1 s = 10 ticks later: the second point


def test_regulation_schedule(farm):
    body = {
        "kind": "regulation",
        "base_mw": 7.0,
        "capacity_mw": 1.5,
        "signal_period_s": 1.0,
        "signal": [1.0, -1.0],
    }
    answer = farm.write("POST", "/v1/schedule", body)
    first = farm.watcher.state_applying(answer["command_id"])
    assert first.reference_w == 8.5e6
    farm.watcher.wait_state(lambda s: s.reference_w == 5.5e6)
    back = farm.watcher.wait_state(lambda s: s.reference_w == 7.0e6)  # the base point after it
    assert back.reference_source == "schedule"


def test_lfsm_o_on_a_posted_frequency(farm):
    farm.write("POST", "/v1/frequency", {"frequency_hz": 50.5})
    # 9 MW * (1 - (50.5 - 50.2) / 50 / 0.05) = 7.92 MW
    state = farm.watcher.wait_state(lambda s: s.reference_source == "lfsm_o")
    assert state.reference_w == pytest.approx(7.92e6)
    assert state.frequency_hz == 50.5
    farm.write("POST", "/v1/frequency", {"frequency_hz": 50.0})
    farm.watcher.wait_state(lambda s: s.reference_source == "scenario")


def test_fsm_after_enabling_it(farm):
    # a 6 MW limit first: the upward response needs headroom (it never asks for more than the
    # farm's available power, which at the scenario's 9 MW is about all the farm makes)
    assert farm.write("POST", "/v1/setpoints", {"power_mw": 6.0})["applied"] is True
    answer = farm.write("PUT", "/v1/frequency/response", {"fsm_enabled": True, "fsm_droop": 0.1})
    assert answer["applied"] is True
    farm.write("POST", "/v1/frequency", {"frequency_hz": 49.91})
    # +30 MW * (0.09 - 0.01) / 50 / 0.1 = +0.48 MW
    state = farm.watcher.wait_state(lambda s: s.reference_source == "fsm")
    assert state.reference_w == pytest.approx(6.48e6)


# ---------------------------------------------------------------------------- reading, refusing


def test_farm_view_stream_and_metrics_of_the_real_farm(farm):
    view = farm.http.get("/v1/farm").json()
    assert view["live_turbines"] == 3 and [t["id"] for t in view["turbines"]] == list(TURBINES)
    assert 0.0 < view["power_mw"] < 30.0
    events, started = [], time.monotonic()
    with farm.http.stream("GET", "/v1/farm/stream", params={"limit": 3}) as response:
        for line in response.iter_lines():
            if line.startswith("data:"):
                events.append(json.loads(line[5:]))
    assert len(events) == 3 and time.monotonic() - started < 3.0
    assert events[-1]["tick"] > events[0]["tick"]
    metrics = farm.http.get("/metrics").text
    assert "windfarm_apc_farm_live_turbines 3.0" in metrics


def test_a_wrong_token_or_bad_input_changes_nothing_on_the_real_farm(farm):
    before = farm.watcher.latest()
    assert (
        farm.http.post(
            "/v1/setpoints", json={"power_mw": 2.0}, headers={"Authorization": "Bearer nope"}
        ).status_code
        == 401
    )
    assert farm.http.post("/v1/setpoints", json={"power_mw": 31.0}, headers=AUTH).status_code == 422
    after = farm.watcher.wait_state(lambda s: s.tick >= before.tick + 5)
    assert (after.reference_w, after.reference_source) == (SCENARIO_MW * 1e6, "scenario")


def test_the_api_refuses_to_start_without_a_router(processes):
    process = processes.python_module(
        "windfarm_apc_services.tso_api",
        "--zenoh-connect",
        f"tcp/127.0.0.1:{free_tcp_port()}",
        "--zenoh-connect-timeout-ms",
        "300",
        "--api-port",
        str(free_tcp_port()),
        env={"WINDFARM_APC_API_TOKEN": TOKEN},
    )
    code = process.wait(30)
    stderr = processes.stderr(process)
    assert code == 1, stderr
    assert "cannot open a Zenoh session" in stderr, stderr


# ---------------------------------------------------------------------------- windfarm-apc up


def test_up_starts_the_api_prints_a_generated_token_and_a_curl_that_works(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "WINDFARM_APC_API_TOKEN"}
    env["PYTHONUNBUFFERED"] = "1"
    port = free_tcp_port()
    # stdout read below; stderr (up's and its children's logs) to a file: a pipe nobody reads
    # would block them once full
    with open(tmp_path / "up.err", "w") as stderr:
        up = subprocess.Popen(
            # the text format: the start-up block a person reads, the stop table
            [
                sys.executable,
                "-m",
                "windfarm_apc.tools.cli",
                "up",
                "--router-listen",
                f"tls/127.0.0.1:{free_tcp_port()}",
                "--api-port",
                str(port),
                "--log-level",
                "WARNING",
                "--run-dir",
                str(tmp_path / "run"),
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
            cwd=REPO_ROOT,
        )
    lines: list[str] = []
    try:
        reader = threading.Thread(
            target=lambda: lines.extend(iter(up.stdout.readline, "")), daemon=True
        )
        reader.start()
        deadline = time.monotonic() + 30.0
        while not any(line.startswith("  try:") for line in lines):  # up's start-up block
            assert time.monotonic() < deadline and up.poll() is None, lines
            time.sleep(0.05)
        token_line = next(line for line in lines if line.startswith("  API token:"))
        assert "(generated; set WINDFARM_APC_API_TOKEN" in token_line
        token = token_line.split(":", 1)[1].split()[0]
        assert len(token) >= 24
        curl = next(line for line in lines if line.startswith("  try:")).split(":", 1)[1].strip()
        assert f"http://127.0.0.1:{port}/v1/setpoints" in curl and token in curl
        url = f"http://127.0.0.1:{port}"
        with httpx.Client(base_url=url, timeout=5.0) as http:
            while True:  # the farm controller's first state reaches the API
                try:
                    if http.get("/v1/farm").status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                assert time.monotonic() < deadline + 30.0 and up.poll() is None, lines
                time.sleep(0.1)
            # the printed command, pasted into a shell
            result = subprocess.run(
                ["bash", "-c", curl + " --silent --show-error"],
                capture_output=True,
                text=True,
                timeout=30,
            )
            assert result.returncode == 0, result.stderr
            answer = json.loads(result.stdout)
            assert answer["command"]["power_w"] == 8e6
            assert answer["in_force"]["reference_mw"] == 8.0
            assert http.post("/v1/setpoints", json={"power_mw": 5.0}).status_code == 401
        up.send_signal(signal.SIGINT)
        assert up.wait(20.0) == 0
        reader.join(5.0)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait(5.0)
        up.stdout.close()
    # up's stop table: every service with its exit code
    codes = {
        m.group(1): int(m.group(2))
        for line in lines
        if (m := re.match(r"^  (\S+) +(-?\d+)  ", line))
    }
    assert codes.get("tso-api") == 0 and len(codes) >= 6 and set(codes.values()) == {0}, lines
    # no token in any log; the run folder and its files are this user's only
    run = tmp_path / "run"
    assert (run / "logs" / "up.log").stat().st_size > 0
    for path in run.rglob("*"):
        mode = path.stat().st_mode & 0o777
        assert mode & 0o077 == 0, f"{path} is mode {mode:o}"
        if path.is_file() and path.name != "api-token" and path.suffix in (".log", ".json", ""):
            assert token not in path.read_text(errors="replace"), f"the API token is in {path}"
    assert (run / "api-token").read_text().strip() == token
    assert (run.stat().st_mode & 0o777) == 0o700
