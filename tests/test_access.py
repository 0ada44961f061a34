"""Only those allowed can command the farm: Zenoh access control and TLS, the API token, and
listeners on loopback.

A router configured as ``up`` and ``deploy/zenoh/router-secure.json5`` configure it (mutual TLS,
access control: ``zenoh_config.farm_router_json5``, the deployed files checked against it) with
certificates made here by ``windfarm-apc certs`` (a CA, the router, one per service identity,
and a ``visitor`` the CA signed but the access control does not know); services connect as
``deploy/zenoh/client-secure.json5`` does (``farm_client_json5``), from JSON files in a
temporary folder.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import psutil
import pytest
import zenoh
from conftest import PYTHON, REPO_ROOT, Processes, stop_process

from windfarm_apc.base import access, protocol
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.certs import CertificateSet, make_certs
from windfarm_apc.base.protocol import FarmState, RotorWind, TurbineDemand, TurbineStatus
from windfarm_apc.base.zenoh_config import (
    config_json,
    farm_client_json5,
    farm_router_json5,
    free_tcp_port,
    tls_json5,
    zenoh_config,
)

pytestmark = pytest.mark.usefixtures("no_leftover_children")

DEPLOY = REPO_ROOT / "deploy" / "zenoh"
TURBINES = ("T1", "T2", "T3")  # scenarios/study-realtime.yaml
SETTLE_S = 0.5  # a put denied or delivered has done so by then on loopback


# ---------------------------------------------------------------------------- configs


def _deploy_config(name: str) -> dict:
    """A deploy/zenoh config file as the full JSON zenoh reads it (defaults filled in)."""
    return json.loads(str(zenoh.Config.from_file(str(DEPLOY / name))))


def router_config(pki: CertificateSet, endpoint: str) -> dict:
    config = zenoh_config(
        "router",
        listen=[endpoint],
        lease_ms=1500,
        extra_json5=farm_router_json5(pki, TURBINES),
    )
    return json.loads(config_json(config))


def client_config(
    pki: CertificateSet, identity: str, endpoint: str, timeout_ms: int = 5000
) -> dict:
    config = zenoh_config(
        "client",
        [endpoint],
        connect_timeout_ms=timeout_ms,
        lease_ms=1500,
        extra_json5=farm_client_json5(pki, identity),
    )
    return json.loads(config_json(config))


def open_session(config: dict) -> zenoh.Session:
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


def wait_for_port(port: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            assert time.monotonic() < deadline, f"nothing listens on port {port}"
            time.sleep(0.02)


class SecureRouter:
    def __init__(self, pki: CertificateSet, directory: Path, endpoint: str, port: int) -> None:
        self.pki = pki
        self.directory = directory
        self.endpoint = endpoint
        self.port = port

    def client_file(self, identity: str) -> Path:
        """A client config file of ``identity`` for a service (``--zenoh-config-file``)."""
        path = self.directory / f"client-{identity}.json5"
        path.write_text(json.dumps(client_config(self.pki, identity, self.endpoint)))
        return path

    def session(self, identity: str) -> zenoh.Session:
        return open_session(client_config(self.pki, identity, self.endpoint))


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> CertificateSet:
    return make_certs(
        tmp_path_factory.mktemp("pki"), [*access.identities(TURBINES), "visitor"], days=2
    )


@pytest.fixture(scope="module")
def secure_router(pki, tmp_path_factory) -> Iterator[SecureRouter]:
    """The secured router in its own process (``windfarm-apc router``)."""
    directory = tmp_path_factory.mktemp("zenoh")
    port = free_tcp_port()
    endpoint = f"tls/127.0.0.1:{port}"
    config_file = directory / "router.json5"
    config_file.write_text(json.dumps(router_config(pki, endpoint)))
    tracker = Processes(directory / "children")
    try:
        router = tracker.python_module(
            "windfarm_apc.tools.cli", "router", "--config-file", str(config_file)
        )
        tracker.reader(router).wait_for_event("ready", 15.0)
        wait_for_port(port)
        yield SecureRouter(pki, directory, endpoint, port)
    finally:
        codes = tracker.stop_all()
    assert codes == [0], f"the secured router exited with {codes}"


# ---------------------------------------------------------------------------- the config files


def _normalised(section: dict) -> dict:
    config = zenoh.Config()
    config.insert_json5("access_control", json.dumps(section))
    return json.loads(config.get_json("access_control"))


def test_the_deployed_router_holds_the_generated_access_control() -> None:
    deployed = json.loads(
        zenoh.Config.from_file(str(DEPLOY / "router-secure.json5")).get_json("access_control")
    )
    assert deployed == _normalised(access.access_control(TURBINES, farm_id="farm1"))
    assert deployed["enabled"] is True and deployed["default_permission"] == "deny"
    # TLS only, with client certificates, on both ends: the settings up uses, container paths
    mounted = "/etc/windfarm-apc/certs"
    for name, serve, pair in (
        ("router-secure.json5", True, "router"),
        ("client-secure.json5", False, "service"),
    ):
        expected = zenoh.Config()
        for key, value in tls_json5(
            f"{mounted}/ca.pem", f"{mounted}/{pair}.pem", f"{mounted}/{pair}.key", serve=serve
        ).items():
            expected.insert_json5(key, json.dumps(value))
        expected_link = json.loads(expected.get_json("transport/link"))
        link = _deploy_config(name)["transport"]["link"]
        assert link["protocols"] == expected_link["protocols"] == ["tls"], name
        assert link["tls"] == expected_link["tls"], name
        assert link["tls"]["enable_mtls"] is True, name


def test_every_message_type_needs_a_publisher(monkeypatch) -> None:
    monkeypatch.setitem(access.PUBLISHES, "tso-api", ((protocol.ReferenceCommand,), None))
    with pytest.raises(ValueError, match="SetpointCommand"):
        access.access_control(TURBINES)
    with pytest.raises(ValueError, match="identify_by"):
        access.access_control(TURBINES, identify_by="passwords")


# ---------------------------------------------------------------------------- who may publish what

# (publisher identity, key under windfarm/<farm>/, delivered?)
PUBLICATIONS = [
    ("turbine-T1", "turbine/T1/status", True),
    ("turbine-T1", "telemetry/turbine/T1/samples", True),
    ("turbine-T1", "turbine/T2/status", False),
    ("turbine-T1", "telemetry/turbine/T2/samples", False),
    ("turbine-T1", "plant/turbine/T1/rotor_wind", False),
    ("turbine-T1", "turbine/T1/demand", False),
    ("turbine-T1", "turbine/T2/demand", False),
    ("turbine-T1", "reference", False),
    ("turbine-T1", "farm/state", False),
    # the farm's measurement of its turbine while the agent is lost (its turbine is in its
    # process): its own turbine's only
    ("turbine-T1", "plant/turbine/T1/sensors", True),
    ("turbine-T1", "plant/turbine/T2/sensors", False),
    ("farm-controller", "turbine/T2/demand", True),
    ("farm-controller", "farm/state", True),
    ("farm-controller", "reference", False),
    ("farm-controller", "tso/setpoint", False),
    ("farm-controller", "turbine/T1/status", False),
    ("tso-api", "reference", True),
    ("tso-api", "tso/setpoint", True),
    ("tso-api", "grid/frequency", True),
    ("tso-api", "turbine/T1/demand", False),
    ("plant", "plant/turbine/T3/sensors", True),
    ("plant", "plant/turbine/T3/rotor_wind", True),
    ("plant", "clock", True),
    ("plant", "telemetry/turbine/T3/samples", False),
    ("plant", "turbine/T3/demand", False),
    ("telemetry", "turbine/T1/demand", False),
    ("telemetry", "reference", False),
    # frequency readings come only from an authorised meter identity (and the API's own)
    ("grid-meter", "grid/frequency", True),
    ("grid-meter", "tso/setpoint", False),
    ("turbine-T1", "grid/frequency", False),
    ("farm-controller", "grid/frequency", False),
    ("telemetry", "grid/frequency", False),
    ("visitor", "grid/frequency", False),
    ("visitor", "turbine/T1/demand", False),  # signed by the CA, unknown to the access control
    ("visitor", "reference", False),
]
# (declaring identity, liveliness key under windfarm/<farm>/alive/, seen?)
TOKENS = [
    ("turbine-T1", "turbine/T1", True),
    ("turbine-T1", "turbine/T2", False),
    ("turbine-T1", "farm_controller", False),
    ("farm-controller", "farm_controller", True),
    ("plant", "plant", True),
    ("telemetry", "telemetry", True),
    ("tso-api", "plant", False),
    ("visitor", "turbine/T3", False),
]


def test_each_identity_publishes_only_its_own_keys_and_tokens(secure_router) -> None:
    farm_id = "acl" + uuid.uuid4().hex[:8]
    prefix = f"{protocol.KEY_ROOT}/{farm_id}"
    received: list[tuple[str, bytes]] = []
    tokens: set[str] = set()
    identities = sorted({who for who, _, _ in PUBLICATIONS + TOKENS})
    sessions = {who: secure_router.session(who) for who in identities}
    # its own session (a session's own puts reach its own subscribers without the router)
    reader = sessions["reader"] = secure_router.session("telemetry")
    declared = []
    try:
        declared.append(
            reader.declare_subscriber(
                f"{prefix}/**", lambda s: received.append((str(s.key_expr), s.payload.to_bytes()))
            )
        )
        declared.append(
            reader.liveliness().declare_subscriber(
                f"{protocol.KEY_ROOT}/*/alive/**",
                lambda s: tokens.add(str(s.key_expr)),
                history=True,
            )
        )
        matching = {}
        for who, key, _ in PUBLICATIONS:
            publisher = sessions[who].declare_publisher(f"{prefix}/{key}")
            declared.append(publisher)
            # an identity the router does not know never hears of a subscriber: no long wait
            deadline = time.monotonic() + (0.2 if who == "visitor" else 2.0)
            while not publisher.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            matching[(who, key)] = publisher.matching_status.matching
            publisher.put(f"{who} -> {key}".encode())
        # one farm per token (the rules hold for any farm id), so a forged token never shares
        # its key with a genuine one
        token_keys = [
            f"{protocol.KEY_ROOT}/{farm_id}t{i}/alive/{key}" for i, (_, key, _) in enumerate(TOKENS)
        ]
        for (who, _, _), key in zip(TOKENS, token_keys):
            declared.append(sessions[who].liveliness().declare_token(key))
        time.sleep(SETTLE_S)
        delivered = {payload.decode() for _, payload in received}
        for who, key, allowed in PUBLICATIONS:
            assert (f"{who} -> {key}" in delivered) == allowed, (who, key, allowed)
        for (who, _, allowed), key in zip(TOKENS, token_keys):
            assert (key in tokens) == allowed, (who, key, allowed)
        # A known identity's denied put did reach the router (its publisher saw the subscriber)
        # and was dropped there, on ingress: the denial is the router's, not the sender's.
        assert matching[("turbine-T1", "turbine/T2/demand")] is True
        assert matching[("farm-controller", "turbine/T2/demand")] is True
        # an unknown identity is told of no subscriber at all
        assert matching[("visitor", "turbine/T1/demand")] is False
    finally:
        for entity in reversed(declared):
            entity.undeclare()
        for session in sessions.values():
            session.close()


def test_a_turbine_hears_only_its_own_keys_and_the_farms_tokens(secure_router) -> None:
    # Before: every identity read every key of the farm; T1 received T2's demands.
    farm_id = "acl" + uuid.uuid4().hex[:8]
    prefix = f"{protocol.KEY_ROOT}/{farm_id}"
    heard: dict[str, list[str]] = {"turbine-T1": [], "telemetry": []}
    tokens: list[str] = []
    sessions = {who: secure_router.session(who) for who in (*heard, "farm-controller", "plant")}
    declared = []
    try:
        for who, keys in heard.items():
            declared.append(
                sessions[who].declare_subscriber(
                    f"{prefix}/**", lambda s, keys=keys: keys.append(str(s.key_expr))
                )
            )
        # what an agent declares (its own keys), and what it may not (another turbine's)
        for key in ("turbine/T1/demand", "plant/turbine/T1/rotor_wind", "turbine/T2/demand"):
            declared.append(
                sessions["turbine-T1"].declare_subscriber(
                    f"{prefix}/{key}", lambda s: heard["turbine-T1"].append(str(s.key_expr))
                )
            )
        declared.append(
            sessions["turbine-T1"]
            .liveliness()
            .declare_subscriber(f"{prefix}/alive/**", lambda s: tokens.append(str(s.key_expr)))
        )
        time.sleep(SETTLE_S)
        declared.append(sessions["plant"].liveliness().declare_token(f"{prefix}/alive/plant"))
        for who, key in (
            ("farm-controller", "turbine/T1/demand"),
            ("farm-controller", "turbine/T2/demand"),
            ("farm-controller", "farm/state"),
            ("plant", "plant/turbine/T1/rotor_wind"),
            ("plant", "plant/turbine/T2/rotor_wind"),
            ("plant", "clock"),
        ):
            sessions[who].put(f"{prefix}/{key}", b"{}")
        time.sleep(2 * SETTLE_S)
    finally:
        for entity in reversed(declared):
            entity.undeclare()
        for session in sessions.values():
            session.close()
    # its own keys only (on each subscription that matches them), nothing of T2 or the farm
    own = {f"{prefix}/turbine/T1/demand", f"{prefix}/plant/turbine/T1/rotor_wind"}
    assert set(heard["turbine-T1"]) == own
    assert len(set(heard["telemetry"])) == 6  # the control: a recorder hears them all
    assert tokens == [f"{prefix}/alive/plant"]


def test_up_names_its_farm_in_the_access_rules() -> None:
    # Before: the rules said farm_id "*", so on a router shared by farms T1 could publish its
    # keys in any of them.
    from windfarm_apc.tools.launch_plan import prepare_up

    setup = prepare_up(viewer="none", log_format="json", telemetry=False)
    try:
        section = setup.router_json5["access_control"]
    finally:
        setup.cleanup()
    keys = [key for rule in section["rules"] for key in rule["key_exprs"]]
    assert keys and all(key.startswith(f"{protocol.KEY_ROOT}/farm1/") for key in keys), keys


def test_a_client_without_a_certificate_of_the_farm_cannot_connect(secure_router, tmp_path) -> None:
    foreign = make_certs(
        tmp_path / "foreign", ["farm-controller"], ca_name="someone else's CA", days=2
    )
    # the farm controller's name, but a certificate the farm's CA did not sign
    config = client_config(foreign, "farm-controller", secure_router.endpoint, timeout_ms=600)
    config["transport"]["link"]["tls"]["root_ca_certificate"] = str(
        secure_router.pki.ca_certificate
    )
    with pytest.raises(zenoh.ZError):
        open_session(config)
    # TLS without a client certificate
    config = client_config(
        secure_router.pki, "farm-controller", secure_router.endpoint, timeout_ms=600
    )
    for name in ("connect_certificate", "connect_private_key"):
        config["transport"]["link"]["tls"][name] = None
    with pytest.raises(zenoh.ZError):
        open_session(config)
    # plain TCP to the TLS port
    plain = zenoh.Config()
    for key, value in (
        ("mode", "client"),
        ("connect/endpoints", [f"tcp/127.0.0.1:{secure_router.port}"]),
        ("connect/timeout_ms", 600),
        ("scouting/multicast/enabled", False),
    ):
        plain.insert_json5(key, json.dumps(value))
    with pytest.raises(zenoh.ZError):
        zenoh.open(plain)


def test_usrpwd_user_names_identify_services_over_tcp(tmp_path) -> None:
    """The other identity ``access_control`` supports: ``transport/auth/usrpwd`` users."""
    from windfarm_apc.base.zenoh_config import run_router, zenoh_config

    farm_id = "usr" + uuid.uuid4().hex[:8]
    passwords = {
        "farm-controller": uuid.uuid4().hex,
        "turbine-T1": uuid.uuid4().hex,
        "turbine-T2": uuid.uuid4().hex,
    }
    dictionary = tmp_path / "users.txt"
    dictionary.write_text("".join(f"{user}:{password}\n" for user, password in passwords.items()))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"

    def client(user: str, password: str) -> zenoh.Config:
        return zenoh_config(
            "client",
            [endpoint],
            connect_timeout_ms=600,
            extra_json5={
                "transport/auth/usrpwd/user": user,
                "transport/auth/usrpwd/password": password,
            },
        )

    acl = access.access_control(TURBINES, identify_by="usernames")
    got: list[TurbineDemand] = []
    with run_router(
        endpoint,
        extra_json5={
            "transport/auth/usrpwd/dictionary_file": str(dictionary),
            "access_control": acl,
        },
    ):
        with (
            Bus(client("turbine-T2", passwords["turbine-T2"]), farm_id) as agent,
            Bus(client("farm-controller", passwords["farm-controller"]), farm_id) as controller,
            Bus(client("turbine-T1", passwords["turbine-T1"]), farm_id) as neighbour,
        ):
            agent.subscribe(TurbineDemand, protocol.TurbineDemand.key(farm_id, "T2"))
            for bus, p_dem_w in ((neighbour, 1e6), (controller, 2e6)):
                publisher = bus.publisher(protocol.TurbineDemand.key(farm_id, "T2"))
                deadline = time.monotonic() + 2.0
                while not publisher.matching_status.matching:
                    assert time.monotonic() < deadline
                    time.sleep(0.01)
                bus.publish(
                    TurbineDemand(
                        farm_id=farm_id, tick=1, time_s=0.1, turbine_id="T2", p_dem_w=p_dem_w
                    )
                )
            deadline = time.monotonic() + SETTLE_S
            while time.monotonic() < deadline:
                message = agent.receive(timeout_s=0.05)
                if message is not None:
                    got.append(message)
        assert [m.p_dem_w for m in got] == [2e6]  # the farm controller's only
        with pytest.raises(ConnectionError):  # a wrong password does not connect
            Bus(client("farm-controller", "not-the-password"), farm_id).open()


# ---------------------------------------------------------------------------- a real agent


def _winds(farm_id: str, tick: int, n: int, start_wall_clock_s=None) -> RotorWind:
    """The flow's winds of T2 for ``n`` ticks from ``tick`` (with a wall clock: its start)."""
    start = (
        {}
        if start_wall_clock_s is None
        else dict(
            rotor_speed_rad_s=0.65,
            pitch_deg=0.5,
            generator_torque_n_m=6.3e4,
            start_wall_clock_s=start_wall_clock_s,
        )
    )
    return RotorWind(
        farm_id=farm_id,
        tick=tick,
        time_s=tick * 0.1,
        turbine_id="T2",
        rotor_wind_speed_m_s=(7.5,) * n,
        **start,
    )


