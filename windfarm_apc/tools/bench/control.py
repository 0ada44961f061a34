"""``windfarm-apc bench control``: the farm's control laws beside peer laws, same runs.

Every law runs in process (``windfarm_apc.tools.simulator.run_in_process``) on the same scenarios
and seeds (turbulence series), at the same turbulence intensity:

* ``closed_loop``: the study's literal law (Gonzalez Silva et al., TORQUE 2022);
* ``closed_loop_aw``: the farm's default law (water-filled feed-forward, anti-windup);
* ``open_loop``: ``P_dem_i = alpha_i r`` (the study's case 0);
* ``plant_pi``: an IEC 61400-27-1-style plant PI (``services/farm_controller/laws/plant_pi.py``);
* ``hycon``: NREL hycon 0.8's ``WindFarmPowerTrackingController`` through its own code
  (``services/farm_controller/laws/hycon.py``);
* any other law by its name (``--laws closed_loop_aw,my_p_law``): an installed entry point of
  the group ``windfarm_apc.farm_laws`` or ``module:Class`` (docs/writing-a-farm-law.md).

A law named ``LAW@available`` runs with shares that follow each turbine's available power
(``farm_controller.alpha_mode: available``, the default of ``windfarm-apc up``) instead of the
scenario's fixed alpha; ``closed_loop_aw@available`` is in the default list: the default law as
an operator runs it.

Every law, built-in or not, is built the same way (``windfarm_apc_services.farm_controller.core
.FarmController`` with ``law=NAME``; the names and the default list are
``windfarm_apc.base.farm_laws``'s).

Scenarios: ``setpoint-steps`` (case-3 alpha) and ``setpoint-steps-equal`` (equal alpha), steps
9 -> 6 -> 8 -> 4 -> 7.5 -> 5 -> 9 MW every 150 s; ``startup`` (constant 9 MW from tick 0);
``pjm-rega`` (PJM RegA regulation test); ``paper-case3-ti5-9mw`` (the study's Table 3 case 3
with the reference set to 9 MW).

Metrics of one run (``run_metrics``; ``DEFINITIONS`` below is written into control.json):
steady RMS error, the worst power above the reference (the limit in force) after the first
15 s following each change and over the whole run, settling times per step, start-up settling
and overshoot, the PJM composite score, and a fatigue proxy, the 1 Hz damage-equivalent load of
each turbine's thrust (rainflow, Woehler exponent 4) and of its generator (shaft) torque (Woehler
exponent 10). Each is reported per seed and as the median and the worst over the seeds.

Writes DIR/control.json, DIR/control.md and DIR/control_steps.png.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import shlex
import time
from pathlib import Path

import numpy as np

from windfarm_apc.base.farm_laws import BENCH_LAWS, check_law_name

# the turbines' ramp rates the step test measures, as closed_loop_aw's reach uses them
from windfarm_apc_services.farm_controller.laws.params import (
    DEFAULT_TURBINE_RAMP_DOWN_W_S as TURBINE_RAMP_DOWN_W_S,
)
from windfarm_apc_services.farm_controller.laws.params import (
    DEFAULT_TURBINE_RAMP_UP_W_S as TURBINE_RAMP_UP_W_S,
)

MW = 1e6
#: ``LAW@MODE``: the law with ``alpha_mode`` MODE instead of the scenario's
ALPHA_MODE_SEPARATOR = "@"
AVAILABLE = "closed_loop_aw@available"  # the default law as `up` runs it
LAWS = (*BENCH_LAWS[:2], AVAILABLE, *BENCH_LAWS[2:])
#: the rows that are the farm's default law, each judged against the peers
OURS = ("closed_loop_aw", AVAILABLE)
LAW_DESCRIPTIONS = {
    "closed_loop": "the study's literal law, P_dem_i = alpha_i r + du (services/farm_controller/laws/closed_loop.py)",
    "closed_loop_aw": "the farm's default law: water-filled feed-forward + anti-windup integrator (laws/closed_loop_aw.py)",
    "open_loop": "P_dem_i = alpha_i r (the study's case 0)",
    "plant_pi": "IEC 61400-27-1-style plant PI: ramp-limited reference, PI on the farm power, "
    "integrator frozen at the output limits, alpha dispatch (services/farm_controller/laws/plant_pi.py; "
    "K_P 0.2, K_I 0.3/s, ramp 0.5 MW/s)",
    "hycon": "NREL hycon 0.8 WindFarmPowerTrackingController through its own code "
    "(services/farm_controller/laws/hycon.py; proportional gain 1, no ramp limit, equal split)",
    AVAILABLE: "the default law with shares that follow each turbine's available power "
    "(alpha_mode: available, the default of `windfarm-apc up`; the scenario's alpha only its start)",
}
SCENARIOS = ("setpoint-steps", "setpoint-steps-equal", "startup", "pjm-rega", "paper-case3-ti5-9mw")
SCENARIO_NOTES = {
    "setpoint-steps": "scenarios/setpoint-steps.yaml",
    "setpoint-steps-equal": "scenarios/setpoint-steps-equal.yaml",
    "startup": "scenarios/startup.yaml",
    "pjm-rega": "scenarios/pjm-rega.yaml",
    "paper-case3-ti5-9mw": "scenarios/paper-case3-ti5.yaml with reference constant 9 MW",
}
SETTLE_WINDOW_S = 30.0  # steady RMS: samples this long after a change are left out
LIMIT_GRACE_S = 15.0  # power above the limit: counted from this long after each change
SETTLE_BAND_W = 0.3 * MW
SETTLE_HOLD_S = 10.0
WOEHLER_M = 4.0  # thrust (tower, steel)
WOEHLER_M_TORQUE = 10.0  # generator torque (drivetrain, gears and shaft)
DEL_FREQUENCY_HZ = 1.0

DEFINITIONS = {
    "steady_rms_mw": f"RMS of P_farm - r over the samples after the warm-up and at least "
    f"{SETTLE_WINDOW_S:g} s after the last change of a step or constant reference "
    "(t = 0 counts as a change); for a regulation reference, all samples after the warm-up",
    "above_limit_after15s_mw": f"max(0, P_farm - r) over the samples after the warm-up and at least "
    f"{LIMIT_GRACE_S:g} s after the last change (step and constant references only)",
    "above_limit_overall_mw": "max(0, P_farm - r) over all samples after the warm-up (on a "
    "down-step this includes the step itself, where P is still at the old reference)",
    "settling": f"per step (a change of a step reference at t > 0): time after the step until "
    f"|P_farm - r| <= {SETTLE_BAND_W / MW:g} MW and stays so for {SETTLE_HOLD_S:g} s "
    "before the next step; a step that does not is counted in n_unsettled",
    "down_step_beyond_rate_worst_s": "per down-step, its settling less the shortest the turbines' "
    "rate limits allow (every turbine at the step test's down rate, "
    f"{TURBINE_RAMP_DOWN_W_S / 1e3:g} kW/s, from the farm power before the step to within "
    f"{SETTLE_BAND_W / MW:g} MW of the new reference); the worst down-step of the run",
    "startup_settling_s": "the same from t = 0 for a constant reference with no warm-up (startup)",
    "startup_overshoot_mw": f"startup: max(P_farm - r) after P_farm first comes within "
    f"{SETTLE_BAND_W / MW:g} MW of r (the plant's initial greedy power excluded)",
    "pjm_composite": "PJM composite performance score (windfarm_apc.base.pjm.pjm_summary), regulation scenario",
    "del_thrust_kn": f"damage-equivalent load of each turbine's thrust after the warm-up: rainflow "
    f"(rainflow.count_cycles), m = {WOEHLER_M:g}, equivalent at {DEL_FREQUENCY_HZ:g} Hz "
    "over the counted duration, DEL = (sum n_i S_i^m / N_eq)^(1/m)",
    "del_torque_knm": f"the same for each turbine's generator torque (the shaft), m = "
    f"{WOEHLER_M_TORQUE:g}, in kN m",
    "median / worst": "over the seeds; worst = highest, except pjm_composite (lowest)",
}
# metric -> True if higher is worse
WORSE_HIGH = {
    "steady_rms_mw": True,
    "above_limit_after15s_mw": True,
    "above_limit_overall_mw": True,
    "settling_median_s": True,
    "settling_worst_s": True,
    "n_unsettled": True,
    "down_step_beyond_rate_worst_s": True,
    "startup_settling_s": True,
    "startup_overshoot_mw": True,
    "pjm_composite": False,
    "del_thrust_mean_kn": True,
    "del_thrust_max_kn": True,
    "del_torque_mean_knm": True,
    "del_torque_max_knm": True,
}
COLUMN_LABELS = {
    "steady_rms_mw": "steady RMS [MW]",
    "above_limit_after15s_mw": "max P-r after 15 s [MW]",
    "above_limit_overall_mw": "max P-r overall [MW]",
    "settling_median_s": "settling median [s]",
    "settling_worst_s": "settling worst [s]",
    "n_unsettled": "steps never settled",
    "down_step_beyond_rate_worst_s": "down-steps: settling beyond the rate limits, worst [s]",
    "startup_settling_s": "start-up settling [s]",
    "startup_overshoot_mw": "start-up overshoot [MW]",
    "pjm_composite": "PJM composite",
    "del_thrust_mean_kn": "thrust DEL mean [kN]",
    "del_thrust_max_kn": "thrust DEL max [kN]",
    "del_torque_mean_knm": "torque DEL mean [kN m]",
    "del_torque_max_knm": "torque DEL max [kN m]",
}


# ---------------------------------------------------------------------------- metrics


def damage_equivalent_load(
    series, duration_s: float, m: float = WOEHLER_M, frequency_hz: float = DEL_FREQUENCY_HZ
) -> float:
    """DEL = (sum_i n_i S_i^m / N_eq)^(1/m), cycles rainflow-counted (``rainflow.count_cycles``:
    ranges S_i with counts n_i, half cycles as 0.5), N_eq = frequency_hz * duration_s."""
    import rainflow

    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f"duration_s must be > 0, got {duration_s!r}")
    n_eq = frequency_hz * duration_s
    damage = math.fsum(
        count * rng**m for rng, count in rainflow.count_cycles(np.asarray(series, dtype=float))
    )
    return (damage / n_eq) ** (1.0 / m)


def settle_time(
    t: np.ndarray,
    err: np.ndarray,
    t0: float,
    t_end: float,
    band: float = SETTLE_BAND_W,
    hold_s: float = SETTLE_HOLD_S,
) -> float | None:
    """Seconds after ``t0`` until ``|err| <= band`` holds for ``hold_s`` within [t0, t_end);
    None if it never does."""
    idx = np.nonzero((t >= t0 - 1e-9) & (t < t_end - 1e-9))[0]
    if idx.size == 0:
        return None
    inside = np.abs(err[idx]) <= band
    ts = t[idx]
    start = None
    for k in range(idx.size):
        if inside[k]:
            if start is None:
                start = k
            if ts[k] - ts[start] >= hold_s - 1e-9:
                return float(ts[start] - t0)
        else:
            start = None
    return None


def rate_limited_settling_s(p_before_w: float, to_w: float, n_turbines: int) -> float:
    """The shortest settling the turbines' rate limits allow after a step to ``to_w`` from a
    farm making ``p_before_w``: every turbine ramping at the step test's rate from there to the
    near edge of the settling band."""
    rate_w_s = TURBINE_RAMP_DOWN_W_S if to_w < p_before_w else TURBINE_RAMP_UP_W_S
    return max(abs(to_w - p_before_w) - SETTLE_BAND_W, 0.0) / (n_turbines * rate_w_s)


def change_times(scenario) -> list[float] | None:
    """Times the reference changes (t = 0 included); None for a regulation signal."""
    ref = scenario.reference
    if ref.kind == "constant":
        return [0.0]
    if ref.kind == "steps":
        out, last = [], None
        for t, p in ref.points:
            if last is None or p != last:
                out.append(float(t))
            last = p
        return out
    return None


def _above_or_none(values: np.ndarray) -> float | None:
    """max(0, max(values)): how far the power went above the limit (0 if never)."""
    return max(float(np.max(values)), 0.0) if values.size else None


def run_metrics(table, scenario) -> dict:
    """The benchmark's metrics of one run (``DEFINITIONS``)."""
    from windfarm_apc.base import trace
    from windfarm_apc.base.pjm import pjm_summary

    t = np.asarray(trace.farm_series(table, "time_s"), dtype=float)
    p = np.asarray(trace.farm_series(table, "p_gen_w"), dtype=float)
    r = np.asarray(trace.farm_series(table, "reference_w"), dtype=float)
    err = p - r
    warm = t >= scenario.warmup_s - 1e-9
    changes = change_times(scenario)
    out: dict = {"mean_power_mw": float(np.mean(p[warm]) / MW)}
    if changes is None:
        steady = warm
        out["above_limit_after15s_mw"] = None
    else:
        c = np.asarray(changes, dtype=float)
        since = t - c[np.maximum(np.searchsorted(c, t + 1e-9, side="right") - 1, 0)]
        steady = warm & (since >= SETTLE_WINDOW_S - 1e-9)
        grace = warm & (since >= LIMIT_GRACE_S - 1e-9)
        value = _above_or_none(err[grace])
        out["above_limit_after15s_mw"] = None if value is None else value / MW
    out["steady_rms_mw"] = float(np.sqrt(np.mean(err[steady] ** 2)) / MW) if steady.any() else None
    value = _above_or_none(err[warm])
    out["above_limit_overall_mw"] = None if value is None else value / MW

    end = float(t[-1]) + scenario.plant.dt_s
    steps = []
    if changes is not None and scenario.reference.kind == "steps":
        bounds = changes + [end]
        for c, c_next in zip(bounds[:-1], bounds[1:]):
            if c <= 0.0 or c < scenario.warmup_s:
                continue
            steps.append(
                {
                    "time_s": c,
                    "to_mw": float(np.interp(c, t, r) / MW),
                    "settling_s": settle_time(t, err, c, c_next),
                }
            )
    for step in steps:
        before = np.nonzero(t < step["time_s"] - 1e-9)[0]
        p_before_w = float(p[before[-1]]) if before.size else float(p[0])
        step["down"] = step["to_mw"] * MW < p_before_w
        step["rate_limited_s"] = rate_limited_settling_s(
            p_before_w, step["to_mw"] * MW, scenario.n_turbines
        )
        step["beyond_rate_s"] = (
            None if step["settling_s"] is None else step["settling_s"] - step["rate_limited_s"]
        )
    out["steps"] = steps
    beyond_down = [
        s["beyond_rate_s"] for s in steps if s["down"] and s["beyond_rate_s"] is not None
    ]
    out["down_step_beyond_rate_worst_s"] = float(max(beyond_down)) if beyond_down else None
    settled = [s["settling_s"] for s in steps if s["settling_s"] is not None]
    out["n_steps"] = len(steps)
    out["n_unsettled"] = len(steps) - len(settled) if steps else None
    out["settling_median_s"] = float(np.median(settled)) if settled else None
    out["settling_worst_s"] = float(np.max(settled)) if settled else None

    if scenario.reference.kind == "constant" and scenario.warmup_s == 0.0:
        out["startup_settling_s"] = settle_time(t, err, 0.0, end)
        near = np.nonzero(np.abs(err) <= SETTLE_BAND_W)[0]
        out["startup_overshoot_mw"] = float(np.max(err[near[0] :]) / MW) if near.size else None
    else:
        out["startup_settling_s"] = None
        out["startup_overshoot_mw"] = None

    pjm = pjm_summary(table, scenario)
    out["pjm"] = None if pjm is None else {k: v for k, v in pjm.items() if k != "window_composite"}
    out["pjm_composite"] = None if pjm is None else pjm.get("composite")

    duration_s = float(np.count_nonzero(warm)) * scenario.plant.dt_s
    dels, torque_dels, mean_power = {}, {}, {}
    for tid in scenario.turbine_ids:
        tt = np.asarray(trace.turbine_series(table, tid, "time_s"), dtype=float)
        counted = tt >= scenario.warmup_s - 1e-9
        thrust = np.asarray(trace.turbine_series(table, tid, "thrust_n"), dtype=float)
        torque = np.asarray(trace.turbine_series(table, tid, "generator_torque_n_m"), dtype=float)
        power = np.asarray(trace.turbine_series(table, tid, "p_gen_w"), dtype=float)
        mean_power[tid] = float(np.mean(power[counted]) / MW)
        dels[tid] = damage_equivalent_load(thrust[counted], duration_s) / 1e3
        torque_dels[tid] = (
            damage_equivalent_load(torque[counted], duration_s, m=WOEHLER_M_TORQUE) / 1e3
        )
    out["del_thrust_kn"] = dels
    out["del_thrust_mean_kn"] = float(np.mean(list(dels.values())))
    out["del_thrust_max_kn"] = float(np.max(list(dels.values())))
    out["del_torque_knm"] = torque_dels
    out["del_torque_mean_knm"] = float(np.mean(list(torque_dels.values())))
    out["del_torque_max_knm"] = float(np.max(list(torque_dels.values())))
    out["mean_power_by_turbine_mw"] = mean_power  # how the law split the farm's power
    return out


