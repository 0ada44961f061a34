"""A child process for the launcher's tests: ``python -m tests.support.ready_child DIR NAME
DELAY_S`` writes ``DIR/NAME.ready`` after ``DELAY_S`` seconds (a service's start-up, then its
ready) and sleeps until it is terminated."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path


def main() -> int:
    folder, name, delay_s = Path(sys.argv[1]), sys.argv[2], float(sys.argv[3])
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    (folder / f"{name}.started").write_text(str(time.monotonic()))
    time.sleep(delay_s)
    (folder / f"{name}.ready").write_text(str(time.monotonic()))
    while True:
        time.sleep(1.0)


if __name__ == "__main__":
    sys.exit(main())
