"""Shared fixtures: a Zenoh router on a free loopback port, clients of it, and child processes
that are always stopped (terminate, wait, kill) when the test ends.

Every Zenoh config here has multicast scouting off, so a test talks only to its own router,
never to another process's.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
STOP_GRACE_S = 5.0  # a child gets this long to exit after SIGTERM before it is killed


def _port_is_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


def stop_process(process: subprocess.Popen, grace_s: float = STOP_GRACE_S) -> int:
    """Terminate, wait, then kill: the launcher's recipe. Returns the exit code."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(grace_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(grace_s)
    for stream in (process.stdout, process.stderr, process.stdin):
        if stream is not None:
            stream.close()
    return process.returncode


class LineReader:
    """Reads a child's stdout on a thread, so a test can wait for a line without blocking."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._changed = threading.Condition()
        self._thread = threading.Thread(target=self._pump, args=(stream,), daemon=True)
        self._thread.start()

    def _pump(self, stream) -> None:
        for line in iter(stream.readline, ""):
            with self._changed:
                self.lines.append(line.rstrip("\n"))
                self._changed.notify_all()
        with self._changed:
            self.lines.append("")  # EOF marker
            self._changed.notify_all()

    def wait_for_event(self, event: str, timeout_s: float = 10.0) -> dict:
        """The first JSON line ``{"event": event, ...}`` printed; TimeoutError if none."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                for line in self.lines:
                    if line.startswith("{"):
                        record = json.loads(line)
                        if record.get("event") == event:
                            return record
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"no {event!r} line within {timeout_s} s; got {self.lines}")
                self._changed.wait(remaining)

    def join(self, timeout_s: float = 5.0) -> None:
        self._thread.join(timeout_s)


class Processes:
    """Children of one test; whatever is still running at the end is stopped."""

    def __init__(self) -> None:
        self.started: list[subprocess.Popen] = []
        self.readers: dict[int, LineReader] = {}

    def spawn(self, args: Sequence[str], *, env: dict[str, str] | None = None) -> subprocess.Popen:
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        process = subprocess.Popen(
            list(args),
            cwd=REPO_ROOT,
            env=full_env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.started.append(process)
        self.readers[process.pid] = LineReader(process.stdout)
        return process

    def python_module(self, module: str, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        return self.spawn([PYTHON, "-m", module, *args], env=env)

    def reader(self, process: subprocess.Popen) -> LineReader:
        return self.readers[process.pid]

    def stop_all(self) -> list[int]:
        return [stop_process(p) for p in reversed(self.started)]


@pytest.fixture
def processes() -> Iterator[Processes]:
    """Start child processes with ``processes.spawn(...)``; whatever still runs after the test
    is stopped (SIGTERM, wait, SIGKILL)."""
    tracker = Processes()
    try:
        yield tracker
    finally:
        tracker.stop_all()


class Router:
    """A Zenoh router in its own process (``python -m windfarm_apc.tools.bus_tools router``)."""

    def __init__(self, process: subprocess.Popen, endpoint: str, port: int) -> None:
        self.process = process
        self.endpoint = endpoint
        self.port = port


def _start_router(tracker: Processes, *, lease_ms: int | None = None, timeout_s: float = 10.0) -> Router:
    from windfarm_apc.base.zenoh_config import free_tcp_port, wait_for_endpoint

    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    args = ["router", "--listen", endpoint]
    if lease_ms is not None:
        args += ["--lease-ms", str(lease_ms)]
    process = tracker.python_module("windfarm_apc.tools.bus_tools", *args)
    tracker.reader(process).wait_for_event("ready", timeout_s)
    wait_for_endpoint(endpoint, timeout_s)
    return Router(process, endpoint, port)


@pytest.fixture(scope="session")
def zenoh_router() -> Iterator[Router]:
    """One router for the whole test session (tests keep apart by using their own farm id).
    On teardown the router is stopped and its port must be free again."""
    tracker = Processes()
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
        leftovers = [p for p in me.children(recursive=True) if p.pid not in before and p.is_running()]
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
