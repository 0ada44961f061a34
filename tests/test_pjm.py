"""PJM regulation performance score against hand-computed cases and the shipped RegA signal."""

from __future__ import annotations

import numpy as np
import pytest

from windfarm_apc.base.pjm import load_rega_signal, pjm_performance_score, pjm_score_from_series

DT_S = 2.0
PER_10S = 5  # 2 s samples per 10 s value
TEST_40_MIN = 1200  # 2 s samples


def noise_signal(n_samples: int, seed: int = 1) -> np.ndarray:
    """Positive white noise, a new value every 2 s: no correlation between shifts."""
    return 0.5 + 0.3 * np.random.default_rng(seed).standard_normal(n_samples)


def hold_10s(values_10s: np.ndarray) -> np.ndarray:
    """2 s samples holding each 10 s value."""
    return np.repeat(np.asarray(values_10s, dtype=float), PER_10S)


def test_identical_signals_score_one():
    r = noise_signal(TEST_40_MIN)
    score = pjm_performance_score(r, r.copy())
    assert (score.accuracy, score.delay, score.precision, score.composite) == pytest.approx(
        (1.0, 1.0, 1.0, 1.0), abs=1e-12
    )
    assert score.best_shift_s == (0.0,) * score.n_windows


def test_windows_are_consecutive_and_the_last_five_minutes_only_look_ahead():
    score = pjm_performance_score(noise_signal(TEST_40_MIN), noise_signal(TEST_40_MIN, seed=2))
    assert score.n_windows == 7  # 40 min: windows start at 0 ... 30 min, 35-40 min is look-ahead
    assert score.window_start_s == tuple(300.0 * w for w in range(7))
    # one window needs 60 values at 10 s: samples 0, 5, ..., 295 at 2 s
    assert pjm_performance_score(noise_signal(296), noise_signal(296)).n_windows == 1
    message = "too short.*need 60 values at 10 s .* 296 samples at 2 s; got 295"
    with pytest.raises(ValueError, match=message):
        pjm_performance_score(noise_signal(295), noise_signal(295))


@pytest.mark.parametrize("lag_s", [10, 30, 60, 120])
def test_pure_lag_is_found_and_scored_by_the_delay_rule(lag_s):
    lag = lag_s // 2
    full = noise_signal(TEST_40_MIN + lag, seed=lag_s)
    r = full[lag:]
    p = full[:-lag]  # p(t) = r(t - lag)
    score = pjm_performance_score(r, p)
    # at delta = lag the correlation is exactly 1 and Delay = |(lag - 5 min) / 5 min|; every
    # other shift of white noise correlates far below, so delta* = lag in every window
    assert score.best_shift_s == (float(lag_s),) * score.n_windows
    assert score.accuracy == pytest.approx(1.0, abs=1e-12)
    assert score.delay == pytest.approx(abs((lag_s - 300.0) / 300.0), abs=1e-12)
    # precision from its definition, on the unshifted 10 s values of each window
    r10, p10 = r[::PER_10S], p[::PER_10S]
    per_window = []
    for j in range(0, 30 * score.n_windows, 30):
        r_w, p_w = r10[j : j + 30], p10[j : j + 30]
        per_window.append(max(0.0, 1.0 - np.mean(np.abs(p_w - r_w)) / np.mean(np.abs(r_w))))
    expected_precision = np.mean(per_window)
    assert score.precision == pytest.approx(expected_precision, abs=1e-12)
    assert score.composite == pytest.approx((1.0 + score.delay + score.precision) / 3.0)


def balanced_steps(n_windows: int, seed: int = 3) -> np.ndarray:
    """10 s values 1 +- 0.5, 15 of each sign in every window: mean |r| = 1 in every window."""
    rng = np.random.default_rng(seed)
    signs = np.concatenate([rng.permutation(np.repeat([1.0, -1.0], 15)) for _ in range(n_windows)])
    return 1.0 + 0.5 * signs


@pytest.mark.parametrize("offset", [0.1, -0.1, 0.25])
def test_constant_offset_lowers_only_precision(offset):
    r = hold_10s(balanced_steps(8))  # 40 min
    score = pjm_performance_score(r, r + offset)
    assert score.accuracy == pytest.approx(1.0, abs=1e-12)
    assert score.delay == 1.0
    # (1/n) sum |p - r| / mean |r| = |offset| / 1
    assert score.precision == pytest.approx(1.0 - abs(offset), abs=1e-12)
    assert score.composite == pytest.approx((2.0 + 1.0 - abs(offset)) / 3.0, abs=1e-12)


def test_flat_reference_uses_the_slope_rule():
    n = 300  # 10 min at 2 s: one window plus its look-ahead
    r = np.full(n, 0.5)
    drift_per_window = 0.1  # the response drifts up by 0.1 every 5 minutes
    p = 0.5 + drift_per_window * (DT_S * np.arange(n)) / 300.0
    score = pjm_performance_score(r, p)
    # Corr = 1 - |0 - 0.1| at every shift -> delta* = 0
    assert score.best_shift_s == (0.0,)
    assert score.accuracy == pytest.approx(0.9, abs=1e-12)
    assert score.delay == 1.0
    # |p - r| at the 10 s values j = 0..29 is 0.1 * 10 j / 300; mean = 0.1 * 145 / 300
    assert score.precision == pytest.approx(1.0 - (0.1 * 145.0 / 300.0) / 0.5, abs=1e-12)


