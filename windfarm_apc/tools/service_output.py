"""Following what the services of ``up`` write to their files in the run folder.

Each service writes its stdout (the JSON event lines of ``runtime.emit``) to ``<name>.out`` and
its stderr (its log) to ``<name>.err``, directly: a slow or paused terminal never blocks a
service's write, and the files hold everything even if ``up`` dies. ``up`` reads the new lines
now and then (:meth:`ServiceOutput.poll`): the warnings and errors go to the terminal, one line
each; the last event of each kind (``ready``, ``finished``, ``stopped``, ``failed``) is kept for
the stop table.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["LogLine", "ServiceOutput", "classify_log_line"]

# runtime's format: "%(asctime)s <service> %(levelname)s %(message)s"
_SERVICE_LOG = re.compile(
    r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} \S+ (DEBUG|INFO|WARNING|ERROR|CRITICAL) (.*)$"
)
# uvicorn's own format (the TSO API's server): "WARNING:  message"
_UVICORN_LOG = re.compile(r"^(DEBUG|INFO|WARNING|ERROR|CRITICAL):\s+(.*)$")
SHOWN_LEVELS = ("WARNING", "ERROR", "CRITICAL")
MAX_SHOWN_CHARS = 300  # a line on the terminal; the file keeps all of it


@dataclass(frozen=True)
class LogLine:
    level: str  # WARNING | ERROR | CRITICAL
    text: str


def classify_log_line(line: str) -> tuple[str, str] | None:
    """(level, message) of a line in a log format we know; None for any other line."""
    for pattern in (_SERVICE_LOG, _UVICORN_LOG):
        match = pattern.match(line)
        if match:
            return match.group(1), match.group(2)
    return None


@dataclass
class _Follower:
    """The complete lines appended to one file since the last read."""

    path: Path
    _offset: int = 0
    _partial: str = ""

    def new_lines(self) -> list[str]:
        try:
            with open(self.path, "rb") as handle:
                handle.seek(self._offset)
                data = handle.read()
        except FileNotFoundError:
            return []
        if not data:
            return []
        self._offset += len(data)
        text = self._partial + data.decode("utf-8", errors="replace")
        lines = text.split("\n")
        self._partial = lines.pop()  # a line still being written
        return lines


@dataclass
class ServiceOutput:
    """One service's two files, read as they grow."""

    name: str
    out_path: Path
    err_path: Path
    events: dict[str, dict] = field(default_factory=dict)  # the last event of each kind
    _out: _Follower = field(init=False)
    _err: _Follower = field(init=False)
    _last_level: str | None = field(default=None, init=False)
    _in_traceback: bool = field(default=False, init=False)
    _traceback_logged: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        self._out = _Follower(Path(self.out_path))
        self._err = _Follower(Path(self.err_path))

    def poll(self) -> list[LogLine]:
        """Read what was appended; returns the warnings and errors among it, oldest first."""
        shown: list[LogLine] = []
        for line in self._out.new_lines():
            if line.startswith("{"):
                try:
                    record = json.loads(line)
                except ValueError:
                    continue
                if isinstance(record, dict) and isinstance(record.get("event"), str):
                    self.events[record["event"]] = record
                    if record["event"] == "failed":
                        shown.append(LogLine("ERROR", f"failed: {record.get('reason', '')}"))
        for line in self._err.new_lines():
            shown.extend(self._take_log_line(line.rstrip("\r")))
        return shown

    def _take_log_line(self, line: str) -> list[LogLine]:
        classified = classify_log_line(line)
        previous, self._last_level = self._last_level, None
        if classified is not None:
            self._in_traceback = False
            self._last_level = classified[0]
            if classified[0] in SHOWN_LEVELS:
                return [LogLine(classified[0], classified[1][:MAX_SHOWN_CHARS])]
            return []
        if line.startswith("Traceback (most recent call last)"):
            self._in_traceback = True
            # right after a logged error (logger.exception): its ERROR line was shown
            self._traceback_logged = previous in ("ERROR", "CRITICAL")
            return []
        if self._in_traceback and line and not line[0].isspace():
            self._in_traceback = False  # the exception's line ends the traceback
            if not self._traceback_logged:
                return [LogLine("ERROR", line[:MAX_SHOWN_CHARS])]
        return []