def test_an_unauthorised_demand_never_reaches_a_real_agent(secure_router, processes) -> None:
    farm_id = "agent" + uuid.uuid4().hex[:8]
    agent = processes.python_module(
        "windfarm_apc_services.turbine_agent",
        "--zenoh-config-file",
        str(secure_router.client_file("turbine-T2")),
        "--farm-id",
        farm_id,
        "--clock",
        "realtime",
        "--turbine-id",
        "T2",
        "--zenoh-connect-timeout-ms",
        "5000",
    )
    processes.reader(agent).wait_for_event("ready", 20.0)
    key = protocol.TurbineDemand.key(farm_id, "T2")
    sessions = {
        who: secure_router.session(who)
        for who in ("plant", "farm-controller", "turbine-T1", "tso-api", "visitor")
    }
    try:
        statuses: list[TurbineStatus] = []
        status_sub = sessions["farm-controller"].declare_subscriber(
            protocol.TurbineStatus.key(farm_id, "T2"),
            lambda s: statuses.append(protocol.decode(TurbineStatus, s.payload.to_bytes())),
        )
        winds = sessions["plant"].declare_publisher(protocol.RotorWind.key(farm_id, "T2"))
        deadline = time.monotonic() + 5.0
        while not winds.matching_status.matching:  # the agent's subscriber has propagated
            assert time.monotonic() < deadline, "the agent never subscribed"
            time.sleep(0.01)

        # the flow's part: the turbine's start, then its winds a flow step (1 s) at a time
        sent = {"winds": 0}
        stop_winds = threading.Event()
        start_wall_clock_s = time.time() + 0.2

        def plant_loop() -> None:
            winds.put(protocol.encode(_winds(farm_id, 0, 21, start_wall_clock_s)))
            sent["winds"] += 1
            while not stop_winds.wait(1.0):
                tick = max(0, int((time.time() - start_wall_clock_s) / 0.1))
                winds.put(protocol.encode(_winds(farm_id, tick + 1, 20)))
                sent["winds"] += 1

        def newest_tick() -> int:
            return max((s.tick for s in list(statuses)), default=0)

        def demand_used_after(since_tick: int) -> float:
            """The demand of the agent's first status after ``since_tick``."""
            deadline = time.monotonic() + 5.0
            while True:
                later = [s for s in list(statuses) if s.tick > since_tick]
                if later:
                    return later[0].p_dem_w
                assert time.monotonic() < deadline, f"no status after tick {since_tick}"
                time.sleep(0.01)

        thread = threading.Thread(target=plant_loop, daemon=True)
        thread.start()
        try:
            before_w = demand_used_after(2)  # no demand yet: the agent's own (bumpless) one
            publishers = []
            for who in ("turbine-T1", "tso-api", "plant", "visitor"):  # none is the farm controller
                publisher = sessions[who].declare_publisher(key)
                publishers.append(publisher)
                time.sleep(0.05)
                publisher.put(
                    protocol.encode(
                        TurbineDemand(
                            farm_id=farm_id, tick=2, time_s=0.2, turbine_id="T2", p_dem_w=1.234e6
                        )
                    )
                )
            time.sleep(SETTLE_S)
            forged_tick = newest_tick()
            assert demand_used_after(forged_tick) == before_w != 1.234e6
            assert 1.234e6 not in {s.p_dem_w for s in list(statuses)}
            allowed = sessions["farm-controller"].declare_publisher(key)
            publishers.append(allowed)
            time.sleep(0.05)
            allowed.put(
                protocol.encode(
                    TurbineDemand(
                        farm_id=farm_id, tick=3, time_s=0.3, turbine_id="T2", p_dem_w=2.5e6
                    )
                )
            )
            time.sleep(SETTLE_S)
            assert demand_used_after(newest_tick()) == 2.5e6
        finally:
            stop_winds.set()
            thread.join(2.0)
        time.sleep(SETTLE_S)
        for entity in [*publishers, winds, status_sub]:
            entity.undeclare()
    finally:
        for session in sessions.values():
            session.close()
    assert stop_process(agent) == 0
    finished = processes.reader(agent).wait_for_event("finished", 2.0)
    # the flow's winds and the one demand of the farm controller; nothing else reached it
    assert finished["decoder"]["accepted"] == sent["winds"] + 1
    assert sum(v for k, v in finished["decoder"].items() if k != "accepted") == 0


