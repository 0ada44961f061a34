"""A farm spread over several sites: one Zenoh router per site, the routers meshed, over mutual
TLS with each router's access control, and the lockstep run through it the in-process trace.

Three "hosts" on this machine (Linux network namespaces and veth pairs, ``tests/support/netns``):

    site A  router A, the plant, the farm controller, a recorder   10.231.1.1
      |  (veth: the link between the sites; router B dials router A)
    site B  router B, agents T1 and T2                             10.231.1.2, 10.231.2.1
      |  (veth)
    host C  agent T3, a client of router B across its own link     10.231.2.2

Every link is TLS with client certificates (``windfarm-apc certs`` profiles): router A's and
router B's server certificates name the address their clients dial; router B dials router A
presenting the client certificate ``router-b-link``. Each router's access control accepts the
other router (``zenoh_config.MeshPeer``) with the rights of the services at the other site only.
The recorder (identity ``monitor``, reads only) builds the trace from the bus with the code of
``run_networked`` (``networked.trace_from_messages``); it must equal ``run_in_process``'s value
for value. Needs root and ``ip`` (CI runs as root); elsewhere it is skipped with the reason. The
loopback test of the mesh's access control needs neither.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml
import zenoh

from tests.support import netns
from tests.support.messages import example_messages
from tests.support.netns import NamespaceChild
from windfarm_apc.base import access
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.certs import CertificateSet, ensure_certs, make_certs
from windfarm_apc.base.protocol import (
    FarmState,
    PlantTruth,
    RotorWind,
    TurbineSamples,
    TurbineStatus,
)
from windfarm_apc.base.runtime import ServiceRunner, scenario_yaml
from windfarm_apc.base.scenario import load_scenario
from windfarm_apc.base.zenoh_config import (
    MeshPeer,
    config_json,
    farm_client_json5,
    farm_router_json5,
    free_tcp_port,
    link_identity,
    mesh_access_control,
    run_router,
    tls_json5,
    wait_for_endpoint,
    zenoh_config,
)
from windfarm_apc.tools import launcher
from windfarm_apc.tools.networked import NetworkedRunError, expected_messages, trace_from_messages
from windfarm_apc.tools.simulator import SimulationResult, run_in_process

pytestmark = pytest.mark.usefixtures("no_leftover_children")

REPO_ROOT = Path(__file__).resolve().parents[1]

TURBINES = ("T1", "T2", "T3")
PORT = 7447  # inside the namespaces: nothing else listens there
ROLES = ("sitea", "siteb", "hostc")
LINKS = (("sitea", "siteb"), ("siteb", "hostc"))
SITE_A = ("plant", "farm-controller", "monitor")  # the services at site A, by identity
SITE_B = tuple(access.turbine_identity(t) for t in TURBINES)  # the agents, on B and C


def _host(identity: str) -> str:
    """Where the service ``identity`` runs."""
    return "sitea" if identity in SITE_A else "hostc" if identity == "turbine-T3" else "siteb"


def _certificates(directory: Path, router_a: str, router_b: str) -> tuple[CertificateSet, ...]:
    """One CA; router A's and router B's server certificates (the addresses their clients
    dial), router B's link certificate and one client certificate per service."""
    names = [*access.identities(TURBINES), link_identity("router-b")]
    pki_a = make_certs(directory, names, router_name="router-a", hosts=[router_a], days=2)
    pki_b = ensure_certs(directory, names, router_name="router-b", hosts=[router_b], days=2)
    assert pki_b.made == ("router-b",)  # the same CA signs both sites
    return pki_a, pki_b


def _mesh_json5(pki_a, pki_b, endpoint_a: str) -> tuple[dict, dict]:
    """Router A's and router B's TLS, access control and mesh (B dials A at ``endpoint_a``)."""
    router_a = farm_router_json5(
        pki_a, TURBINES, router_name="router-a", peers=[MeshPeer("router-b", SITE_B)]
    )
    router_b = farm_router_json5(
        pki_b,
        TURBINES,
        router_name="router-b",
        peers=[MeshPeer("router-a", SITE_A, endpoint=endpoint_a)],
    )
    return router_a, router_b


