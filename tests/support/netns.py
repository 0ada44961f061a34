"""Hosts on this machine: Linux network namespaces joined by veth pairs, and processes in them.

A test names its hosts (roles) and the links between them; :class:`Hosts` makes one namespace
per role (loopback up), one veth pair per link with an address of 10.231.0.0/16 at each end
(link ``i``: ``10.231.<i+1>.1`` at its first host, ``.2`` at its second), which exist only
inside these namespaces: nothing is routed between links or to the machine's own namespace,
which is not touched. :func:`hosts` is the context manager a fixture uses: skipped with the
reason where namespaces cannot be made (:func:`namespaces_unavailable`: not Linux, not root, no
``ip``), and every namespace removed whatever happens (deleting a namespace deletes its veth
ends). :class:`NamespaceChild` runs ``python ...`` inside a host and collects its JSON lines.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest

from .processes import PYTHON, REPO_ROOT

__all__ = ["SUBNET", "Hosts", "NamespaceChild", "hosts", "ip", "namespaces_unavailable"]

SUBNET = "10.231"


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=check)


def namespaces_unavailable() -> str | None:
    """Why this machine cannot make network namespaces, or None."""
    if not sys.platform.startswith("linux"):
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    if shutil.which("ip") is None:
        return "the 'ip' command (iproute2) is not installed"
    probe = f"wfprobe{os.getpid()}"
    try:
        result = ip("netns", "add", probe, check=False)
        if result.returncode != 0:
            return f"'ip netns add' failed: {result.stderr.strip()}"
    finally:
        ip("netns", "del", probe, check=False)
    return None


class Hosts:
    """One namespace per role (``ns[role]``), one veth pair per ``(role, role)`` link."""

    def __init__(self, roles: Sequence[str], links: Sequence[tuple[str, str]]) -> None:
        tag = str(os.getpid() % 100000)
        self.ns = {role: f"wf{role}{tag}" for role in roles}
        for a, b in links:
            if a not in self.ns or b not in self.ns or a == b:
                raise ValueError(f"a link joins two of the hosts {list(roles)}, got {(a, b)}")
        # per link: the two roles, their interfaces and their addresses
        self.links = [
            (
                (a, b),
                (f"wf{tag}{i}a", f"wf{tag}{i}b"),
                (f"{SUBNET}.{i + 1}.1", f"{SUBNET}.{i + 1}.2"),
            )
            for i, (a, b) in enumerate(links)
        ]
        self.created: list[str] = []

    def create(self) -> None:
        for name in self.ns.values():
            ip("netns", "add", name)
            self.created.append(name)
            self.run(name, "ip", "link", "set", "lo", "up")
        for (a, b), (if_a, if_b), (addr_a, addr_b) in self.links:
            # the pair is made inside a's namespace, one end moved to b's
            self.run(self.ns[a], "ip", "link", "add", if_a, "type", "veth", "peer", "name", if_b)
            self.run(self.ns[a], "ip", "link", "set", if_b, "netns", self.ns[b])
            for role, interface, address in ((a, if_a, addr_a), (b, if_b, addr_b)):
                self.run(self.ns[role], "ip", "addr", "add", f"{address}/24", "dev", interface)
                self.run(self.ns[role], "ip", "link", "set", interface, "up")

    def run(self, ns: str, *command: str) -> None:
        result = subprocess.run(
            ["ip", "netns", "exec", ns, *command], capture_output=True, text=True, timeout=10
        )
        if result.returncode != 0:
            raise RuntimeError(f"in {ns}: {' '.join(command)}: {result.stderr.strip()}")

    def _end(self, role: str, towards: str | None) -> tuple[str, str]:
        """``role``'s interface and address on its link to ``towards`` (None: its only link)."""
        ends = [
            (interfaces[i], addresses[i])
            for roles, interfaces, addresses in self.links
            for i in (0, 1)
            if roles[i] == role and (towards is None or roles[1 - i] == towards)
        ]
        if len(ends) != 1:
            raise ValueError(f"{role} has {len(ends)} links towards {towards or 'anyone'}")
        return ends[0]

    def address(self, role: str, towards: str | None = None) -> str:
        """``role``'s address on its link to ``towards``: what a process there dials."""
        return self._end(role, towards)[1]

    def set_link(self, role: str, up: bool, towards: str | None = None) -> None:
        """Cut (down) or restore (up) ``role``'s end of its link, from inside ``role``."""
        interface = self._end(role, towards)[0]
        self.run(self.ns[role], "ip", "link", "set", interface, "up" if up else "down")

    def remove(self) -> list[str]:
        problems = []
        for name in reversed(self.created):  # deleting a namespace deletes its veth ends
            result = ip("netns", "del", name, check=False)
            if result.returncode != 0:
                problems.append(f"{name}: {result.stderr.strip()}")
        self.created.clear()
        return problems


@contextlib.contextmanager
def hosts(roles: Sequence[str], links: Sequence[tuple[str, str]], what: str) -> Iterator[Hosts]:
    """The namespaces of ``roles`` joined by ``links``, removed on leaving, whatever happens;
    the test ``what`` is skipped with the reason where namespaces cannot be made."""
    reason = namespaces_unavailable()
    if reason is not None:
        pytest.skip(f"{what} skipped: {reason}")
    made = Hosts(roles, links)
    try:
        made.create()
        yield made
    finally:
        problems = made.remove()
        assert not problems, f"namespaces left behind: {problems}"


class NamespaceChild:
    """``python args...`` in namespace ``ns``; its stdout JSON lines are collected with their
    arrival times (``stderr``: a file for its log, default discarded)."""

    def __init__(self, ns: str, args: list[str], stderr: Path | None = None) -> None:
        self._stderr = open(stderr, "w") if stderr is not None else None  # noqa: SIM115
        self.process = subprocess.Popen(
            ["ip", "netns", "exec", ns, PYTHON, *args],  # ip execs python: the same pid
            cwd=REPO_ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self._stderr if self._stderr is not None else subprocess.DEVNULL,
            text=True,
        )
        self.events: list[tuple[float, dict]] = []
        self._changed = threading.Condition()
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        for line in iter(self.process.stdout.readline, ""):
            if line.startswith("{"):
                try:
                    record = json.loads(line)
                except json.JSONDecodeError:
                    continue
                with self._changed:
                    self.events.append((time.monotonic(), record))
                    self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    def wait_for(
        self, predicate: Callable[[dict], bool], timeout_s: float, what: str, after_s: float = 0.0
    ) -> tuple[float, dict]:
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                for t, record in self.events:
                    if t >= after_s and predicate(record):
                        return t, record
                remaining = deadline - time.monotonic()
                exited = self.process.poll() is not None and not self._thread.is_alive()
                if remaining <= 0 or exited:
                    last = self.events[-1][1] if self.events else None
                    state = (
                        f"it exited with {self.process.poll()}"
                        if exited
                        else f"within {timeout_s} s"
                    )
                    raise AssertionError(f"{what}: not seen ({state}); last {last}")
                self._changed.wait(min(remaining, 0.2))

    def between(self, t0: float, t1: float) -> list[dict]:
        with self._changed:
            return [r for t, r in self.events if t0 <= t <= t1]

    def stop(self) -> int | None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(5.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5.0)
        self._thread.join(5.0)
        self.process.stdout.close()
        if self._stderr is not None:
            self._stderr.close()
        return self.process.returncode