# ---------------------------------------------------------------------------- the whole farm over TLS


def test_the_farm_runs_over_tls_with_access_control_and_the_token_stays_out_of_logs(
    secure_router, processes, tmp_path
) -> None:
    farm_id = "tls" + uuid.uuid4().hex[:8]
    token = "tok-" + uuid.uuid4().hex
    port = free_tcp_port()

    def args(identity: str) -> list[str]:
        return [
            "--zenoh-config-file",
            str(secure_router.client_file(identity)),
            "--farm-id",
            farm_id,
            "--zenoh-connect-timeout-ms",
            "5000",
            "--log-level",
            "DEBUG",
        ]

    def start(name: str, module: str, *extra: str, env: dict[str, str] | None = None) -> None:
        # stdout and stderr to files (tests/support/processes.py), read after the child exited
        started[name] = processes.python_module(module, *extra, env=env, name=name)

    started: dict[str, subprocess.Popen] = {}
    start("plant", "windfarm_apc_services.plant", *args("plant"), "--clock", "realtime")
    for turbine_id in TURBINES:
        start(
            turbine_id,
            "windfarm_apc_services.turbine_agent",
            *args(access.turbine_identity(turbine_id)),
            "--clock",
            "realtime",
            "--turbine-id",
            turbine_id,
        )
    start(
        "farm_controller",
        "windfarm_apc_services.farm_controller",
        *args("farm-controller"),
        "--clock",
        "realtime",
    )
    start(
        "tso_api",
        "windfarm_apc_services.tso_api",
        *args("tso-api"),
        "--scenario",
        "study-realtime",
        "--api-port",
        str(port),
        "--ack-timeout-s",
        "3",
        env={"WINDFARM_APC_API_TOKEN": token},
    )
    for process in started.values():
        processes.reader(process).wait_for_event("ready", 30.0)
    watcher = secure_router.session("telemetry")
    states: list[FarmState] = []
    subscriber = watcher.declare_subscriber(
        protocol.FarmState.key(farm_id),
        lambda s: states.append(protocol.decode(FarmState, s.payload.to_bytes())),
    )
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as http:
            deadline = time.monotonic() + 30.0
            while not (states and len(states[-1].live_turbines) == 3 and states[-1].tick > 20):
                assert time.monotonic() < deadline, f"the farm never ran over TLS: {states[-1:]}"
                time.sleep(0.1)
            first = states[-1].tick
            assert (
                http.post(
                    "/v1/setpoints",
                    json={"power_mw": 6.0},
                    headers={"Authorization": "Bearer wrong"},
                ).status_code
                == 401
            )
            answer = http.post(
                "/v1/setpoints",
                json={"power_mw": 6.0},
                headers={"Authorization": f"Bearer {token}"},
            )
            assert answer.status_code == 200, answer.text
            assert answer.json()["applied"] is True
            assert answer.json()["in_force"]["reference_mw"] == pytest.approx(6.0)
            assert http.get("/v1/farm").json()["reference_source"] == "absolute"
            time.sleep(1.0)
            assert states[-1].tick >= first + 5
            assert all(len(s.turbines) == 3 for s in states[-5:])
    finally:
        subscriber.undeclare()
        watcher.close()
    codes = {name: stop_process(process) for name, process in started.items()}
    assert all(code == 0 for code in codes.values()), codes
    for name, process in started.items():
        processes.reader(process).join()
        output = processes.stdout(process) + processes.stderr(process)
        assert token not in output, f"{name} wrote the API token"
    # the API's log does record the requests, with their headers' status (not vacuous)
    api_log = processes.stderr(started["tso_api"])
    assert api_log.count("POST /v1/setpoints") == 2 and " 401" in api_log