def _client_file(directory: Path, pki: CertificateSet, identity: str, endpoint: str) -> Path:
    config = zenoh_config(
        "client",
        [endpoint],
        connect_timeout_ms=10_000,
        extra_json5=farm_client_json5(pki, identity),
    )
    path = directory / f"{identity}.json5"
    path.write_text(config_json(config))
    return path


# ---------------------------------------------------------------------------- loopback


def _delivered(sender, receiver, message, what: str) -> bool:
    """Whether ``message`` sent by ``sender`` reaches ``receiver`` (a subscriber of its type)
    within a few seconds of repeating it (the mesh may still be settling)."""
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        sender.publish(message)
        got = receiver.receive(timeout_s=0.1)
        if got is not None:
            assert got.tick == message.tick, what
            return True
    return False


def test_a_peer_router_forwards_only_what_its_site_may_publish(tmp_path) -> None:
    """Router A accepts from router B only the messages of site B's services: a router that
    dials with B's link certificate but checks nothing (no access control of its own) gets
    its clients' turbine statuses through, not a forged rotor wind (the flow's, site A's)."""
    endpoint_a = f"tls/127.0.0.1:{free_tcp_port()}"
    endpoint_b = f"tls/127.0.0.1:{free_tcp_port()}"
    pki_a, pki_b = _certificates(tmp_path / "pki", "127.0.0.1", "127.0.0.1")
    router_a, _ = _mesh_json5(pki_a, pki_b, endpoint_a)
    careless_b = {  # router B's certificates, no access control
        **tls_json5(
            pki_b.ca_certificate, pki_b.certificate("router-b"), pki_b.key("router-b"), serve=True
        ),
        "transport/link/tls/connect_certificate": str(pki_b.certificate("router-b-link")),
        "transport/link/tls/connect_private_key": str(pki_b.key("router-b-link")),
        "connect/endpoints": [endpoint_a],
    }
    messages = {type(m): m for m in example_messages("farm1", "T1")}
    wind, status = messages[RotorWind], messages[TurbineStatus]

    def client(identity: str, endpoint: str):
        return zenoh_config(
            "client",
            [endpoint],
            connect_timeout_ms=5000,
            extra_json5=farm_client_json5(pki_a, identity),
        )

    with (
        run_router(endpoint_a, extra_json5=router_a),
        run_router(endpoint_b, extra_json5=careless_b),
    ):
        wait_for_endpoint(endpoint_a)
        wait_for_endpoint(endpoint_b)
        with (
            Bus(client("monitor", endpoint_a), "farm1") as site_a,
            Bus(client("turbine-T1", endpoint_b), "farm1") as site_b,
        ):
            site_a.subscribe(RotorWind)
            site_a.subscribe(TurbineStatus)
            assert _delivered(site_b, site_a, status, "T1's status")  # the control: meshed
            assert not _delivered(site_b, site_a, wind, "the flow's wind from site B")


def test_a_mesh_peer_must_name_services_of_the_farm(tmp_path) -> None:
    section = access.access_control(TURBINES)
    with pytest.raises(ValueError, match="turbine-T9"):
        mesh_access_control(section, [MeshPeer("router-b", ("turbine-T9",))])
    with pytest.raises(ValueError, match="'plant'"):
        mesh_access_control(section, [MeshPeer("plant", ("turbine-T1",))])
    meshed = mesh_access_control(section, [MeshPeer("router-b", SITE_B)])
    assert meshed["subjects"][-1] == {
        "id": "router-b",
        "cert_common_names": ["router-b", "router-b-link"],
    }
    assert meshed["policies"][-1]["rules"] == [
        "read",
        "deliver",
        *(f"{kind} {identity}" for identity in SITE_B for kind in ("publish", "token")),
    ]
    assert section == access.access_control(TURBINES)  # not changed in place


# ---------------------------------------------------------------------------- three hosts


@pytest.fixture
def sites():
    with netns.hosts(ROLES, LINKS, "multi-site namespace test") as made:
        yield made


def _endpoint(sites: netns.Hosts, host: str) -> str:
    """The router a process on ``host`` dials: its site's, across the host's link to it."""
    if host == "sitea":
        return f"tls/{sites.address('sitea', 'siteb')}:{PORT}"
    return f"tls/{sites.address('siteb', 'hostc')}:{PORT}"


