"""A farm started the way ``windfarm-apc up`` starts it: the launcher's :class:`LaunchPlan`,
its spec builders (``farm_specs``) and :class:`Child` (``Child.start(..., log_dir=...)``), so a
test runs the commands the launcher runs, not a copy of them.

Every child's stdout and stderr go to ``<name>.out`` / ``<name>.err`` in the farm's log folder
(a child started again: in ``restart-<n>/``); :meth:`Farm.logs` reads them all, e.g. to check
after the farm stopped that a secret never reached a log.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import signal
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Self

from windfarm_apc.base.zenoh_config import wait_for_endpoint
from windfarm_apc.tools.launcher import (
    FARM_SERVICES,
    STOP_GRACE_S,
    Child,
    ChildSpec,
    LaunchPlan,
    SpecBuilder,
    farm_specs,
    stop_all,
)

from .processes import LogReader

READY_TIMEOUT_S = 30.0


def router_spec(endpoint: str, lease_ms: int | None = None) -> ChildSpec:
    """A Zenoh router of its own process listening on ``endpoint``."""
    args = ["router", "--listen", endpoint]
    if lease_ms is not None:
        args += ["--lease-ms", str(lease_ms)]
    return ChildSpec("router", "windfarm_apc.tools.cli", tuple(args))


class Farm:
    """The children of ``plan`` (``builders``: the launcher's ``FARM_SERVICES`` unless told,
    ``SERVICES`` for the API and telemetry too), by the launcher's names (``plant``,
    ``turbine-T1``, ``farm-controller``, ``tso-api``, ``telemetry``).

    ``extra_args`` adds arguments to the specs whose name matches a pattern
    (``{"turbine-*": ("--demand-hold-s", "2")}``); ``router`` (a :func:`router_spec`) is
    started first and stopped last."""

    def __init__(
        self,
        plan: LaunchPlan,
        log_dir: str | Path,
        *,
        builders: Sequence[SpecBuilder] = FARM_SERVICES,
        extra_args: Mapping[str, Sequence[str]] | None = None,
        router: ChildSpec | None = None,
    ) -> None:
        self.plan = plan
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.specs: dict[str, ChildSpec] = {}
        for spec in farm_specs(plan, builders):
            extra = [
                arg
                for pattern, args in (extra_args or {}).items()
                if fnmatch.fnmatchcase(spec.name, pattern)
                for arg in args
            ]
            self.specs[spec.name] = dataclasses.replace(spec, args=(*spec.args, *extra))
        self.router_spec = router
        self.router: Child | None = None
        self.children: dict[str, Child] = {}
        self.readers: dict[str, LogReader] = {}
        self._starts: dict[str, int] = {}

    @property
    def farm_id(self) -> str | None:
        return self.plan.farm_id

    @property
    def endpoint(self) -> str:
        return self.plan.connect

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _start(self, spec: ChildSpec) -> Child:
        n = self._starts.get(spec.name, 0)
        self._starts[spec.name] = n + 1
        log_dir = self.log_dir if n == 0 else self.log_dir / f"restart-{n}"
        log_dir.mkdir(exist_ok=True)
        child = Child.start(spec, log_dir=log_dir)
        self.readers[spec.name] = LogReader(child.stdout_path, child.process)
        return child

    def start_router(self, timeout_s: float = 15.0) -> Child:
        """Start the router (again, on the same endpoint, after a kill) and wait until it listens."""
        assert self.router_spec is not None, "this farm has no router of its own"
        self.router = self._start(self.router_spec)
        self.readers["router"].wait_for_event("ready", timeout_s)
        wait_for_endpoint(self.endpoint, timeout_s)
        return self.router

    def start(
        self, name: str, *extra: str, wait_ready: bool = True, timeout_s: float = READY_TIMEOUT_S
    ) -> Child:
        """Start the child ``name`` (again), with ``extra`` arguments this time only."""
        spec = self.specs[name]
        if extra:
            spec = dataclasses.replace(spec, args=(*spec.args, *extra))
        child = self.children[name] = self._start(spec)
        if wait_ready:
            self.readers[name].wait_for_event("ready", timeout_s)
        return child

    def start_all(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """The router if there is one, then every child at once; returns when all are ready."""
        if self.router_spec is not None and self.router is None:
            self.start_router()
        for name in self.specs:
            self.start(name, wait_ready=False)
        for name in self.specs:
            self.readers[name].wait_for_event("ready", timeout_s)

    def reader(self, name: str) -> LogReader:
        return self.readers[name]

    def process(self, name: str):
        """The ``subprocess.Popen`` of the child ``name`` (its last start)."""
        return self.children[name].process

    def stderr(self, name: str) -> str:
        """What the child ``name`` (its last start) wrote to stderr so far: its log."""
        return self.children[name].stderr_path.read_text(errors="replace")

    def signal(self, name: str, signum: int) -> float:
        """Send ``signum`` to ``name``; after a SIGKILL, once it is gone. Returns the monotonic time."""
        child = self.children[name]
        child.process.send_signal(signum)
        if signum == signal.SIGKILL:
            child.process.wait(5.0)
            child.close_files()
        return time.monotonic()

    def kill(self, name: str) -> float:
        return self.signal(name, signal.SIGKILL)

    def stop(self, grace_s: float = STOP_GRACE_S, *, router: bool = True) -> dict[str, int]:
        """The launcher's stop: SIGTERM to every child, SIGKILL after ``grace_s``; the router
        last (``router=False``: left running, for the last messages to arrive). Returns the
        exit codes by name."""
        for child in self.children.values():
            if child.poll() is None:
                child.process.send_signal(signal.SIGCONT)  # a frozen one must see its SIGTERM
        codes = stop_all(list(self.children.values()), grace_s)
        if router and self.router is not None:
            codes.update(stop_all([self.router], grace_s))
        for reader in self.readers.values():
            reader.join()
        return codes

    def log_files(self) -> list[Path]:
        return sorted(p for p in self.log_dir.rglob("*") if p.suffix in (".out", ".err"))

    def logs(self) -> dict[str, str]:
        """Every file the children wrote, by its path in the log folder."""
        return {
            str(p.relative_to(self.log_dir)): p.read_text(errors="replace")
            for p in self.log_files()
        }