# ---------------------------------------------------------------------------- runs


def bench_scenario(key: str, seed: int, ti: float, quick: bool = False):
    """The benchmark's scenario ``key`` with this seed and turbulence intensity."""
    from windfarm_apc.base.scenario import Scenario, load_scenario

    base = {"paper-case3-ti5-9mw": "paper-case3-ti5"}.get(key, key)
    data = load_scenario(base).model_dump()
    if key == "paper-case3-ti5-9mw":
        data["name"] = key
        data["reference"] = {"kind": "constant", "power_mw": 9.0}
    data["seed"] = int(seed)
    data["inflow"]["turbulence_intensity"] = float(ti)
    if quick:  # a smoke run: short, the same structure
        if data["reference"]["kind"] == "steps":
            data["reference"]["points"] = [[0.0, 9.0], [40.0, 6.0], [80.0, 8.0]]
            data["duration_s"], data["warmup_s"] = 120.0, 0.0
        elif data["reference"]["kind"] == "regulation":
            data["duration_s"], data["warmup_s"] = 610.0, 10.0  # one PJM window needs 10 min
        elif key == "startup":
            data["duration_s"] = 40.0
        else:
            data["duration_s"], data["warmup_s"] = 50.0, 20.0
    return Scenario.model_validate(data)


def split_law(law: str) -> tuple[str, str | None]:
    """``LAW@MODE`` -> (LAW, MODE); a plain name -> (name, None: the scenario's alpha_mode).
    An unknown mode or a law name that cannot be one is an error naming it."""
    name, separator, mode = law.partition(ALPHA_MODE_SEPARATOR)
    check_law_name(name)
    if not separator:
        return name, None
    from windfarm_apc_services.farm_controller.laws.params import ALPHA_MODES

    if mode not in ALPHA_MODES:
        raise ValueError(
            f"law {law!r}: the shares' mode after {ALPHA_MODE_SEPARATOR!r} must be one of "
            f"{', '.join(ALPHA_MODES)}; got {mode!r}"
        )
    return name, mode