def _site_files(sites: netns.Hosts, directory: Path) -> dict[str, str]:
    """Certificates (router A's and B's name the addresses dialed), both routers' configs in
    ``directory/zenoh`` and a client config per identity for its site's router (returned)."""
    endpoint_a = _endpoint(sites, "sitea")
    pki_a, pki_b = _certificates(
        directory / "pki", sites.address("sitea", "siteb"), sites.address("siteb", "hostc")
    )
    configs = directory / "zenoh"
    configs.mkdir()
    for name, extra in zip(("router-a", "router-b"), _mesh_json5(pki_a, pki_b, endpoint_a)):
        config = zenoh_config("router", listen=[f"tls/0.0.0.0:{PORT}"], extra_json5=extra)
        (configs / f"{name}.json5").write_text(config_json(config))
    return {
        identity: str(_client_file(configs, pki_a, identity, _endpoint(sites, _host(identity))))
        for identity in (*SITE_A, *SITE_B)
    }


def _start_routers(start, directory: Path) -> None:
    """Router A at site A, router B at site B (``windfarm-apc router``), each ready."""
    for name, role in (("router-a", "sitea"), ("router-b", "siteb")):
        config = directory / "zenoh" / f"{name}.json5"
        router = start(
            name, role, "-m", "windfarm_apc.tools.cli", "router", "--config-file", str(config)
        )
        router.wait_for(lambda r: r.get("event") == "ready", 20.0, name)


def test_lockstep_across_two_meshed_routers_gives_the_in_process_trace(sites, tmp_path) -> None:
    from conftest import assert_same_trace

    scenario = load_scenario("paper-case3-ti5").with_overrides(duration_s=10.0, seed=3)
    scenario_path = tmp_path / "scenario.yaml"
    scenario_path.write_text(scenario_yaml(scenario))
    files = _site_files(sites, tmp_path)
    site_endpoint = {host: _endpoint(sites, host) for host in ROLES}
    plans = {
        site: launcher.LaunchPlan(
            scenario=str(scenario_path),
            clock="lockstep",
            connect=endpoint,
            turbine_ids=TURBINES,
            farm_id=scenario.farm_id,
            extra_args=("--zenoh-connect-timeout-ms", "10000"),
            zenoh_config_files=tuple(files.items()),
        )
        for site, endpoint in site_endpoint.items()
    }
    logs = tmp_path / "logs"
    logs.mkdir()
    children: dict[str, NamespaceChild] = {}

    def start(name: str, role: str, *args: str) -> NamespaceChild:
        children[name] = NamespaceChild(sites.ns[role], list(args), stderr=logs / f"{name}.err")
        return children[name]

    def logs_of(*names: str) -> str:
        return "\n".join(
            f"--- {n}: " + "".join((logs / f"{n}.err").read_text().splitlines(True)[-8:])
            for n in names
        )

    trace_path = tmp_path / "trace.parquet"
    try:
        _start_routers(start, tmp_path)
        recorder = start(
            "recorder",
            "sitea",
            "-m",
            "tests.test_multisite",  # a module: ``tests.support`` found from the repository
            "record",
            files["monitor"],
            str(scenario_path),
            str(trace_path),
        )
        recorder.wait_for(lambda r: r.get("event") == "ready", 20.0, "the recorder")
        specs = {}
        for spec in launcher.farm_specs(plans["siteb"]):  # one spec per service, its site's plan
            site = _host(spec.name)
            specs[spec.name] = next(
                s for s in launcher.farm_specs(plans[site]) if s.name == spec.name
            )
        assert set(specs) == {"plant", "farm-controller", *SITE_B}
        for name, spec in specs.items():
            assert spec.env == ()
            start(name, _host(name), "-m", spec.module, *spec.args)
        timeout_s = 60.0 + 10.0 * scenario.duration_s
        deadline = time.monotonic() + timeout_s
        while any(children[n].process.poll() is None for n in specs):
            failed = [n for n in specs if children[n].process.poll() not in (None, 0)]
            assert not failed and time.monotonic() < deadline, (
                f"the lockstep run failed ({failed or 'timed out'}):\n{logs_of(*specs)}"
            )
            time.sleep(0.1)
        codes = {n: children[n].process.returncode for n in specs}
        assert set(codes.values()) == {0}, f"{codes}\n{logs_of(*specs)}"
        _, finished = recorder.wait_for(
            lambda r: r.get("event") in ("finished", "failed"), 30.0, "the recorder's trace"
        )
        assert finished["event"] == "finished", f"{finished}\n{logs_of('recorder')}"
    finally:
        codes = {name: child.stop() for name, child in reversed(children.items())}
    assert codes["router-a"] == codes["router-b"] == 0, codes

    local = run_in_process(scenario)
    remote = SimulationResult(scenario=scenario, trace=pq.read_table(trace_path), summary={})
    assert_same_trace(local, remote, scenario)
    # Everything crossed: the agents' statuses (site B and host C) reached the farm controller
    # at site A, the plant's readings reached host C through both routers.
    assert finished["messages"] >= finished["expected"]