# ---------------------------------------------------------------------------- loopback only


FORGED_W = 1.234e6  # a demand nobody in the farm sends


def _forge_demands(run_dir: Path, router_port: int, farm_id: str, duration_s: float) -> dict:
    """While ``up`` runs: a plain-TCP client on the router's port publishes demands for T1 of
    the ticks just ahead of T1's, every 20 ms; a watcher with ``up``'s read-only ``monitor``
    certificate (its config file in the run folder) keeps T1's statuses."""
    statuses: list[TurbineStatus] = []
    watcher = zenoh.open(zenoh.Config.from_file(str(run_dir / "zenoh" / "monitor.json5")))
    subscriber = watcher.declare_subscriber(
        protocol.TurbineStatus.key(farm_id, "T1"),
        lambda s: statuses.append(protocol.decode(TurbineStatus, s.payload.to_bytes())),
    )
    try:
        deadline = time.monotonic() + 10.0
        while not statuses:
            assert time.monotonic() < deadline, "the watcher never saw T1's status"
            time.sleep(0.05)
        plain = zenoh_config("client", [f"tcp/127.0.0.1:{router_port}"], connect_timeout_ms=1000)
        try:
            forger = zenoh.open(plain)
        except zenoh.ZError:
            forger = None
        sent = 0
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            if forger is not None:
                for ahead in (1, 2):
                    tick = statuses[-1].tick + ahead
                    demand = TurbineDemand(
                        farm_id=farm_id,
                        tick=tick,
                        time_s=tick * 0.1,
                        turbine_id="T1",
                        p_dem_w=FORGED_W,
                    )
                    forger.put(protocol.TurbineDemand.key(farm_id, "T1"), protocol.encode(demand))
                    sent += 1
            time.sleep(0.02)
        time.sleep(SETTLE_S)
        if forger is not None:
            forger.close()
    finally:
        subscriber.undeclare()
        watcher.close()
    return {"plain_connected": forger is not None, "sent": sent, "statuses": statuses}


