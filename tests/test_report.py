"""``windfarm-apc report``: metrics from the trace alone, PJM score when the reference is a
regulation signal (from the scenario or detected), the figures, and the .rrd."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from windfarm_apc.base import trace
from windfarm_apc.tools import report
from windfarm_apc_services.telemetry import recording
from windfarm_apc_services.telemetry.recording import ChunkedTraceWriter

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _parser() -> argparse.ArgumentParser:
    from windfarm_apc.tools.commands import report as command

    parser = argparse.ArgumentParser(prog="windfarm-apc")
    command.register(parser.add_subparsers(dest="command"))
    return parser


def run_command(*argv: str) -> int:
    args = _parser().parse_args(["report", *argv])
    return args.func(args)


@pytest.fixture(scope="module")
def simulated_run(tmp_path_factory) -> tuple[Path, object]:
    """A short case-2 run written as ``simulate`` writes it (trace + summary.json)."""
    from windfarm_apc.base.scenario import load_scenario
    from windfarm_apc.tools.simulator import run_in_process

    out = tmp_path_factory.mktemp("run")
    scenario = load_scenario("paper-case2-ti5").with_overrides(duration_s=60.0)
    writer = ChunkedTraceWriter(out)
    result = run_in_process(scenario, recorder=writer)
    writer.finish()
    (out / "summary.json").write_text(json.dumps(result.summary))
    return out, scenario


def test_report_of_a_run_folder(simulated_run, tmp_path) -> None:
    run_dir, scenario = simulated_run
    assert run_command(str(run_dir), "--out", str(tmp_path)) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    table = recording.read_run_trace(run_dir)
    warmup = scenario.warmup_s  # from summary.json's scenario
    assert metrics["scenario"] == scenario.name and metrics["warmup_s"] == warmup
    time_s = trace.farm_series(table, "time_s")
    keep = time_s >= warmup
    power = trace.farm_series(table, "p_gen_w")[keep]
    error = trace.farm_series(table, "reference_w")[keep] - power
    assert metrics["mean_power_mw"] == pytest.approx(power.mean() / 1e6, rel=1e-12)
    assert metrics["rms_error_mw"] == pytest.approx(np.sqrt(np.mean(error**2)) / 1e6, rel=1e-12)
    for turbine_id in scenario.turbine_ids:
        sat = trace.turbine_series(table, turbine_id, "saturated")[keep].astype(float)
        thrust = trace.turbine_series(table, turbine_id, "thrust_n")[keep]
        got = metrics["turbines"][turbine_id]
        assert got["saturated_fraction"] == pytest.approx(sat.mean(), abs=1e-12)
        assert got["mean_thrust_n"] == pytest.approx(thrust.mean(), rel=1e-12)
    assert metrics["trace_check"]["complete"] is True
    assert metrics["regulation"] is None and metrics["pjm"] is None  # constant 10 MW
    for name in ("farm_power.png", "turbine_power.png", "saturation.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 10_000, name

    # the .rrd carries the same ticks, and the map (layout from the scenario)
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(tmp_path / "trace.rrd").stream().collect().stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/farm/power_mw"] == scenario.n_ticks
    assert rows["/map/turbines"] == scenario.n_ticks
    assert rows["/turbines/T2/thrust_kn"] == scenario.n_ticks


def test_report_of_a_crashed_run_reads_its_parts(simulated_run, tmp_path) -> None:
    run_dir, scenario = simulated_run
    crashed = tmp_path / "crashed"
    writer = ChunkedTraceWriter(crashed, flush_interval_s=0.0)
    by_tick: dict[int, list[tuple]] = {}
    for row in recording.read_run_trace(run_dir).to_pylist():
        by_tick.setdefault(row["tick"], []).append(tuple(row[c] for c in trace.COLUMNS))
    for tick in range(100):
        writer.add_tick(by_tick[tick])
    # no finish(): only trace.parts/ is there, as after a SIGKILL
    metrics = report.write_report(crashed, tmp_path / "out", warmup_s=0.0, rrd=False)
    assert metrics["n_ticks"] == 100 and metrics["trace_check"]["complete"]


def _regulation_trace(lag_s: float, duration_s: float = 720.0, dt_s: float = 0.1):
    """One turbine following a PJM RegA reference with a pure lag (a synthetic trace)."""
    from windfarm_apc.base.pjm import load_rega_signal

    _, signal = load_rega_signal("8/1/2017")
    signal = signal[11_000:]  # an active stretch (the day starts pinned at -1)
    base_w, capacity_w = 8e6, 2e6
    n = int(round(duration_s / dt_s))
    time_s = np.arange(n) * dt_s

    def reference_at(t):
        return base_w + capacity_w * signal[np.clip((t // 2.0).astype(int), 0, None)]

    reference = reference_at(time_s)
    response = reference_at(np.maximum(time_s - lag_s, 0.0))
    rows = trace.TraceBuffer()
    for k in range(n):
        rows.append(
            trace.turbine_row(
                k,
                time_s[k],
                "T1",
                p_dem_w=reference[k],
                p_gen_w=response[k],
                saturated=False,
                mode="tracking",
                pitch_deg=1.0,
                rotor_speed_rad_s=0.9,
                rotor_wind_speed_m_s=10.0,
                generator_torque_n_m=1e7,
                thrust_n=8e5,
                available_power_w=1e7,
            )
        )
        rows.append(
            trace.farm_row(
                k,
                time_s[k],
                reference_w=reference[k],
                total_p_dem_w=reference[k],
                total_p_gen_w=response[k],
                total_available_power_w=1e7,
                total_thrust_n=8e5,
                error_w=reference[k] - response[k],
                integrator_w=0.0,
                n_saturated=0,
            )
        )
    return rows.table(), base_w, capacity_w


def test_pjm_score_of_a_detected_regulation_reference(tmp_path) -> None:
    table, base_w, capacity_w = _regulation_trace(lag_s=10.0)
    trace.write_trace(table, tmp_path / "trace.parquet")
    metrics = report.write_report(tmp_path / "trace.parquet", tmp_path / "out", rrd=False)
    regulation = metrics["regulation"]
    assert regulation["source"].startswith("estimated")
    lo = trace.farm_series(table, "reference_w").min()
    hi = trace.farm_series(table, "reference_w").max()
    assert regulation["capacity_w"] == pytest.approx((hi - lo) / 2)
    assert abs(regulation["base_point_w"] - base_w) < capacity_w
    pjm = metrics["pjm"]
    assert pjm["n_windows"] == 1
    shift = pjm["best_shift_s"][0]
    assert shift in (0.0, 10.0) and pjm["delay"] == pytest.approx(1.0 - shift / 300.0)
    # a 10 s lag on RegA costs about 0.02 of composite score (docs/grid-code.md)
    assert 0.95 < pjm["composite"] < 0.995 and pjm["qualifies"]
    assert pjm["precision"] < 1.0 and pjm["accuracy"] < 1.0
    # given the true base and capacity, the score is that of the direct computation
    from windfarm_apc.base.pjm import pjm_score_from_series

    given = report.write_report(
        tmp_path / "trace.parquet",
        tmp_path / "out2",
        rrd=False,
        base_mw=base_w / 1e6,
        capacity_mw=capacity_w / 1e6,
    )
    direct = pjm_score_from_series(
        trace.farm_series(table, "time_s"),
        trace.farm_series(table, "reference_w"),
        trace.farm_series(table, "p_gen_w"),
        regulation_capacity=capacity_w,
        base_point=base_w,
    )
    assert given["pjm"]["composite"] == pytest.approx(direct.composite, abs=1e-12)
    assert given["regulation"]["source"] == "given"
    off = report.write_report(tmp_path / "trace.parquet", tmp_path / "out3", rrd=False, pjm="off")
    assert off["pjm"] is None


def test_constant_flat_or_short_references_are_not_scored(simulated_run, tmp_path) -> None:
    run_dir, _ = simulated_run
    from windfarm_apc.base.pjm import load_rega_signal

    _, signal = load_rega_signal("8/1/2017")
    t = np.arange(7200) * 0.1
    pinned = 8e6 + 2e6 * signal[(t // 2).astype(int)]  # 12 min pinned near -1: flat
    assert np.ptp(pinned) < 0.01 * 6e6 and np.unique(pinned).size > 20
    assert report.detect_regulation(t, pinned) is None
    table, _, _ = _regulation_trace(lag_s=0.0, duration_s=300.0)
    assert (
        report.detect_regulation(
            trace.farm_series(table, "time_s"), trace.farm_series(table, "reference_w")
        )
        is None
    )  # < 10 min
    with pytest.raises(ValueError, match="regulation"):
        report.write_report(run_dir, tmp_path, pjm="on", rrd=False)
    with pytest.raises(ValueError, match="both"):
        report.write_report(run_dir, tmp_path, base_mw=5.0, rrd=False)
    with pytest.raises(ValueError, match="no trace"):
        report.write_report(tmp_path / "missing", tmp_path, rrd=False)


def test_spans_keep_single_tick_saturation() -> None:
    t = np.arange(6) * 0.1
    spans = report._spans(t, np.array([1, 0, 1, 1, 0, 1], dtype=bool))
    assert [(round(a, 9), round(w, 9)) for a, w in spans] == [(0.0, 0.1), (0.2, 0.2), (0.5, 0.1)]
    assert report._spans(t, np.zeros(6, dtype=bool)) == []