# ---------------------------------------------------------------------------- deploy/multisite

MULTISITE = REPO_ROOT / "deploy" / "multisite"
SITE_FILES = ("site-a.yml", "site-b.yml", "turbine-host.yml")
SITE_ENV = {"SITE_A_ADDRESS": "192.0.2.10", "SITE_B_ADDRESS": "192.0.2.20", "TURBINE_ID": "T3"}
MOUNTED = "/etc/windfarm-apc/certs"
SERVICE_FILES = ("ca.pem", "service.pem", "service.key")  # what a service gets, nothing else
# the sites of deploy/multisite: A the control site, B the turbines' (the turbine hosts dial B)
DEPLOYED_PEERS = {
    "router-a": [MeshPeer("router-b", SITE_B)],
    "router-b": [MeshPeer("router-a", tuple(access.PUBLISHES), endpoint="tls/router-a:7447")],
}


def _site(name: str, env: dict[str, str] | None = None) -> dict:
    """A site's compose services, variables substituted as compose does (no Docker needed)."""
    text = (MULTISITE / name).read_text(encoding="utf-8")
    for key, value in {**SITE_ENV, **(env or {})}.items():
        text = text.replace(f"${{{key}}}", value)
        text = re.sub(r"\$\{" + key + r":\?[^}]*\}", value, text)
    return yaml.safe_load(text)["services"]


def _mounts(service: dict) -> dict[str, Path]:
    return {
        v.split(":")[1]: (MULTISITE / v.split(":")[0]).resolve()
        for v in service.get("volumes", [])
        if v.startswith(".")
    }


def test_the_site_compose_files_validate() -> None:
    binary = shutil.which("docker-compose")
    if binary is None:
        pytest.skip(
            "docker-compose is not on PATH, so the compose files were not checked: "
            "`make setup` installs it when run as root (Debian's docker-compose package)"
        )
    for name in SITE_FILES:
        result = subprocess.run(
            [binary, "-f", str(MULTISITE / name), "config"],
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, **SITE_ENV, "WINDFARM_APC_API_TOKEN": "x" * 32},
        )
        assert result.returncode == 0, f"{name}: {result.stderr}"
        for service_name, service in yaml.safe_load(result.stdout)["services"].items():
            assert service.get("healthcheck", {}).get("test"), f"{name}: {service_name}"
    # a site that does not say where the other site is fails, naming the variable
    result = subprocess.run(
        [binary, "-f", str(MULTISITE / "site-b.yml"), "config"],
        capture_output=True,
        text=True,
        timeout=60,
        env={k: v for k, v in os.environ.items() if k != "SITE_A_ADDRESS"},
    )
    assert result.returncode != 0 and "SITE_A_ADDRESS" in result.stderr