@pytest.fixture(scope="module")
def up_listeners(tmp_path_factory) -> Iterator[dict]:
    """``windfarm-apc up`` with its defaults (free ports, the token from the environment, TLS):
    every listening socket of it and its children, what it printed, and what a plain-TCP
    client's demands for T1 did while it ran."""
    ports = {
        "router": free_tcp_port(),
        "api": free_tcp_port(),
        "web": free_tcp_port(),
        "grpc": free_tcp_port(),
    }
    token = "up-" + uuid.uuid4().hex
    run_dir = tmp_path_factory.mktemp("up-run")
    log_path = run_dir / "up.log"
    log = open(log_path, "w")
    env = {**os.environ, "WINDFARM_APC_API_TOKEN": token, "PYTHONUNBUFFERED": "1"}
    env.pop("DISPLAY", None)  # headless: the default viewer is the web viewer
    process = subprocess.Popen(
        [
            PYTHON,
            "-m",
            "windfarm_apc.tools.cli",
            "up",
            "--router-listen",
            f"tls/127.0.0.1:{ports['router']}",
            "--api-port",
            str(ports["api"]),
            "--web-port",
            str(ports["web"]),
            "--grpc-port",
            str(ports["grpc"]),
            "--run-dir",
            str(run_dir),
        ],
        cwd=REPO_ROOT,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        text=True,
    )
    listeners: dict[int, list[tuple[str, int]]] = {}
    try:
        deadline = time.monotonic() + 60.0
        while True:
            try:
                if (
                    httpx.get(f"http://127.0.0.1:{ports['api']}/v1/farm", timeout=1.0).status_code
                    == 200
                ):
                    break
            except httpx.HTTPError:
                pass
            assert process.poll() is None, "up exited"
            assert time.monotonic() < deadline, "the farm of up never answered"
            time.sleep(0.2)
        wait_for_port(ports["web"], 20.0)
        me = psutil.Process(process.pid)
        for child in [me, *me.children(recursive=True)]:
            try:
                sockets = child.net_connections(kind="inet")
            except psutil.Error:
                continue
            listening = [
                (c.laddr.ip, c.laddr.port) for c in sockets if c.status == psutil.CONN_LISTEN
            ]
            if listening:
                listeners[child.pid] = listening
        attack = _forge_demands(run_dir, ports["router"], "farm1", duration_s=2.0)
    finally:
        code = stop_process(process, grace_s=15.0)
        log.close()
    yield {
        "listeners": listeners,
        "ports": ports,
        "token": token,
        "code": code,
        "output": log_path.read_text(),
        "run_dir": run_dir,
        "attack": attack,
    }


