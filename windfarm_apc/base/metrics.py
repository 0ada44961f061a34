"""Statistics of a run, computed from its trace (so every kind of run is scored alike)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from windfarm_apc.base import trace


def summarise(table: pa.Table, scenario=None, warmup_s: float | None = None) -> dict:
    """Mean power, RMS tracking error, thrust and saturation after the warm-up.

    ``warmup_s`` defaults to the scenario's; the statistics use ticks with ``time_s >= warmup_s``.
    """
    if warmup_s is None:
        warmup_s = scenario.warmup_s if scenario is not None else 0.0
    time_s = trace.farm_series(table, "time_s")
    if time_s.size == 0:
        raise ValueError("the trace has no farm rows")
    keep = time_s >= warmup_s
    if not keep.any():
        raise ValueError(f"no tick after the warm-up of {warmup_s} s")
    power_w = trace.farm_series(table, "p_gen_w")[keep]
    reference = trace.farm_series(table, "reference_w")[keep]
    error_w = reference - power_w
    turbines = {}
    for turbine_id in trace.turbine_ids(table):
        t_time = trace.turbine_series(table, turbine_id, "time_s")
        t_keep = t_time >= warmup_s
        turbines[turbine_id] = {
            "mean_power_mw": float(
                np.mean(trace.turbine_series(table, turbine_id, "p_gen_w")[t_keep]) / 1e6
            ),
            "mean_demand_mw": float(
                np.mean(trace.turbine_series(table, turbine_id, "p_dem_w")[t_keep]) / 1e6
            ),
            "mean_thrust_n": float(
                np.mean(trace.turbine_series(table, turbine_id, "thrust_n")[t_keep])
            ),
            "saturated_fraction": float(
                np.mean(trace.turbine_series(table, turbine_id, "saturated")[t_keep].astype(float))
            ),
            "mean_rotor_wind_speed_m_s": float(
                np.mean(trace.turbine_series(table, turbine_id, "rotor_wind_speed_m_s")[t_keep])
            ),
            "mean_available_power_mw": float(
                np.mean(trace.turbine_series(table, turbine_id, "available_power_w")[t_keep]) / 1e6
            ),
        }
    summary = {
        "n_ticks": int(time_s.size),
        "duration_s": float(
            time_s[-1] - time_s[0] + (time_s[1] - time_s[0] if time_s.size > 1 else 0.0)
        ),
        "warmup_s": float(warmup_s),
        "mean_power_mw": float(np.mean(power_w) / 1e6),
        "mean_reference_mw": float(np.mean(reference) / 1e6),
        "rms_error_mw": float(np.sqrt(np.mean(error_w**2)) / 1e6),
        "mean_available_power_mw": float(
            np.mean(trace.farm_series(table, "available_power_w")[keep]) / 1e6
        ),
        "turbines": turbines,
        "estimation": estimation_errors(table, warmup_s),
    }
    if scenario is not None:
        summary = {
            "scenario": scenario.name,
            "alpha": list(scenario.alpha),
            "law": scenario.farm_controller.law,
            "turbulence_intensity": scenario.inflow.turbulence_intensity,
            "seed": scenario.seed,
            **summary,
        }
        # PJM performance score when the reference is a regulation signal
        from windfarm_apc.base.pjm import pjm_summary

        pjm = pjm_summary(table, scenario, warmup_s)
        if pjm is not None:
            summary["pjm"] = pjm
    return summary


def _error_stats(estimate: np.ndarray, truth: np.ndarray) -> dict | None:
    """RMS and mean (bias) of ``estimate - truth`` over the samples that have both."""
    both = np.isfinite(estimate) & np.isfinite(truth)
    if not both.any():
        return None
    error = estimate[both] - truth[both]
    return {
        "rms": float(np.sqrt(np.mean(error**2))),
        "bias": float(np.mean(error)),
        "samples": int(both.sum()),
    }


def estimation_errors(table: pa.Table, warmup_s: float = 0.0) -> dict:
    """How far the controllers' estimates are from the plant's truth after the warm-up: each
    turbine's rotor-effective wind speed [m/s] and available power (as a fraction of the true
    available power: RMS and bias of ``(estimate - truth) / truth``), and the farm's greedy
    power (the farm controller's estimate against the plant's greedy farm power of the tick, as
    a fraction of the latter). None where the trace has no estimate."""
    turbines = {}
    for turbine_id in trace.turbine_ids(table):
        keep = trace.turbine_series(table, turbine_id, "time_s") >= warmup_s

        def column(name: str, turbine_id: str = turbine_id, keep: np.ndarray = keep):
            return trace.turbine_series(table, turbine_id, name).astype(float)[keep]

        true_w = column("available_power_w")
        with np.errstate(divide="ignore", invalid="ignore"):
            relative = np.where(true_w > 0.0, column("available_power_est_w") / true_w, np.nan)
        turbines[turbine_id] = {
            "rotor_wind_speed_m_s": _error_stats(
                column("rotor_wind_speed_est_m_s"), column("rotor_wind_speed_m_s")
            ),
            "available_power_fraction": _error_stats(relative, np.ones_like(relative)),
        }
    keep = trace.farm_series(table, "time_s") >= warmup_s
    greedy_w = trace.farm_series(table, "greedy_farm_power_w").astype(float)[keep]
    estimate_w = trace.farm_series(table, "available_power_est_w").astype(float)[keep]
    with np.errstate(divide="ignore", invalid="ignore"):
        farm = np.where(greedy_w > 0.0, estimate_w / greedy_w, np.nan)
    return {
        "turbines": turbines,
        "farm_greedy_power_fraction": _error_stats(farm, np.ones_like(farm)),
    }