def make_controller(law: str, scenario):
    """A fresh controller of ``law`` (a name of ``windfarm_apc.base.farm_laws``: built-in,
    entry point or ``module:Class``, ``@MODE`` for another alpha_mode) for ``scenario``; a law
    that fails is an error naming it."""
    from windfarm_apc.base import dtu10mw
    from windfarm_apc_services.farm_controller.core import FarmController, FarmControllerParams

    name, mode = split_law(law)
    return FarmController(
        FarmControllerParams(
            n_turbines=scenario.n_turbines,
            dt_s=scenario.plant.dt_s,
            alpha=scenario.alpha,
            integrator_gain_per_s=scenario.farm_controller.integrator_gain_per_s,
            rated_power_w=dtu10mw.RATED_POWER_W,
            law=name,
            alpha_mode=mode or scenario.farm_controller.alpha_mode,
        ),
        on_law_error="raise",
    )


def law_description(law: str) -> str:
    """What control.md says of ``law``: the built-in's description, or where a plug-in is."""
    if law in LAW_DESCRIPTIONS:
        return LAW_DESCRIPTIONS[law]
    from windfarm_apc.base.farm_laws import installed_laws

    plugins = installed_laws()
    if law in plugins:
        return f"a plug-in law: entry point {plugins[law].value} (group windfarm_apc.farm_laws)"
    return f"a plug-in law: {law}"


