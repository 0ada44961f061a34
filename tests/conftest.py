"""Shared fixtures: a Zenoh router on a free loopback port, clients of it, and child processes
that are always stopped (terminate, wait, kill) when the test ends.

Every Zenoh config here has multicast scouting off, so a test talks only to its own router,
never to another process's.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # ``tests.support`` whatever the directory pytest started in
    sys.path.insert(0, str(REPO_ROOT))

# the children's output goes to files (tests/support/processes.py); imported here for the tests
# that take them from conftest
from tests import lanes  # noqa: E402
from tests.support.farm import Farm  # noqa: E402
from tests.support.processes import (  # noqa: E402
    PYTHON,
    STOP_GRACE_S,
    LineReader,
    LogReader,
    Processes,
    stop_process,
)

__all__ = [
    "PYTHON",
    "REPO_ROOT",
    "Farm",
    "STOP_GRACE_S",
    "LineReader",
    "LogReader",
    "Processes",
    "stop_process",
]


def pytest_configure(config) -> None:
    config.addinivalue_line("markers", "unit: no process, no socket, no Zenoh (tests/lanes.py)")
    config.addinivalue_line("markers", "system: real processes, Zenoh, HTTP (tests/lanes.py)")


def pytest_collection_modifyitems(config, items) -> None:
    """Every test gets its lane's marker (tests/lanes.py): ``-m unit`` is ``make test-fast``."""
    lanes.mark(items)


@pytest.fixture(autouse=True)
def _unit_lane_guard(request, monkeypatch) -> None:
    """A unit test that starts a process, uses a socket or opens a Zenoh session fails."""
    if request.node.get_closest_marker(lanes.UNIT) is not None:
        lanes.guard_unit_test(request.node, monkeypatch)


@pytest.fixture(scope="session", autouse=True)
def state_home(tmp_path_factory) -> Iterator[Path]:
    """``up`` keeps the farm's certificates in ``$XDG_STATE_HOME``: the tests' own folder (one
    per session, so its first ``up`` makes them and the others reuse them), never the user's."""
    import os

    folder = tmp_path_factory.mktemp("state")
    before = os.environ.get("XDG_STATE_HOME")
    os.environ["XDG_STATE_HOME"] = str(folder)
    yield folder
    if before is None:
        os.environ.pop("XDG_STATE_HOME", None)
    else:
        os.environ["XDG_STATE_HOME"] = before


def _port_is_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


@pytest.fixture
def processes(tmp_path) -> Iterator[Processes]:
    """Start child processes with ``processes.spawn(...)``; whatever still runs after the test
    is stopped (SIGTERM, wait, SIGKILL). Their stdout and stderr go to files in
    ``tmp_path / "children"`` (``processes.stderr(process)`` reads one)."""
    tracker = Processes(tmp_path / "children")
    try:
        yield tracker
    finally:
        tracker.stop_all()


@pytest.fixture
def make_farm(tmp_path) -> Iterator[Callable[..., Farm]]:
    """``make_farm(plan, **options)`` -> a :class:`tests.support.Farm` of the launcher's specs
    for ``plan`` (not started yet), its logs in ``tmp_path``; stopped when the test ends."""
    farms: list[Farm] = []

    def make(plan, **options) -> Farm:
        farm = Farm(plan, tmp_path / f"farm-{len(farms)}", **options)
        farms.append(farm)
        return farm

    try:
        yield make
    finally:
        for farm in farms:
            farm.stop()


class Router:
    """A Zenoh router in its own process (``windfarm-apc router``)."""

    def __init__(self, process: subprocess.Popen, endpoint: str, port: int) -> None:
        self.process = process
        self.endpoint = endpoint
        self.port = port


def _start_router(
    tracker: Processes, *, lease_ms: int | None = None, timeout_s: float = 10.0
) -> Router:
    from windfarm_apc.base.zenoh_config import free_tcp_port, wait_for_endpoint

    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    args = ["router", "--listen", endpoint]
    if lease_ms is not None:
        args += ["--lease-ms", str(lease_ms)]
    process = tracker.python_module("windfarm_apc.tools.cli", *args)
    tracker.reader(process).wait_for_event("ready", timeout_s)
    wait_for_endpoint(endpoint, timeout_s)
    return Router(process, endpoint, port)


@pytest.fixture(scope="session")
def zenoh_router(tmp_path_factory) -> Iterator[Router]:
    """One router for the whole test session (tests keep apart by using their own farm id).
    On teardown the router is stopped and its port must be free again."""
    tracker = Processes(tmp_path_factory.mktemp("router"))
    router = _start_router(tracker)
    try:
        yield router
    finally:
        codes = tracker.stop_all()
        assert codes == [0], f"router exited with {codes}"
        assert _port_is_free("127.0.0.1", router.port), f"port {router.port} still taken"


@pytest.fixture
def start_router(processes: Processes) -> Callable[..., Router]:
    """``start_router(lease_ms=None)`` -> a router process of this test alone."""

    def start(**kwargs) -> Router:
        return _start_router(processes, **kwargs)

    return start


@pytest.fixture
def router_endpoint(zenoh_router: Router) -> str:
    """The endpoint of the session's router, e.g. ``tcp/127.0.0.1:40123``."""
    assert zenoh_router.process.poll() is None, "the shared router died"
    return zenoh_router.endpoint


@pytest.fixture
def farm_id() -> str:
    """A farm id of this test alone, so tests sharing a router never see each other's keys."""
    return "test" + uuid.uuid4().hex[:12]


@pytest.fixture
def client_config(router_endpoint: str) -> Callable[..., object]:
    """``client_config(**overrides)`` -> a client zenoh.Config connected to the test router."""
    from windfarm_apc.base.zenoh_config import zenoh_config

    def make(**overrides):
        kwargs = {"mode": "client", "connect": [router_endpoint], "connect_timeout_ms": 5000}
        kwargs.update(overrides)
        return zenoh_config(**kwargs)

    return make


@pytest.fixture
def no_leftover_children() -> Iterator[None]:
    """Fails the test if it leaves a child process of the test process running."""
    import psutil

    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    yield
    deadline = time.monotonic() + 2.0
    while True:
        leftovers = [
            p for p in me.children(recursive=True) if p.pid not in before and p.is_running()
        ]
        leftovers = [p for p in leftovers if p.status() != psutil.STATUS_ZOMBIE]
        if not leftovers or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    for p in leftovers:
        p.kill()
    assert not leftovers, f"test left processes running: {[p.cmdline() for p in leftovers]}"


def assert_same_trace(local, remote, scenario) -> None:
    """Two runs of ``scenario`` (``SimulationResult``) wrote the same trace, value for value."""
    from windfarm_apc.base.trace import sort_trace

    a, b = sort_trace(local.trace), sort_trace(remote.trace)
    assert a.num_rows == b.num_rows == scenario.n_ticks * (scenario.n_turbines + 1)
    for column in a.column_names:
        assert a[column].equals(b[column]), f"column {column} differs"
    assert a.equals(b)
