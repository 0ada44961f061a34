"""A line that tells how a long command is getting on.

On a terminal the line is rewritten in place (``\\r``) at most once per ``tty_interval_s``
(1 s); on anything else (a pipe, a CI log) a full line is printed at most once per
``log_interval_s`` (10 s), so a log stays short. :class:`LiveLine` is the mechanism (``up``'s
status line uses it too); :class:`Progress` is the ``paper`` / ``bench`` / ``simulate`` side:
a label ("case 3/10") and a callback for the simulator (``run_in_process(progress=...)``)
that reports simulated time against the duration. The cores never print.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

__all__ = ["LiveLine", "Progress", "is_terminal"]

CLEAR_LINE = "\r\x1b[K"  # back to column 0, erase to the end of the line


def is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


class LiveLine:
    """One status line on ``stream``: in place on a terminal, a line now and then elsewhere."""

    def __init__(
        self,
        stream=None,
        *,
        tty: bool | None = None,
        tty_interval_s: float = 1.0,
        log_interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        first_at_once: bool = True,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = is_terminal(self.stream) if tty is None else bool(tty)
        self.interval_s = tty_interval_s if self.tty else log_interval_s
        self.clock = clock
        # first_at_once False: the first line waits one interval too (a short run shows none)
        self._shown_at: float | None = None if first_at_once else clock()
        self._text = ""  # on a terminal: the line now shown (empty: none)

    def due(self) -> bool:
        """Whether a line given now would be shown."""
        return self._shown_at is None or self.clock() - self._shown_at >= self.interval_s

    def show(self, text: str, *, force: bool = False) -> bool:
        """Show ``text`` if the last line is old enough (or ``force``); True if shown."""
        if not (force or self.due()):
            return False
        self._shown_at = self.clock()
        if self.tty:
            self.stream.write(CLEAR_LINE + text)
            self._text = text
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        return True

    def clear(self) -> None:
        """Erase the line in place (before other output), to be drawn again by ``restore``."""
        if self.tty and self._text:
            self.stream.write(CLEAR_LINE)
            self.stream.flush()

    def restore(self) -> None:
        if self.tty and self._text:
            self.stream.write(self._text)
            self.stream.flush()

    def close(self) -> None:
        """Leave the terminal at the start of an empty line."""
        self.clear()
        self._text = ""


class Progress:
    """How far a long command is: ``step("case 3/10 ...")`` per unit of work, and
    :meth:`simulated` as the simulator's progress callback (simulated time / duration).

    Writes to stderr (stdout keeps the command's results, printed through :meth:`print`); use it
    as a context manager, or call ``close`` at the end, so a terminal's last line is erased.
    """

    def __init__(
        self,
        command: str,
        *,
        stream=None,
        tty: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
        **intervals: float,
    ) -> None:
        self.command = command
        stream = stream if stream is not None else sys.stderr
        tty = is_terminal(stream) if tty is None else bool(tty)
        # in a log, nothing for a command done within the first interval
        self.line = LiveLine(stream, tty=tty, clock=clock, first_at_once=tty, **intervals)
        self.clock = clock
        self.started_s = clock()
        self.label = ""

    def step(self, label: str) -> None:
        """A new unit of work begins (shown with the next line due)."""
        self.label = label
        self.line.show(self._text())

    def simulated(self, time_s: float, duration_s: float) -> None:
        """The simulator's callback: ``time_s`` of ``duration_s`` simulated so far."""
        if not self.line.due():  # the common case, once per tick: nothing to format
            return
        share = f" ({100.0 * time_s / duration_s:.0f} %)" if duration_s > 0 else ""
        self.line.show(self._text(f"{time_s:.0f}/{duration_s:.0f} s simulated{share}"))

    def _text(self, detail: str = "") -> str:
        parts = [f"{self.command}:", self.label, detail, f"[{self.clock() - self.started_s:.0f} s]"]
        return " ".join(p for p in parts if p)

    def print(self, text: str, file=None) -> None:
        """A result line (stdout by default) that the progress line does not run into."""
        self.line.clear()
        print(text, file=file if file is not None else sys.stdout, flush=True)
        self.line.restore()

    def close(self) -> None:
        self.line.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
