"""``windfarm-apc calibrate-wakes``: the ``study`` wake preset against more of Table 3.

Beside the greedy total the preset is calibrated on, the downstream thrust ratios of cases 1-4:
T1 is derated (by the real controller, mode II, constant 9 m/s) to its Table 3 thrust ratio
against greedy, T2 and T3 run greedy, and the steady wake solve gives their thrust against the
greedy case. Three knobs with bounds (``STUDY_WAKE_KNOBS``), bounded least squares on the
relative residuals; the present preset and FLORIS's defaults are evaluated on the same targets,
and the fit is repeated with the greedy total our rotor would make in the LES's wakes (the LES
rotor's higher Cp taken out). Writes DIR/wake_calibration.json and DIR/wake_calibration.md.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import shlex
import time
from pathlib import Path

#: T1's Ct is matched to its Table 3 ratio within this (the thrust ratio at 9 m/s).
CT_TOLERANCE = 1e-4


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "calibrate-wakes",
        help="the study wake preset against Table 3's greedy total and thrust ratios",
        description="Evaluate and fit the 'study' wake preset (knobs alpha, ka, ti_ai, each "
        "bounded) on Table 3: the greedy total and the downstream thrust ratios of cases 1-4, "
        "with T1 derated by the controller to its thrust ratio. Writes "
        "DIR/wake_calibration.json and DIR/wake_calibration.md.",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--workers", type=int, default=2, choices=(1, 2), help="worker processes (default 2)"
    )
    parser.set_defaults(func=run)


def t1_point_at_ct(target_ct: float) -> tuple[float, float, float]:
    """(demand_w, power_w, ct) of T1 settled by the controller at 9 m/s with ``target_ct``:
    secant iterations on the demand (Ct rises with it)."""
    from windfarm_apc.tools.derate_scan import derated_operating_point
    from windfarm_apc.tools.wake_calibration import STUDY_WIND_SPEED_M_S
    from windfarm_apc_services.plant.farm import default_greedy_curve

    curve = default_greedy_curve()
    u = STUDY_WIND_SPEED_M_S
    greedy_w, greedy_ct = float(curve.power_at(u)), float(curve.ct_at(u))
    if not 0.0 < target_ct < greedy_ct:
        raise ValueError(f"T1's target Ct must be in (0, {greedy_ct:.4f}), got {target_ct}")
    d0 = greedy_w * target_ct / greedy_ct
    _, c0 = derated_operating_point(d0, u)
    d1 = min(d0 * 1.1, greedy_w)
    p1, c1 = derated_operating_point(d1, u)
    for _ in range(20):
        if abs(c1 - target_ct) < CT_TOLERANCE:
            return d1, p1, c1
        slope = (c1 - c0) / (d1 - d0) if d1 != d0 else greedy_ct / greedy_w
        d_next = min(max(d1 + (target_ct - c1) / slope, 0.05 * greedy_w), greedy_w)
        d0, c0 = d1, c1
        d1 = d_next
        p1, c1 = derated_operating_point(d1, u)
    raise ValueError(f"T1's Ct {target_ct:.4f} not reached (last {c1:.4f} at {d1 / 1e6:.3f} MW)")


def calibrate(workers: int = 2) -> dict:
    from windfarm_apc.base import wake as wk
    from windfarm_apc.tools import wake_calibration as farm
    from windfarm_apc_services.plant.farm import default_greedy_curve

    curve = default_greedy_curve()
    greedy_ct = float(curve.ct_at(farm.STUDY_WIND_SPEED_M_S))
    ratios = farm.study_t1_thrust_ratios()
    cases = sorted(ratios)
    targets_ct = [ratios[c] * greedy_ct for c in cases]
    if workers == 1:
        found = list(map(t1_point_at_ct, targets_ct))
    else:
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            found = pool.map(t1_point_at_ct, targets_ct)
    t1_points = {c: (p, ct) for c, (_, p, ct) in zip(cases, found)}
    t1 = {
        str(c): {"thrust_ratio": ratios[c], "demand_mw": d / 1e6, "power_mw": p / 1e6, "ct": ct}
        for c, (d, p, ct) in zip(cases, found)
    }
    preset = farm.study_wake_table3(wk.wake_params("study"), t1_points, curve)
    rotor = farm.rotor_difference(1e6 * preset["values"]["greedy_total_power_mw"], curve)
    consistent_w = rotor["rotor_consistent_target_mw"] * 1e6
    evaluations = {
        "study_preset": preset,
        "floris_preset": farm.study_wake_table3(wk.wake_params("floris"), t1_points, curve),
        "fit": farm.fit_study_wake_table3(t1_points, curve),
        "fit_rotor_consistent_total": farm.fit_study_wake_table3(t1_points, curve, consistent_w),
        "study_preset_on_rotor_consistent_total": farm.study_wake_table3(
            wk.wake_params("study"), t1_points, curve, consistent_w
        ),
        "two_knob_calibration_on_rotor_consistent_total": farm.study_wake_table3(
            farm.calibrate_study_wake(curve, total_power_w=consistent_w)[0],
            t1_points,
            curve,
            consistent_w,
        ),
        "fit_without_case2_t3": farm.fit_study_wake_table3(
            t1_points, curve, exclude=("case2_t3_thrust_vs_greedy",)
        ),
    }
    return {
        "farm": "study row: 3 x DTU 10 MW at 5 D, 9 m/s, TI 5 %; steady wake solve, T2 and T3 "
        "greedy, T1 at the controller's settled point for its Table 3 thrust ratio",
        "targets": [{"name": n, "value": v, "what": w} for n, v, w in farm.study_wake_targets()],
        "rotor_consistent_targets": [
            {"name": n, "value": v, "what": w} for n, v, w in farm.study_wake_targets(consistent_w)
        ],
        "residual": "model / target - 1, equal weights",
        "knobs": [
            {"name": k.name, "lower": k.lower, "upper": k.upper, "reason": k.reason}
            for k in farm.STUDY_WAKE_KNOBS
        ],
        "t1": t1,
        "evaluations": evaluations,
        "rotor_difference": rotor,
    }


def markdown(result: dict, command: str) -> str:
    ev = result["evaluations"]
    order = [
        ("study_preset", "study preset (total 9.834)"),
        ("floris_preset", "floris preset"),
        ("fit", "fit, total 9.834"),
        ("fit_without_case2_t3", "fit, total 9.834, without case 2 T3"),
        ("study_preset_on_rotor_consistent_total", "study preset, rotor-consistent total"),
        (
            "two_knob_calibration_on_rotor_consistent_total",
            "two-knob calibration on the rotor-consistent total",
        ),
        ("fit_rotor_consistent_total", "fit, rotor-consistent total"),
    ]
    rc = {t["name"]: t["value"] for t in result["rotor_consistent_targets"]}
    lines = [
        "# The study wake preset against Table 3",
        "",
        f"`{command}`. {result['farm']}. Residual: {result['residual']}.",
        "",
        "T1 (controller, 9 m/s): "
        + "; ".join(
            f"case {c} thrust ratio {t['thrust_ratio']:.3f}: demand {t['demand_mw']:.3f} MW, "
            f"{t['power_mw']:.3f} MW, Ct {t['ct']:.4f}"
            for c, t in result["t1"].items()
        )
        + ".",
        "",
        "| target | Table 3 | " + " | ".join(label for _, label in order) + " |",
        "|---|---|" + "---|" * len(order),
    ]
    for t in result["targets"]:
        n = t["name"]
        value = t["value"]
        if n == "greedy_total_power_mw":
            value_text = f"{value:.3f} (rotor-consistent {rc[n]:.3f})"
        else:
            value_text = f"{value:.3f}"
        cells = [
            f"{ev[key]['values'][n]:.3f} ({100 * ev[key]['residuals'][n]:+.1f} %)"
            for key, _ in order
        ]
        lines.append(f"| {n} | {value_text} | " + " | ".join(cells) + " |")
    lines.append(
        "| RMS residual | | "
        + " | ".join(f"{100 * ev[key]['rms_residual']:.1f} %" for key, _ in order)
        + " |"
    )
    lines.append(
        "| alpha / ka / ti_ai | | "
        + " | ".join(
            " / ".join(f"{ev[key]['params'][k]:.4g}" for k in ("alpha", "ka", "ti_ai"))
            for key, _ in order
        )
        + " |"
    )
    lines.append(
        "| case 3: U2 / U3 change (Table 3: +16.8 / +2.2 %) | | "
        + " | ".join(
            f"{100 * ev[key]['cases'][3]['u2_change']:+.1f} / "
            f"{100 * ev[key]['cases'][3]['u3_change']:+.1f} %"
            for key, _ in order
        )
        + " |"
    )
    lines.append(
        "| case 3: farm vs greedy MW (Table 3: +0.146) | | "
        + " | ".join(f"{ev[key]['cases'][3]['gain_vs_greedy_mw']:+.3f}" for key, _ in order)
        + " |"
    )
    lines += ["", "Knobs:", ""]
    for k in result["knobs"]:
        fitted = [ev[key] for key in ("fit", "fit_rotor_consistent_total")]
        at = [next(x for x in f["knobs"] if x["name"] == k["name"])["at_bound"] for f in fitted]
        lines.append(
            f"- `{k['name']}` in [{k['lower']}, {k['upper']}]"
            + (" (the fits end at a bound)" if all(at) else "")
            + f": {k['reason']}."
        )
    r = result["rotor_difference"]
    lines += [
        "",
        f"Rotor: Cp max ours {r['cp_max_ours']:.4f}, LES {r['cp_max_les']:.3f} (x "
        f"{r['cp_scale']:.4f}; air density x {r['air_density_scale']:.4f}). The study preset's "
        f"wakes with the LES's Cp: greedy {r['greedy_total_same_wakes_les_cp_mw']:.3f} MW "
        f"({r['greedy_total_same_wakes_les_cp_and_density_mw']:.3f} with its density); the "
        f"total our rotor would make where the LES's made 9.834 MW: "
        f"{r['rotor_consistent_target_mw']:.3f} MW "
        f"({r['rotor_consistent_target_with_density_mw']:.3f}). T1's greedy thrust: ours "
        f"{r['t1_greedy_thrust_ours_n'] / 1e5:.2f}e5 N (Ct {r['t1_ct_ours']:.3f}), LES "
        f"{r['t1_greedy_thrust_les_n'] / 1e5:.2f}e5 N (Ct {r['t1_ct_implied_by_les_thrust']:.3f} "
        f"at 9 m/s). One rotor at one Ct would put P ~ F^1.5: T1 "
        f"{r['les_t1_power_if_one_rotor_mw']:.2f} MW of the 9.834, Cp "
        f"{r['les_t1_cp_if_one_rotor']:.3f} (above the LES's {r['cp_max_les']}): the LES's "
        "thrusts and powers do not close with one rotor.",
    ]
    return "\n".join(lines) + "\n"


def write_calibration(out: Path, workers: int, command: str) -> tuple[dict, str]:
    """Run the calibration and write OUT/wake_calibration.json and .md (``paper`` writes them
    beside Table 3 too); returns the result and its markdown."""
    started = time.perf_counter()
    result = calibrate(workers)
    result["command"] = command
    result["wall_s"] = time.perf_counter() - started
    out.mkdir(parents=True, exist_ok=True)
    (out / "wake_calibration.json").write_text(json.dumps(result, indent=1))
    text = markdown(result, command)
    (out / "wake_calibration.md").write_text(text)
    return result, text


def run(args: argparse.Namespace) -> int:
    argv = ["calibrate-wakes", "--out", str(args.out)]
    command = "windfarm-apc " + " ".join(shlex.quote(a) for a in argv)
    result, text = write_calibration(args.out, args.workers, command)
    print(text)
    print(f"wrote {args.out / 'wake_calibration.json'} ({result['wall_s']:.0f} s)")
    return 0
