"""Child processes of a test whose output is drained to files.

A pipe nobody reads fills up (64 KiB on Linux) and then blocks the child on its next log line.
:class:`Processes` sends a child's stderr (its log) to a file and reads its stdout pipe on a
thread (:class:`LineReader`, the JSON event lines a test waits for) that copies every line to a
file too; both files are still there after the child exited, for the checks that read them then
(a token that must not be in any log). :class:`LogReader` follows a stdout that is a file
already (the launcher's ``Child.start(..., log_dir=...)``).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
STOP_GRACE_S = 5.0  # a child gets this long to exit after SIGTERM before it is killed
FOLLOW_PERIOD_S = 0.01  # how often a LogReader looks for new lines


def stop_process(process: subprocess.Popen, grace_s: float = STOP_GRACE_S) -> int:
    """Terminate, wait, then kill: the launcher's recipe. Returns the exit code.

    A stdout pipe is left to its :class:`LineReader`, which reads it to the end and closes it
    (closed here, the lines still in the pipe would be lost)."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(grace_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(grace_s)
    for stream in (process.stderr, process.stdin):
        if stream is not None:
            stream.close()
    return process.returncode


class _Lines:
    """Lines of a child's output as they come, with waits; ``""`` is appended at the end."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self._changed = threading.Condition()
        self._thread: threading.Thread | None = None

    def _add(self, lines: Sequence[str]) -> None:
        with self._changed:
            self.lines.extend(lines)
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

    def events(self) -> list[dict]:
        """Every JSON line so far."""
        with self._changed:
            return [json.loads(line) for line in self.lines if line.startswith("{")]

    def join(self, timeout_s: float = 5.0) -> None:
        if self._thread is not None:
            self._thread.join(timeout_s)


class LineReader(_Lines):
    """Reads a child's stdout pipe on a thread, to its end; with ``copy_to``, writes every line
    to that file as well."""

    def __init__(self, stream, copy_to: Path | None = None) -> None:
        super().__init__()
        self._thread = threading.Thread(target=self._pump, args=(stream, copy_to), daemon=True)
        self._thread.start()

    def _pump(self, stream, copy_to: Path | None) -> None:
        copy = open(copy_to, "a") if copy_to is not None else None  # noqa: SIM115 (closed below)
        try:
            for line in iter(stream.readline, ""):
                if copy is not None:
                    copy.write(line)
                    copy.flush()
                self._add([line.rstrip("\n")])
        except ValueError:  # the stream closed under us by its owner: the end as well
            pass
        finally:
            if copy is not None:
                copy.close()
            stream.close()
        self._add([""])  # EOF marker


class LogReader(_Lines):
    """Follows the file a child writes its stdout to; the end once the child exited and the
    file is read to its end."""

    def __init__(self, path: Path, process: subprocess.Popen) -> None:
        super().__init__()
        self.path = Path(path)
        self._process = process
        self._thread = threading.Thread(target=self._follow, daemon=True)
        self._thread.start()

    def _follow(self) -> None:
        partial = ""
        with open(self.path, errors="replace") as stream:
            while True:
                exited = self._process.poll() is not None  # before the read: nothing after it
                chunk = stream.read()
                if chunk:
                    *complete, partial = (partial + chunk).split("\n")
                    if complete:
                        self._add(complete)
                elif exited:
                    break
                else:
                    time.sleep(FOLLOW_PERIOD_S)
        self._add([partial, ""] if partial else [""])  # EOF marker


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "child"


class Processes:
    """Children of one test; whatever is still running at the end is stopped.

    A child's stderr goes to ``<log_dir>/<n>-<name>.err``; its stdout is read as it comes
    (``reader(process)``) and copied to ``<n>-<name>.out``."""

    def __init__(self, log_dir: str | Path | None = None) -> None:
        if log_dir is None:
            log_dir = tempfile.mkdtemp(prefix="windfarm-test-children-")
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.started: list[subprocess.Popen] = []
        self.readers: dict[int, _Lines] = {}
        self.paths: dict[int, tuple[Path, Path]] = {}

    def spawn(
        self, args: Sequence[str], *, env: dict[str, str] | None = None, name: str | None = None
    ) -> subprocess.Popen:
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        base = self.log_dir / f"{len(self.started):02d}-{_safe_name(name or Path(args[-1]).name)}"
        out_path, err_path = base.with_suffix(".out"), base.with_suffix(".err")
        out_path.touch()
        # the child keeps its own copy of the descriptor: ours is closed at once
        with open(err_path, "ab") as err:
            process = subprocess.Popen(
                list(args),
                cwd=REPO_ROOT,
                env=full_env,
                text=True,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=err,
            )
        self.started.append(process)
        self.paths[process.pid] = (out_path, err_path)
        self.readers[process.pid] = LineReader(process.stdout, copy_to=out_path)
        return process

    def python_module(
        self, module: str, *args: str, env: dict[str, str] | None = None, name: str | None = None
    ) -> subprocess.Popen:
        return self.spawn([PYTHON, "-m", module, *args], env=env, name=name or module)

    def reader(self, process: subprocess.Popen) -> _Lines:
        return self.readers[process.pid]

    def wait_for_lines(
        self, process: subprocess.Popen, predicate, timeout_s: float = 30.0
    ) -> list[str]:
        """The child's stdout lines once ``predicate(lines)`` holds; AssertionError if it never
        does within ``timeout_s`` or the child exits first (its output read to the end: the
        reader thread may lag behind the exit)."""
        reader = self.reader(process)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            exited = process.poll() is not None
            if exited:
                reader.join()
            lines = list(reader.lines)
            if predicate(lines):
                return lines
            if exited:
                break
            time.sleep(0.05)
        raise AssertionError(f"the child's output never matched; got {reader.lines}")

    def stdout(self, process: subprocess.Popen) -> str:
        """What the child wrote to stdout so far (all of it once it exited)."""
        if process.poll() is not None:
            self.readers[process.pid].join()
        return self.paths[process.pid][0].read_text(errors="replace")

    def stderr(self, process: subprocess.Popen) -> str:
        """What the child wrote to stderr so far (its log)."""
        return self.paths[process.pid][1].read_text(errors="replace")

    def logs(self) -> dict[str, str]:
        """Every file a child of this tracker wrote, by file name."""
        return {
            path.name: path.read_text(errors="replace")
            for pair in self.paths.values()
            for path in pair
        }

    def stop_all(self) -> list[int]:
        codes = [stop_process(p) for p in reversed(self.started)]
        for process in self.started:
            self.readers[process.pid].join()
        return codes
