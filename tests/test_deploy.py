"""The deployment files: docker-compose.yml validates, every container command is a real entry
point of the project (its --help runs), the Zenoh config files are valid, the Dockerfile is sane.

These need no Docker engine: `docker-compose config` (Debian's docker-compose, installed by
scripts/ensure_docker_compose.sh) parses and checks the compose file without one. The farm
itself, up in containers: tests/test_compose_system.py.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
import zenoh

from windfarm_apc.base import protocol
from windfarm_apc.base.bus import Bus
from windfarm_apc.base.protocol import TurbineDemand
from windfarm_apc.base.zenoh_config import free_tcp_port, run_router, zenoh_config

REPO_ROOT = Path(__file__).resolve().parents[1]
DEPLOY = REPO_ROOT / "deploy"
COMPOSE_FILE = DEPLOY / "docker-compose.yml"
PYTHON = sys.executable
ROUTER_COMMAND = ["python", "-m", "windfarm_apc.tools.cli", "router"]
CONFIG_ENV = "WINDFARM_APC_ZENOH_CONFIG_FILE"


COMPOSE_MISSING = (
    "docker-compose is not on PATH, so deploy/docker-compose.yml was not validated: "
    "`make setup` installs it when run as root (Debian's docker-compose package)"
)


def _compose_binary() -> str | None:
    return shutil.which("docker-compose")


def _services() -> dict[str, dict]:
    """The compose services with YAML anchors and merge keys resolved (no Docker needed)."""
    return yaml.safe_load(COMPOSE_FILE.read_text(encoding="utf-8"))["services"]


def _farm_services() -> dict[str, dict]:
    """The farm's own services (not the router, nor the one-shot that makes the certificates)."""
    return {
        name: s
        for name, s in _services().items()
        if s["command"][:2] == ["python", "-m"]
        and s["command"][2].startswith("windfarm_apc_services.")
    }


def _host_path(volume: str) -> tuple[Path, str]:
    host, container = volume.split(":")[:2]
    return (DEPLOY / host).resolve(), container


def _bind_mounts(service: dict) -> list[str]:
    """Volumes that mount a file of the repository (named volumes like ``runs:/runs`` are not)."""
    return [v for v in service.get("volumes", []) if v.startswith((".", "/"))]


def _help_env(service: dict) -> dict[str, str]:
    """The service's compose environment, with container paths of mounted files mapped to the
    repository's files, so the command runs here as it would in its container."""
    mounts = {
        container: str(host) for host, container in (_host_path(v) for v in _bind_mounts(service))
    }
    env = {k: str(v) for k, v in (service.get("environment") or {}).items()}
    env = {k: mounts.get(v, v) for k, v in env.items()}
    return {**os.environ, **env}


def _python_module_of(command: list[str]) -> tuple[str, list[str]]:
    assert command[:2] == ["python", "-m"], (
        f"command must be 'python -m <module> ...', got {command}"
    )
    return command[2], command[3:]


def _module_is_runnable(module: str) -> bool:
    spec = importlib.util.find_spec(module)
    if spec is None:
        return False
    if spec.submodule_search_locations is not None:  # a package runs through its __main__
        return importlib.util.find_spec(f"{module}.__main__") is not None
    return True