TURBINE_CONTROLLERS = ("study", "rosco")  # the turbines' controller: the bench's second axis
TURBINE_CONTROLLER_NOTES = {
    "study": "the study's power-tracking turbine controller (windfarm_apc/base/turbine_controller.py)",
    "rosco": "NREL ROSCO 2.10's compiled controller, R from the demand (windfarm_apc/base/rosco.py, "
    "docs/rosco.md)",
}


def run_one(task: tuple) -> dict:
    """Worker: one (scenario, law, seed, turbine controller) run -> its metrics (and the farm
    series if asked)."""
    from windfarm_apc.base import trace
    from windfarm_apc.tools.simulator import run_in_process

    key, law, seed, ti, quick, keep_series, *rest = task
    turbine_controller = rest[0] if rest else "study"
    started = time.perf_counter()
    scenario = bench_scenario(key, seed, ti, quick).with_overrides(
        turbine_controller=turbine_controller
    )
    result = {"scenario": key, "law": law, "seed": seed, "turbine_controller": turbine_controller}
    from windfarm_apc_services.farm_controller.laws import FarmLawError

    try:
        controller = make_controller(law, scenario)
    except FarmLawError as error:  # e.g. hycon not installed: say so, run the rest
        result["error"] = f"{law} could not be built: {error}"
        return result
    try:
        run = run_in_process(scenario, farm_controller=controller)
    except RuntimeError as error:  # e.g. ROSCO without the rosco extra: say so, run the rest
        if turbine_controller == "study":
            raise
        result["error"] = f"{turbine_controller} turbines could not run: {error}"
        return result
    result["metrics"] = run_metrics(run.trace, scenario)
    result["metrics"]["wall_s"] = time.perf_counter() - started
    if keep_series:
        result["series"] = {
            "time_s": trace.farm_series(run.trace, "time_s").tolist(),
            "p_gen_mw": (trace.farm_series(run.trace, "p_gen_w") / MW).tolist(),
            "reference_mw": (trace.farm_series(run.trace, "reference_w") / MW).tolist(),
        }
    return result


