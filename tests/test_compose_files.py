"""What the compose farm is made of, checked without an engine: the host-network file is the
farm of docker-compose.yml with every listener on 127.0.0.1, each container gets only its own certificate pair, the image's
lock pins what the test lock pins, and `make images` is a valid script. The farm itself, up in
containers: tests/test_compose_system.py."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO_ROOT = Path(__file__).resolve().parents[1]
DEPLOY = REPO_ROOT / "deploy"
BASE = DEPLOY / "docker-compose.yml"
HOST = DEPLOY / "docker-compose.host.yml"
PIN = re.compile(r"^([A-Za-z0-9_.-]+)==(\S+)", re.MULTILINE)
# what the image adds to the runtime packages: pyproject.toml's build backend
BUILD_ONLY = {"setuptools", "wheel"}


def _resolved(*files: Path) -> dict:
    """The compose files merged and interpolated by docker-compose itself."""
    binary = shutil.which("docker-compose")
    if binary is None:
        pytest.skip(
            "docker-compose is not installed (run scripts/ensure_docker_compose.sh as root)"
        )
    args = [a for f in files for a in ("-f", str(f))]
    env = {**os.environ, "WINDFARM_APC_API_TOKEN": "a-token"}
    for name in ("APC_ROUTER_PORT", "APC_API_PORT", "APC_WEB_PORT", "APC_GRPC_PORT"):
        env.pop(name, None)
    result = subprocess.run(
        [binary, *args, "config"], capture_output=True, text=True, timeout=60, env=env
    )
    assert result.returncode == 0, result.stderr
    return yaml.safe_load(result.stdout)


def _port(port: str | dict) -> dict[str, str]:
    """A published port as docker-compose 1.29 prints it (``IP:HOST:CONTAINER/PROTO``) or as
    the v2 plugin does (a mapping)."""
    if isinstance(port, dict):
        return {k: str(v) for k, v in port.items()}
    host_ip, published, target = port.split("/")[0].rsplit(":", 2)
    return {"host_ip": host_ip, "published": published, "target": target}


def _volume_spec(volume: str | dict) -> str:
    """A volume as docker-compose 1.29 prints it (``SOURCE:TARGET:MODE``, the source made
    absolute) or as the v2 plugin does (a mapping)."""
    if isinstance(volume, dict):
        return f"{volume.get('source', '')}:{volume['target']}"
    return volume


def _pins(path: Path) -> dict[str, str]:
    return {name.lower(): version for name, version in PIN.findall(path.read_text())}


HOST_ONLY_FLAGS = ("--listen", "--web-port", "--grpc-port")  # with their values


def _as_on_the_bridge(command: list[str]) -> list[str]:
    """A host-network command with what only the host network needs taken out: the router's
    loopback listener, the viewer's ports (their defaults) and 127.0.0.1 for 0.0.0.0."""
    out: list[str] = []
    skip = False
    for word in command:
        if skip:
            skip = False
        elif word in HOST_ONLY_FLAGS:
            skip = True
        else:
            out.append("0.0.0.0" if word == "127.0.0.1" else word)
    return out


@pytest.mark.system  # runs docker-compose config / bash (tests/lanes.py)
def test_the_host_file_is_the_farm_on_the_host_network_on_loopback() -> None:
    """docker-compose.host.yml is docker-compose.yml with only the network changed: every
    service on the host's network, every listener on 127.0.0.1, nothing published."""
    base = _resolved(BASE)
    host = _resolved(HOST)
    assert set(host["services"]) == set(base["services"])
    assert not host.get("networks")
    assert host["volumes"] == base["volumes"]
    for name, service in host["services"].items():
        mine = base["services"][name]
        assert "ports" not in service, name
        assert service.get("network_mode") == ("none" if name == "certs" else "host"), name
        words = [*service["command"], *map(str, service.get("environment", {}).values())]
        words += service["healthcheck"]["test"]
        assert not any("0.0.0.0" in w or "[::]" in w for w in words), (name, words)
        same = ("image", "volumes", "depends_on", "healthcheck", "restart", "init", "user")
        for key in same:
            assert service.get(key) == mine.get(key), (name, key)
        env = dict(service.get("environment", {}))
        if name not in ("certs", "router"):
            assert env.pop("WINDFARM_APC_ZENOH_CONNECT") == "tls/127.0.0.1:7447", name
        assert env == mine.get("environment", {}), name
        assert _as_on_the_bridge(service["command"]) == mine["command"], name
    router = host["services"]["router"]["command"]
    assert router[router.index("--listen") + 1] == "tls/127.0.0.1:7447"


