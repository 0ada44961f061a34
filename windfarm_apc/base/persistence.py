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
  the caller reports (and does not trust: the farm controller then starts curtailed).
- Integrity: with a ``key`` (:func:`load_or_create_key`, 32 random bytes in a file of mode
  0600, kept beside the certificates), the file carries an HMAC-SHA256 of its content
  (``hmac``); reading with the key refuses a file without one or with a wrong one
  (:class:`StateFileTampered`: edited by hand, or written with another key). A file saved
  longer ago than ``max_age_s`` raises :class:`StateFileStale`, which carries the
  (authenticated) data: too old to be the operator's last word, yet not proof that a
  curtailment it holds has ended.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import secrets
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "MAX_STATE_FILE_BYTES",
    "STATE_KEY_BYTES",
    "StateFileError",
    "StateFileStale",
    "StateFileTampered",
    "StateFileWriter",
    "load_or_create_key",
    "read_json_state",
    "write_json_atomic",
]

MAX_STATE_FILE_BYTES = 1 << 20  # a state file is a few kB; anything larger is not ours
STATE_FORMAT_VERSION = 1


STATE_KEY_BYTES = 32  # the HMAC-SHA256 key of a state file


class StateFileError(ValueError):
    """A state file exists but cannot be used (corrupt, foreign, too large)."""


class StateFileTampered(StateFileError):
    """A state file whose integrity check (HMAC) is missing or wrong: not to be trusted."""


class StateFileStale(StateFileError):
    """A state file saved longer ago than allowed; ``data`` is its (authenticated) content and
    ``age_s`` how old it is."""

    def __init__(self, message: str, data: dict[str, Any], age_s: float) -> None:
        super().__init__(message)
        self.data = data
        self.age_s = age_s


def load_or_create_key(path: str | Path) -> bytes:
    """The state file key in ``path`` (hex, ``STATE_KEY_BYTES`` bytes), made if missing (random,
    the file created with mode 0600, never overwritten). A key file that is not such a key, or
    that others than its owner may read or write, raises :class:`StateFileError` naming it."""
    path = Path(path)
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        text = secrets.token_hex(STATE_KEY_BYTES)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:  # made by another process meanwhile: that one is the key
            pass
        else:
            with os.fdopen(fd, "w", encoding="ascii") as handle:
                handle.write(text + "\n")
                handle.flush()
                os.fsync(handle.fileno())
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as error:
        raise StateFileError(f"{path}: the state key cannot be read: {error}") from None
    if mode & 0o077:
        raise StateFileError(
            f"{path}: the state key is open to others (mode {mode & 0o777:o}); "
            f"`chmod 600 {path}` (or remove it: a new one is made, and the old state refused)"
        )
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != STATE_KEY_BYTES:
        raise StateFileError(f"{path}: not a state key ({2 * STATE_KEY_BYTES} hex digits)")
    return key


def _mac(key: bytes, document: dict[str, Any]) -> str:
    """The HMAC-SHA256 of a state document (without its ``hmac``), over canonical JSON."""
    body = {k: v for k, v in document.items() if k != "hmac"}
    text = json.dumps(body, allow_nan=False, sort_keys=True, separators=(",", ":"))
    return hmac.new(key, text.encode("utf-8"), hashlib.sha256).hexdigest()


def write_json_atomic(
    path: str | Path,
    kind: str,
    data: dict[str, Any],
    *,
    key: bytes | None = None,
    now_s: float | None = None,
) -> Path:
    """Write ``{"kind": kind, "version": 1, "saved_wall_time_s": ..., "data": data}`` to
    ``path`` atomically (temporary file, fsync, rename, fsync of the folder), with its HMAC
    (``"hmac"``) when a ``key`` is given; saved at ``now_s`` (wall-clock seconds, default
    now). Raises ``OSError`` when the file could not be written (a full disk, a read-only
    folder): the old file, if any, is then untouched."""
    path = Path(path)
    if not kind:
        raise ValueError("kind must be a non-empty string")
    document = {
        "kind": kind,
        "version": STATE_FORMAT_VERSION,
        "saved_wall_time_s": time.time() if now_s is None else float(now_s),
        "data": data,
    }
    if key is not None:
        document["hmac"] = _mac(key, document)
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
        key: bytes | None = None,
    ) -> None:
        if not kind:
            raise ValueError("kind must be a non-empty string")
        if not (math.isfinite(retry_s) and retry_s >= 0.0):
            raise ValueError(f"retry_s must be finite and >= 0, got {retry_s!r}")
        self.path = Path(path)
        self.kind = kind
        self.retry_s = float(retry_s)
        self._on_done = on_done
        self.key = key  # the files carry an HMAC with it (None: none)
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
                write_json_atomic(self.path, self.kind, data, key=self.key)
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
    path: str | Path,
    kind: str,
    *,
    max_age_s: float | None = None,
    now_s: float | None = None,
    key: bytes | None = None,
) -> dict[str, Any] | None:
    """The ``data`` of a state file written by :func:`write_json_atomic` with this ``kind``;
    None if there is no file; :class:`StateFileError` (with the reason) if it is unusable;
    with a ``key``, :class:`StateFileTampered` if its HMAC is missing or wrong (checked before
    anything of its content is looked at); :class:`StateFileStale` (carrying the data) if
    saved more than ``max_age_s`` before ``now_s`` (wall-clock seconds, default now)."""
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
    if key is not None:
        mac = document.get("hmac")
        if not isinstance(mac, str):
            raise StateFileTampered(
                f"{path}: no integrity check (HMAC): written without the state key, or edited"
            )
        try:
            expected = _mac(key, document)
        except ValueError as error:  # NaN and the like: not ours
            raise StateFileTampered(f"{path}: not a state file of ours: {error}") from None
        if not hmac.compare_digest(mac, expected):
            raise StateFileTampered(
                f"{path}: integrity check (HMAC) failed: the file was edited, or written "
                "with another state key; not trusted"
            )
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
            raise StateFileStale(
                f"{path}: saved {age_s:.0f} s ago, more than the "
                f"{max_age_s:.0f} s a state may be old",
                data,
                age_s,
            )
        if age_s < -60.0:  # its age unknown: as cautious as with an old one
            raise StateFileStale(
                f"{path}: saved {-age_s:.0f} s in the future (a clock error?)", data, age_s
            )
    return data