def test_flat_signals_at_different_levels():
    n = 300
    score = pjm_performance_score(np.full(n, 0.5), np.full(n, 0.4))
    assert score.accuracy == 1.0  # equal slopes (zero)
    assert score.precision == pytest.approx(0.8, abs=1e-12)


def test_base_point_and_capacity_normalise_both_signals():
    s = hold_10s(balanced_steps(8))
    base_w, capacity_w = 20e6, 4e6
    r = base_w + capacity_w * s
    p = base_w + capacity_w * (s + 0.1)
    score = pjm_performance_score(r, p, regulation_capacity=capacity_w, base_point=base_w)
    assert score.precision == pytest.approx(0.9, abs=1e-12)
    # without normalisation mean |r| is dominated by the base point and hides the error
    raw = pjm_performance_score(r, p)
    assert raw.precision == pytest.approx(1.0 - 0.4e6 / 24e6, abs=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"response": np.ones(400)}, "same length"),
        ({"reference": np.r_[np.nan, np.ones(399)]}, "finite"),
        ({"response": np.r_[np.ones(399), np.inf]}, "finite"),
        ({"sample_period_s": 3.0}, "divide"),
        ({"sample_period_s": 0.0}, "sample_period_s"),
        ({"base_point": 1.0}, "base_point needs regulation_capacity"),
        ({"regulation_capacity": -1.0}, "regulation_capacity"),
        ({"regulation_capacity": 1.0, "base_point": np.ones(3)}, "base_point"),
    ],
)
def test_bad_inputs_raise(kwargs, message):
    args = {"reference": noise_signal(600), "response": noise_signal(600, seed=2)} | kwargs
    with pytest.raises(ValueError, match=message):
        pjm_performance_score(**args)


# --- resampling an arbitrary-dt trace ----------------------------------------------------


@pytest.mark.parametrize("method", ["mean", "sample"])
def test_trace_held_on_2s_resamples_to_itself(method):
    r2 = noise_signal(TEST_40_MIN)
    p2 = noise_signal(TEST_40_MIN, seed=5)
    per_2s = 20  # dt 0.1 s
    time_s = 0.1 * np.arange(TEST_40_MIN * per_2s) + 3.0  # any start time
    r, p = np.repeat(r2, per_2s), np.repeat(p2, per_2s)
    score = pjm_score_from_series(time_s, r, p, method=method)
    direct = pjm_performance_score(r2, p2)
    assert score.best_shift_s == direct.best_shift_s
    for field in ("accuracy", "delay", "precision", "composite", "window_precision"):
        assert getattr(score, field) == pytest.approx(getattr(direct, field), abs=1e-12)


def test_fine_trace_of_a_lagged_sine():
    time_s = 0.1 * np.arange(24_000)  # 40 min at 0.1 s
    r = 1.0 + 0.5 * np.sin(2 * np.pi * time_s / 120.0)
    p = 1.0 + 0.5 * np.sin(2 * np.pi * (time_s - 30.0) / 120.0)
    for method in ("mean", "sample"):
        score = pjm_score_from_series(time_s, r, p, method=method)
        # a 120 s sine lagged a quarter period: Corr(0) = 0, Corr(30 s) = 1
        assert score.best_shift_s == (30.0,) * 7
        assert score.accuracy == pytest.approx(1.0, abs=1e-9)
        assert score.delay == pytest.approx(0.9, abs=1e-12)


def test_series_validation():
    t = np.arange(400) * 2.0
    x = noise_signal(400)
    with pytest.raises(ValueError, match="method"):
        pjm_score_from_series(t, x, x, method="nearest")
    with pytest.raises(ValueError, match="strictly increasing"):
        pjm_score_from_series(t[::-1], x, x)
    with pytest.raises(ValueError, match="same length"):
        pjm_score_from_series(t, x, x[:-1])
    with pytest.raises(ValueError, match="coarser"):
        pjm_score_from_series(np.arange(400) * 3.0, x, x)


# --- the shipped RegA signal ------------------------------------------------------------


def test_rega_loader():
    time_s, s = load_rega_signal()
    assert s.size == time_s.size == 14_401
    assert time_s[0] == 16 * 3600.0 and time_s[-1] == 24 * 3600.0
    assert np.all(np.diff(time_s) == 2.0)
    assert s[0] == -1.0 and s.min() >= -1.0 and s.max() <= 1.0
    _, s2 = load_rega_signal("8/2/2017")
    assert s2[0] == pytest.approx(-0.91885458)
    with pytest.raises(ValueError, match="8/1/2017, 8/2/2017"):
        load_rega_signal("8/3/2017")


@pytest.mark.parametrize(("lag_s", "expected_loss"), [(10, 0.02), (30, 0.05), (60, 0.09)])
def test_rega_pure_lag_costs_about_the_published_composite(lag_s, expected_loss):
    """Mean composite loss of a pure lag over every consecutive 40-minute test of both days."""
    lag = lag_s // 2
    start = 30  # 60 s of signal before the first test, so the lagged response exists
    losses = []
    for day in ("8/1/2017", "8/2/2017"):
        _, s = load_rega_signal(day)
        for i0 in range(start, s.size - TEST_40_MIN + 1, TEST_40_MIN):
            r = s[i0 : i0 + TEST_40_MIN]
            p = s[i0 - lag : i0 - lag + TEST_40_MIN]
            losses.append(1.0 - pjm_performance_score(r, p).composite)
    assert len(losses) == 22
    assert np.mean(losses) == pytest.approx(expected_loss, abs=0.03)
    assert min(losses) > 0.0
