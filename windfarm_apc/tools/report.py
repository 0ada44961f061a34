"""The report of a run, from its trace alone: metrics, the study's kind of figures, and the
same traces as a rerun recording.

``write_report(trace_path, out_dir)`` writes

- ``metrics.json``: mean power, RMS tracking error, mean available power, per turbine mean
  power, demand, thrust and saturated fraction (after the warm-up), the trace's completeness
  (``recording.trace_gaps``) and, when the reference is a regulation signal, the PJM
  performance score (``windfarm_apc.base.pjm``);
- ``farm_power.png``: farm power against the reference (and the available power), shaded
  where turbines are saturated (darker where all are), as the study's figure 8;
- ``turbine_power.png``: each turbine's P_gen and P_dem, shaded where it is saturated;
- ``saturation.png``: when each turbine is saturated, as the study's figure 9;
- ``trace.rrd``: every series for rerun's viewer (``rerun trace.rrd``).

A regulation reference is taken from the scenario when it is known (``--scenario``, the
``scenario.yaml`` that ``up`` writes in its run folder, or the scenario the ``summary.json`` of
``simulate`` names); without one it is
detected from the trace (a reference that moves on a quarter of its 2 s steps or more, over at
least ten minutes, by at least 2 % of its magnitude)
and its base point and capacity are estimated as the middle and half the span of its range.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa

from windfarm_apc.base import trace
from windfarm_apc.base.metrics import summarise
from windfarm_apc_services.telemetry.recording import read_run_trace, trace_gaps

__all__ = [
    "PJM_MIN_DURATION_S",
    "PJM_MODES",
    "detect_regulation",
    "plot_farm_power",
    "plot_saturation",
    "plot_turbine_power",
    "pjm_metrics",
    "report_metrics",
    "scenario_for_trace",
    "write_report",
    "write_rrd",
]

PJM_MODES = ("auto", "on", "off")
PJM_SAMPLE_PERIOD_S = 2.0
# One PJM window is 5 minutes plus 5 minutes of look-ahead for the delay search.
PJM_MIN_DURATION_S = 600.0
# Detection without a scenario: the reference moves on at least this share of its 2 s steps.
REGULATION_MOVING_SHARE = 0.25
# ... and spans at least this share of its magnitude (a signal pinned at a limit is flat).
REGULATION_MIN_SPAN = 0.02


def scenario_for_trace(trace_path: Path, scenario: str | None = None):
    """The scenario given by name or path, else the ``scenario.yaml`` beside the trace (``up``
    writes it in its run folder), else the one ``summary.json`` there names (``simulate``), if
    it loads; else None."""
    from windfarm_apc.base.scenario import load_scenario

    if scenario is not None:
        return load_scenario(scenario)
    folder = trace_path if trace_path.is_dir() else trace_path.parent
    if (folder / "scenario.yaml").is_file():
        try:
            return load_scenario(folder / "scenario.yaml")
        except ValueError:
            pass
    summary = folder / "summary.json"
    if summary.is_file():
        try:
            name = json.loads(summary.read_text()).get("scenario")
            return load_scenario(name) if name else None
        except (ValueError, OSError):
            return None
    return None


def _default_warmup_s(trace_path: Path, scenario, time_s: np.ndarray) -> float:
    """The warm-up ``simulate`` used (its summary.json), else the scenario's, shortened as
    ``simulate --duration`` does when the run is shorter than it; else 0."""
    folder = trace_path if trace_path.is_dir() else trace_path.parent
    try:
        summary = json.loads((folder / "summary.json").read_text())
        if isinstance(summary.get("warmup_s"), int | float):
            return float(summary["warmup_s"])
    except (OSError, ValueError):
        pass
    if scenario is None or time_s.size == 0:
        return 0.0
    duration_s = float(time_s[-1] - time_s[0]) + scenario.plant.dt_s
    return float(scenario.warmup_s if scenario.warmup_s < duration_s else duration_s / 2.0)


def detect_regulation(time_s: np.ndarray, reference_w: np.ndarray, scenario=None) -> dict | None:
    """``{"base_point_w", "capacity_w", "source"}`` if the reference is a regulation signal
    (``r = P_base + R s``), else None. From the scenario when given, else estimated."""
    if scenario is not None:
        ref = scenario.reference
        if getattr(ref, "kind", None) == "regulation":
            return {
                "base_point_w": ref.base_point_mw * 1e6,
                "capacity_w": ref.capacity_mw * 1e6,
                "source": "scenario",
                "signal_day": ref.signal_day,
            }
        return None
    t = np.asarray(time_s, dtype=float)
    r = np.asarray(reference_w, dtype=float)
    if t.size < 2 or t[-1] - t[0] < PJM_MIN_DURATION_S:
        return None
    grid = np.arange(t[0], t[-1], PJM_SAMPLE_PERIOD_S)
    sampled = r[np.searchsorted(t, grid + 1e-9, side="right") - 1]
    moving = np.mean(np.abs(np.diff(sampled)) > 1e-9 * max(1.0, float(np.max(np.abs(r)))))
    lo, hi = float(np.min(r)), float(np.max(r))
    if (
        moving < REGULATION_MOVING_SHARE
        or np.unique(sampled).size < 20
        or hi - lo < REGULATION_MIN_SPAN * max(abs(hi), abs(lo))
    ):
        return None
    return {
        "base_point_w": (hi + lo) / 2.0,
        "capacity_w": (hi - lo) / 2.0,
        "source": "estimated from the reference's range",
    }


def pjm_metrics(table: pa.Table, regulation: dict, warmup_s: float = 0.0) -> dict:
    """The PJM score of the farm's power against its reference after the warm-up."""
    from windfarm_apc.base.pjm import pjm_score_from_series

    time_s = trace.farm_series(table, "time_s")
    keep = time_s >= warmup_s
    t = time_s[keep]
    if t.size < 2 or t[-1] - t[0] + (t[1] - t[0]) < PJM_MIN_DURATION_S:
        return {"skipped": f"needs at least {PJM_MIN_DURATION_S:.0f} s after the warm-up"}
    score = pjm_score_from_series(
        t,
        trace.farm_series(table, "reference_w")[keep],
        trace.farm_series(table, "p_gen_w")[keep],
        sample_period_s=PJM_SAMPLE_PERIOD_S,
        method="mean",
        regulation_capacity=regulation["capacity_w"],
        base_point=regulation["base_point_w"],
    )
    return {
        "accuracy": score.accuracy,
        "delay": score.delay,
        "precision": score.precision,
        "composite": score.composite,
        "n_windows": score.n_windows,
        "qualifies": score.composite >= 0.75,
        "best_shift_s": list(score.best_shift_s),
    }


