"""``windfarm-apc derate-scan``: T1 derated, T2 and T3 greedy, steady and dynamic farm power."""

from __future__ import annotations

import json

import pytest

from windfarm_apc.tools.cli import main
from windfarm_apc.tools.derate_scan import derated_operating_point, steady_point


def test_derated_operating_point_makes_the_demand_with_less_thrust():
    power_w, ct = derated_operating_point(3e6, 9.0)
    assert power_w == pytest.approx(3e6, rel=1e-6)
    greedy = steady_point(None)
    assert ct < 0.5 * greedy["ct"][0]


def test_steady_scan_at_the_reviews_points():
    # a review's steady figures: 8.74 / 9.29 / 9.76 MW; greedy is what `study` is fitted to
    assert steady_point(None)["total_power_mw"] == pytest.approx(9.834, abs=1e-3)
    for demand_mw, expect_mw in ((3.0, 8.737), (4.0, 9.294), (4.9, 9.762)):
        assert steady_point(demand_mw * 1e6)["total_power_mw"] == pytest.approx(expect_mw, abs=2e-3)


def test_derate_scan_command_writes_json_and_table(tmp_path):
    argv = ["derate-scan", "--out", str(tmp_path), "--demands-mw", "4.9"]
    assert main([*argv, "--duration", "400", "--workers", "1"]) == 0
    result = json.loads((tmp_path / "derate_scan.json").read_text())
    (row,) = result["rows"]
    assert row["t1_demand_mw"] == pytest.approx(4.9)
    assert row["dynamic"]["power_mw"][0] == pytest.approx(4.9, rel=0.02)
    # derating T1 loses more than T2, T3 gain, steady and dynamic
    assert row["steady_change_vs_greedy_mw"] < 0.0 and row["dynamic_change_vs_greedy_mw"] < 0.0
    assert "windfarm-apc derate-scan" in (tmp_path / "derate_scan.md").read_text()
