"""Smoke test of ``windfarm-apc bench estimation`` (short runs): it writes its three files and
its report has every case, every turbine and the step cost."""

from __future__ import annotations

import json

from windfarm_apc.tools.cli import main


def test_bench_estimation_writes_its_report(tmp_path) -> None:
    assert main(["bench", "estimation", "--out", str(tmp_path), "--duration", "25"]) == 0
    report = json.loads((tmp_path / "estimation.json").read_text())
    assert len(report["cases"]) == 6 and len(report["robustness"]) == 3
    for case in report["cases"] + report["robustness"]:
        assert [m["turbine"] for m in case["turbines"]] == ["T1", "T2", "T3"]
        for m in case["turbines"]:
            assert m["wind_rms_m_s"] < 0.3
    assert report["step_cost"]["median_us"] > 0.0
    assert "| 9 m/s TI 5 %, greedy | T1 |" in (tmp_path / "estimation.md").read_text()
    assert (tmp_path / "estimation.png").stat().st_size > 10_000