def aggregate(per_seed: dict) -> tuple[dict, dict]:
    """Median and worst over the seeds of every scalar metric in WORSE_HIGH."""
    median, worst = {}, {}
    for name, high_is_worse in WORSE_HIGH.items():
        values = [m[name] for m in per_seed.values() if m.get(name) is not None]
        if not values:
            median[name] = worst[name] = None
            continue
        median[name] = float(np.median(values))
        worst[name] = float(max(values) if high_is_worse else min(values))
    return median, worst


# ---------------------------------------------------------------------------- outputs


def _fmt(value, name: str) -> str:
    if value is None:
        return "-"
    if name == "n_unsettled":
        return f"{value:g}"
    if name in ("pjm_composite",):
        return f"{value:.3f}"
    if name.endswith("_s") or name.endswith("_kn") or name.endswith("_knm"):
        return f"{value:.1f}"
    return f"{value:.3f}"


def markdown(report: dict) -> str:
    lines = [
        "# Control benchmark",
        "",
        f"Command: `{report['command']}`",
        "",
        f"Seeds {report['seeds']}, turbulence intensity {report['turbulence_intensity'] * 100:g} %"
        f"{', quick smoke run (short scenarios)' if report['quick'] else ''}. "
        "Each cell: median / worst over the seeds (worst = highest; for the PJM score, lowest).",
        "",
    ]
    by_controller = report.get("results_by_turbine_controller") or {"study": report["results"]}
    for key in report["results"]:
        law_results = {
            (law if tc == "study" else f"{law} on {tc}"): lr
            for tc, results in by_controller.items()
            for law, lr in results.get(key, {}).items()
        }
        columns = [
            c
            for c in WORSE_HIGH
            if any((lr.get("median") or {}).get(c) is not None for lr in law_results.values())
        ]
        lines += [
            f"## {key}",
            "",
            f"{report['scenarios'][key]}",
            "",
            "| law | " + " | ".join(COLUMN_LABELS[c] for c in columns) + " |",
            "|---|" + "---|" * len(columns),
        ]
        for law, lr in law_results.items():
            if "error" in lr:
                lines.append(f"| {law} | {lr['error']} |")
                continue
            cells = [f"{_fmt(lr['median'][c], c)} / {_fmt(lr['worst'][c], c)}" for c in columns]
            lines.append(f"| {law} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        "## Where a peer beats closed_loop_aw",
        "",
        f"The default law with the scenario's fixed shares (`closed_loop_aw`) and as `up` runs "
        f"it (`{AVAILABLE}`). "
        "By the median over seeds, better by more than 5 % and more than 0.01 MW, 0.5 s, "
        "1 kN (m) or 0.005 (PJM score):",
        "",
    ]
    lines += report["peer_wins"] or ["none"]
    lines += ["", "## Laws", ""] + [f"- `{k}`: {v}" for k, v in report["laws"].items()]
    if report.get("turbine_controllers"):  # a row "LAW on rosco": that law on ROSCO turbines
        lines += ["", "## Turbine controllers", ""] + [
            f"- `{k}`: {v}" for k, v in report["turbine_controllers"].items()
        ]
    lines += ["", "## Definitions", ""] + [f"- {k}: {v}" for k, v in report["definitions"].items()]
    return "\n".join(lines) + "\n"