def test_up_by_default_refuses_a_plain_tcp_client_and_its_demands(up_listeners) -> None:
    """``up``'s router serves mutual TLS only: a plain-TCP client cannot open a session on its
    port, and T1's agent never steps on the demand it would send."""
    attack = up_listeners["attack"]
    assert attack["plain_connected"] is False
    statuses = attack["statuses"]
    assert len(statuses) >= 20  # 2 s of a real-time farm, watched over TLS: not vacuous
    assert FORGED_W not in {s.p_dem_w for s in statuses}
    # said so at start-up, and the run folder holds the client configs but no CA key
    output = up_listeners["output"]
    links = [line for line in output.splitlines() if line.startswith("  zenoh links:")]
    assert links and "mutual TLS and access control" in links[0], output
    run_files = {path.name for path in up_listeners["run_dir"].rglob("*")}
    assert {"plant.json5", "turbine-T1.json5", "monitor.json5"} <= run_files
    assert not {name for name in run_files if name.endswith((".key", ".pem"))}


def _loopback(ip: str) -> bool:
    return ip.startswith("127.") or ip == "::1"


def test_up_listens_on_loopback_only_and_never_prints_a_given_token(up_listeners) -> None:
    ports = up_listeners["ports"]
    found = {port: ip for sockets in up_listeners["listeners"].values() for ip, port in sockets}
    for name in ("router", "api", "grpc", "web"):
        assert ports[name] in found, (name, found)
    exposed = {port: ip for port, ip in found.items() if not _loopback(ip)}
    assert exposed == {}, f"listening beyond loopback: {exposed}"
    assert up_listeners["code"] == 0
    output = up_listeners["output"]
    assert "API token:        the one in WINDFARM_APC_API_TOKEN" in output  # up's start-up block
    # nor do the services' logs and events, kept in the run folder
    logs = "".join(path.read_text() for path in (up_listeners["run_dir"] / "logs").iterdir())
    assert "tso-api.err" in {path.name for path in (up_listeners["run_dir"] / "logs").iterdir()}
    assert up_listeners["token"] not in output + logs


