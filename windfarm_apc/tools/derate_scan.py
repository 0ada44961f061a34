"""The study's farm with its first turbine derated and the others greedy: the farm's total power.

Two ways, side by side, on the study's row (3 x DTU 10 MW at 5 D, 9 m/s, TI 5 %, wake preset
``study``):

- **steady**: the steady wake solve (``windfarm_apc_services.plant.farm.steady_state_farm``)
  with T1 at the settled operating point of the real controller asked for the demand (mode II,
  constant 9 m/s, 300 s; its power and Ct), T2 and T3 on the greedy curve;
- **dynamic**: a simulated run (in process, turbulence seed 1) of the ``paper-case0-ti5``
  scenario with open-loop shares that ask T1 for the demand and T2, T3 for more than rated (so
  greedy), the time mean after the scenario's warm-up (300 s).

Pure of I/O: ``windfarm-apc derate-scan`` writes the files.
"""

from __future__ import annotations

import multiprocessing

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.rotor import RotorParams
from windfarm_apc.base.turbine_controller import ControllerParams
from windfarm_apc.tools.single_turbine import DT_S, ClosedLoopTurbine
from windfarm_apc.tools.wake_calibration import (
    STUDY_TURBULENCE_INTENSITY,
    STUDY_WIND_SPEED_M_S,
    study_row_layout,
)
from windfarm_apc_services.plant.farm import default_greedy_curve, steady_state_farm

#: A review's points and the README's former figure: T1 at 3 / 4 / 4.9 MW.
NAMED_DEMANDS_MW = (3.0, 4.0, 4.9)
#: The finer sweep, fractions of T1's greedy power at 9 m/s.
SWEEP_FRACTIONS = tuple(np.round(np.arange(0.30, 1.0001, 0.05), 2))
#: Open loop asks T1 for d = alpha_1 r; r this large asks T2 and T3 for more than rated.
_OPEN_LOOP_REFERENCE_MW = 30.0
_SETTLE_S = 300.0
_AVERAGE_S = 20.0


def derated_operating_point(
    demand_w: float, wind_speed_m_s: float, controller_params: ControllerParams | None = None
) -> tuple[float, float]:
    """Settled (power_w, ct) of one turbine under the controller at a constant wind.

    Mean of the last 20 s of a 300 s closed-loop run from the greedy operating point.
    """
    params = controller_params if controller_params is not None else ControllerParams()
    turbine = ClosedLoopTurbine(wind_speed_m_s, params, RotorParams())
    n = int(round(_SETTLE_S / DT_S))
    keep = int(round(_AVERAGE_S / DT_S))
    power, ct = [], []
    for k in range(n):
        out, _ = turbine.step(wind_speed_m_s, demand_w)
        if k >= n - keep:
            power.append(float(out.generator_power_w[0]))
            ct.append(float(out.ct[0]))
    return float(np.mean(power)), float(np.mean(ct))


def steady_point(demand_w: float, wake_preset: str = "study") -> dict:
    """Steady wake solve with T1 asked for ``demand_w`` (None: greedy), T2 and T3 greedy."""
    x, y = study_row_layout()
    points = None
    if demand_w is not None:
        points = {0: lambda u: derated_operating_point(demand_w, u)}
    steady = steady_state_farm(
        x,
        y,
        STUDY_WIND_SPEED_M_S,
        STUDY_TURBULENCE_INTENSITY,
        wake_preset,
        operating_points=points,
    )
    return {
        "total_power_mw": steady.total_power_w / 1e6,
        "power_mw": [float(p) / 1e6 for p in steady.power_w],
        "rotor_wind_speed_m_s": [float(u) for u in steady.rotor_wind_speed_m_s],
        "ct": [float(c) for c in steady.ct],
        "turbulence_intensity": [float(t) for t in steady.turbulence_intensity],
    }


def derate_scenario(demand_w: float | None, duration_s: float | None = None, seed: int = 1):
    """``paper-case0-ti5`` asking T1 for ``demand_w`` and T2, T3 for more than rated (open loop);
    ``None``: the greedy case (``paper-case4-ti5``)."""
    from windfarm_apc.base.scenario import load_scenario, parse_scenario

    if demand_w is None:
        scenario = load_scenario("paper-case4-ti5")
    else:
        r_w = _OPEN_LOOP_REFERENCE_MW * 1e6
        if not 0.0 < demand_w <= dtu10mw.RATED_POWER_W:
            raise ValueError(f"demand_w must be in (0, rated], got {demand_w}")
        a1 = demand_w / r_w
        data = load_scenario("paper-case0-ti5").model_dump()
        data["name"] = f"derate-t1-{demand_w / 1e6:.3f}mw"
        data["farm_controller"]["alpha"] = [a1, (1.0 - a1) / 2.0, (1.0 - a1) / 2.0]
        data["reference"] = {"kind": "constant", "power_mw": _OPEN_LOOP_REFERENCE_MW}
        scenario = parse_scenario(data, data["name"])
    overrides = {"seed": seed}
    if duration_s is not None:
        overrides["duration_s"] = duration_s
    return scenario.with_overrides(**overrides)