@pytest.mark.system  # runs docker-compose config / bash (tests/lanes.py)
def test_the_default_file_publishes_only_on_loopback() -> None:
    services = _resolved(BASE)["services"]
    published = {
        name: service["ports"] for name, service in services.items() if service.get("ports")
    }
    assert set(published) == {"router", "tso-api", "telemetry"}
    for name, ports in published.items():
        for port in map(_port, ports):
            assert port["host_ip"] == "127.0.0.1", (name, port)
    assert [_port(p)["published"] for p in published["tso-api"]] == ["8000"]


def test_each_container_gets_only_the_ca_and_its_own_pair() -> None:
    """The certs one-shot writes each service's pair into that service's volume; the CA's key
    stays in certs-ca, which no other container mounts."""
    config = yaml.safe_load(BASE.read_text(encoding="utf-8"))
    services = config["services"]
    outputs = {}
    for volume in services["certs"]["volumes"]:
        source, target = volume.split(":")[:2]
        if target.startswith("/out/"):
            outputs[source] = target.removeprefix("/out/")
    assert "certs-ca:/ca" in services["certs"]["volumes"]
    identity = {"turbine-t1": "turbine-T1", "turbine-t2": "turbine-T2", "turbine-t3": "turbine-T3"}
    for name, service in services.items():
        if name == "certs":
            continue
        named = [v.split(":") for v in service["volumes"] if not v.startswith((".", "/"))]
        certs = [v for v in named if v[1] == "/etc/windfarm-apc/certs"]
        assert len(certs) == 1 and certs[0][2] == "ro", (name, named)
        assert outputs[certs[0][0]] == identity.get(name, name), name
        assert not any(v[0] == "certs-ca" for v in named), name
    assert set(outputs) | {"certs-ca"} <= set(config["volumes"])


def test_the_image_lock_pins_what_the_test_lock_pins_with_hashes() -> None:
    image = _pins(DEPLOY / "requirements.lock")
    test = _pins(REPO_ROOT / "requirements-test.lock")
    assert {"eclipse-zenoh", "numpy", "fastapi", "uvicorn"} <= set(image)
    for name, version in image.items():
        if name in BUILD_ONLY:
            continue
        assert test.get(name) == version, f"{name}: image {version}, tests {test.get(name)}"
    text = (DEPLOY / "requirements.lock").read_text()
    blocks = re.split(r"\n(?=[A-Za-z0-9_.-]+==)", text.split("\n", 2)[-1])
    for block in blocks:
        if PIN.match(block.strip()):
            assert "--hash=sha256:" in block, block.splitlines()[0]


def test_the_image_lock_holds_every_runtime_dependency_within_its_bounds() -> None:
    """A dependency added to pyproject.toml without `make lock` would be missing from the
    image: its lock must hold every runtime requirement, at a version it allows."""
    image = {canonicalize_name(n): v for n, v in _pins(DEPLOY / "requirements.lock").items()}
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    for line in project["dependencies"]:
        requirement = Requirement(line)
        name = canonicalize_name(requirement.name)
        assert name in image, f"{name} is not in deploy/requirements.lock: run make lock"
        assert requirement.specifier.contains(image[name]), (name, image[name], line)


@pytest.mark.system  # runs docker-compose config / bash (tests/lanes.py)
@pytest.mark.parametrize("script", ["build-images.sh", "certs-init.sh"])
def test_the_deploy_scripts_are_valid_bash(script: str) -> None:
    path = DEPLOY / script
    assert os.access(path, os.X_OK)
    subprocess.run(["bash", "-n", str(path)], check=True, timeout=10)


@pytest.mark.system  # runs docker-compose config / bash (tests/lanes.py)
def test_make_images_says_what_is_missing_without_an_engine(tmp_path: Path) -> None:
    """Without a docker command the script stops at once, saying what to install."""
    dirname = shutil.which("dirname")
    assert dirname is not None
    (tmp_path / "dirname").symlink_to(dirname)  # all the script runs before its check
    env = {"PATH": str(tmp_path), "HOME": str(tmp_path)}
    bash = shutil.which("bash")
    assert bash is not None
    result = subprocess.run(
        [bash, str(DEPLOY / "build-images.sh")], capture_output=True, text=True, env=env, timeout=30
    )
    assert result.returncode == 1
    assert "no docker command (apt-get install docker.io)" in result.stderr


@pytest.mark.system  # runs docker-compose config (tests/lanes.py)
def test_the_insecure_override_swaps_every_zenoh_config_for_the_plain_one() -> None:
    services = _resolved(BASE, DEPLOY / "docker-compose.insecure.yml")["services"]
    for name, service in services.items():
        if name == "certs":
            continue
        mounted = {
            v.split(":")[1]: Path(v.split(":")[0]).name
            for v in map(_volume_spec, service["volumes"])
            if v.startswith("/")
        }
        config = "/etc/windfarm-apc/zenoh/" + (
            "router.json5" if name == "router" else "client.json5"
        )
        assert mounted[config] == ("router.json5" if name == "router" else "client.json5"), name
