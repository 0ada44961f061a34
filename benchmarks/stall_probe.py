"""The machine's stall probe (``windfarm_apc.tools.stall_probe``), runnable from here as before:
``python benchmarks/stall_probe.py --cpu 0 --duration 300``."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from windfarm_apc.tools.stall_probe import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
