"""The process supervision of ``up`` (the farm controller's decisions about turbines are
``services/farm_controller/supervisor.py``): starts the children, reports the ones that exit
(with their code) and, with ``restart``, starts them again after a back-off. ``stop`` stops every
child: SIGTERM to all, wait up to ``STOP_GRACE_S``, SIGKILL whoever is left.

Its reports are ``up: ...`` lines on ``out`` (the JSON stream's, or ``up.log`` in the run folder);
``notify`` (the terminal) gets the ones an operator must see at once: an exit while running, a
restart.

A large farm starts staggered (``start_all(ready=...)``): at most ``max_starting`` children are
starting at once (started, not yet ready: their liveliness token not seen, ``farm_ready``), the
next one is started as soon as one is ready, has exited or has been starting for
``START_TIMEOUT_S``, and the plant (whose clock starts the farm) comes last. A hundred agents
started at once took every CPU for a minute and the router's TLS handshakes with them ran past
the sessions' 10 s connect timeout (23 of 100 agents exited); started four at a time each is
ready in about a second of CPU. ``up`` staggers a start of more than ``STAGGER_ABOVE``
children (ten turbines and up); a smaller farm starts at once, in order, as before.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from collections.abc import Callable, Collection, Sequence
from pathlib import Path

from windfarm_apc.tools.processes import STOP_GRACE_S, Child, ChildSpec, stop_all

__all__ = ["RESTART_BACKOFF_S", "Supervisor", "farm_ready", "start_farm", "start_telemetry_first"]

RESTART_BACKOFF_S = (1.0, 2.0, 5.0, 10.0)  # delays before successive restarts of one child
TELEMETRY_START_TIMEOUT_S = 30.0
START_TIMEOUT_S = 30.0  # a staggered start stops waiting for a child's token after this
START_POLL_S = 0.02
START_LAST = ("plant",)  # started after every other child of a staggered start
STAGGER_ABOVE = 12  # up staggers a start of more children than this (a farm of 10 and up)


def max_starting_default() -> int:
    """Children starting at once in a staggered start: two per CPU (each start is CPU bound:
    imports, the scenario, its session's TLS handshake)."""
    return max(2, 2 * (os.cpu_count() or 1))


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

    def start_all(
        self,
        ready: Callable[[str], bool] | None = None,
        *,
        max_starting: int | None = None,
        last: Collection[str] = START_LAST,
        stop: threading.Event | None = None,
        timeout_s: float = START_TIMEOUT_S,
    ) -> None:
        """Start every spec not started yet. With ``ready`` (a child's name -> whether it is
        ready) and more of them than ``max_starting``: staggered (the module's docstring),
        ``last`` after the others; ``stop`` set ends the wait (the children started so far run
        on, for ``stop`` to stop)."""
        todo = [spec for spec in self.specs if spec.name not in self.children]
        limit = max_starting if max_starting is not None else max_starting_default()
        if ready is None or len(todo) <= limit:
            for spec in todo:
                self._start(spec)
            return
        todo = [s for s in todo if s.name not in last] + [s for s in todo if s.name in last]
        starting: dict[str, float] = {}  # name -> when it was started
        while todo or starting:
            if stop is not None and stop.is_set():
                return
            now = time.monotonic()
            for name, started_s in list(starting.items()):
                child = self.children.get(name)
                if (
                    child is None
                    or child.poll() is not None
                    or ready(name)
                    or now - started_s > timeout_s
                ):
                    del starting[name]
            # the last ones wait for every other child to be ready
            while todo and len(starting) < limit and (todo[0].name not in last or not starting):
                spec = todo.pop(0)
                self._start(spec)
                starting[spec.name] = time.monotonic()
            if todo or starting:
                time.sleep(START_POLL_S)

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


def farm_ready(alive: Callable[[], Collection[str]], farm_id: str) -> Callable[[str], bool]:
    """A child's name -> whether its liveliness token is among ``alive()`` (the keys of a
    ``bus.LivenessTracker`` on the farm's ``alive/**``); a child without a token (the TSO API,
    the telemetry, started first) is ready at once."""
    from windfarm_apc.base import protocol

    keys = {
        "plant": protocol.alive_plant_key(farm_id),
        "farm-controller": protocol.alive_farm_controller_key(farm_id),
    }

    def ready(name: str) -> bool:
        if name.startswith("turbine-"):
            key = protocol.alive_turbine_key(farm_id, name.removeprefix("turbine-"))
        else:
            key = keys.get(name)
        return key is None or key in alive()

    return ready


def _watch_session(stack: contextlib.ExitStack, router, endpoint: str, farm_id: str, extra_json5):
    """The session to watch the farm's liveliness tokens on: ``router``'s own, or a client
    session to ``endpoint`` (``extra_json5``: its TLS) closed with ``stack``."""
    if router is not None:
        return router
    from windfarm_apc.base.bus import Bus
    from windfarm_apc.base.zenoh_config import zenoh_config

    config = zenoh_config(
        "client", connect=[endpoint], connect_timeout_ms=10_000, extra_json5=extra_json5
    )
    return stack.enter_context(Bus(config, farm_id)).session


def start_farm(
    supervisor: Supervisor,
    endpoint: str,
    farm_id: str,
    router,
    *,
    extra_json5=None,
    stop: threading.Event | None = None,
) -> None:
    """``supervisor.start_all`` staggered on the farm's liveliness tokens, seen on ``router``'s
    session or, without one, a client session to ``endpoint`` (``extra_json5``: its TLS)."""
    from windfarm_apc.base import protocol
    from windfarm_apc.base.bus import LivenessTracker

    pending = [s for s in supervisor.specs if s.name not in supervisor.children]
    if len(pending) <= max(STAGGER_ABOVE, max_starting_default()):
        supervisor.start_all()
        return
    with contextlib.ExitStack() as stack:
        session = _watch_session(stack, router, endpoint, farm_id, extra_json5)
        tracker = stack.enter_context(LivenessTracker(session, protocol.alive_key_all(farm_id)))
        t0 = time.monotonic()
        supervisor.start_all(farm_ready(tracker.alive, farm_id), stop=stop)
        supervisor.say(
            f"started {len(pending)} services staggered ({max_starting_default()} at a time, "
            f"the plant last) in {time.monotonic() - t0:.1f} s"
        )


def start_telemetry_first(
    supervisor: Supervisor, endpoint: str, farm_id: str, router, *, extra_json5=None
) -> None:
    """Start the telemetry and wait for its liveliness token (declared once it listens)
    before the farm starts, so its trace holds the run from tick 0. ``extra_json5``: the
    client session's TLS (``zenoh_config``), when there is no ``router`` session to use."""
    if not any(s.name == "telemetry" for s in supervisor.specs):
        return
    from windfarm_apc.base import protocol
    from windfarm_apc.base.bus import LivenessTracker

    supervisor.start("telemetry")
    key = protocol.alive_telemetry_key(farm_id)
    with contextlib.ExitStack() as stack:
        session = _watch_session(stack, router, endpoint, farm_id, extra_json5)
        tracker = stack.enter_context(LivenessTracker(session, key))
        if not tracker.wait_until(bool, TELEMETRY_START_TIMEOUT_S):
            supervisor.warn(
                f"telemetry not listening after {TELEMETRY_START_TIMEOUT_S:g} s: the "
                "farm starts anyway (its first ticks may be missing from the trace)"
            )
