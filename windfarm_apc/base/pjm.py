"""PJM regulation performance score (docs/grid-code.md) and the shipped RegA signal.

Definition implemented here, exactly:

* reference r and response p are sampled every 2 s (``sample_period_s``); the score uses the
  10 s values, i.e. every 5th sample starting with the first (sampling, not averaging);
* the 10 s series is tiled into consecutive, non-overlapping 5-minute windows of n = 30
  samples starting at the first sample: window w holds r[30 w .. 30 w + 29];
* for each window, 31 shifts delta = 0, 10, ..., 300 s:
  ``Corr(delta)`` = Pearson correlation of the window of r with p[30 w + delta/10 ...] (30
  samples), ``Delay(delta) = |(delta - 5 min) / 5 min|``;
  ``delta* = argmax(Corr + Delay)`` (ties: the smallest shift);
  accuracy = ``Corr(delta*)``, delay score = ``Delay(delta*)``;
* precision of a window = ``1 - (1/n) sum |p - r| / mean(|r|)`` on the unshifted samples of the
  window (mean(|r|) over the same window; a window with r identically 0 scores 1 if p == r
  there, else 0);
* where the window of r or the shifted window of p is flat (zero variance, to 1e-9 of the
  signal scale) the correlation is replaced by ``1 - |slope_r - slope_p|``, slopes being the
  least-squares slopes in signal units per 5-minute window (per 300 s);
* each window's three scores are clipped to [0, 1]; the test's accuracy, delay and precision
  are their means over the scored windows; composite = mean of the three.

The last window: the shift search needs 5 minutes of response after each window, so a window is
scored only if the trace holds its 30 samples plus 30 more; later samples serve as look-ahead
only (a 40-minute test scores 7 windows, its first 35 minutes; at least 10 minutes are needed
for one window). A trailing part shorter than a window is ignored.

For a regulating resource ``r = P_base + R s``: pass ``base_point`` and
``regulation_capacity`` and both signals are scored as ``(x - P_base) / R``.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from importlib import resources

import numpy as np

from windfarm_apc.base import trace as trace_module
from windfarm_apc.base.quantities import MW

SCORE_PERIOD_S = 10.0
WINDOW_SAMPLES = 30  # 5 minutes of 10 s values
WINDOW_S = WINDOW_SAMPLES * SCORE_PERIOD_S
N_SHIFTS = WINDOW_SAMPLES + 1  # 0 ... 5 min in 10 s steps
FLAT_TOLERANCE = 1e-9  # relative to the signal scale
RESAMPLE_METHODS = ("mean", "sample")
REGA_FILE = "pjm_rega_2017-08-01_02_2s.csv"


@dataclass(frozen=True)
class PjmScore:
    """Scores of one test; per-window values are already clipped to [0, 1]."""

    accuracy: float
    delay: float
    precision: float
    composite: float
    n_windows: int
    window_start_s: tuple[float, ...]  # from the first sample
    best_shift_s: tuple[float, ...]  # delta* of each window
    window_accuracy: tuple[float, ...]
    window_delay: tuple[float, ...]
    window_precision: tuple[float, ...]


def pjm_performance_score(
    reference,
    response,
    sample_period_s: float = 2.0,
    regulation_capacity: float | None = None,
    base_point=None,
) -> PjmScore:
    """Score ``response`` against ``reference`` (same length, every ``sample_period_s``)."""
    r = _as_series(reference, "reference")
    p = _as_series(response, "response")
    if r.size != p.size:
        raise ValueError(
            f"reference and response must have the same length, got {r.size} and {p.size}"
        )
    step = _decimation_step(sample_period_s)
    r, p = _normalise(r, p, regulation_capacity, base_point)

    r10 = r[::step]
    p10 = p[::step]
    # a window is scored only with its 30 values plus 30 of look-ahead for the shifts
    n_windows = max(0, (p10.size - WINDOW_SAMPLES) // WINDOW_SAMPLES)
    if n_windows < 1:
        need = (2 * WINDOW_SAMPLES - 1) * step + 1
        raise ValueError(
            f"reference is too short for one scored window: need {2 * WINDOW_SAMPLES} values "
            f"at {SCORE_PERIOD_S:g} s (5 min window + 5 min of response for the shifts), i.e. "
            f"{need} samples at {sample_period_s:g} s; got {r.size}"
        )

    scale = max(1.0, float(np.max(np.abs(r))), float(np.max(np.abs(p))))
    flat_std = FLAT_TOLERANCE * scale
    shifts = np.arange(N_SHIFTS)
    delay_of_shift = np.abs((shifts * SCORE_PERIOD_S - WINDOW_S) / WINDOW_S)
    # every 30-sample segment of p, by start index
    p_segments = np.lib.stride_tricks.sliding_window_view(p10, WINDOW_SAMPLES)

    starts, best, acc, dly, prec = [], [], [], [], []
    for w in range(n_windows):
        j0 = w * WINDOW_SAMPLES
        r_win = r10[j0 : j0 + WINDOW_SAMPLES]
        p_shifted = p_segments[j0 : j0 + N_SHIFTS]  # (31, 30)
        corr = _correlations(r_win, p_shifted, flat_std)
        k = int(np.argmax(corr + delay_of_shift))
        starts.append(j0 * SCORE_PERIOD_S)
        best.append(k * SCORE_PERIOD_S)
        acc.append(_clip01(corr[k]))
        dly.append(_clip01(delay_of_shift[k]))
        prec.append(_clip01(_precision(r_win, p10[j0 : j0 + WINDOW_SAMPLES])))

    accuracy = float(np.mean(acc))
    delay = float(np.mean(dly))
    precision = float(np.mean(prec))
    return PjmScore(
        accuracy=accuracy,
        delay=delay,
        precision=precision,
        composite=(accuracy + delay + precision) / 3.0,
        n_windows=n_windows,
        window_start_s=tuple(starts),
        best_shift_s=tuple(best),
        window_accuracy=tuple(acc),
        window_delay=tuple(dly),
        window_precision=tuple(prec),
    )


def pjm_score_from_series(
    time_s,
    reference,
    response,
    sample_period_s: float = 2.0,
    method: str = "mean",
    regulation_capacity: float | None = None,
    base_point=None,
) -> PjmScore:
    """Resample an arbitrary-dt trace onto the ``sample_period_s`` grid, then score it.

    The grid starts at ``time_s[0]``. ``method="mean"``: grid value k is the arithmetic mean
    of the samples with ``time_s`` in [t0 + k T, t0 + (k + 1) T) (what a 2 s averaging meter
    reports); only complete intervals are kept, the trace being taken to cover up to
    ``time_s[-1]`` plus its last step; an empty interval (trace coarser than T) raises.
    ``method="sample"``: grid value k is the last sample at or before t0 + k T (zero-order
    hold, what a 2 s telemetry poll sees). A trace already on the T grid is unchanged by both.
    """
    t = _as_series(time_s, "time_s")
    r = _as_series(reference, "reference")
    p = _as_series(response, "response")
    if not (t.size == r.size == p.size):
        raise ValueError(
            f"time_s, reference and response must have the same length, got "
            f"{t.size}, {r.size} and {p.size}"
        )
    if t.size < 2 or np.any(np.diff(t) <= 0.0):
        raise ValueError("time_s must be strictly increasing with at least 2 samples")
    period = float(sample_period_s)
    _decimation_step(period)
    if method not in RESAMPLE_METHODS:
        raise ValueError(f"method must be one of {', '.join(RESAMPLE_METHODS)}; got {method!r}")
    r, p = _normalise(r, p, regulation_capacity, base_point)

    # float-safe bin index: a sample exactly on a grid point belongs to the bin it opens
    position = (t - t[0]) / period + 1e-9
    if method == "mean":
        n_bins = int(math.floor((t[-1] - t[0] + (t[-1] - t[-2])) / period + 1e-9))
        index = np.floor(position).astype(np.int64)
        keep = index < n_bins
        counts = np.bincount(index[keep], minlength=n_bins)
        if n_bins == 0 or np.any(counts == 0):
            raise ValueError(
                f"trace is coarser than the {period:g} s grid: some intervals hold no sample"
            )
        r_grid = np.bincount(index[keep], weights=r[keep], minlength=n_bins) / counts
        p_grid = np.bincount(index[keep], weights=p[keep], minlength=n_bins) / counts
    else:
        n_grid = int(math.floor((t[-1] - t[0]) / period + 1e-9)) + 1
        grid = t[0] + period * np.arange(n_grid)
        index = np.searchsorted(t, grid + 1e-9 * period, side="right") - 1
        r_grid = r[index]
        p_grid = p[index]
    return pjm_performance_score(r_grid, p_grid, sample_period_s=period)


def load_rega_signal(day: str = "8/1/2017") -> tuple[np.ndarray, np.ndarray]:
    """The shipped PJM RegA signal of one day: (time of day in s, normalised signal in [-1, 1]).

    2 s samples from 16:00:00 (57,600 s) to 24:00:00 (86,400 s; the file's last row reads
    0:00:00), 14,401 samples.
    """
    path = resources.files("windfarm_apc") / "data" / "signals" / REGA_FILE
    with path.open("r", newline="") as f:
        rows = list(csv.reader(f))
    header = [h.strip() for h in rows[0]]
    days = header[1:]
    if day not in days:
        raise ValueError(f"day must be one of {', '.join(days)}; got {day!r}")
    col = header.index(day)
    time_s = []
    signal = []
    for row in rows[1:]:
        if not row or not row[0].strip():
            continue
        h, m, s = (int(x) for x in row[0].strip().split(":"))
        time_s.append(3600.0 * h + 60.0 * m + s)
        signal.append(float(row[col]))
    t = np.asarray(time_s)
    # the day rolls over at the last row (0:00:00): keep the time increasing
    t = t + 86_400.0 * np.concatenate(([0], np.cumsum(np.diff(t) < 0)))
    return t, np.asarray(signal)


def _as_series(x, name: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 1-D sequence of numbers") from exc
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return a


def _decimation_step(sample_period_s: float) -> int:
    if not _is_finite_number(sample_period_s) or sample_period_s <= 0:
        raise ValueError(f"sample_period_s must be a finite number > 0, got {sample_period_s!r}")
    ratio = SCORE_PERIOD_S / sample_period_s
    step = round(ratio)
    if step < 1 or abs(ratio - step) > 1e-9 * ratio:
        raise ValueError(
            f"sample_period_s must divide the {SCORE_PERIOD_S:g} s scoring period, "
            f"got {sample_period_s!r}"
        )
    return int(step)


def _normalise(r, p, regulation_capacity, base_point):
    if regulation_capacity is None:
        if base_point is not None:
            raise ValueError("base_point needs regulation_capacity (scores use (x - P_base) / R)")
        return r, p
    if not _is_finite_number(regulation_capacity) or regulation_capacity <= 0:
        raise ValueError(
            f"regulation_capacity must be a finite number > 0, got {regulation_capacity!r}"
        )
    base = 0.0 if base_point is None else np.asarray(base_point, dtype=float)
    if np.ndim(base) not in (0, 1) or (np.ndim(base) == 1 and np.size(base) != r.size):
        raise ValueError("base_point must be a number or a series as long as the reference")
    if not np.all(np.isfinite(base)):
        raise ValueError("base_point must be finite")
    return (r - base) / regulation_capacity, (p - base) / regulation_capacity


def _correlations(r_win: np.ndarray, p_shifted: np.ndarray, flat_std: float) -> np.ndarray:
    """Corr(delta) for every shift (rows of ``p_shifted``), with the flat-signal rule."""
    rc = r_win - r_win.mean()
    pc = p_shifted - p_shifted.mean(axis=1, keepdims=True)
    r_std = math.sqrt(float(np.mean(rc**2)))
    p_std = np.sqrt(np.mean(pc**2, axis=1))
    flat = (p_std <= flat_std) | (r_std <= flat_std)
    corr = np.empty(p_shifted.shape[0])
    ok = ~flat
    if np.any(ok):
        corr[ok] = (pc[ok] @ rc) / (WINDOW_SAMPLES * r_std * p_std[ok])
    if np.any(flat):
        # least-squares slope, in signal units per 5-minute window (per 300 s)
        j = np.arange(WINDOW_SAMPLES) - (WINDOW_SAMPLES - 1) / 2.0
        per_window = WINDOW_SAMPLES / float(j @ j)
        slope_r = float(j @ rc) * per_window
        slope_p = (pc[flat] @ j) * per_window
        corr[flat] = 1.0 - np.abs(slope_r - slope_p)
    return corr


def _precision(r_win: np.ndarray, p_win: np.ndarray) -> float:
    mean_abs_r = float(np.mean(np.abs(r_win)))
    mean_abs_error = float(np.mean(np.abs(p_win - r_win)))
    if mean_abs_r == 0.0:
        return 1.0 if mean_abs_error == 0.0 else 0.0
    return 1.0 - mean_abs_error / mean_abs_r


def _is_finite_number(x: object) -> bool:
    if isinstance(x, bool) or not isinstance(x, int | float | np.integer | np.floating):
        return False
    return math.isfinite(float(x))


def _clip01(x: float) -> float:
    return float(min(max(float(x), 0.0), 1.0))


# ---------------------------------------------------------------------------- a run's score


def score_trace(
    table,
    *,
    signal_column: str = "reference_w",
    response_column: str = "p_gen_w",
    base_point_w: float | None = None,
    capacity_w: float | None = None,
    warmup_s: float = 0.0,
    sample_period_s: float = 2.0,
    method: str = "mean",
) -> PjmScore:
    """PJM score of the farm rows of ``table`` with ``time_s >= warmup_s``."""
    for name in (signal_column, response_column):
        if name not in table.column_names:
            raise ValueError(f"column {name!r} is not in the trace; it has {table.column_names}")
    if (base_point_w is None) != (capacity_w is None):
        raise ValueError("base point and capacity go together: give both or neither")
    if not (math.isfinite(warmup_s) and warmup_s >= 0.0):
        raise ValueError(f"warmup_s must be finite and >= 0, got {warmup_s!r}")
    time_s = np.asarray(trace_module.farm_series(table, "time_s"), dtype=float)
    signal = np.asarray(trace_module.farm_series(table, signal_column), dtype=float)
    response = np.asarray(trace_module.farm_series(table, response_column), dtype=float)
    if time_s.size == 0:
        raise ValueError("the trace has no farm rows")
    keep = time_s >= warmup_s - 1e-9
    if np.count_nonzero(keep) < 2:
        raise ValueError(f"the trace has fewer than 2 farm rows after warmup_s = {warmup_s:g} s")
    for name, values in ((signal_column, signal), (response_column, response)):
        if not np.all(np.isfinite(values[keep])):
            raise ValueError(f"column {name!r} has missing or non-finite values on farm rows")
    return pjm_score_from_series(
        time_s[keep],
        signal[keep],
        response[keep],
        sample_period_s=sample_period_s,
        method=method,
        regulation_capacity=capacity_w,
        base_point=base_point_w,
    )


def regulation_of(scenario) -> tuple[float, float] | None:
    """``(P_base, R)`` in W of a scenario whose reference is a regulation signal, else None."""
    reference = scenario.reference
    if getattr(reference, "kind", None) != "regulation":
        return None
    return reference.base_point_mw * MW, reference.capacity_mw * MW


def score_dict(score: PjmScore, base_point_w: float | None, capacity_w: float | None) -> dict:
    return {
        "accuracy": score.accuracy,
        "delay": score.delay,
        "precision": score.precision,
        "composite": score.composite,
        "qualifies": score.composite >= 0.75,
        "n_windows": score.n_windows,
        "base_point_mw": None if base_point_w is None else base_point_w / MW,
        "capacity_mw": None if capacity_w is None else capacity_w / MW,
        "best_shift_s": list(score.best_shift_s),
        "window_composite": [
            (a + d + p) / 3.0
            for a, d, p in zip(score.window_accuracy, score.window_delay, score.window_precision)
        ],
    }


def pjm_summary(table, scenario, warmup_s: float | None = None) -> dict | None:
    """The ``pjm`` entry of a run's summary: the score of the reference against the farm's
    power after the warm-up, when the scenario's reference is a regulation signal (else None,
    or when the run is too short to score one window)."""
    regulation = regulation_of(scenario)
    if regulation is None:
        return None
    base_point_w, capacity_w = regulation
    try:
        score = score_trace(
            table,
            base_point_w=base_point_w,
            capacity_w=capacity_w,
            warmup_s=scenario.warmup_s if warmup_s is None else warmup_s,
        )
    except ValueError as error:
        return {
            "error": str(error),
            "base_point_mw": base_point_w / MW,
            "capacity_mw": capacity_w / MW,
        }
    return score_dict(score, base_point_w, capacity_w)