def test_the_sites_together_run_the_single_host_farm() -> None:
    """Every service of deploy/docker-compose.yml runs on one of the sites, with the same
    command, image and health check; each site has its own router, of the same image as there;
    services are clients of their own site's router with their own certificate (copied to
    each host: no `certs` one-shot across machines)."""
    single = yaml.safe_load((REPO_ROOT / "deploy" / "docker-compose.yml").read_text())["services"]
    sites = {name: _site(name) for name in SITE_FILES}
    spread = {}
    for name, services in sites.items():
        for service_name, service in services.items():
            key = "turbine-t3" if service_name == "turbine" else service_name
            if key == "router":
                assert service["image"] == single["router"]["image"], name
                continue
            assert key not in spread, f"{key} on two sites"
            spread[key] = service
            assert service["environment"] == single[key]["environment"], key
            assert _mounts(service)["/etc/windfarm-apc/zenoh/client.json5"] == (
                REPO_ROOT / "deploy" / "zenoh" / "client-secure.json5"
            )
    assert set(spread) == set(single) - {"router", "certs"}
    for key, service in spread.items():
        assert service["command"] == single[key]["command"], key
        assert service["healthcheck"]["test"] == single[key]["healthcheck"]["test"], key
        own = {c: p.name for c, p in _mounts(service).items() if p.parent.name == "certs"}
        assert set(own) == {f"{MOUNTED}/{f}" for f in SERVICE_FILES}, key
        identity = key.replace("turbine-t", "turbine-T")  # the compose name: lower case
        assert sorted(own.values()) == sorted([f"{identity}.pem", f"{identity}.key", "ca.pem"])
    for site, router in (("site-a.yml", "router-a"), ("site-b.yml", "router-b")):
        mounts = _mounts(sites[site]["router"])
        assert mounts["/etc/zenoh/router.json5"] == MULTISITE / "zenoh" / f"{router}.json5"
        for container, host in mounts.items():
            if host.parent.name != "certs":
                assert host.is_file(), f"{site} mounts {host}, which does not exist"
            else:  # mounted under their own names: the paths the router's config holds
                assert container == f"{MOUNTED}/{host.name}", site


def _deployed_names() -> tuple[str, ...]:
    return (*access.identities(TURBINES), link_identity("router-b"))


@pytest.mark.parametrize("router", sorted(DEPLOYED_PEERS))
def test_the_site_routers_hold_the_generated_mesh(router: str) -> None:
    """TLS, access control and mesh of deploy/multisite/zenoh/<router>.json5 are what
    ``farm_router_json5`` makes for that site (container paths)."""
    deployed = zenoh.Config.from_file(str(MULTISITE / "zenoh" / f"{router}.json5"))
    pki = CertificateSet(Path(MOUNTED), (router, *_deployed_names()))
    expected = zenoh.Config()
    made = farm_router_json5(
        pki, TURBINES, router_name=router, peers=DEPLOYED_PEERS[router], farm_id="farm1"
    )
    for key, value in made.items():
        expected.insert_json5(key, json.dumps(value))
        assert json.loads(deployed.get_json(key)) == json.loads(expected.get_json(key)), key
    assert json.loads(deployed.get_json("mode")) == "router"
    assert json.loads(deployed.get_json("scouting/multicast/enabled")) is False
    assert json.loads(deployed.get_json("listen/endpoints")) == ["tls/[::]:7447"]
    if router == "router-a":  # router B dials; router A only listens
        assert json.loads(deployed.get_json("connect/endpoints")) == []