# a peer "beats" closed_loop_aw on a metric when its median is better by more than 5 % and
# by more than this much in the metric's unit
WIN_ABS_TOL = {
    "_mw": 0.01,
    "_s": 0.5,
    "_kn": 1.0,
    "_knm": 1.0,
    "pjm_composite": 0.005,
    "n_unsettled": 0.5,
}


def _win_tol(name: str) -> float:
    for suffix, tol in WIN_ABS_TOL.items():
        if name.endswith(suffix):
            return tol
    return 0.0


#: a peer's split of the farm's power differs from closed_loop_aw's where a turbine's mean power
#: differs by more than this [MW]: its loads are then those of other operating points
SPLIT_DIFFERS_MW = 0.5


#: why a peer may keep a lower figure, measured where the benchmark can (the split), else
#: where it was measured (docs/farm-control.md, "Fatigue": the law's trade-off figure)
def rms_reason() -> str:
    from windfarm_apc_services.farm_controller.laws.params import (
        DEFAULT_REDISTRIBUTION_RATE_W_S as rate_w_s,
    )

    if rate_w_s is None:
        return ""
    return (
        f" (closed_loop_aw limits the power moved between turbines to {rate_w_s / 1e3:g} kW/s "
        "per turbine while the farm's total is right, for thrust DEL: docs/farm-control.md, "
        '"Fatigue", has the trade-off)'
    )


def mean_split_mw(lr: dict) -> dict[str, float] | None:
    """Median over the seeds of each turbine's mean power (None for older results)."""
    splits = [m.get("mean_power_by_turbine_mw") for m in lr.get("per_seed", {}).values()]
    splits = [x for x in splits if x]
    if not splits:
        return None
    return {tid: float(np.median([x[tid] for x in splits])) for tid in splits[0]}


def win_reason(name: str, law: str, ours: str, law_results: dict) -> str:
    """The measured reason a peer's lower figure than the row ``ours`` is left, or ''."""
    ours_lr, theirs_lr = law_results[ours], law_results[law]
    if name.startswith("del_"):
        mine, theirs = mean_split_mw(ours_lr), mean_split_mw(theirs_lr)
        if mine and theirs and max(abs(mine[t] - theirs[t]) for t in mine) > SPLIT_DIFFERS_MW:
            split = "/".join(f"{theirs[t]:.2f}" for t in theirs)
            by_shares = "/".join(f"{mine[t]:.2f}" for t in mine)
            kept = "keeps the shares alpha" if ours == "closed_loop_aw" else "shares by"
            reason = (
                f" (another split: `{law}` runs {'/'.join(theirs)} at {split} MW, "
                f"{ours} {kept}: {by_shares} MW"
            )
            free = (law_results.get(AVAILABLE) or {}).get("median") or {}
            if ours != AVAILABLE and free.get(name) is not None:
                reason += (
                    f"; with the shares following the available power, {AVAILABLE}: "
                    f"{_fmt(free[name], name)}"
                )
            return reason + ")"
    if name == "steady_rms_mw":
        return rms_reason()
    return ""


def peer_wins(results: dict) -> list[str]:
    """Each figure where a peer (a law not in ``OURS``) beats a row of the default law."""
    lines = []
    for key, law_results in results.items():
        for row in OURS:
            ours = law_results.get(row, {}).get("median")
            if not ours:
                continue
            for law, lr in law_results.items():
                if law in OURS or "median" not in lr:
                    continue
                for name, high_is_worse in WORSE_HIGH.items():
                    a, b = ours.get(name), lr["median"].get(name)
                    if a is None or b is None:
                        continue
                    better = b < a if high_is_worse else b > a
                    if better and abs(b - a) > max(0.05 * abs(a), _win_tol(name)):
                        lines.append(
                            f"- {key}: `{law}` {COLUMN_LABELS[name]} {_fmt(b, name)} "
                            f"vs {row} {_fmt(a, name)}" + win_reason(name, law, row, law_results)
                        )
    return lines


