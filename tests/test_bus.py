"""Zenoh plumbing over a real router on loopback: config, pub/sub of every message, liveliness,
clean shutdown on SIGINT/SIGTERM, hostile payloads. Every test leaves no process behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from tests.support.messages import example_messages
from windfarm_apc.base import protocol, runtime
from windfarm_apc.base import zenoh_config as zenoh_config_module
from windfarm_apc.base.bus import Bus, LivenessTracker
from windfarm_apc.base.protocol import MESSAGE_TYPES, TurbineDemand, TurbineStatus
from windfarm_apc.base.runtime import ServiceRunner
from windfarm_apc.base.zenoh_config import free_tcp_port, run_router, zenoh_config

pytestmark = pytest.mark.usefixtures("no_leftover_children")

DEMO = ["windfarm_apc.tools.cli", "bus"]  # windfarm-apc bus demo|ping|alive
PYTHON = sys.executable
REPO_ROOT = Path(__file__).resolve().parents[1]


def _get(config: zenoh.Config, key: str):
    return json.loads(config.get_json(key))


# ---------------------------------------------------------------------------- config


def test_zenoh_config_sets_what_it_is_given(tmp_path) -> None:
    config = zenoh_config("client", ["tcp/127.0.0.1:1234"], lease_ms=1500, connect_timeout_ms=250)
    assert _get(config, "mode") == "client"
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:1234"]
    assert _get(config, "transport/link/tx/lease") == 1500
    assert _get(config, "connect/timeout_ms") == 250
    assert _get(config, "scouting/multicast/enabled") is False

    config_file = tmp_path / "peer.json5"
    config_file.write_text(
        '{ mode: "peer", connect: { endpoints: ["tcp/10.0.0.1:7447"] }, // comment\n}'
    )
    from_file = zenoh_config(None, config_file=config_file, multicast_scouting=None)
    assert _get(from_file, "mode") == "peer"
    assert _get(from_file, "connect/endpoints") == ["tcp/10.0.0.1:7447"]
    overridden = zenoh_config("client", ["tcp/127.0.0.1:9"], config_file=config_file)
    assert _get(overridden, "mode") == "client"
    assert _get(overridden, "connect/endpoints") == ["tcp/127.0.0.1:9"]
    extra = zenoh_config(extra_json5={"transport/link/tx/keep_alive": 2})
    assert _get(extra, "transport/link/tx/keep_alive") == 2


def test_zenoh_config_names_what_is_wrong(tmp_path) -> None:
    with pytest.raises(ValueError, match="mode"):
        zenoh_config("server")
    with pytest.raises(ValueError, match="lease_ms"):
        zenoh_config(lease_ms=0)
    with pytest.raises(ValueError, match="no/such/key"):
        zenoh_config(extra_json5={"no/such/key": 1})
    with pytest.raises(ValueError, match="config_file"):
        zenoh_config(config_file=tmp_path / "missing.json5")
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(ValueError, match="not a valid Zenoh config"):
        zenoh_config(config_file=broken)


def test_endpoint_helpers() -> None:
    assert zenoh_config_module.parse_tcp_endpoint("tcp/127.0.0.1:7447") == ("127.0.0.1", 7447)
    assert zenoh_config_module.parse_tcp_endpoint("tcp/[::1]:7447#iface=lo") == ("::1", 7447)
    with pytest.raises(ValueError, match="endpoint"):
        zenoh_config_module.parse_tcp_endpoint("udp/127.0.0.1:7447")
    port = free_tcp_port()
    with pytest.raises(TimeoutError, match=str(port)):
        zenoh_config_module.wait_for_endpoint(f"tcp/127.0.0.1:{port}", timeout_s=0.2)


def test_client_without_router_fails_with_connection_error() -> None:
    config = zenoh_config("client", [f"tcp/127.0.0.1:{free_tcp_port()}"], connect_timeout_ms=0)
    with pytest.raises(ConnectionError, match="Zenoh session"):
        Bus(config, "farm1").open()


# ---------------------------------------------------------------------------- pub/sub


def _receive_n(receiver: Bus, n: int, timeout_s: float = 5.0) -> list[protocol.Message]:
    got: list[protocol.Message] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        message = receiver.receive(timeout_s=0.05)
        if message is not None:
            got.append(message)
    return got


def _wait_until_subscribed(sender: Bus, key: str, timeout_s: float = 5.0) -> None:
    """Zenoh declarations propagate asynchronously: wait until the publisher sees a match."""
    publisher = sender.publisher(key)
    deadline = time.monotonic() + timeout_s
    while not publisher.matching_status.matching:
        assert time.monotonic() < deadline, f"no subscriber matched {key}"
        time.sleep(0.01)


def test_every_message_type_round_trips_through_the_router(client_config, farm_id) -> None:
    messages = example_messages(farm_id, "T2")
    with Bus(client_config(), farm_id) as sender, Bus(client_config(), farm_id) as receiver:
        for cls in MESSAGE_TYPES:
            receiver.subscribe(cls)
        for message in messages:
            _wait_until_subscribed(sender, protocol.key_of(message))
        before_s = time.time()
        sent = [sender.publish(message) for message in messages]
        got = _receive_n(receiver, len(messages))
        assert receiver.decoder.n_rejected == 0
    assert got == sent  # same order, every field equal, floats exact
    for original, sent_message in zip(messages, sent):
        assert sent_message.sent_wall_time_s >= before_s  # stamped at send
        assert sent_message.model_copy(update={"sent_wall_time_s": 0.0}) == original


def test_subscribe_to_one_turbine_gets_only_its_messages(client_config, farm_id) -> None:
    with Bus(client_config(), farm_id) as sender, Bus(client_config(), farm_id) as receiver:
        receiver.subscribe(TurbineDemand, protocol.TurbineDemand.key(farm_id, "T2"))
        _wait_until_subscribed(sender, protocol.TurbineDemand.key(farm_id, "T2"))
        for turbine_id in ("T1", "T2", "T3"):
            sender.publish(
                TurbineDemand(
                    farm_id=farm_id, tick=1, time_s=0.1, turbine_id=turbine_id, p_dem_w=1e6
                )
            )
        got = _receive_n(receiver, 1)
        time.sleep(0.1)
        assert receiver.receive_all() == []
    assert [m.turbine_id for m in got] == ["T2"]


def test_pull_bus_drains_zenoh_channels_by_tick_and_still_rejects_bad_payloads(
    client_config, farm_id
) -> None:
    # A recorder's bus: samples wait in Zenoh's ring channels, no Python on Zenoh's thread.
    with (
        Bus(client_config(), farm_id) as sender,
        Bus(client_config(), farm_id) as watcher,
        Bus(client_config(), farm_id, pull=True, queue_capacity=100) as recorder,
    ):
        for bus in (recorder, watcher):
            bus.subscribe(TurbineDemand)
            bus.subscribe(TurbineStatus)
        for key in (
            protocol.TurbineDemand.key(farm_id, "T1"),
            protocol.TurbineStatus.key(farm_id, "T1"),
        ):
            _wait_until_subscribed(sender, key)
        example = example_messages(farm_id, "T1")
        status = next(m for m in example if isinstance(m, TurbineStatus))
        for tick in (2, 1, 3):  # published out of tick order, statuses before demands
            sender.publish(status.model_copy(update={"tick": tick}))
            sender.publish(
                TurbineDemand(
                    farm_id=farm_id, tick=tick, time_s=0.1 * tick, turbine_id="T1", p_dem_w=1e6
                )
            )
        sender.put_raw(protocol.TurbineDemand.key(farm_id, "T1"), b"{not json")
        assert len(_receive_n(watcher, 6)) == 6  # everything is through the router
        time.sleep(0.2)
        got = recorder.receive_all()  # one drain
        assert recorder.receive(timeout_s=0.05) is None  # nothing more, and receive() polls
        assert recorder.decoder.counts()["not_json"] == 1
    assert [m.tick for m in got] == [1, 1, 2, 2, 3, 3]
    # within a tick, subscription order: the demand (subscribed first) before the status
    assert [type(m) for m in got[:2]] == [TurbineDemand, TurbineStatus]


def test_pull_bus_receive_hands_out_one_message_at_a_time(client_config, farm_id) -> None:
    with (
        Bus(client_config(), farm_id) as sender,
        Bus(client_config(), farm_id, pull=True) as recorder,
    ):
        recorder.subscribe(TurbineDemand)
        _wait_until_subscribed(sender, protocol.TurbineDemand.key(farm_id, "T1"))
        for tick in range(3):
            sender.publish(
                TurbineDemand(farm_id=farm_id, tick=tick, time_s=0.0, turbine_id="T1", p_dem_w=1.0)
            )
        first = recorder.receive(timeout_s=5.0)
        time.sleep(0.2)
        rest = recorder.receive_all()  # what receive() drained but did not hand out is kept
    assert [first.tick] + [m.tick for m in rest] == [0, 1, 2]


def test_freeze_heap_leaves_a_full_collection_nothing_to_scan() -> None:
    # In a child process: freezing pytest's own heap would keep its garbage for good.
    code = (
        "import gc, time, windfarm_apc_services.plant.node, windfarm_apc.base.runtime as r\n"
        "n = r.freeze_heap()\n"
        "t = time.perf_counter(); gc.collect(); print(n, len(gc.get_objects()))\n"
    )
    out = subprocess.run(
        [PYTHON, "-c", code], capture_output=True, text=True, check=True, cwd=REPO_ROOT, timeout=60
    ).stdout.split()
    frozen, still_tracked = int(out[0]), int(out[1])
    assert frozen > 10_000  # numpy, scipy, pydantic, zenoh ...
    assert still_tracked < frozen / 100


def test_slow_garbage_collections_are_logged(monkeypatch, caplog) -> None:
    import gc

    monkeypatch.setattr(runtime, "SLOW_COLLECTION_S", -1.0)  # every collection is "slow"
    gc.callbacks.append(runtime._log_slow_collection)
    try:
        with caplog.at_level("WARNING", logger="windfarm_apc.base.runtime"):
            gc.collect()
    finally:
        gc.callbacks.remove(runtime._log_slow_collection)
    assert "garbage collection of generation 2 took" in caplog.text


def test_declared_publishers_are_matched_before_the_first_message(client_config, farm_id) -> None:
    key = protocol.TurbineDemand.key(farm_id, "T1")
    with Bus(client_config(), farm_id) as sender, Bus(client_config(), farm_id) as receiver:
        receiver.subscribe(TurbineDemand, key)
        sender.declare_publishers(key)
        declared = sender.publisher(key)
        _wait_until_subscribed(sender, key)  # the declared publisher sees the subscriber
        assert sender.publisher(key) is declared  # publish() will use it, not declare anew
        assert sender.n_published == 0


def test_bus_refuses_a_message_of_another_farm(client_config, farm_id) -> None:
    with Bus(client_config(), farm_id) as sender:
        with pytest.raises(ValueError, match="farm"):
            sender.publish(
                TurbineDemand(farm_id="elsewhere", tick=0, time_s=0.0, turbine_id="T1", p_dem_w=0.0)
            )


def test_embedded_router_in_process() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    config = zenoh_config("client", [endpoint], connect_timeout_ms=5000)
    with run_router(endpoint):
        with Bus(config, "farm1") as a, Bus(config, "farm1") as b:
            b.subscribe(TurbineDemand)
            key = protocol.TurbineDemand.key("farm1", "T1")
            _wait_until_subscribed(a, key)
            a.publish(
                TurbineDemand(farm_id="farm1", tick=7, time_s=0.7, turbine_id="T1", p_dem_w=2e6)
            )
            [got] = _receive_n(b, 1)
    assert got.tick == 7 and got.p_dem_w == 2e6
    with pytest.raises(ConnectionError):  # the router is gone with the block
        Bus(zenoh_config("client", [endpoint], connect_timeout_ms=0), "farm1").open()


# ---------------------------------------------------------------------------- hostile payloads


def test_hostile_payloads_are_dropped_and_counted_while_the_loop_runs(
    client_config, farm_id
) -> None:
    t1, t2 = protocol.TurbineDemand.key(farm_id, "T1"), protocol.TurbineDemand.key(farm_id, "T2")

    def demand(**changes) -> bytes:
        fields = {
            "farm_id": farm_id,
            "tick": 1,
            "time_s": 0.1,
            "turbine_id": "T1",
            "p_dem_w": 3e6,
            **changes,
        }
        return json.dumps(fields).encode()

    hostile = [  # (key, payload, reason)
        (t1, os.urandom(300), "not_json"),
        (t1, b"", "not_json"),
        (t1, b"[1, 2]", "invalid"),
        (t1, demand(p_dem_w="3e6"), "invalid"),
        (t1, demand(p_dem_w=float("nan")), "invalid"),
        (t1, demand(p_dem_w=float("inf")), "invalid"),
        (t1, demand(tick=-1), "invalid"),
        (t1, demand(extra=1), "invalid"),
        (t1, demand(farm_id="other"), "wrong_farm"),
        (t2, demand(turbine_id="T1"), "wrong_turbine"),
        (t1, b" " * (protocol.MAX_PAYLOAD_BYTES + 1), "too_large"),
        # under Zenoh's bound (zenoh_config.MAX_MESSAGE_BYTES: a larger one never arrives,
        # tests/test_trust.py), over the decoder's: refused before it is copied
        (t1, b"x" * 200_000, "too_large"),
    ]
    with Bus(client_config(), farm_id) as attacker, Bus(client_config(), farm_id) as service:
        service.subscribe(TurbineDemand)  # every turbine's demand key of this farm
        _wait_until_subscribed(attacker, t1)
        _wait_until_subscribed(attacker, t2)
        for key, payload, _reason in hostile:
            attacker.put_raw(key, payload)
        attacker.session.delete(t1)
        sent = attacker.publish(
            TurbineDemand(farm_id=farm_id, tick=9, time_s=0.9, turbine_id="T1", p_dem_w=4e6)
        )
        got = _receive_n(service, 1)
        counts = service.decoder.counts()
    assert got == [sent]
    expected = {"delete": 1}
    for *_rest, reason in hostile:
        expected[reason] = expected.get(reason, 0) + 1
    assert {k: v for k, v in counts.items() if k != "accepted" and v} == expected
    assert counts["accepted"] == 1


def _start_demo(processes, endpoint: str, farm_id: str, *extra: str, env=None) -> subprocess.Popen:
    process = processes.python_module(
        *DEMO,
        "demo",
        "--farm-id",
        farm_id,
        "--zenoh-connect",
        endpoint,
        "--turbine-id",
        "T1",
        *extra,
        env=env,
    )
    processes.reader(process).wait_for_event("ready", 10.0)
    return process


def _echo(bus: Bus, farm_id: str, tick: int, timeout_s: float = 5.0) -> TurbineStatus:
    bus.publish(
        TurbineDemand(
            farm_id=farm_id, tick=tick, time_s=tick * 0.1, turbine_id="T1", p_dem_w=1e6 + tick
        )
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        reply = bus.receive(timeout_s=0.05)
        if isinstance(reply, TurbineStatus) and reply.tick == tick:
            return reply
    raise AssertionError(f"no echo of tick {tick}")


def test_demo_service_survives_hostile_payloads_and_reports_them(
    processes, router_endpoint, client_config, farm_id
) -> None:
    demo = _start_demo(processes, router_endpoint, farm_id)
    with Bus(client_config(), farm_id) as tester:
        tester.subscribe(TurbineStatus, protocol.TurbineStatus.key(farm_id, "T1"))
        _wait_until_subscribed(tester, protocol.TurbineDemand.key(farm_id, "T1"))
        assert _echo(tester, farm_id, 1).p_dem_w == 1e6 + 1
        key = protocol.TurbineDemand.key(farm_id, "T1")
        hostile = [b"\x00\xff" * 10, b"{}", b"[]", b"null", b'{"farm_id": NaN}', b"x" * 70_000]
        for payload in hostile:
            tester.put_raw(key, payload)
        tester.put_raw(
            key,
            protocol.encode(
                TurbineDemand(farm_id=farm_id, tick=2, time_s=0.2, turbine_id="T1", p_dem_w=1.0)
            ).replace(b'"T1"', b'"T9"'),
        )
        assert _echo(tester, farm_id, 3).p_dem_w == 1e6 + 3  # still serving
    demo.send_signal(signal.SIGINT)
    assert demo.wait(5.0) == 0
    stopped = processes.reader(demo).wait_for_event("stopped", 2.0)
    assert stopped["accepted"] == 2
    assert stopped["not_json"] == 1
    assert stopped["invalid"] == 4  # {}, [], null, NaN
    assert stopped["too_large"] == 1
    assert stopped["wrong_turbine"] == 1


# ---------------------------------------------------------------------------- liveliness


def test_liveliness_put_then_delete_when_the_token_process_is_killed(
    processes, router_endpoint, client_config, farm_id
) -> None:
    with Bus(client_config(), farm_id) as watcher:
        tracker = watcher.track_liveliness(protocol.alive_turbine_key_all(farm_id))
        assert tracker.alive() == frozenset()
        demo = _start_demo(processes, router_endpoint, farm_id, "--lease-ms", "500")
        assert tracker.wait_until(
            lambda alive: protocol.alive_turbine_key(farm_id, "T1") in alive, 5.0
        )
        assert tracker.turbine_ids() == {"T1"}
        # a tracker declared after the token sees it through history
        late = watcher.track_liveliness(protocol.alive_key_all(farm_id))
        assert late.wait_until(bool, 5.0) and late.turbine_ids() == {"T1"}
        demo.send_signal(signal.SIGKILL)
        killed_s = time.monotonic()
        assert tracker.wait_until(lambda alive: not alive, 5.0), "DELETE not seen after SIGKILL"
        lost_after_s = time.monotonic() - killed_s
        assert demo.wait(2.0) == -signal.SIGKILL
        assert tracker.n_events == 2  # one PUT, one DELETE
    assert lost_after_s < 3.0


def test_liveliness_delete_on_clean_exit(
    processes, router_endpoint, client_config, farm_id
) -> None:
    changes: list[tuple[str, bool]] = []
    with Bus(client_config(), farm_id) as watcher:
        tracker = watcher.track_liveliness(
            protocol.alive_key_all(farm_id), on_change=lambda k, a: changes.append((k, a))
        )
        demo = _start_demo(processes, router_endpoint, farm_id)
        assert tracker.wait_until(bool, 5.0)
        demo.send_signal(signal.SIGTERM)
        assert demo.wait(5.0) == 0
        assert tracker.wait_until(lambda alive: not alive, 5.0)
    key = protocol.alive_turbine_key(farm_id, "T1")
    assert changes == [(key, True), (key, False)]


def test_liveness_tracker_wait_stops_on_stop_event(client_config, farm_id) -> None:
    stop = threading.Event()
    stop.set()
    with Bus(client_config(), farm_id) as watcher:
        tracker = watcher.track_liveliness(protocol.alive_key_all(farm_id))
        started_s = time.monotonic()
        assert tracker.wait_until(bool, 10.0, stop) is False
    assert time.monotonic() - started_s < 1.0
    assert isinstance(tracker, LivenessTracker)


# ---------------------------------------------------------------------------- shutdown


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_service_exits_0_within_5_s_of_a_signal(
    processes, router_endpoint, client_config, farm_id, signum
) -> None:
    demo = _start_demo(processes, router_endpoint, farm_id)
    with Bus(client_config(), farm_id) as tester:
        tester.subscribe(TurbineStatus, protocol.TurbineStatus.key(farm_id, "T1"))
        _wait_until_subscribed(tester, protocol.TurbineDemand.key(farm_id, "T1"))
        for tick in range(5):  # subscribers, token, publisher all busy
            _echo(tester, farm_id, tick)
        # keep it busy receiving while the signal arrives and while it shuts down: callbacks
        # in flight at exit are what hangs a careless zenoh-python process
        flooding = threading.Event()
        flooding.set()

        def flood() -> None:
            tick = 5
            while flooding.is_set():
                tester.publish(
                    TurbineDemand(
                        farm_id=farm_id, tick=tick, time_s=0.0, turbine_id="T1", p_dem_w=1.0
                    )
                )
                tick += 1
                time.sleep(0.0002)

        flooder = threading.Thread(target=flood)
        flooder.start()
        try:
            time.sleep(0.3)
            signalled_s = time.monotonic()
            demo.send_signal(signum)
            try:
                code = demo.wait(5.0)
            except subprocess.TimeoutExpired:
                code = None
            exit_s = time.monotonic() - signalled_s
        finally:
            flooding.clear()
            flooder.join()
    assert code == 0
    assert exit_s < 5.0
    stopped = processes.reader(demo).wait_for_event("stopped", 2.0)
    assert stopped["accepted"] >= 5
    assert signal.Signals(signum).name in processes.stderr(demo)


def test_service_runner_turns_signals_into_a_stop_event() -> None:
    previous = signal.getsignal(signal.SIGTERM)
    with ServiceRunner("test") as runner:
        os.kill(os.getpid(), signal.SIGTERM)
        assert runner.stop_event.wait(2.0)
        assert runner.stop_reason == "SIGTERM"
        with pytest.raises(KeyboardInterrupt):  # a second signal is not ignored
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)
    assert signal.getsignal(signal.SIGTERM) is previous


def test_service_with_a_wrong_setting_fails_at_start_with_code_2() -> None:
    result = subprocess.run(
        [PYTHON, "-m", *DEMO, "demo", "--turbine-id", "T/1", "--dt-s", "0"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert result.returncode == 2
    assert "turbine_id" in result.stderr and "dt_s" in result.stderr


def test_service_without_router_exits_1_with_a_clear_message() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    result = subprocess.run(
        [
            PYTHON,
            "-m",
            *DEMO,
            "demo",
            "--zenoh-connect",
            endpoint,
            "--zenoh-connect-timeout-ms",
            "0",
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert result.returncode == 1
    assert (
        "cannot open a Zenoh session" in result.stderr
        and endpoint.partition("/")[2] in result.stderr
    )


# ---------------------------------------------------------------------------- tools


def test_ping_measures_round_trips_through_the_router(processes, router_endpoint, farm_id) -> None:
    _start_demo(processes, router_endpoint, farm_id)
    result = subprocess.run(
        [
            PYTHON,
            "-m",
            *DEMO,
            "ping",
            "--farm-id",
            farm_id,
            "--zenoh-connect",
            router_endpoint,
            "--count",
            "50",
            "--warmup",
            "5",
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 0, result.stderr
    latency = json.loads(result.stdout.strip().splitlines()[-1])
    assert latency["count"] == 50
    assert 0.0 < latency["p50_ms"] <= latency["p99_ms"] <= latency["max_ms"] < 2000.0


def test_alive_health_check(processes, router_endpoint, farm_id) -> None:
    _start_demo(processes, router_endpoint, farm_id)
    common = ["--farm-id", farm_id, "--zenoh-connect", router_endpoint, "--timeout-s", "2"]
    up = subprocess.run(
        [PYTHON, "-m", *DEMO, "alive", "--role", "turbine", "--turbine-id", "T1", *common],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert up.returncode == 0 and "alive" in up.stdout
    down = subprocess.run(
        [PYTHON, "-m", *DEMO, "alive", "--role", "plant", *common[:-1], "0.3"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert down.returncode == 1 and "not alive" in down.stdout
    missing_id = subprocess.run(
        [PYTHON, "-m", *DEMO, "alive", "--role", "turbine", *common],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert missing_id.returncode == 2 and "turbine_id" in missing_id.stderr


def test_router_process_stops_cleanly_and_frees_its_port(start_router) -> None:
    router = start_router(lease_ms=1000)
    router.process.send_signal(signal.SIGINT)
    assert router.process.wait(5.0) == 0
    deadline = time.monotonic() + 2.0
    while True:
        try:
            zenoh_config_module.wait_for_endpoint(router.endpoint, timeout_s=0.05)
        except TimeoutError:
            break  # nothing listens any more
        assert time.monotonic() < deadline, "router port still open"
