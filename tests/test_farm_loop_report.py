"""The farm controller's report of the real-time loop in its farm state
(``services/farm_controller/loop_report.py``): the agents' misses summed, the latency of the
tick answered from the send stamps, a restarted agent's count kept."""

from __future__ import annotations

import pytest

from windfarm_apc_services.farm_controller.loop_report import LoopReport, LoopReportFields


def test_latency_of_a_tick_is_each_status_sent_to_its_demand_sent() -> None:
    report = LoopReport()
    assert report.answered(0, {"T1": 1.0}) == LoopReportFields()  # nothing heard: nothing known
    # tick 5: statuses sent at 100.000, 100.002, 100.004 s; the demands all at 100.010 s
    for i, turbine_id in enumerate(("T1", "T2", "T3")):
        report.status(turbine_id, 5, 100.0 + 0.002 * i, deadline_misses=i)
    report.status("T1", 5, 100.008, deadline_misses=0)  # a copy: the first stamp counts
    report.status("T1", 6, 100.1, deadline_misses=0)  # the next tick's, not yet answered
    fields = report.answered(5, {t: 100.010 for t in ("T1", "T2", "T3")})
    assert fields.deadline_misses == 0 + 1 + 2
    assert fields.loop_latency_p50_ms == pytest.approx(8.0)  # T2's, the median
    assert fields.loop_latency_max_ms == pytest.approx(10.0)  # T1's
    # a tick answered twice (the demands re-sent): its statuses were taken the first time
    assert report.answered(5, {"T1": 100.02}).loop_latency_p50_ms is None
    # a status whose turbine got no demand of the tick gives no latency
    fields = report.answered(6, {"T2": 100.2})
    assert fields.loop_latency_max_ms is None and fields.deadline_misses == 3
    assert fields.as_update() == {
        "deadline_misses": 3,
        "loop_latency_p50_ms": None,
        "loop_latency_max_ms": None,
    }


def test_farm_misses_are_each_turbines_latest_count_and_survive_a_restart() -> None:
    report = LoopReport()
    report.status("T1", 0, 1.0, deadline_misses=None)  # a lockstep agent counts none
    assert report.deadline_misses is None
    report.status("T1", 1, 1.1, deadline_misses=4)
    report.status("T2", 1, 1.1, deadline_misses=2)
    report.status("T1", 2, 1.2, deadline_misses=5)  # cumulative: the latest, not a sum
    assert report.deadline_misses == 7
    report.status("T1", 3, 1.3, deadline_misses=1)  # its agent started again, from 0
    assert report.deadline_misses == 5 + 1 + 2  # what it counted before stays
    report.status("T1", 4, 1.4, deadline_misses=3)
    assert report.deadline_misses == 5 + 3 + 2
    with pytest.raises(ValueError, match="deadline_misses of T2"):
        report.status("T2", 4, 1.4, deadline_misses=-1)


def test_statuses_of_ticks_never_answered_are_forgotten() -> None:
    report = LoopReport(kept_ticks=10)
    for tick in range(100):  # the farm controller answers none of them (it skipped them)
        report.status("T1", tick, 0.1 * tick, deadline_misses=0)
    report.answered(100, {"T1": 10.0})
    assert sorted(report._sent_s) == list(range(90, 100))
