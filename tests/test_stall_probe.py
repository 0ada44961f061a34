"""The stall probe beside the real-time benchmarks (``windfarm_apc.tools.stall_probe``): it
runs at real-time priority where the system allows it, so that a full machine does not pass
for a stalling one, and stops on its own or on SIGTERM."""

from __future__ import annotations

import os
import time

from windfarm_apc.tools.farm_bench import StallProbes


def test_the_probes_run_at_real_time_priority_where_allowed_and_stop(tmp_path) -> None:
    probes = StallProbes(tmp_path, duration_s=30.0)
    assert probes.realtime_priority is None  # not started
    started = time.monotonic()
    with probes:
        time.sleep(0.5)  # each has set its priority by now
        priority = probes.realtime_priority
    assert time.monotonic() - started < 10.0  # SIGTERM stopped them long before 30 s
    if os.geteuid() == 0:
        assert priority is True
    else:
        assert priority in (True, False)
    assert all(probe.returncode == 0 for probe in probes._probes)
    for stall in probes.stalls():
        assert stall["gap_ms"] > 15.0 and stall["cpu"] in probes.cpus
