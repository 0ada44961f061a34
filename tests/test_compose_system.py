"""The compose farm for real: `make images`, then deploy/docker-compose.host.yml (the farm of
deploy/docker-compose.yml on host networking, every service on 127.0.0.1) up on a real Docker
engine, driven only through the TSO API.

One test walks the whole life of the deployment, step after step, and times each step
(``pytest -s`` prints them; docs/deployment.md keeps the measured figures): up and the farm at
the scenario's 9 MW; a 6 MW setpoint followed; ``docker-compose restart farm-controller`` keeps
the curtailment (its state volume); ``docker kill`` of one agent's container is seen and its
share moves to the others (the plant stops a turbine whose agent is lost, as
``--lost-agent stop``); ``down -v`` leaves no container, network or volume.

The engine: the one running, else ``dockerd`` started here (as root) and stopped at the end.
Skipped, saying why, only where no engine can be had (no docker/dockerd/docker-compose: `make
setup` installs them as root; not root; or a dockerd that cannot start in this sandbox).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest

from windfarm_apc.base.zenoh_config import free_tcp_port

REPO_ROOT = Path(__file__).resolve().parents[1]
DEPLOY = REPO_ROOT / "deploy"
BUILD_IMAGES = DEPLOY / "build-images.sh"
COMPOSE_FILES = ("docker-compose.host.yml",)
SCENARIO_MW = 9.0  # scenarios/study-realtime.yaml, the plant's default: its constant reference
SETPOINT_MW = 6.0
BAND_MW = 0.3  # the farm's power this close to its reference: there
HOLD_S = 3.0  # ... and for this long
UP_BOUND_S = 120.0  # `up` to the farm at 9 MW through the API, images built
ENGINE_START_S = 60.0
BUILD_TIMEOUT_S = 1800.0  # a first build: debootstrap and every wheel (about 4 min here)
TOKEN = "compose-" + uuid.uuid4().hex
AUTH = {"Authorization": f"Bearer {TOKEN}"}

pytestmark = [pytest.mark.slow, pytest.mark.timeout(2400)]


def _run(args: list[str], timeout_s: float, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        args, capture_output=True, text=True, timeout=timeout_s, check=False, **kwargs
    )


def _engine_answers(docker: str) -> bool:
    return _run([docker, "info", "--format", "{{.ServerVersion}}"], 20).returncode == 0


def _remove_stale_pid_file(path: Path = Path("/var/run/docker.pid")) -> None:
    """A dockerd killed before it could clean up leaves its pid file, and a new one refuses
    to start while it is there."""
    try:
        pid = int(path.read_text().strip())
    except (OSError, ValueError):
        return
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        path.unlink(missing_ok=True)


@pytest.fixture(scope="module")
def docker(tmp_path_factory) -> Iterator[str]:
    """The docker command, with an engine answering it for the module's life."""
    docker = shutil.which("docker")
    missing = [n for n in ("docker", "docker-compose") if shutil.which(n) is None]
    if missing:
        pytest.skip(
            f"no {' and no '.join(missing)} here: `make setup` as root installs them "
            "(apt-get install docker.io docker-compose debootstrap)"
        )
    assert docker is not None
    if _engine_answers(docker):
        yield docker  # someone else's engine: theirs to stop
        return
    dockerd = shutil.which("dockerd")
    if dockerd is None or os.geteuid() != 0:
        pytest.skip(
            "no Docker engine answers and none can be started here "
            + ("(no dockerd: apt-get install docker.io)" if dockerd is None else "(not root)")
        )
    _remove_stale_pid_file()
    log = tmp_path_factory.mktemp("dockerd") / "dockerd.log"
    with log.open("wb") as out:
        # no default bridge and no NAT rules: the test's containers and builds use the host's
        # network, on loopback only, and nothing else is given an address
        engine = subprocess.Popen(
            [dockerd, "--bridge=none", "--iptables=false"],
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        deadline = time.monotonic() + ENGINE_START_S
        while not _engine_answers(docker):
            if engine.poll() is not None or time.monotonic() > deadline:
                tail = log.read_text(errors="replace").splitlines()[-15:]
                pytest.skip(
                    "dockerd cannot start in this sandbox (exit "
                    f"{engine.poll()}):\n" + "\n".join(tail)
                )
            time.sleep(0.5)
        yield docker
    finally:
        if engine.poll() is None:
            engine.send_signal(signal.SIGTERM)  # dockerd stops its containerd and containers
            try:
                engine.wait(timeout=60)
            except subprocess.TimeoutExpired:
                engine.kill()
                engine.wait(timeout=10)


def _remove_earlier_test_projects(docker: str) -> None:
    """What a test run killed before its ``down -v`` left (its containers restart with the
    engine: restart unless-stopped): every container and volume of an ``apc-test-*`` project."""
    listed = _run(
        [docker, "ps", "-a", "--format", '{{.ID}} {{.Label "com.docker.compose.project"}}'], 30
    )
    stale = [line.split()[0] for line in listed.stdout.splitlines() if " apc-test-" in line]
    if stale:
        _run([docker, "rm", "-f", "-v", *stale], 120)
    volumes = _run([docker, "volume", "ls", "--format", "{{.Name}}"], 30).stdout.split()
    stale = [v for v in volumes if v.startswith("apc-test-")]
    if stale:
        _run([docker, "volume", "rm", "-f", *stale], 120)


@pytest.fixture(scope="module")
def images(docker: str) -> dict[str, float]:
    """`make images` twice: the first builds (or reuses what an earlier run built), the second
    must reuse everything."""
    _remove_earlier_test_projects(docker)
    times = {}
    for run in ("first", "second"):
        start = time.monotonic()
        result = _run(["bash", str(BUILD_IMAGES)], BUILD_TIMEOUT_S, cwd=REPO_ROOT)
        assert result.returncode == 0, f"make images failed:\n{result.stderr[-4000:]}"
        times[run] = time.monotonic() - start
    return times


class ComposeFarm:
    """One compose project of the farm on host networking, its ports free loopback ports."""

    def __init__(self, docker: str) -> None:
        self.docker = docker
        self.project = f"apc-test-{uuid.uuid4().hex[:8]}"
        self.api_port = free_tcp_port()
        self.env = {
            **os.environ,
            "WINDFARM_APC_API_TOKEN": TOKEN,
            "APC_ROUTER_PORT": str(free_tcp_port()),
            "APC_API_PORT": str(self.api_port),
            "APC_WEB_PORT": str(free_tcp_port()),
            "APC_GRPC_PORT": str(free_tcp_port()),
            "APC_LOST_AGENT": "stop",  # the others must make up a lost turbine's power
        }
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{self.api_port}", timeout=5.0)

    def compose(self, *args: str, timeout_s: float = 300.0) -> subprocess.CompletedProcess:
        files = [a for f in COMPOSE_FILES for a in ("-f", str(DEPLOY / f))]
        result = _run(
            ["docker-compose", "-p", self.project, *files, *args], timeout_s, env=self.env
        )
        assert result.returncode == 0, f"docker-compose {' '.join(args)}:\n{result.stderr}"
        return result

    def container(self, service: str) -> str:
        container = self.compose("ps", "-q", service).stdout.strip()
        assert container, f"no container of {service}"
        return container

    def inspect(self, container: str, template: str) -> str:
        result = _run([self.docker, "inspect", "--format", template, container], 30)
        assert result.returncode == 0, result.stderr
        return result.stdout.strip()

    def view(self) -> dict | None:
        """GET /v1/farm, or None while the API or the farm state is not there."""
        try:
            response = self.http.get("/v1/farm", headers=AUTH)
        except httpx.HTTPError:
            return None
        return response.json() if response.status_code == 200 else None

    def wait_for(
        self, what: str, ok: Callable[[dict], bool], timeout_s: float, hold_s: float = HOLD_S
    ) -> tuple[float, dict]:
        """The first time ``ok`` holds for ``hold_s`` on every fresh view (monotonic seconds)
        and the view then; fails naming ``what`` and the last view after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        since: float | None = None
        view = None
        while time.monotonic() < deadline:
            view = self.view()
            if view is not None and view["age_s"] < 1.0 and ok(view):
                since = time.monotonic() if since is None else since
                if time.monotonic() - since >= hold_s:
                    return since, view
            else:
                since = None
            time.sleep(0.2)
        pytest.fail(f"{what}: not within {timeout_s:g} s; last GET /v1/farm: {view}")

    def leftovers(self) -> dict[str, list[str]]:
        label = f"label=com.docker.compose.project={self.project}"
        found = {}
        for kind, args in {
            "containers": ["ps", "-aq"],
            "networks": ["network", "ls", "-q"],
            "volumes": ["volume", "ls", "-q"],
        }.items():
            result = _run([self.docker, *args, "--filter", label], 30)
            assert result.returncode == 0, result.stderr
            found[kind] = result.stdout.split()
        return found

    def logs(self) -> str:
        files = [a for f in COMPOSE_FILES for a in ("-f", str(DEPLOY / f))]
        result = _run(
            ["docker-compose", "-p", self.project, *files, "logs", "--no-color", "--tail", "40"],
            60,
            env=self.env,
        )
        return result.stdout[-20000:]


def _near(mw: float) -> Callable[[dict], bool]:
    return lambda v: v["reference_mw"] == mw and abs(v["power_mw"] - mw) < BAND_MW


@pytest.fixture
def farm(docker: str, images: dict[str, float]) -> Iterator[ComposeFarm]:
    farm = ComposeFarm(docker)
    try:
        yield farm
    finally:
        farm.http.close()
        if any(farm.leftovers().values()):
            print(farm.logs())  # what the services said, for a failed run
            _run(
                ["docker-compose", "-p", farm.project]
                + [a for f in COMPOSE_FILES for a in ("-f", str(DEPLOY / f))]
                + ["down", "-v", "--remove-orphans", "-t", "10"],
                300,
                env=farm.env,
            )


def test_the_compose_farm_up_curtailed_restarted_an_agent_killed_and_down(
    farm: ComposeFarm, images: dict[str, float]
) -> None:
    figures: dict[str, float] = {
        "make_images_first_s": images["first"],
        "make_images_second_s": images["second"],
    }
    # a second `make images` reuses the base and every layer but the project's source
    assert images["second"] < 90.0, images

    # up: the farm at the scenario's 9 MW through the published API
    t_up = time.monotonic()
    farm.compose("up", "-d")
    figures["compose_up_returns_s"] = time.monotonic() - t_up
    t_9, view = farm.wait_for(
        "the farm at 9 MW with three turbines",
        lambda v: v["live_turbines"] == 3 and _near(SCENARIO_MW)(v),
        UP_BOUND_S,
    )
    figures["up_to_9_mw_s"] = t_9 - t_up
    assert view["reference_source"] == "scenario", view

    # the TSO's 6 MW
    t_set = time.monotonic()
    response = farm.http.post("/v1/setpoints", json={"power_mw": SETPOINT_MW}, headers=AUTH)
    assert response.status_code == 200, response.text
    t_6, view = farm.wait_for("the farm at the 6 MW setpoint", _near(SETPOINT_MW), 60.0)
    figures["setpoint_to_6_mw_s"] = t_6 - t_set
    assert view["winner"] == "absolute", view

    # restart the farm controller: the curtailment is in its state volume
    container = farm.container("farm-controller")
    started_before = farm.inspect(container, "{{.State.StartedAt}}")
    t_restart = time.monotonic()
    farm.compose("restart", "farm-controller")
    figures["compose_restart_returns_s"] = time.monotonic() - t_restart
    assert farm.inspect(container, "{{.State.StartedAt}}") != started_before
    peak_mw = 0.0

    def curtailed_again(v: dict) -> bool:
        nonlocal peak_mw
        peak_mw = max(peak_mw, v["power_mw"])
        return _near(SETPOINT_MW)(v)

    t_back, view = farm.wait_for("6 MW after the restart", curtailed_again, 60.0)
    figures["restart_to_6_mw_again_s"] = t_back - t_restart
    assert view["winner"] == "absolute", view
    assert peak_mw < SETPOINT_MW + 2 * BAND_MW, f"the farm left its curtailment: {peak_mw} MW"
    restored = farm.compose("logs", "--no-color", "farm-controller").stdout
    assert "restored the reference in force" in restored, restored[-3000:]

    # kill one agent's container: its turbine is dropped and its share moves to the others
    before = {t["id"]: t for t in view["turbines"]}
    t3 = farm.container("turbine-t3")
    t_kill = time.monotonic()
    killed = _run([farm.docker, "kill", t3], 30)
    assert killed.returncode == 0, killed.stderr
    t_seen, view = farm.wait_for(
        "T3 dropped from the live set",
        lambda v: v["live_turbine_ids"] == ["T1", "T2"],
        30.0,
        hold_s=0.0,
    )
    figures["kill_seen_s"] = t_seen - t_kill

    def redistributed(v: dict) -> bool:
        dem = {t["id"]: t["p_dem_mw"] for t in v["turbines"]}
        t3 = next(t for t in v["turbines"] if t["id"] == "T3")
        return (
            v["live_turbine_ids"] == ["T1", "T2"]
            and t3["mode"] == "offline"
            and t3["p_gen_mw"] < 0.1  # stopped by the plant
            and dem["T1"] > before["T1"]["p_dem_mw"] + 0.2
            and dem["T2"] > before["T2"]["p_dem_mw"] + 0.2
            and abs(v["power_mw"] - SETPOINT_MW) < 2 * BAND_MW
        )

    t_moved, view = farm.wait_for("T3's share moved to T1 and T2", redistributed, 60.0)
    figures["kill_to_redistributed_s"] = t_moved - t_kill

    # down -v: nothing of the project left
    t_down = time.monotonic()
    farm.compose("down", "-v", "--remove-orphans", "-t", "10")
    figures["compose_down_s"] = time.monotonic() - t_down
    assert farm.leftovers() == {"containers": [], "networks": [], "volumes": []}
    print("compose farm:", json.dumps({k: round(v, 1) for k, v in figures.items()}))
