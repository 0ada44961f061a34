"""``windfarm-apc bench scale`` at two small sizes for a few seconds each: the real ``up`` with
its router, plant, agents, farm controller and telemetry; the report has every figure per size,
the markdown table a row per size and the figure is drawn. No timed assertion: only that the
figures are there and make sense (counts, kinds)."""

from __future__ import annotations

import json

import pytest

from windfarm_apc.tools.cli import main


@pytest.mark.timeout(300)
def test_bench_scale_writes_its_report(tmp_path, no_leftover_children) -> None:
    out = tmp_path / "scale"
    assert main(["bench", "scale", "--out", str(out), "--sizes", "2,3", "--wall-s", "3"]) == 0
    report = json.loads((out / "scale.json").read_text())
    assert report["machine"]["uptime_at_start"]
    assert report["wall_s"] == 3.0
    assert [r["n"] for r in report["sizes"]] == [2, 3]
    for r in report["sizes"]:
        n = r["n"]
        assert r["exit_code"] == 0
        assert r["startup"]["not_ready"] == []
        assert 0 < r["startup"]["first_agent_ready_s"] <= r["startup"]["all_ready_s"]
        assert r["ticks"] > 0 and r["deadline_misses"] is not None
        assert 0.0 <= r["deadline_miss_fraction"] <= 1.0
        assert r["loop_latency_ms"]["count"] > 0
        assert {"plant", "agent", "farm_controller", "telemetry", "up"} <= set(r["cpu_ms_per_tick"])
        assert r["cpu_ms_per_tick"]["agent"]["processes"] == n
        assert r["cpu_ms_per_tick_total"] > 0.0
        assert r["rss_mb"]["agent"]["max"] > 10.0
        # each tick: a demand per agent, the statuses at the farm controller; once per flow
        # step the winds at each agent and the samples at the plant
        assert r["messages_received_per_tick"] >= 2 * n
        # per agent per tick: status out, demand in, its samples out once per meter period
        # and its winds in once per flow step (the default scenario's: 2 + 1/2 + 1/10)
        assert 1.5 <= r["messages_per_agent_per_tick"] <= 2.7
        assert r["tracking"]["rms_error_mw"] >= 0.0
        assert r["uptime_before"] and r["load_before"]
    md = (out / "scale.md").read_text()
    assert "| 2 (row:2) |" in md and "| 3 (row:3) |" in md
    assert [r["layout"] for r in report["sizes"]] == ["row:2", "row:3"]
    assert (out / "scale.png").stat().st_size > 10_000


def test_bench_scale_rejects_bad_sizes(tmp_path, capsys) -> None:
    for sizes in ("0,3", "three", ""):
        with pytest.raises(SystemExit):
            main(["bench", "scale", "--out", str(tmp_path), "--sizes", sizes])
        assert "--sizes must be" in capsys.readouterr().err


def test_each_size_runs_the_squarest_grid_or_a_row() -> None:
    from windfarm_apc.tools.bench.scale import layout_for

    assert [layout_for(n) for n in (3, 10, 30, 100, 7)] == [
        "row:3",
        "grid:2x5",
        "grid:5x6",
        "grid:10x10",
        "row:7",
    ]
    assert layout_for(100, "row") == "row:100"
    with pytest.raises(ValueError, match="grid, row"):
        layout_for(4, "hex")
