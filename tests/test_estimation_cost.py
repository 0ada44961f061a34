"""The in-process oracle (``run_in_process(available_power="oracle")``) and
``windfarm-apc bench estimation-cost``: estimated and oracle runs both run and differ a little;
"within 10 %" with its floor near zero."""

from __future__ import annotations

import json

import numpy as np
import pytest

from windfarm_apc.base import trace
from windfarm_apc.tools.bench.control_shares import shares_scenario
from windfarm_apc.tools.bench.estimation_cost import compare
from windfarm_apc.tools.cli import main
from windfarm_apc.tools.simulator import run_in_process
from windfarm_apc_services.farm_controller.supervisor import (
    FARM_AVAILABLE_PERIOD_S,
    FARM_AVAILABLE_TIME_CONSTANT_S,
)


def _delta_scenario():
    # the delta function: the farm's available power is the reference itself
    scenario = shares_scenario("delta", "case3", "closed_loop_aw available", 1, 0.05, quick=True)
    return scenario.with_overrides(duration_s=60.0)  # warm-up 30 s


def test_oracle_and_estimated_runs_both_run_and_differ_slightly() -> None:
    scenario = _delta_scenario()
    estimated = run_in_process(scenario)
    oracle = run_in_process(scenario, available_power="oracle")
    assert estimated.summary["run"]["available_power"] == "estimated"
    assert oracle.summary["run"]["available_power"] == "oracle"
    # the oracle's statuses carried the truth, its farm controller the greedy farm power
    for tid in scenario.turbine_ids:
        truth = trace.turbine_series(oracle.trace, tid, "available_power_w")
        carried = trace.turbine_series(oracle.trace, tid, "available_power_est_w")
        np.testing.assert_array_equal(carried, truth)
        wind = trace.turbine_series(oracle.trace, tid, "rotor_wind_speed_m_s")
        np.testing.assert_array_equal(
            trace.turbine_series(oracle.trace, tid, "rotor_wind_speed_est_m_s"), wind
        )
    # ... and its farm controller the plant's greedy farm power of the tick, sampled and lagged
    # as the farm controller's own estimate is (the oracle knows, it does not filter better)
    truth = np.asarray(trace.farm_series(oracle.trace, "greedy_farm_power_w"), dtype=float)
    every = round(FARM_AVAILABLE_PERIOD_S / scenario.plant.dt_s)
    lag = FARM_AVAILABLE_PERIOD_S / FARM_AVAILABLE_TIME_CONSTANT_S
    expected = np.empty_like(truth)
    value = truth[0]
    for tick in range(truth.size):
        if tick % every == 0 and tick > 0:
            value += (truth[tick] - value) * lag
        expected[tick] = value
    np.testing.assert_allclose(
        trace.farm_series(oracle.trace, "available_power_est_w"), expected, rtol=1e-12
    )
    assert np.ptp(truth) > 0.0  # the truth moves with the turbulence of the tick
    assert estimated.summary["estimation"]["farm_greedy_power_fraction"]["rms"] > 0.0
    # different runs, the same farm: the power differs, but not by much
    p_est = trace.farm_series(estimated.trace, "p_gen_w")
    p_oracle = trace.farm_series(oracle.trace, "p_gen_w")
    assert not np.array_equal(p_est, p_oracle)
    mean_est, mean_oracle = estimated.summary["mean_power_mw"], oracle.summary["mean_power_mw"]
    assert abs(mean_est - mean_oracle) < 0.15 * mean_oracle


def test_an_unknown_source_of_available_power_is_refused_naming_the_choices() -> None:
    with pytest.raises(ValueError, match="estimated, oracle"):
        run_in_process(_delta_scenario(), available_power="truth")


def test_within_ten_percent_has_an_absolute_floor_near_zero() -> None:
    assert compare(1.05, 1.0, "steady_rms_mw")["within"] is True
    assert compare(1.2, 1.0, "steady_rms_mw")["within"] is False
    # 0.004 against 0.002 MW: twice, but within the 0.01 MW floor
    near_zero = compare(0.004, 0.002, "steady_rms_mw")
    assert near_zero["within"] is True and near_zero["ratio"] == pytest.approx(2.0)
    assert compare(0.3, 0.0, "settling_median_s") == {
        "estimated": 0.3,
        "oracle": 0.0,
        "ratio": None,
        "tolerance": 0.5,
        "within": True,
        "estimated_is": "same",
    }
    # outside 10 %, but which way: a lower maximum above the limit is better
    assert compare(0.087, 0.107, "above_limit_after15s_mw")["estimated_is"] == "better"
    assert compare(0.9, 0.999, "pjm_composite")["estimated_is"] == "worse"
    assert compare(1.5, 1.0, "reserve_turbine_sum_mean_mw")["estimated_is"] == "worse"
    assert compare(1, 0, "n_unsettled")["within"] is False  # a count: the same, or not
    assert compare(None, 1.0, "pjm_composite")["within"] is None


def test_quick_run_writes_json_and_markdown_side_by_side(tmp_path) -> None:
    out = tmp_path / "cost"
    argv = ["bench", "estimation-cost", "--quick", "--cases", "startup", "--workers", "1"]
    assert main([*argv, "--out", str(out)]) == 0
    report = json.loads((out / "estimation-cost.json").read_text())
    figures = report["results"]["startup"]
    assert {"startup_settling_s", "startup_overshoot_mw"} <= figures.keys()
    for c in figures.values():
        assert {"estimated", "oracle", "ratio", "within"} <= c.keys()
    assert set(report["per_seed"]["startup"]) == {"estimated", "oracle"}
    assert report["n_figures"] == len(figures)
    text = (out / "estimation-cost.md").read_text()
    assert "| startup | start-up settling [s] |" in text and "within 10 %" in text
