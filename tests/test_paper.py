"""The study's farm experiment on our plant: the findings that are robust, and the command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from windfarm_apc.base import trace
from windfarm_apc.tools.cli import main
from windfarm_apc.tools.commands import paper
from windfarm_apc.tools.commands.paper import STUDY_HEADROOM_RATIO, paper_scenario
from windfarm_apc.tools.simulator import run_in_process

# The scenarios' own 1200 s (wakes need ~100 s to cross 5 D at 9 m/s; statistics after 300 s):
# shorter runs leave too few minutes of turbulence for stable means.


def run(case: int, ti_pct: int, reference_mw: float | None = None) -> dict:
    return run_in_process(paper_scenario(case, ti_pct, None, reference_mw)).summary


@pytest.fixture(scope="module")
def at_10_mw():
    return {case: run(case, 5) for case in (0, 1, 2, 3, 4)}


@pytest.fixture(scope="module")
def at_9_mw():
    return {case: run(case, 5, 9.0) for case in (0, 1, 2, 3)}


def test_closed_loop_tracks_several_times_better_than_open_loop(at_9_mw, at_10_mw):
    # within what the farm can make (9 MW, ~92 % of greedy): feedback removes most of the error
    for case in (1, 2, 3):
        assert at_9_mw[case]["rms_error_mw"] < at_9_mw[0]["rms_error_mw"] / 3.0
    # at the study's 10 MW, above what our farm can make, still about twice better
    for case in (1, 2, 3):
        assert at_10_mw[case]["rms_error_mw"] < at_10_mw[0]["rms_error_mw"] / 1.8


def test_closed_loop_makes_more_power_than_open_loop(at_10_mw):
    for case in (1, 2, 3):
        assert at_10_mw[case]["mean_power_mw"] > 1.05 * at_10_mw[0]["mean_power_mw"]


def test_case_2_tracks_worst_of_the_closed_loop_cases(at_9_mw):
    # the study: case 2 (alpha favouring the upstream turbine) is the worst closed-loop case
    rms = {case: at_9_mw[case]["rms_error_mw"] for case in (1, 2, 3)}
    assert rms[2] > rms[1] and rms[2] > rms[3]


def test_greedy_case_makes_about_what_the_les_made(at_10_mw):
    # the `study` wake preset is calibrated to the LES's 9.83 MW in greedy operation
    assert at_10_mw[4]["mean_power_mw"] == pytest.approx(9.83, rel=0.02)
    assert all(t["saturated_fraction"] == 1.0 for t in at_10_mw[4]["turbines"].values())


@pytest.fixture(scope="module")
def at_headroom(at_10_mw):
    # the study's operating point: 10 MW against its greedy 9.834 MW, the same ratio to ours
    reference_mw = STUDY_HEADROOM_RATIO * at_10_mw[4]["mean_power_mw"]  # 9.94 MW at TI 5 %
    return {case: run(case, 5, reference_mw) for case in (2, 3)}


@pytest.mark.xfail(
    strict=True,
    reason="not reproduced on our plant, measured at the study's headroom (9.94 MW, TI 5 %): "
    "turbine-time saturated (mean over T1-T3 of the fraction of ticks after the warm-up with "
    "the controller's flag) case 3 75 % against case 2 63 %; case 3's 50 % share keeps T3 "
    "saturated all the time, and derating T1 frees no wind for it (windfarm-apc derate-scan: "
    "the farm loses power at every T1 derating; docs/farm.md, 'Table 3 on our plant')",
)
def test_alpha_favouring_downstream_turbines_saturates_less_than_favouring_upstream(at_headroom):
    def saturated(case):
        return np.mean([t["saturated_fraction"] for t in at_headroom[case]["turbines"].values()])

    assert saturated(3) < saturated(2)


def test_paper_command_writes_table_and_figures(tmp_path, monkeypatch):
    # the three tables (10 MW, 9 MW, the study's headroom), shortened: TI 5 % only, 400 s
    monkeypatch.setattr(paper, "TURBULENCE_PCT", (5,))
    assert main(["paper", "--out", str(tmp_path), "--duration", "400"]) == 0
    tables = json.loads((tmp_path / "table3.json").read_text())["tables"]
    assert [t["name"] for t in tables] == ["10mw", "9mw", "headroom"]
    assert tables[0]["reference_mw"] == {"ti5": 10.0} and tables[1]["reference_mw"] == {"ti5": 9.0}
    greedy_mw = tables[0]["entries"][4]["mean_power_mw"]
    assert tables[2]["reference_mw"]["ti5"] == pytest.approx(
        STUDY_HEADROOM_RATIO * greedy_mw, abs=1e-3
    )
    # beside Table 3, the study wake preset's residuals on it (as calibrate-wakes writes them)
    calibration = json.loads((tmp_path / "wake_calibration.json").read_text())
    assert calibration["command"] == f"windfarm-apc paper --out {tmp_path}"
    assert "study_preset" in calibration["evaluations"]
    for t in tables:
        assert set(t["saturation_case3_vs_case2"]) == {"ti5"}
        assert sorted(e["case"] for e in t["entries"]) == list(range(5))
    entries = [e for t in tables for e in t["entries"]]
    for e in entries:
        assert e["reference_mw"] > 0.0
        assert len(e["mean_thrust_n"]) == 3 and len(e["saturated_fraction"]) == 3
        assert np.isfinite(e["mean_power_mw"]) and e["rms_error_mw"] >= 0.0
        if e["case"] == 0:
            assert e["change_pct"] == 0.0
    text = (tmp_path / "table3.md").read_text()
    assert "8.654" in text and "9.980" in text  # the study's numbers beside ours
    assert "headroom" in (tmp_path / "table3_headroom.md").read_text()
    for name in ("total_power.png", "saturation.png", "saturation_headroom.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_trace_has_one_row_per_turbine_per_tick_plus_a_farm_row():
    result = run_in_process(paper_scenario(1, 5, 20.0))
    table = result.trace
    n_ticks = int(round(20.0 / 0.1))
    assert table.num_rows == n_ticks * 4
    assert trace.turbine_ids(table) == ["T1", "T2", "T3"]
    ticks = trace.farm_series(table, "tick")
    assert list(ticks) == list(range(n_ticks))
    # the farm row's total is the sum of the turbines' powers at that tick
    total = sum(trace.turbine_series(table, t, "p_gen_w") for t in ("T1", "T2", "T3"))
    np.testing.assert_allclose(trace.farm_series(table, "p_gen_w"), total, rtol=1e-12)