def _run_help(module: str, args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [PYTHON, "-m", module, *args, "--help"],
        cwd=REPO_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


# ---------------------------------------------------------------------------- compose


@pytest.mark.system  # a process, socket or Zenoh session (tests/lanes.py)
def test_ensure_docker_compose_script_is_valid_bash() -> None:
    script = REPO_ROOT / "scripts" / "ensure_docker_compose.sh"
    assert os.access(script, os.X_OK)
    subprocess.run(["bash", "-n", str(script)], check=True, timeout=10)


@pytest.mark.system  # a process, socket or Zenoh session (tests/lanes.py)
def test_docker_compose_config_validates_the_file() -> None:
    binary = _compose_binary()
    if binary is None:
        pytest.skip(COMPOSE_MISSING)
    env = {**os.environ, "WINDFARM_APC_API_TOKEN": "a-token"}
    result = subprocess.run(
        [binary, "-f", str(COMPOSE_FILE), "config"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert result.returncode == 0, result.stderr
    resolved = yaml.safe_load(result.stdout)["services"]
    assert set(resolved) == set(_services())
    for name, service in resolved.items():
        assert service.get("healthcheck", {}).get("test"), f"{name} has no health check"
    # without a token the farm does not start, and compose says which variable is missing
    env.pop("WINDFARM_APC_API_TOKEN")
    result = subprocess.run(
        [binary, "-f", str(COMPOSE_FILE), "config"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        cwd=REPO_ROOT,
    )
    assert result.returncode != 0 and "set WINDFARM_APC_API_TOKEN" in result.stderr


def test_router_is_the_projects_own_on_the_secure_config() -> None:
    """No image registry is needed: the router is `windfarm-apc router` (eclipse-zenoh, the
    version the lock pins) from the project's image, as every other service."""
    services = _services()
    routers = [n for n, s in services.items() if s["command"][:4] == ROUTER_COMMAND]
    assert routers == ["router"]
    router = services["router"]
    assert router["image"] == services["plant"]["image"]
    config = router["command"][router["command"].index("--config-file") + 1]
    mounts = {c: h for h, c in (_host_path(v) for v in _bind_mounts(router))}
    assert mounts[config] == DEPLOY / "zenoh" / "router-secure.json5"
    assert importlib.metadata.version("eclipse-zenoh") == "1.10.2"


def test_the_study_farm_is_deployed() -> None:
    commands = {name: _python_module_of(s["command"]) for name, s in _farm_services().items()}
    modules = sorted(module for module, _ in commands.values())
    assert modules == (
        [
            "windfarm_apc_services.farm_controller",
            "windfarm_apc_services.plant",
            "windfarm_apc_services.telemetry",
            "windfarm_apc_services.tso_api",
        ]
        + ["windfarm_apc_services.turbine_agent"] * 3
    )
    turbine_ids = sorted(
        args[args.index("--turbine-id") + 1]
        for module, args in commands.values()
        if module == "windfarm_apc_services.turbine_agent"
    )
    assert turbine_ids == ["T1", "T2", "T3"]
    farm_ids = {s["environment"]["WINDFARM_APC_FARM_ID"] for s in _farm_services().values()}
    assert len(farm_ids) == 1 and protocol.validate_id(farm_ids.pop())


def test_every_service_has_a_health_check_and_waits_for_the_router() -> None:
    for name, service in _services().items():
        assert service.get("healthcheck", {}).get("test"), f"{name} has no health check"
    for name, service in _farm_services().items():
        assert service["depends_on"]["router"]["condition"] == "service_healthy", name
    assert (
        _services()["router"]["depends_on"]["certs"]["condition"]
        == "service_completed_successfully"
    )


def test_mounted_files_exist_and_the_config_file_is_mounted() -> None:
    for name, service in _services().items():
        for volume in _bind_mounts(service):
            host, _container = _host_path(volume)
            assert host.is_file(), f"{name} mounts {host}, which does not exist"
    for name, service in _farm_services().items():
        mounted = {container for _host, container in (_host_path(v) for v in service["volumes"])}
        assert service["environment"][CONFIG_ENV] in mounted, (
            f"{name}: its Zenoh config is not mounted"
        )


@pytest.mark.parametrize(
    "config_file", sorted((DEPLOY / "zenoh").glob("*.json5")), ids=lambda p: p.name
)
def test_zenoh_config_files_are_valid(config_file: Path) -> None:
    config = zenoh.Config.from_file(str(config_file))
    assert json.loads(config.get_json("mode")) in ("router", "client", "peer")
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False


@pytest.mark.system  # a process, socket or Zenoh session (tests/lanes.py)
def test_router_and_client_configs_work_together() -> None:
    """The deploy router config runs as a router (on a free port here) and a client built
    from the deploy client config (endpoint overridden) talks through it."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    client = zenoh_config(
        None, [endpoint], config_file=DEPLOY / "zenoh" / "client.json5", connect_timeout_ms=5000
    )
    assert json.loads(client.get_json("mode")) == "client"
    with run_router(endpoint, config_file=DEPLOY / "zenoh" / "router.json5") as router:
        assert str(router.info.zid())  # an open router session
        with Bus(client, "farm1") as sender, Bus(client, "farm1") as receiver:
            receiver.subscribe(TurbineDemand)
            publisher = sender.publisher(protocol.TurbineDemand.key("farm1", "T1"))
            deadline = time.monotonic() + 5.0
            while not publisher.matching_status.matching:
                assert time.monotonic() < deadline
                time.sleep(0.01)
            sent = sender.publish(
                TurbineDemand(farm_id="farm1", tick=1, time_s=0.1, turbine_id="T1", p_dem_w=1.0)
            )
            assert receiver.receive(timeout_s=5.0) == sent


# ---------------------------------------------------------------------------- entry points

FARM_SERVICES = sorted(_farm_services().items())


@pytest.mark.system  # runs the command's --help (tests/lanes.py)
@pytest.mark.parametrize("name,service", FARM_SERVICES, ids=[n for n, _ in FARM_SERVICES])
def test_service_command_is_a_real_entry_point(name: str, service: dict) -> None:
    module, args = _python_module_of(service["command"])
    assert _module_is_runnable(module), (
        f"{name} runs python -m {module}: no such module, or a package without __main__"
    )
    result = _run_help(module, args, _help_env(service))
    assert result.returncode == 0, (
        f"python -m {module} {' '.join(args)} --help failed:\n{result.stderr}"
    )
    assert "usage" in result.stdout.lower()


@pytest.mark.system  # runs the command's --help (tests/lanes.py)
@pytest.mark.parametrize(
    "name,service", sorted(_services().items()), ids=[n for n in sorted(_services())]
)
def test_health_check_command_is_a_real_entry_point(name: str, service: dict) -> None:
    test = service["healthcheck"]["test"]
    assert test[0] == "CMD"
    if test[1:3] == ["python", "-c"]:
        assert name == "router"  # a TCP connect to its port: it runs no HTTP
        compile(test[3], "<healthcheck>", "exec")
        return
    if test[1] == "test":
        assert name == "certs"  # the one-shot: its CA is there
        return
    module, args = _python_module_of(test[1:])
    result = _run_help(module, args, _help_env(service))
    assert result.returncode == 0, result.stderr
    if args[0] == "healthcheck":
        # an HTTP service: the check fetches a port the service publishes
        port = args[1].split(":")[2].split("/")[0]
        assert any(p.split(":")[-1].split("/")[0] == port for p in service["ports"]), name
    else:
        assert "--role" in result.stdout


# ---------------------------------------------------------------------------- Dockerfile


@pytest.mark.system  # a process, socket or Zenoh session (tests/lanes.py)
def test_dockerfile_installs_the_project_as_a_non_root_user() -> None:
    lines = [line.strip() for line in (DEPLOY / "Dockerfile").read_text().splitlines()]
    instructions = [line for line in lines if line and not line.startswith("#")]
    # the base is a build argument, python:3.11-slim unless `make images` names its own
    assert instructions[:2] == ["ARG BASE_IMAGE=python:3.11-slim", "FROM ${BASE_IMAGE}"]
    copies = [line.split()[1:-1] for line in instructions if line.startswith("COPY ")]
    for sources in copies:
        for source in sources:
            assert (REPO_ROOT / source).exists(), (
                f"Dockerfile copies {source}, which does not exist"
            )
    text = " ".join(instructions)
    assert "pip install --require-hashes -r /tmp/requirements.lock" in text
    assert any(
        line.startswith("RUN pip install --no-deps --no-build-isolation .") for line in instructions
    )
    users = [line.split()[1] for line in instructions if line.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    cmd = json.loads(next(line for line in instructions if line.startswith("CMD "))[4:])
    module, args = _python_module_of(cmd)
    assert _run_help(module, [a for a in args if a != "--help"], dict(os.environ)).returncode == 0


@pytest.mark.system  # a process, socket or Zenoh session (tests/lanes.py)
def test_http_healthcheck_passes_on_2xx_and_fails_on_a_closed_port() -> None:
    import http.server
    import threading

    from windfarm_apc.base.zenoh_config import free_tcp_port
    from windfarm_apc.tools.cli import main

    server = http.server.HTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        assert main(["healthcheck", f"http://127.0.0.1:{server.server_port}/"]) == 0
    finally:
        server.shutdown()
        server.server_close()
    assert main(["healthcheck", f"http://127.0.0.1:{free_tcp_port()}/", "--timeout-s", "1"]) == 1


def test_the_farm_controller_keeps_its_state_on_a_volume() -> None:
    """A compose restart of the farm controller keeps the TSO's curtailment: its state file is
    on a named volume (a folder of the image its user owns)."""
    service = _services()["farm-controller"]
    command = service["command"]
    state_file = Path(command[command.index("--state-file") + 1])
    mounts = dict(v.split(":")[:2][::-1] for v in service["volumes"])
    volume = mounts.get(str(state_file.parent))
    assert volume in yaml.safe_load(COMPOSE_FILE.read_text(encoding="utf-8"))["volumes"]
    dockerfile = (DEPLOY / "Dockerfile").read_text(encoding="utf-8")
    assert f"chown windfarm {state_file.parent}" in dockerfile