def report_metrics(
    table: pa.Table, *, warmup_s: float = 0.0, regulation: dict | None = None, pjm: str = "auto"
) -> dict:
    """Everything ``metrics.json`` holds (see the module docstring)."""
    if pjm not in PJM_MODES:
        raise ValueError(f"pjm must be one of {PJM_MODES}, got {pjm!r}")
    metrics = summarise(table, warmup_s=warmup_s)
    gaps = trace_gaps(table)
    metrics["trace_check"] = {
        "first_tick": gaps["first_tick"],
        "last_tick": gaps["last_tick"],
        "n_missing_ticks": len(gaps["missing_ticks"]),
        "n_missing_turbine_rows": len(gaps["missing_turbine_rows"]),
        "n_duplicate_rows": len(gaps["duplicate_rows"]),
        "complete": not (
            gaps["missing_ticks"] or gaps["missing_turbine_rows"] or gaps["duplicate_rows"]
        ),
    }
    metrics["regulation"] = regulation
    metrics["pjm"] = None
    if pjm == "on" and regulation is None:
        raise ValueError(
            "pjm 'on' needs a regulation reference: give --scenario, or --base-mw and --capacity-mw"
        )
    if regulation is not None and pjm != "off":
        metrics["pjm"] = pjm_metrics(table, regulation, warmup_s)
    return metrics


# ---------------------------------------------------------------------------- figures


def _spans(time_s: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """(start, width) of each run of True, a sample holding until the next (zero-order hold):
    a turbine saturated for single ticks still shows (fill_between's ``where`` would not)."""
    t = np.asarray(time_s, dtype=float)
    m = np.asarray(mask, dtype=bool)
    if t.size == 0 or not m.any():
        return []
    step = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    ends_t = np.append(t[1:], t[-1] + step)
    edges = np.diff(np.concatenate(([0], m.astype(np.int8), [0])))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(float(t[a]), float(ends_t[b - 1] - t[a])) for a, b in zip(starts, stops)]


def _shade(ax, time_s, mask, *, color="tab:red", alpha=0.15, label=None) -> None:
    spans = _spans(time_s, mask)
    if spans:
        ax.broken_barh(
            spans,
            (0.0, 1.0),
            transform=ax.get_xaxis_transform(),
            color=color,
            alpha=alpha,
            lw=0,
            label=label,
        )


def _saturated_matrix(table: pa.Table, ids: list[str], n_ticks: int) -> np.ndarray:
    rows = []
    for turbine_id in ids:
        sat = trace.turbine_series(table, turbine_id, "saturated")
        sat = (
            np.array([bool(v) if v is not None else False for v in sat])
            if sat.dtype == object
            else sat.astype(bool)
        )
        rows.append(sat if sat.size == n_ticks else np.resize(sat, n_ticks))
    return np.array(rows)