def plot_steps(series: dict, path: Path, title: str) -> None:
    from windfarm_apc.tools.plotting import plt

    laws = [law for law in LAWS if law in series] + [law for law in series if law not in LAWS]
    fig, axes = plt.subplots(
        len(laws), 1, figsize=(11, 2.3 * len(laws) + 0.8), sharex=True, squeeze=False
    )
    for ax, law in zip(axes[:, 0], laws):
        s = series[law]
        ax.plot(s["time_s"], s["reference_mw"], color="black", lw=1.1, label="reference")
        ax.plot(s["time_s"], s["p_gen_mw"], color="tab:blue", lw=0.8, label="farm power")
        ax.set_ylabel("MW")
        ax.set_title(law, fontsize=10, loc="left")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------- command


def parse_seeds(text: str) -> list[int]:
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if "-" in part:
            lo, hi = part.split("-", 1)
            seeds.extend(range(int(lo), int(hi) + 1))
        elif part:
            seeds.append(int(part))
    if not seeds:
        raise argparse.ArgumentTypeError(f"no seeds in {text!r}")
    return seeds


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "control",
        help="the farm's laws beside an IEC-style plant PI and NREL hycon, same runs",
        description="Run closed_loop, closed_loop_aw, open_loop, an IEC 61400-27-1-style plant "
        "PI and NREL hycon's WindFarmPowerTrackingController on the same scenarios and seeds "
        "(in process); write DIR/control.json, DIR/control.md and DIR/control_steps.png.",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--seeds",
        type=parse_seeds,
        default=[1, 2, 3, 4, 5],
        metavar="LIST",
        help="seeds, e.g. 1-5 or 1,3 (default: 1-5)",
    )
    parser.add_argument(
        "--ti",
        type=float,
        default=5.0,
        metavar="PCT",
        help="turbulence intensity [%%] (default: 5)",
    )
    parser.add_argument(
        "--laws",
        default=",".join(LAWS),
        metavar="LIST",
        help=f"laws to run (default: {','.join(LAWS)}); a plug-in by its entry point's name "
        "(group windfarm_apc.farm_laws) or as module:Class",
    )
    parser.add_argument(
        "--law",
        action="append",
        default=[],
        metavar="NAME",
        help="one more law to run beside --laws (repeatable): a plug-in's entry point name or "
        "module:Class (docs/writing-a-farm-law.md)",
    )
    parser.add_argument(
        "--turbine-controllers",
        default=",".join(TURBINE_CONTROLLERS),
        metavar="LIST",
        help="the turbines' controllers, every law on each (default: study,rosco; rosco needs "
        "the rosco extra): the study's power tracking, NREL ROSCO (docs/rosco.md)",
    )
    parser.add_argument(
        "--scenarios",
        default=",".join(SCENARIOS),
        metavar="LIST",
        help=f"scenarios to run (default: {','.join(SCENARIOS)})",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=2,
        choices=(1, 2),
        help="worker processes (at most 2; default 2)",
    )
    parser.add_argument(
        "--quick", action="store_true", help="a short smoke run: shortened scenarios (tests use it)"
    )
    parser.add_argument(
        "--shares",
        action="store_true",
        help="instead: fixed alpha beside shares that follow the available power "
        "(bench/control_shares.py; DIR/shares.json, DIR/shares.md)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "shares", False):
        from windfarm_apc.tools.bench import control_shares

        command = "windfarm-apc bench control " + " ".join(
            shlex.quote(a) for a in _args_to_argv(args)
        )
        return control_shares.run(args, command, run_metrics)
    laws = [x.strip() for x in args.laws.split(",") if x.strip()]
    laws += [x for x in getattr(args, "law", []) if x not in laws]
    keys = [x.strip() for x in args.scenarios.split(",") if x.strip()]
    controllers = [x.strip() for x in args.turbine_controllers.split(",") if x.strip()]
    for tc in controllers:
        if tc not in TURBINE_CONTROLLERS:
            raise ValueError(
                f"unknown turbine controller {tc!r}; one of {', '.join(TURBINE_CONTROLLERS)}"
            )
    if not controllers:
        raise ValueError("--turbine-controllers names none")
    for law in laws:
        split_law(law)
    for key in keys:
        if key not in SCENARIOS:
            raise ValueError(f"unknown scenario {key!r}; one of {', '.join(SCENARIOS)}")
    if not 0.0 <= args.ti <= 50.0:
        raise ValueError(f"--ti must be in [0, 50] %, got {args.ti}")
    ti = args.ti / 100.0
    seeds = list(args.seeds)
    plot_key = "setpoint-steps" if "setpoint-steps" in keys else keys[0]
    tasks = [
        (key, law, seed, ti, args.quick, key == plot_key and seed == seeds[0], tc)
        for tc in controllers
        for key in keys
        for law in laws
        for seed in seeds
    ]
    cost = {key: bench_scenario(key, seeds[0], ti, args.quick).duration_s for key in keys}
    tasks.sort(key=lambda task: -cost[task[0]])  # longest first: the two workers end together
    command = "windfarm-apc bench control " + " ".join(shlex.quote(a) for a in _args_to_argv(args))
    print(
        f"bench control: {len(tasks)} runs ({len(keys)} scenarios x {len(laws)} laws x "
        f"{len(seeds)} seeds x {len(controllers)} turbine controllers), {args.workers} worker(s)",
        flush=True,
    )
    started = time.perf_counter()
    results: list[dict] = []
    if args.workers == 1:
        iterator = map(run_one, tasks)
        pool = None
    else:
        pool = multiprocessing.get_context("fork").Pool(args.workers)
        iterator = pool.imap_unordered(run_one, tasks)
    from windfarm_apc.tools.progress import Progress

    progress = Progress("bench control")  # on stderr: runs done / runs, wall time
    progress.step(f"0/{len(tasks)} runs done")
    try:
        for done, res in enumerate(iterator, 1):
            results.append(res)
            m = res.get("metrics")
            detail = (
                res.get("error")
                if m is None
                else (
                    f"steady rms {_fmt(m['steady_rms_mw'], 'steady_rms_mw')} MW, max P-r "
                    f"{_fmt(m['above_limit_overall_mw'], 'above_limit_overall_mw')} MW, settling "
                    f"median {_fmt(m['settling_median_s'], 'settling_median_s')} s, thrust DEL "
                    f"{m['del_thrust_mean_kn']:.0f} kN ({m['wall_s']:.1f} s)"
                )
            )
            progress.print(
                f"[{done}/{len(tasks)}] {res['scenario']} {res['law']} seed {res['seed']} "
                f"{res['turbine_controller']} turbines: {detail}"
            )
            progress.step(f"{done}/{len(tasks)} runs done")
    finally:
        progress.close()
        if pool is not None:
            pool.close()
            pool.join()

    by_controller: dict = {}
    series: dict = {}
    for tc in controllers:
        report_results = by_controller[tc] = {}
        for key in keys:
            report_results[key] = {}
            for law in laws:
                runs = sorted(
                    (
                        r
                        for r in results
                        if r["scenario"] == key
                        and r["law"] == law
                        and r["turbine_controller"] == tc
                    ),
                    key=lambda r: r["seed"],
                )
                errors = [r["error"] for r in runs if "error" in r]
                if errors:
                    report_results[key][law] = {"error": errors[0]}
                    continue
                per_seed = {str(r["seed"]): r["metrics"] for r in runs}
                median, worst = aggregate(per_seed)
                report_results[key][law] = {"median": median, "worst": worst, "per_seed": per_seed}
                for r in runs:
                    if "series" in r:
                        series[law if tc == "study" else f"{law} on {tc}"] = r["series"]
    # "results": the first turbine controller's (the study's by default), as before the axis
    report_results = by_controller[controllers[0]]

    try:
        from windfarm_apc_services.farm_controller.laws.hycon import hycon_version

        hycon = {
            "version": hycon_version(),
            "called": "hycon.controllers.wind_farm_power_tracking_controller."
            "WindFarmPowerTrackingController.compute_controls, kW in and out",
        }
    except Exception as error:  # noqa: BLE001 - reported, not raised
        hycon = {"error": repr(error)}
    report = {
        "command": command,
        "laws": {law: law_description(law) for law in laws},
        "seeds": seeds,
        "turbulence_intensity": ti,
        "quick": bool(args.quick),
        "scenarios": {key: SCENARIO_NOTES[key] for key in keys},
        "definitions": DEFINITIONS,
        "hycon": hycon,
        "results": report_results,
        "turbine_controllers": {tc: TURBINE_CONTROLLER_NOTES[tc] for tc in controllers},
        "results_by_turbine_controller": by_controller,
        "wall_time_s": time.perf_counter() - started,
    }
    report["peer_wins"] = peer_wins(report_results)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "control.json").write_text(json.dumps(report, indent=1))
    (out / "control.md").write_text(markdown(report))
    plot_steps(
        series,
        out / "control_steps.png",
        f"{plot_key}, seed {seeds[0]}, TI {args.ti:g} %: farm power vs reference",
    )
    print(
        f"bench control: wrote {out / 'control.json'}, {out / 'control.md'}, "
        f"{out / 'control_steps.png'} in {report['wall_time_s']:.0f} s",
        flush=True,
    )
    return 0


def _args_to_argv(args: argparse.Namespace) -> list[str]:
    argv = [
        "--out",
        str(args.out),
        "--seeds",
        ",".join(str(s) for s in args.seeds),
        "--ti",
        f"{args.ti:g}",
        "--workers",
        str(args.workers),
    ]
    if args.laws != ",".join(LAWS):
        argv += ["--laws", args.laws]
    for law in getattr(args, "law", []):
        argv += ["--law", law]
    if args.scenarios != ",".join(SCENARIOS):
        argv += ["--scenarios", args.scenarios]
    if getattr(args, "turbine_controllers", ",".join(TURBINE_CONTROLLERS)) != ",".join(
        TURBINE_CONTROLLERS
    ):
        argv += ["--turbine-controllers", args.turbine_controllers]
    if args.quick:
        argv.append("--quick")
    if getattr(args, "shares", False):
        argv.append("--shares")
    return argv
