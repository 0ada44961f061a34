"""The supervisor of ``up``: starts the children, reports the ones that exit (with their code)
and, with ``restart``, starts them again after a back-off. ``stop`` stops every child: SIGTERM to
all, wait up to ``STOP_GRACE_S``, SIGKILL whoever is left.

Its reports are ``up: ...`` lines on ``out`` (the JSON stream's, or ``up.log`` in the run folder);
``notify`` (the terminal) gets the ones an operator must see at once: an exit while running, a
restart.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from windfarm_apc.tools.processes import STOP_GRACE_S, Child, ChildSpec, stop_all

__all__ = ["RESTART_BACKOFF_S", "Supervisor", "start_telemetry_first"]

RESTART_BACKOFF_S = (1.0, 2.0, 5.0, 10.0)  # delays before successive restarts of one child
TELEMETRY_START_TIMEOUT_S = 30.0


class Supervisor:
    """Starts the children, reports the ones that exit, restarts them if asked, stops them all.

    ``log_dir``: each child's stdout and stderr go to ``<name>.out``/``.err`` there (a restarted
    child appends); without, the children share this process's stdout and stderr.
    """

    def __init__(
        self,
        specs: Sequence[ChildSpec],
        *,
        restart: bool = False,
        python: str = sys.executable,
        out=None,
        log_dir: Path | None = None,
        notify: Callable[[str], None] | None = None,
    ) -> None:
        self.specs = list(specs)
        self.restart = restart
        self.python = python
        self.out = out if out is not None else sys.stdout
        self.log_dir = log_dir
        self.notify = notify
        self.children: dict[str, Child] = {}
        self.exit_codes: dict[str, int] = {}
        self.restarts: dict[str, int] = {}
        self.pids: dict[str, int] = {}  # the newest pid of every child started
        self._restart_at: dict[str, float] = {}

    def say(self, text: str) -> None:
        print(f"up: {text}", file=self.out, flush=True)

    def warn(self, text: str) -> None:
        """A report the operator must see: in ``out`` and, if there is one, on the terminal."""
        self.say(text)
        if self.notify is not None:
            self.notify(text)

    def start_all(self) -> None:
        """Start every spec not started yet."""
        for spec in self.specs:
            if spec.name not in self.children:
                self._start(spec)

    def start(self, name: str) -> bool:
        """Start the spec named ``name`` now; False if there is none."""
        spec = next((s for s in self.specs if s.name == name), None)
        if spec is None:
            return False
        self._start(spec)
        return True

    def _start(self, spec: ChildSpec) -> None:
        again = spec.name in self.restarts  # a restart appends to the first run's log files
        child = Child.start(spec, python=self.python, log_dir=self.log_dir, append=again)
        self.children[spec.name] = child
        self.pids[spec.name] = child.pid
        self.say(f"started {spec.name:<18} pid {child.pid:<7} {' '.join(spec.argv('python'))}")
        if again and self.notify is not None:
            self.notify(f"started {spec.name} again, pid {child.pid}")

    def running(self) -> list[Child]:
        return [c for c in self.children.values() if c.poll() is None]

    def poll_once(self, stopping: bool = False) -> None:
        """Report children that exited; schedule and perform restarts."""
        now = time.monotonic()
        for spec in self.specs:
            child = self.children.get(spec.name)
            if child is not None:
                code = child.poll()
                if code is None:
                    continue
                child.close_files()
                del self.children[spec.name]
                self.exit_codes[spec.name] = code
                uptime_s = now - child.started_s
                text = (
                    f"{spec.name} (pid {child.pid}) exited with code {code} after {uptime_s:.1f} s"
                )
                if code != 0 or self.restart:
                    self.warn(text)
                else:
                    self.say(text)  # a lockstep run's service done with its scenario
                if self.restart and not stopping:
                    n = self.restarts.get(spec.name, 0)
                    if uptime_s > 60.0:  # it ran fine for a while: start the back-off afresh
                        n = 0
                    delay_s = RESTART_BACKOFF_S[min(n, len(RESTART_BACKOFF_S) - 1)]
                    self.restarts[spec.name] = n + 1
                    self._restart_at[spec.name] = now + delay_s
                    self.warn(f"restarting {spec.name} in {delay_s:g} s")
            elif (
                spec.name in self._restart_at
                and not stopping
                and now >= self._restart_at[spec.name]
            ):
                del self._restart_at[spec.name]
                self._start(spec)

    def pending_restarts(self) -> bool:
        return bool(self._restart_at)

    def stop(self, grace_s: float = STOP_GRACE_S) -> dict[str, int]:
        children = list(self.children.values())
        self._restart_at.clear()
        if children:
            self.say(
                f"stopping {len(children)} children (SIGTERM, then SIGKILL after {grace_s:g} s)"
            )
        codes = stop_all(children, grace_s)
        for name, code in codes.items():
            self.exit_codes[name] = code
            self.say(f"{name} stopped with code {code}")
        self.children.clear()
        return codes


def start_telemetry_first(
    supervisor: Supervisor, endpoint: str, farm_id: str, router, *, extra_json5=None
) -> None:
    """Start the telemetry and wait for its liveliness token (declared once it listens)
    before the farm starts, so its trace holds the run from tick 0. ``extra_json5``: the
    client session's TLS (``zenoh_config``), when there is no ``router`` session to use."""
    if not any(s.name == "telemetry" for s in supervisor.specs):
        return
    from windfarm_apc.base import protocol
    from windfarm_apc.base.bus import Bus, LivenessTracker
    from windfarm_apc.base.zenoh_config import zenoh_config

    supervisor.start("telemetry")
    key = protocol.alive_telemetry_key(farm_id)
    with contextlib.ExitStack() as stack:
        if router is not None:
            session = router
        else:
            config = zenoh_config(
                "client", connect=[endpoint], connect_timeout_ms=10_000, extra_json5=extra_json5
            )
            session = stack.enter_context(Bus(config, farm_id)).session
        tracker = stack.enter_context(LivenessTracker(session, key))
        if not tracker.wait_until(bool, TELEMETRY_START_TIMEOUT_S):
            supervisor.warn(
                f"telemetry not listening after {TELEMETRY_START_TIMEOUT_S:g} s: the "
                "farm starts anyway (its first ticks may be missing from the trace)"
            )
