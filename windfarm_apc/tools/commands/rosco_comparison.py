"""The study's turbine controller beside NREL ROSCO on the step test's demand sequence.

One turbine at 9 m/s (``single_turbine.STEP_SEQUENCE_MW``), the same inflow and seed for
both controllers; per controller: each step's settling time and overshoot, the pitch travel,
and the damage-equivalent loads of the rotor thrust and the low-speed shaft torque (rainflow,
Woehler exponents 4 and 10, equivalent at 1 Hz: ``bench/control.py``'s ``damage_equivalent_load``).
"""

from __future__ import annotations

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.rotor import RotorParams
from windfarm_apc.base.turbine_controller import ControllerParams
from windfarm_apc.tools.bench.control import damage_equivalent_load, settle_time
from windfarm_apc.tools.single_turbine import (
    DT_S,
    STEP_SEQUENCE_MW,
    STEP_TEST_DURATION_S,
    _run,
    step_demand_w,
)
from windfarm_apc_services.plant.wind import rotor_effective_wind_speed

SETTLE_BAND_W = 0.01 * dtu10mw.RATED_POWER_W  # 100 kW
SETTLE_HOLD_S = 5.0
WOEHLER_EXPONENTS = (4.0, 10.0)

DEFINITIONS = {
    "settling_s": f"per step: seconds until |P_gen - P_dem| <= {SETTLE_BAND_W / 1e3:g} kW holds "
    f"for {SETTLE_HOLD_S:g} s before the next step (None: never; the step beyond the wind "
    "is measured against the greedy power the turbine settles at instead)",
    "overshoot_kw": "per step: the largest excursion of P_gen past the new demand, in the "
    "step's direction",
    "pitch_travel_deg": "sum of |pitch[k] - pitch[k-1]| over the recorded sequence",
    "del_*": "damage-equivalent load over the recorded sequence, rainflow, exponent m, "
    "equivalent at 1 Hz",
}


def run_sequence(turbine_controller: str, ti: float, seed: int = 1) -> dict:
    params = ControllerParams(torque_mode="II")
    rotor = RotorParams()
    n = int(round(STEP_TEST_DURATION_S / DT_S))
    t = np.arange(n) * DT_S
    demand = step_demand_w(t)
    wind = rotor_effective_wind_speed(9.0, ti, STEP_TEST_DURATION_S + 200.0, DT_S, seed)[0]
    rec = _run(wind[:n], demand, params, rotor, float(demand[0]), turbine_controller)
    rec["time_s"], rec["p_dem_w"] = t, demand
    return rec


def sequence_metrics(rec: dict) -> dict:
    t, gen = rec["time_s"], rec["p_gen_w"]
    starts = [s for s, _ in STEP_SEQUENCE_MW] + [t[-1] + DT_S]
    steps = []
    for i in range(1, len(STEP_SEQUENCE_MW)):
        t0, t1 = starts[i], starts[i + 1]
        window = (t >= t0) & (t < t1)
        before, after = STEP_SEQUENCE_MW[i - 1][1] * 1e6, STEP_SEQUENCE_MW[i][1] * 1e6
        # beyond the wind the target is what the turbine settles at (its last 10 s)
        target = after
        if rec["saturated"][window][-50:].all():
            target = float(np.mean(gen[window][-100:]))
        err = gen - target
        direction = np.sign(after - before)
        steps.append(
            {
                "at_s": t0,
                "from_mw": before / 1e6,
                "to_mw": after / 1e6,
                "target_mw": target / 1e6,
                "settling_s": settle_time(t, err, t0, t1, SETTLE_BAND_W, SETTLE_HOLD_S),
                "overshoot_kw": float(max(np.max(direction * err[window]), 0.0) / 1e3),
            }
        )
    duration = float(t[-1] - t[0] + DT_S)
    out = {
        "steps": steps,
        "pitch_travel_deg": float(np.sum(np.abs(np.diff(rec["pitch_deg"])))),
    }
    for m in WOEHLER_EXPONENTS:
        out[f"del_thrust_m{m:g}_kn"] = damage_equivalent_load(rec["thrust_n"], duration, m) / 1e3
        out[f"del_shaft_torque_m{m:g}_knm"] = (
            damage_equivalent_load(rec["shaft_torque_n_m"], duration, m) / 1e3
        )
    settled = [s["settling_s"] for s in steps if s["settling_s"] is not None]
    out["settling_median_s"] = float(np.median(settled)) if settled else None
    out["settling_worst_s"] = float(np.max(settled)) if settled else None
    out["n_unsettled"] = len(steps) - len(settled)
    out["overshoot_worst_kw"] = float(max(s["overshoot_kw"] for s in steps))
    return out


def compare(ti: float, seed: int = 1) -> dict:
    return {
        "wind_speed_m_s": 9.0,
        "ti": ti,
        "seed": seed,
        "definitions": DEFINITIONS,
        "study": sequence_metrics(run_sequence("study", ti, seed)),
        "rosco": sequence_metrics(run_sequence("rosco", ti, seed)),
    }