def test_the_web_viewer_page_listens_on_loopback_only(up_listeners) -> None:
    """The web viewer's page (static files served by the rerun CLI the telemetry starts, with
    ``--bind``) listens on the telemetry's bind address, loopback by default, like its data."""
    found = {port: ip for sockets in up_listeners["listeners"].values() for ip, port in sockets}
    assert _loopback(found[up_listeners["ports"]["web"]]), found


# ---------------------------------------------------------------------------- deployment and certificates


# The compose files' security (loopback ports, one certificate pair per container, the
# insecure override) is checked in tests/test_compose_files.py, which reads them as they are.


def test_make_certs_names_each_certificate_and_refuses_bad_names(pki, tmp_path) -> None:
    text = subprocess.run(
        [
            "openssl",
            "x509",
            "-in",
            str(pki.certificate("turbine-T1")),
            "-noout",
            "-subject",
            "-ext",
            "subjectAltName",
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "CN = turbine-T1" in text or "CN=turbine-T1" in text
    assert "IP Address" not in text  # a client certificate names no address
    assert oct(pki.key("turbine-T1").stat().st_mode & 0o777) == "0o600"
    with pytest.raises(ValueError, match="every name"):
        make_certs(tmp_path, ["turbine/T1"])
    with pytest.raises(ValueError, match="unique"):
        make_certs(tmp_path, ["plant", "plant"])
    with pytest.raises(ValueError, match="name must be one of"):
        pki.certificate("nobody")
