"""``windfarm-apc score`` and the ``pjm`` summary: the PJM score of a trace's farm rows."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from windfarm_apc.base import pjm, trace
from windfarm_apc.base.quantities import MW
from windfarm_apc.base.scenario import load_scenario
from windfarm_apc.tools.commands import score

DT_S = 0.1
BASE_W, CAPACITY_W = 7 * MW, 2 * MW
WARMUP_S = 300.0
TEST_S = 2400.0  # 40 minutes: 7 scored windows


def random_signs(n_values: int, seed: int = 3) -> np.ndarray:
    """A 10 s signal of +-0.5: |s| is 0.5 everywhere, and shifts of it do not correlate."""
    return np.where(np.random.default_rng(seed).random(n_values) < 0.5, -0.5, 0.5)


def farm_trace(reference_w: np.ndarray, power_w: np.ndarray) -> trace.pa.Table:
    rows = trace.TraceBuffer()
    for tick, (r, p) in enumerate(zip(reference_w, power_w)):
        rows.append(
            trace.farm_row(
                tick,
                tick * DT_S,
                reference_w=float(r),
                total_p_dem_w=float(r),
                total_p_gen_w=float(p),
                total_available_power_w=10 * MW,
                total_thrust_n=0.0,
                error_w=float(r - p),
                integrator_w=0.0,
                n_saturated=0,
            )
        )
    return rows.table()


def regulation_trace(offset_w: float = 0.0, lag_s: float = 0.0) -> trace.pa.Table:
    """Warm-up (response 0, must not count), then 40 minutes of r = P_base + R s."""
    per_10s = int(round(10.0 / DT_S))
    s10 = random_signs(int((WARMUP_S + TEST_S) / 10.0) + 1)
    s = np.repeat(s10, per_10s)[: int((WARMUP_S + TEST_S) / DT_S)]
    reference = BASE_W + CAPACITY_W * s
    lag = int(round(lag_s / DT_S))
    power = (
        np.concatenate((np.full(lag, reference[0]), reference[: reference.size - lag])) + offset_w
    )
    power[: int(WARMUP_S / DT_S)] = 0.0
    return farm_trace(reference, power)


def test_identical_response_scores_one():
    result = pjm.score_trace(
        regulation_trace(), base_point_w=BASE_W, capacity_w=CAPACITY_W, warmup_s=WARMUP_S
    )
    assert result.n_windows == 7
    assert (result.accuracy, result.delay, result.precision) == pytest.approx(
        (1.0, 1.0, 1.0), abs=1e-12
    )


def test_a_constant_offset_lowers_only_precision_by_hand():
    # normalised: p = s + 0.1 with |s| = 0.5: precision = 1 - 0.1 / 0.5 = 0.8 in every window
    result = pjm.score_trace(
        regulation_trace(offset_w=0.1 * CAPACITY_W),
        base_point_w=BASE_W,
        capacity_w=CAPACITY_W,
        warmup_s=WARMUP_S,
    )
    assert result.accuracy == pytest.approx(1.0, abs=1e-12)
    assert result.delay == pytest.approx(1.0, abs=1e-12)
    assert result.precision == pytest.approx(0.8, abs=1e-9)
    assert result.composite == pytest.approx(2.8 / 3.0, abs=1e-9)


def test_a_pure_lag_of_30_s_gives_delay_score_0_9():
    # delta* = 30 s: Delay = |30 - 300| / 300 = 0.9; correlation 1 at that shift
    result = pjm.score_trace(
        regulation_trace(lag_s=30.0), base_point_w=BASE_W, capacity_w=CAPACITY_W, warmup_s=WARMUP_S
    )
    assert result.best_shift_s == (30.0,) * 7
    assert result.delay == pytest.approx(0.9, abs=1e-12)
    assert result.accuracy == pytest.approx(1.0, abs=1e-12)


def test_the_warm_up_is_left_out_and_normalisation_matters():
    table = regulation_trace()
    with_warmup = pjm.score_trace(table, base_point_w=BASE_W, capacity_w=CAPACITY_W, warmup_s=0.0)
    # the zero response of the warm-up counts then: one more window, whose precision is 0
    # (normalised p = -3.5 against |s| = 0.5), so precision = 7/8 over 8 windows
    assert with_warmup.n_windows == 8
    assert with_warmup.window_precision[0] == 0.0
    assert with_warmup.precision == pytest.approx(7 / 8, abs=1e-12)
    # unnormalised, |r| ~ 7 MW: the same offset costs far less precision than normalised
    offset = regulation_trace(offset_w=0.1 * CAPACITY_W)
    raw = pjm.score_trace(offset, warmup_s=WARMUP_S)
    assert raw.precision > 0.95


def test_score_refuses_what_it_cannot_score():
    table = regulation_trace()
    with pytest.raises(ValueError, match="column 'power' is not in the trace"):
        pjm.score_trace(table, response_column="power")
    with pytest.raises(ValueError, match="give both or neither"):
        pjm.score_trace(table, base_point_w=BASE_W)
    with pytest.raises(ValueError, match="too short"):
        pjm.score_trace(table, warmup_s=WARMUP_S + TEST_S - 300.0)


def test_score_command_prints_and_writes_json(tmp_path, capsys):
    path = tmp_path / "trace.parquet"
    trace.write_trace(regulation_trace(offset_w=0.1 * CAPACITY_W), path)
    parser = argparse.ArgumentParser()
    score.register(parser.add_subparsers())
    args = parser.parse_args(
        [
            "score",
            str(path),
            "--base-mw",
            "7",
            "--capacity-mw",
            "2",
            "--warmup",
            str(WARMUP_S),
            "--json",
            str(tmp_path / "score.json"),
        ]
    )
    assert args.func(args) == 0
    assert "composite 0.933" in capsys.readouterr().out
    written = json.loads((tmp_path / "score.json").read_text())
    assert written["precision"] == pytest.approx(0.8, abs=1e-9)
    assert (written["base_point_mw"], written["capacity_mw"], written["n_windows"]) == (7.0, 2.0, 7)


def test_pjm_summary_only_for_regulation_scenarios():
    table = regulation_trace()
    assert pjm.pjm_summary(table, load_scenario("paper-case1-ti5")) is None
    scenario = load_scenario("pjm-rega")
    assert pjm.regulation_of(scenario) == (7 * MW, 2 * MW)
    summary = pjm.pjm_summary(table, scenario, warmup_s=WARMUP_S)
    assert summary["composite"] == pytest.approx(1.0)
    assert set(summary) >= {"accuracy", "delay", "precision", "composite"}