def test_the_commands_make_the_sites_certificates_and_access_control(tmp_path, capsys) -> None:
    """``windfarm-apc access --peer`` prints the deployed routers' sections; ``certs
    --router-name`` makes one server certificate per site with the same CA; bad input fails
    naming the problem."""
    from windfarm_apc.tools.cli import main

    for router, command in (
        ("router-a", ["--peer", "router-b=" + ",".join(SITE_B)]),
        ("router-b", ["--peer", "router-a=" + ",".join(access.PUBLISHES)]),
    ):
        assert main(["access", "--turbines", *TURBINES, "--farm-id", "farm1", *command]) == 0
        deployed = zenoh.Config.from_file(str(MULTISITE / "zenoh" / f"{router}.json5"))
        printed = zenoh.Config()
        printed.insert_json5("access_control", capsys.readouterr().out)
        assert printed.get_json("access_control") == deployed.get_json("access_control"), router
    assert main(["access", "--peer", "router-b"]) == 2
    assert "ROUTER=IDENTITY" in capsys.readouterr().err
    assert main(["access", "--peer", "router-b=turbine-T9"]) == 2
    assert "turbine-T9" in capsys.readouterr().err
    folder = tmp_path / "certs"
    first = ["certs", "--out", str(folder), "--router-name", "router-a", "--host", "router-a"]
    assert main([*first, "--name", link_identity("router-b")]) == 0
    ca = (folder / "ca.pem").read_bytes()
    assert main(["certs", "--out", str(folder), "--router-name", "router-b"]) == 0
    assert "router-b: " in capsys.readouterr().out and (folder / "ca.pem").read_bytes() == ca
    names = ("router-a", "router-b", link_identity("router-b"), *access.identities(TURBINES))
    assert {p.stem for p in folder.glob("*.pem")} == {"ca", *names}
    text = subprocess.run(
        ["openssl", "x509", "-in", str(folder / "router-a.pem"), "-noout", "-text"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "DNS:router-a" in text and "TLS Web Server Authentication" in text
    assert main(["certs", "--out", str(folder), "--router-name", "router a"]) == 1
    assert "router_name" in capsys.readouterr().err


def test_the_deployed_site_routers_mesh_over_tls(tmp_path) -> None:
    """The two deployed router configs, run here on loopback (certificate paths and endpoints
    changed, nothing else): site B's agent's status reaches site A, the plant's reading site B."""
    pki = make_certs(tmp_path / "pki", _deployed_names(), router_name="router-a", days=2)
    ensure_certs(tmp_path / "pki", _deployed_names(), router_name="router-b", days=2)
    endpoint_a = f"tls/127.0.0.1:{free_tcp_port()}"
    endpoint_b = f"tls/127.0.0.1:{free_tcp_port()}"
    configs = []
    for router, listen, dial in (
        ("router-a", endpoint_a, []),
        ("router-b", endpoint_b, [endpoint_a]),
    ):
        text = (MULTISITE / "zenoh" / f"{router}.json5").read_text()
        path = tmp_path / f"{router}.json5"
        path.write_text(text.replace(MOUNTED, str(pki.directory)))
        configs.append(
            (
                listen,
                path,
                {"connect/endpoints": dial, "listen/endpoints": [listen]},
            )
        )
    messages = {type(m): m for m in example_messages("farm1", "T1")}
    with (
        run_router(None, config_file=configs[0][1], extra_json5=configs[0][2]),
        run_router(None, config_file=configs[1][1], extra_json5=configs[1][2]),
    ):
        wait_for_endpoint(endpoint_a)
        wait_for_endpoint(endpoint_b)
        plant_config = zenoh_config(
            "client",
            [endpoint_a],
            connect_timeout_ms=5000,
            extra_json5=farm_client_json5(pki, "plant"),
        )
        agent_config = zenoh_config(
            "client",
            [endpoint_b],
            connect_timeout_ms=5000,
            extra_json5=farm_client_json5(pki, "turbine-T1"),
        )
        with Bus(plant_config, "farm1") as plant, Bus(agent_config, "farm1") as agent:
            plant.subscribe(TurbineStatus)
            # as T1's agent does: its own rotor wind's key (a turbine reads only its own keys)
            agent.subscribe(RotorWind, RotorWind.key("farm1", "T1"))
            assert _delivered(agent, plant, messages[TurbineStatus], "T1's status at site A")
            assert _delivered(plant, agent, messages[RotorWind], "the flow's wind at site B")


def test_a_cut_link_between_the_sites_drops_its_tokens_until_it_is_back(sites, tmp_path) -> None:
    """The link between the sites cut (veth down at site B: no FIN, no RST): site A sees host
    C's agent token go within the routers' lease, and come back once the link is restored
    (router B dials again by itself)."""
    files = _site_files(sites, tmp_path)
    farm_id = "mesh"
    children: list[NamespaceChild] = []

    def start(name: str, role: str, *args: str) -> NamespaceChild:
        children.append(NamespaceChild(sites.ns[role], list(args)))
        return children[-1]

    def live(t3: bool):
        return lambda r: "alive" in r and (access.turbine_identity("T3") in r["alive"]) == t3

    try:
        _start_routers(start, tmp_path)
        module = ("-m", "tests.test_multisite")
        watcher = start("watcher", "sitea", *module, "tokens", files["monitor"], farm_id)
        watcher.wait_for(lambda r: r.get("event") == "ready", 20.0, "the watcher")
        start("T3", "hostc", *module, "hold", files["turbine-T3"], farm_id, "T3")
        t_seen, _ = watcher.wait_for(live(True), 20.0, "T3's token at site A")
        t_cut = time.monotonic()
        sites.set_link("siteb", up=False, towards="sitea")
        t_gone, _ = watcher.wait_for(live(False), 15.0, "T3's token gone", after_s=t_cut)
        t_heal = time.monotonic()
        sites.set_link("siteb", up=True, towards="sitea")
        t_back, _ = watcher.wait_for(live(True), 30.0, "T3's token back", after_s=t_heal)
        print(
            "MESH FIGURE "
            + json.dumps(
                {"token_gone_s": round(t_gone - t_cut, 3), "back_s": round(t_back - t_heal, 3)}
            )
        )
        assert t_seen < t_cut < t_gone < t_heal < t_back
    finally:
        codes = [child.stop() for child in reversed(children)]
    assert codes == [0] * len(codes), codes


# ---------------------------------------------------------------------------- the recorder


def _record(config_file: str, scenario_path: str, out: str) -> int:
    """Record a lockstep run of the scenario from the bus (run inside site A) and write its
    trace; JSON lines ``ready``, then ``finished`` or ``failed``."""

    def say(event: str, **fields) -> None:
        print(json.dumps({"event": event, **fields}), flush=True)

    scenario = load_scenario(scenario_path)
    expected = expected_messages(scenario)
    config = zenoh_config(None, config_file=config_file)
    messages: list = []
    with (
        ServiceRunner("record") as runner,
        Bus(config, scenario.farm_id, queue_capacity=expected + 1000, pull=True) as bus,
    ):
        for cls in (TurbineSamples, TurbineStatus, FarmState, PlantTruth):
            bus.subscribe(cls)
        say("ready")
        while len(messages) < expected and not runner.stop_event.is_set():
            messages.extend(bus.receive_all())
            time.sleep(0.05)
    try:
        table = trace_from_messages(scenario, messages, note=f"{len(messages)} of {expected}")
    except NetworkedRunError as error:
        say("failed", reason=str(error), messages=len(messages), expected=expected)
        return 1
    pq.write_table(table, out)
    say("finished", messages=len(messages), expected=expected, rows=table.num_rows)
    return 0


def _tokens(config_file: str, farm_id: str) -> int:
    """Print the farm's live identities at each change (``{"alive": [...]}``), until SIGTERM."""
    from windfarm_apc.base import protocol

    def say(**fields) -> None:
        print(json.dumps(fields), flush=True)

    config = zenoh_config(None, config_file=config_file)
    with ServiceRunner("tokens") as runner, Bus(config, farm_id) as bus:
        tracker = bus.track_liveliness(protocol.alive_key_all(farm_id))
        say(event="ready")
        seen = None
        while not runner.stop_event.wait(0.05):
            alive = sorted(access.turbine_identity(t) for t in tracker.turbine_ids())
            if alive != seen:
                seen = alive
                say(alive=alive)
    return 0


def _hold(config_file: str, farm_id: str, turbine_id: str) -> int:
    """Hold turbine ``turbine_id``'s liveliness token until SIGTERM."""
    from windfarm_apc.base import protocol

    config = zenoh_config(None, config_file=config_file)
    with ServiceRunner("hold") as runner, Bus(config, farm_id) as bus:
        bus.declare_token(protocol.alive_turbine_key(farm_id, turbine_id))
        print(json.dumps({"event": "ready"}), flush=True)
        runner.stop_event.wait()
    return 0


if __name__ == "__main__":
    modes = {"record": (_record, 3), "tokens": (_tokens, 2), "hold": (_hold, 3)}
    if len(sys.argv) >= 2 and sys.argv[1] in modes and len(sys.argv) == 2 + modes[sys.argv[1]][1]:
        sys.exit(modes[sys.argv[1]][0](*sys.argv[2:]))
    print(
        f"usage: {sys.argv[0]} record CLIENT_CONFIG SCENARIO OUT | tokens CLIENT_CONFIG FARM_ID"
        " | hold CLIENT_CONFIG FARM_ID TURBINE_ID",
        file=sys.stderr,
    )
    sys.exit(2)