def plot_farm_power(table: pa.Table, path: Path, title: str = "") -> None:
    from windfarm_apc.tools.plotting import plt

    time_s = trace.farm_series(table, "time_s")
    n_sat = trace.farm_series(table, "n_saturated").astype(float)
    n_turbines = len(trace.turbine_ids(table))
    fig, ax = plt.subplots(figsize=(11, 4.5))
    ax.plot(
        time_s,
        trace.farm_series(table, "available_power_w") / 1e6,
        color="0.6",
        lw=0.8,
        label="available",
    )
    ax.plot(
        time_s,
        trace.farm_series(table, "p_gen_w") / 1e6,
        color="tab:blue",
        lw=1.0,
        label="farm power",
    )
    ax.plot(time_s, trace.farm_series(table, "reference_w") / 1e6, "k--", lw=1.0, label="reference")
    _shade(ax, time_s, n_sat > 0, label="some turbines saturated", alpha=0.12)
    if n_turbines:
        _shade(ax, time_s, n_sat >= n_turbines, label="all saturated", alpha=0.25)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("power [MW]")
    ax.set_title(title or "Farm power vs reference")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8, ncol=5)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_turbine_power(table: pa.Table, path: Path) -> None:
    from windfarm_apc.tools.plotting import plt

    ids = trace.turbine_ids(table)
    fig, axes = plt.subplots(
        len(ids), 1, figsize=(11, 2.2 * len(ids) + 0.8), sharex=True, squeeze=False
    )
    for ax, turbine_id in zip(axes[:, 0], ids):
        t = trace.turbine_series(table, turbine_id, "time_s")
        sat = _saturated_matrix(table, [turbine_id], t.size)[0]
        ax.plot(
            t,
            trace.turbine_series(table, turbine_id, "p_dem_w").astype(float) / 1e6,
            color="0.45",
            lw=0.8,
            label="P_dem",
        )
        ax.plot(
            t,
            trace.turbine_series(table, turbine_id, "p_gen_w").astype(float) / 1e6,
            color="tab:blue",
            lw=1.0,
            label="P_gen",
        )
        _shade(ax, t, sat, label="saturated")
        ax.set_ylabel(f"{turbine_id} [MW]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[0, 0].set_title("Power and demand per turbine")
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_saturation(table: pa.Table, path: Path) -> None:
    from windfarm_apc.tools.plotting import plt

    ids = trace.turbine_ids(table)
    time_s = trace.farm_series(table, "time_s")
    sat = _saturated_matrix(table, ids, time_s.size)
    fig, ax = plt.subplots(figsize=(11, 0.7 * len(ids) + 1.4))
    for row in range(len(ids)):
        ax.broken_barh(_spans(time_s, sat[row]), (row + 0.1, 0.8), color=f"C{row}", lw=0)
    ax.set_yticks(
        np.arange(len(ids)) + 0.5, [f"{i} ({100 * s.mean():.0f} %)" for i, s in zip(ids, sat)]
    )
    ax.set_ylim(0, len(ids))
    ax.set_xlim(time_s[0], time_s[-1] if time_s.size > 1 else time_s[0] + 1.0)
    ax.set_xlabel("time [s]")
    ax.set_title("Saturated turbines (share of the run)")
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_rrd(table: pa.Table, path: Path, scenario=None) -> None:
    from windfarm_apc_services.telemetry import viewer

    session = viewer.open_viewer("none", record_path=path)
    layout = {t.id: (t.x_m, t.y_m) for t in scenario.turbines} if scenario is not None else None
    if layout is not None and set(layout) != set(trace.turbine_ids(table)):
        layout = None
    try:
        viewer.log_trace(session.recording, table, layout=layout)
    finally:
        session.close()


def write_report(
    trace_path: str | Path,
    out_dir: str | Path,
    *,
    scenario: str | None = None,
    warmup_s: float | None = None,
    pjm: str = "auto",
    base_mw: float | None = None,
    capacity_mw: float | None = None,
    rrd: bool = True,
) -> dict:
    """Write the report of the trace at ``trace_path`` (a ``.parquet`` file or a run folder,
    finished or not) into ``out_dir``; returns the metrics."""
    trace_path, out_dir = Path(trace_path), Path(out_dir)
    table = read_run_trace(trace_path)
    if table.num_rows == 0:
        raise ValueError(f"{trace_path}: the trace is empty")
    if (base_mw is None) != (capacity_mw is None):
        raise ValueError("give both --base-mw and --capacity-mw, or neither")
    if capacity_mw is not None and not (math.isfinite(capacity_mw) and capacity_mw > 0):
        raise ValueError(f"capacity_mw must be finite and > 0, got {capacity_mw!r}")
    known = scenario_for_trace(trace_path, scenario)
    if warmup_s is None:
        warmup_s = _default_warmup_s(trace_path, known, trace.farm_series(table, "time_s"))
    if base_mw is not None:
        regulation = {
            "base_point_w": base_mw * 1e6,
            "capacity_w": capacity_mw * 1e6,
            "source": "given",
        }
    elif pjm == "off":
        regulation = None
    else:
        regulation = detect_regulation(
            trace.farm_series(table, "time_s"), trace.farm_series(table, "reference_w"), known
        )
    metrics = report_metrics(table, warmup_s=warmup_s, regulation=regulation, pjm=pjm)
    metrics = {"trace": str(trace_path), "scenario": known.name if known else None, **metrics}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=1))
    title = f"{known.name}: farm power vs reference" if known else ""
    plot_farm_power(table, out_dir / "farm_power.png", title)
    plot_turbine_power(table, out_dir / "turbine_power.png")
    plot_saturation(table, out_dir / "saturation.png")
    if rrd:
        write_rrd(table, out_dir / "trace.rrd", known)
    return metrics
