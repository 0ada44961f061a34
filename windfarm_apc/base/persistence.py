"""Small JSON state files that survive a crash: written atomically, read defensively.

A service keeps a little state across its own restart in one file (the farm controller: the
grid-code functions in force, so a restarted controller keeps the last valid reference).

- :func:`write_json_atomic` writes a temporary file in the same folder, flushes and fsyncs it,
  then renames it over the target (``os.replace``, atomic on POSIX) and fsyncs the folder: a
  reader sees the old file or the new one, never half of one, even if the writer is killed.
- :func:`read_json_state` never raises for a bad file: a missing file is ``None``; a file that
  is not JSON, not an object, or of another ``kind`` raises :class:`StateFileError`, which
  the caller reports and ignores (the service starts without it).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["MAX_STATE_FILE_BYTES", "StateFileError", "read_json_state", "write_json_atomic"]

MAX_STATE_FILE_BYTES = 1 << 20  # a state file is a few kB; anything larger is not ours
STATE_FORMAT_VERSION = 1


class StateFileError(ValueError):
    """A state file exists but cannot be used (corrupt, foreign, too large)."""


def write_json_atomic(path: str | Path, kind: str, data: dict[str, Any]) -> Path:
    """Write ``{"kind": kind, "version": 1, "saved_wall_time_s": ..., "data": data}`` to
    ``path`` atomically (temporary file, fsync, rename, fsync of the folder)."""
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
        except FileNotFoundError:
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
