"""Small JSON state files that survive a crash: written atomically, read defensively.

A service keeps a little state across its own restart in one file (the farm controller: the
grid-code functions in force, so a restarted controller keeps the last valid reference).

- :func:`write_json_atomic` writes a temporary file in the same folder, flushes and fsyncs it,
  then renames it over the target (``os.replace``, atomic on POSIX) and fsyncs the folder: a
  reader sees the old file or the new one, never half of one, even if the writer is killed.
- :class:`StateFileWriter` does those writes on a thread of its own, so a slow or full disk
  never holds up the caller's loop: the newest state wins, one write is in flight at a time,
  and a failed write is counted and reported (``on_done(error)``), never taken for saved.
- :func:`read_json_state` never raises for a bad file: a missing file is ``None``; a file that
  is not JSON, not an object, or of another ``kind`` raises :class:`StateFileError`, which
  the caller reports and ignores (the service starts without it).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "MAX_STATE_FILE_BYTES",
    "StateFileError",
    "StateFileWriter",
    "read_json_state",
    "write_json_atomic",
]

MAX_STATE_FILE_BYTES = 1 << 20  # a state file is a few kB; anything larger is not ours
STATE_FORMAT_VERSION = 1


class StateFileError(ValueError):
    """A state file exists but cannot be used (corrupt, foreign, too large)."""


def write_json_atomic(path: str | Path, kind: str, data: dict[str, Any]) -> Path:
    """Write ``{"kind": kind, "version": 1, "saved_wall_time_s": ..., "data": data}`` to
    ``path`` atomically (temporary file, fsync, rename, fsync of the folder). Raises
    ``OSError`` when the file could not be written (a full disk, a read-only folder): the
    old file, if any, is then untouched."""
    path = Path(path)
    if not kind:
        raise ValueError("kind must be a non-empty string")
    document = {
        "kind": kind,
        "version": STATE_FORMAT_VERSION,
        "saved_wall_time_s": time.time(),
        "data": data,
    }
    text = json.dumps(document, allow_nan=False, separators=(",", ":"))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        try:
            os.unlink(temporary)
        except OSError:  # gone already, or the folder refuses: the first error is the one
            pass
        raise
    try:  # make the rename itself durable
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return path
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)
    return path


class StateFileWriter:
    """Writes a state file with :func:`write_json_atomic` on a thread of its own.

    ``submit(data)`` hands over the newest state and returns at once. Latest wins: a state
    still waiting when a newer one comes is dropped (``n_superseded``); one write is in flight
    at a time. A write failing with ``OSError`` (a full disk, a read-only folder) is counted
    (``n_failed``, ``last_error``) and tried again after ``retry_s`` unless a newer state came
    meanwhile; a state that is not JSON (``ValueError``) is counted and dropped.
    ``on_done(error)`` is called on the thread after every write (``None``: written).
    :meth:`flush` waits until the newest state was tried; :meth:`close` tries it (once more
    if it failed) and ends the thread. The thread runs only while there is something to write.
    """

    def __init__(
        self,
        path: str | Path,
        kind: str,
        *,
        retry_s: float = 1.0,
        on_done: Callable[[Exception | None], None] | None = None,
    ) -> None:
        if not kind:
            raise ValueError("kind must be a non-empty string")
        if not (math.isfinite(retry_s) and retry_s >= 0.0):
            raise ValueError(f"retry_s must be finite and >= 0, got {retry_s!r}")
        self.path = Path(path)
        self.kind = kind
        self.retry_s = float(retry_s)
        self._on_done = on_done
        self._lock = threading.Condition()
        self._pending: dict[str, Any] | None = None
        self._retry_at_s: float | None = None  # the pending state failed: try it again then
        self._in_flight = False
        self._thread: threading.Thread | None = None
        self._closed = False
        self.n_submitted = 0
        self.n_written = 0
        self.n_failed = 0
        self.n_superseded = 0
        self.last_error: str | None = None

    def submit(self, data: dict[str, Any]) -> None:
        """The newest state to write; never waits for the disk."""
        with self._lock:
            if self._closed:
                raise RuntimeError(f"the writer of {self.path} is closed")
            if self._pending is not None and self._retry_at_s is None:
                self.n_superseded += 1
            self._pending, self._retry_at_s = data, None
            self.n_submitted += 1
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._run, name=f"state-writer {self.path.name}", daemon=True
                )
                self._thread.start()
            self._lock.notify_all()

    def _idle(self) -> bool:
        return not self._in_flight and (self._pending is None or self._retry_at_s is not None)

    def flush(self, timeout_s: float | None = None) -> bool:
        """Wait until the newest state was tried (written, or failed and waiting for its
        retry); False if that took longer than ``timeout_s``."""
        with self._lock:
            return self._lock.wait_for(self._idle, timeout_s)

    def close(self, timeout_s: float | None = 5.0) -> bool:
        """Try the newest state (now, if it waits for a retry), then end the thread; False if
        a write was still going after ``timeout_s`` (the thread finishes it on its own)."""
        with self._lock:
            self._closed = True
            self._lock.notify_all()
            return self._lock.wait_for(lambda: self._thread is None, timeout_s)

    def _take(self) -> dict[str, Any] | None:
        """Under the lock: the state to write now, or None when there is none (the thread
        ends; a later submit starts another)."""
        while True:
            if self._pending is None:
                self._thread = None
                self._lock.notify_all()
                return None
            if self._retry_at_s is None or self._closed:
                break
            wait_s = self._retry_at_s - time.monotonic()
            if wait_s <= 0.0:
                break
            self._lock.wait(wait_s)
        data, self._pending, self._retry_at_s = self._pending, None, None
        self._in_flight = True
        return data

    def _run(self) -> None:
        while True:
            with self._lock:
                data = self._take()
            if data is None:
                return
            error: Exception | None = None
            try:
                write_json_atomic(self.path, self.kind, data)
            except (OSError, ValueError) as caught:
                error = caught
            with self._lock:
                if error is None:
                    self.n_written += 1
                    self.last_error = None
                else:
                    self.n_failed += 1
                    self.last_error = str(error)[:500]
            if self._on_done is not None:
                try:
                    self._on_done(error)
                except Exception:  # a reporting problem must not end the writer
                    pass
            with self._lock:
                self._in_flight = False
                retry = isinstance(error, OSError) and not self._closed
                if retry and self._pending is None:
                    self._pending, self._retry_at_s = data, time.monotonic() + self.retry_s
                self._lock.notify_all()


def read_json_state(
    path: str | Path, kind: str, *, max_age_s: float | None = None, now_s: float | None = None
) -> dict[str, Any] | None:
    """The ``data`` of a state file written by :func:`write_json_atomic` with this ``kind``;
    None if there is no file; :class:`StateFileError` (with the reason) if it is unusable, or
    saved more than ``max_age_s`` before ``now_s`` (wall-clock seconds, default now): a
    state that old is no longer the operator's last word."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return None
    except OSError as error:
        raise StateFileError(f"{path}: cannot be read: {error}") from None
    if size > MAX_STATE_FILE_BYTES:
        raise StateFileError(f"{path}: {size} bytes, more than {MAX_STATE_FILE_BYTES}")
    try:
        document = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise StateFileError(f"{path}: not a JSON state file: {error}") from None
    if not isinstance(document, dict):
        raise StateFileError(f"{path}: not a JSON object")
    if document.get("kind") != kind:
        raise StateFileError(f"{path}: kind {document.get('kind')!r}, expected {kind!r}")
    if document.get("version") != STATE_FORMAT_VERSION:
        raise StateFileError(
            f"{path}: version {document.get('version')!r}, expected {STATE_FORMAT_VERSION}"
        )
    data = document.get("data")
    if not isinstance(data, dict):
        raise StateFileError(f"{path}: its data is not a JSON object")
    if max_age_s is not None:
        saved_s = document.get("saved_wall_time_s")
        if (
            not isinstance(saved_s, (int, float))
            or isinstance(saved_s, bool)
            or not math.isfinite(saved_s)
        ):
            raise StateFileError(f"{path}: no valid saved_wall_time_s ({saved_s!r:.40})")
        age_s = (time.time() if now_s is None else now_s) - saved_s
        if age_s > max_age_s:
            raise StateFileError(
                f"{path}: saved {age_s:.0f} s ago, more than the "
                f"{max_age_s:.0f} s a state may be old"
            )
        if age_s < -60.0:
            raise StateFileError(f"{path}: saved {-age_s:.0f} s in the future (a clock error?)")
    return data
