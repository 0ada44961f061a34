"""Child processes of the farm's tools: what to run (:class:`ChildSpec`), one running process
(:class:`Child`) and stopping many at once (:func:`stop_all`).

Children run in their own session (a terminal's Ctrl-C reaches the launcher only, which then
stops them in order) and, on Linux, get SIGTERM if the process that started them dies.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]  # the services run from the checkout

__all__ = ["REPO_ROOT", "STOP_GRACE_S", "Child", "ChildSpec", "stop_all"]

logger = logging.getLogger(__name__)

STOP_GRACE_S = 5.0  # a child gets this long after SIGTERM before SIGKILL


@dataclass(frozen=True)
class ChildSpec:
    """One child process: a name for the reports and the module with its arguments."""

    name: str
    module: str
    args: tuple[str, ...] = ()
    env: tuple[tuple[str, str], ...] = field(default=(), repr=False)  # added to the child's

    def argv(self, python: str = sys.executable) -> list[str]:
        return [python, "-m", self.module, *self.args]


def _parent_death_signal() -> Callable[[], None] | None:
    """A preexec function asking Linux to SIGTERM the child when this process dies."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, not after fork
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig = 1
    sigterm = int(signal.SIGTERM)

    def preexec() -> None:
        prctl(pr_set_pdeathsig, sigterm)

    return preexec


_PREEXEC = _parent_death_signal()


def log_paths(log_dir: Path, name: str) -> tuple[Path, Path]:
    """Where a child named ``name`` writes its stdout (``.out``) and stderr (``.err``)."""
    return Path(log_dir) / f"{name}.out", Path(log_dir) / f"{name}.err"


@dataclass
class Child:
    """A running (or finished) child process of one spec."""

    spec: ChildSpec
    process: subprocess.Popen
    stdout_path: Path | None = None
    stderr_path: Path | None = None
    started_s: float = field(default_factory=time.monotonic)
    _files: list = field(default_factory=list, repr=False)

    @classmethod
    def start(
        cls,
        spec: ChildSpec,
        *,
        log_dir: Path | None = None,
        python: str = sys.executable,
        own_session: bool = True,
        append: bool = False,
    ) -> Child:
        """Start ``spec``. With ``log_dir`` its stdout/stderr go to ``<name>.out``/``.err``
        there (``append``: after what an earlier run of the same name wrote); without, the
        child shares this process's stdout and stderr."""
        files = []
        stdout_path = stderr_path = None
        stdout = stderr = None
        if log_dir is not None:
            stdout_path, stderr_path = log_paths(log_dir, spec.name)
            mode = "a" if append else "w"
            stdout = open(stdout_path, mode)
            stderr = open(stderr_path, mode)
            files = [stdout, stderr]
        process = subprocess.Popen(
            spec.argv(python),
            cwd=REPO_ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **dict(spec.env)},
            stdin=subprocess.DEVNULL,
            stdout=stdout,
            stderr=stderr,
            start_new_session=own_session,
            preexec_fn=_PREEXEC,
        )
        return cls(spec, process, stdout_path, stderr_path, _files=files)

    @property
    def pid(self) -> int:
        return self.process.pid

    def poll(self) -> int | None:
        return self.process.poll()

    def terminate(self) -> None:
        if self.process.poll() is None:
            try:
                self.process.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass

    def stop(self, grace_s: float = STOP_GRACE_S) -> int:
        """Terminate, wait, kill. Returns the exit code."""
        self.terminate()
        try:
            self.process.wait(grace_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(grace_s)
        self.close_files()
        return self.process.returncode

    def close_files(self) -> None:
        for handle in self._files:
            handle.close()
        self._files = []


def stop_all(children: Sequence[Child], grace_s: float = STOP_GRACE_S) -> dict[str, int]:
    """SIGTERM every child at once, wait for all up to ``grace_s``, SIGKILL the rest."""
    for child in children:
        child.terminate()
    deadline = time.monotonic() + grace_s
    for child in children:
        try:
            child.process.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    codes = {}
    for child in children:
        if child.process.poll() is None:
            logger.warning(
                "%s (pid %d) did not stop within %g s: killing it",
                child.spec.name,
                child.pid,
                grace_s,
            )
            child.process.kill()
            child.process.wait(grace_s)
        child.close_files()
        codes[child.spec.name] = child.process.returncode
    return codes