def dynamic_point(demand_w: float | None, duration_s: float | None = None, seed: int = 1) -> dict:
    from windfarm_apc.tools.simulator import run_in_process

    scenario = derate_scenario(demand_w, duration_s, seed)
    summary = run_in_process(scenario).summary
    ids = sorted(summary["turbines"])
    return {
        "total_power_mw": summary["mean_power_mw"],
        "power_mw": [summary["turbines"][i]["mean_power_mw"] for i in ids],
        "rotor_wind_speed_m_s": [summary["turbines"][i]["mean_rotor_wind_speed_m_s"] for i in ids],
        "mean_thrust_n": [summary["turbines"][i]["mean_thrust_n"] for i in ids],
        "saturated_fraction": [summary["turbines"][i]["saturated_fraction"] for i in ids],
        "duration_s": scenario.duration_s,
        "warmup_s": scenario.warmup_s,
        "seed": scenario.seed,
    }


def _one(task: tuple) -> tuple:
    label, demand_w, duration_s, seed = task
    return label, steady_point(demand_w), dynamic_point(demand_w, duration_s, seed)


def derate_scan(
    demands_w: list[float] | None = None,
    duration_s: float | None = None,
    seed: int = 1,
    workers: int = 2,
) -> dict:
    """The scan: greedy, the named demands and the sweep (or ``demands_w``), each steady and
    dynamic, and each beside greedy (``change_vs_greedy_mw``)."""
    greedy_t1_w = float(default_greedy_curve().power_at(STUDY_WIND_SPEED_M_S))
    if demands_w is None:
        demands_w = [d * 1e6 for d in NAMED_DEMANDS_MW] + [f * greedy_t1_w for f in SWEEP_FRACTIONS]
    tasks = [("greedy", None, duration_s, seed)] + [
        (f"{d / 1e6:.3f}", float(d), duration_s, seed) for d in sorted(set(demands_w))
    ]
    if workers == 1:
        results = list(map(_one, tasks))
    else:
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            results = pool.map(_one, tasks)
    greedy_steady, greedy_dynamic = results[0][1], results[0][2]
    rows = []
    for (_, demand_w, *_), (_, steady, dynamic) in zip(tasks[1:], results[1:]):
        rows.append(
            {
                "t1_demand_mw": demand_w / 1e6,
                "t1_fraction_of_greedy": demand_w / greedy_t1_w,
                "steady": steady,
                "dynamic": dynamic,
                "steady_change_vs_greedy_mw": steady["total_power_mw"]
                - greedy_steady["total_power_mw"],
                "dynamic_change_vs_greedy_mw": dynamic["total_power_mw"]
                - greedy_dynamic["total_power_mw"],
            }
        )
    return {
        "farm": "study row: 3 x DTU 10 MW at 5 D, 9 m/s, TI 5 %, wake preset study",
        "t1_greedy_power_mw": greedy_t1_w / 1e6,
        "greedy": {"steady": greedy_steady, "dynamic": greedy_dynamic},
        "rows": rows,
    }


def derate_scan_markdown(result: dict, command: str) -> str:
    g = result["greedy"]
    lines = [
        "# T1 derated, T2 and T3 greedy: the farm's total power",
        "",
        f"`{command}`. {result['farm']}. Steady: the steady wake solve with T1 at the "
        "controller's settled operating point (power and Ct); dynamic: an in-process run "
        f"({g['dynamic']['duration_s']:g} s, mean after {g['dynamic']['warmup_s']:g} s, seed "
        f"{g['dynamic']['seed']}). Greedy: steady {g['steady']['total_power_mw']:.3f} MW, "
        f"dynamic {g['dynamic']['total_power_mw']:.3f} MW.",
        "",
        "| T1 demand MW (% of greedy) | T1 Ct | farm MW steady (vs greedy) | "
        "farm MW dynamic (vs greedy) | U2 / U3 m/s steady | T1 / T2 / T3 MW dynamic |",
        "|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        s, d = r["steady"], r["dynamic"]
        lines.append(
            f"| {r['t1_demand_mw']:.3f} ({100 * r['t1_fraction_of_greedy']:.0f} %) | "
            f"{s['ct'][0]:.3f} | {s['total_power_mw']:.3f} ({r['steady_change_vs_greedy_mw']:+.3f}) | "
            f"{d['total_power_mw']:.3f} ({r['dynamic_change_vs_greedy_mw']:+.3f}) | "
            f"{s['rotor_wind_speed_m_s'][1]:.2f} / {s['rotor_wind_speed_m_s'][2]:.2f} | "
            + " / ".join(f"{p:.2f}" for p in d["power_mw"])
            + " |"
        )
    return "\n".join(lines) + "\n"
