"""The "study" wake preset's calibration to the study's LES (Table 3), and the study's row.

Only tools use it (``windfarm-apc calibrate-wakes``, ``derate-scan``, the tests): the plant's
steady solve (``windfarm_apc_services.plant.farm.steady_state_farm``) is run on the study's
three turbines and the wake model's knobs are fitted to the study's greedy power and thrusts
(docs/physics.md, "Wake presets").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base import wake as wk
from windfarm_apc.base.rotor import RotorParams
from windfarm_apc.base.wake import WakeParams
from windfarm_apc_services.plant.farm import (
    GreedyCurve,
    SteadyFarm,
    as_greedy_curve,
    steady_state_farm,
)

# --- the study's row and the "study" wake preset's calibration ---
#: The study's greedy case (Table 3, case 4): 3 turbines in a row at 5 D, 9 m/s, TI 5 %.
STUDY_GREEDY_TOTAL_POWER_W = 9.834e6
STUDY_GREEDY_MEAN_THRUST_N = (11.70e5, 5.01e5, 5.73e5)
STUDY_SPACING_D = 5.0
STUDY_WIND_SPEED_M_S = 9.0
STUDY_TURBULENCE_INTENSITY = 0.05


def study_row_layout(rotor_diameter_m: float = dtu10mw.ROTOR_DIAMETER_M) -> tuple[list, list]:
    """The study's three turbines, west to east, 5 D apart."""
    spacing_m = STUDY_SPACING_D * rotor_diameter_m
    return [0.0, spacing_m, 2.0 * spacing_m], [0.0, 0.0, 0.0]


def calibrate_study_wake(
    greedy_curve: GreedyCurve | Mapping[str, object] | None = None,
    base: WakeParams = wk.FLORIS_WAKE,
    tolerance: float = 1e-9,
    total_power_w: float = STUDY_GREEDY_TOTAL_POWER_W,
) -> tuple[WakeParams, SteadyFarm]:
    """Fit ``alpha`` (near-wake length) and ``ka`` (far-wake expansion) of ``base`` to the LES.

    Two targets for the study's greedy case (Table 3, case 4, TI 5 %): the farm's total power,
    9.834 MW, and the split between the two waked turbines, taken from their mean thrusts
    (5.01 and 5.73 x 1e5 N): in region 2 both run at the same Ct, so thrust scales with U^2
    and ``U3 / U2 = sqrt(5.73 / 5.01) = 1.069``. Damped Newton iterations on the two
    residuals (total power in MW, speed ratio) with a finite-difference Jacobian, from
    FLORIS's values; returns the fitted parameters and the fitted steady state.
    ``total_power_w`` replaces the LES's total (e.g. by the one our rotor would make in the
    LES's wakes, ``rotor_difference``).
    """
    curve = as_greedy_curve(greedy_curve)
    x, y = study_row_layout()
    ratio_target = math.sqrt(STUDY_GREEDY_MEAN_THRUST_N[2] / STUDY_GREEDY_MEAN_THRUST_N[1])

    def solve(knobs: np.ndarray) -> SteadyFarm:
        params = replace(base, alpha=float(knobs[0]), ka=float(knobs[1]))
        return steady_state_farm(
            x, y, STUDY_WIND_SPEED_M_S, STUDY_TURBULENCE_INTENSITY, params, curve
        )

    def residual(knobs: np.ndarray) -> np.ndarray:
        steady = solve(knobs)
        u = steady.rotor_wind_speed_m_s
        return np.array(
            [
                (steady.total_power_w - total_power_w) / 1e6,
                u[2] / u[1] - ratio_target,
            ]
        )

    knobs = np.array([base.alpha, base.ka])
    r = residual(knobs)
    for _ in range(50):
        if np.max(np.abs(r)) < tolerance:
            break
        jacobian = np.empty((2, 2))
        for k in range(2):
            h = 1e-6 * max(abs(knobs[k]), 1.0)
            bumped = knobs.copy()
            bumped[k] += h
            jacobian[:, k] = (residual(bumped) - r) / h
        step = np.linalg.solve(jacobian, -r)
        scale = 1.0
        while scale > 1e-3:  # halve the step until the residual falls and the knobs stay > 0
            trial = knobs + scale * step
            if np.all(trial > 0.0):
                r_trial = residual(trial)
                if np.max(np.abs(r_trial)) < np.max(np.abs(r)):
                    break
            scale *= 0.5
        knobs, r = trial, r_trial
    else:
        raise ValueError("calibrate_study_wake: no convergence")
    params = replace(base, alpha=float(knobs[0]), ka=float(knobs[1]))
    return params, solve(knobs)


# --- the calibration on more of Table 3: the downstream thrust ratios of cases 1-4 ---
#: Table 3's mean thrusts [N] of T1 / T2 / T3 in the cases the extended calibration uses: the
#: closed-loop cases 1-3 and greedy case 4 (case 0, open loop, asks T2 and T3 for less than
#: they can make, so their thrust is not the greedy one).
STUDY_CASE_MEAN_THRUST_N = {
    1: (8.50e5, 6.50e5, 6.07e5),
    2: (10.33e5, 5.62e5, 5.19e5),
    3: (8.14e5, 6.83e5, 5.99e5),
    4: STUDY_GREEDY_MEAN_THRUST_N,
}
#: The LES rotor's maximum power coefficient and air density (ours: the rotor tables' 0.470 and
#: 1.225 kg/m^3).
LES_ROTOR_CP_MAX = 0.495
LES_AIR_DENSITY_KG_M3 = 1.23


@dataclass(frozen=True)
class WakeKnob:
    """One parameter of ``WakeParams`` the calibration may move, its bounds and their reason."""

    name: str
    lower: float
    upper: float
    reason: str


#: The three knobs of the extended calibration and their bounds (docs/physics.md, "Wake
#: presets"). Everything else stays FLORIS's.
STUDY_WAKE_KNOBS = (
    WakeKnob(
        "alpha",
        0.58,
        2.196,
        "how fast ambient turbulence shortens the near wake (x0); from FLORIS's 0.58 "
        "(Bastankhah & Porte-Agel 2016, alpha* = 4 alpha = 2.32; the LES recovers faster than "
        "FLORIS's defaults, 9.834 against 7.88 MW, so not slower) up to the value at which the "
        "far wake would start 2 D behind a rotor at Ct 0.777, TI 5 %: closer than that the "
        "Gaussian far-wake form has no support",
    ),
    WakeKnob(
        "ka",
        0.38,
        0.76,
        "how fast the far wake widens with turbulence (k = ka TI + kb); from the published fits "
        "of this form (FLORIS 0.38, Niayifar & Porte-Agel 2016 0.3837) to twice them",
    ),
    WakeKnob(
        "ti_ai",
        wk.TI_AI_RANGE[0],
        wk.TI_AI_RANGE[1],
        "how strongly the wake-added turbulence follows the source's axial induction (derating "
        "T1 lowers T2's turbulence, so T2's wake recovers more slowly); the published "
        "Crespo-Hernandez exponents, FLORIS 0.8 and Crespo & Hernandez 1996 0.8325",
    ),
)


def study_wake_targets(
    total_power_w: float = STUDY_GREEDY_TOTAL_POWER_W,
) -> list[tuple[str, float, str]]:
    """The targets (name, value, what it is) from Table 3.

    In greedy operation (T2, T3 in region 2 at one Ct) and with T2, T3 saturated to greedy in
    cases 1-3 (as the study reports), a downstream turbine's thrust scales with U^2, so the
    ratio of its mean thrust in case c to case 4 is its (U_c / U_4)^2 whatever the rotor's Ct.
    """
    f = STUDY_CASE_MEAN_THRUST_N
    targets = [
        ("greedy_total_power_mw", total_power_w / 1e6, "case 4, farm mean power"),
        ("case4_t3_over_t2_thrust", f[4][2] / f[4][1], "case 4, T3 over T2 mean thrust"),
    ]
    for c in (1, 2, 3):
        for i, name in ((1, "t2"), (2, "t3")):
            targets.append(
                (
                    f"case{c}_{name}_thrust_vs_greedy",
                    f[c][i] / f[4][i],
                    f"case {c} over case 4, {name.upper()} mean thrust, with T1's thrust at "
                    f"{f[c][0] / f[4][0]:.3f} of greedy",
                )
            )
    return targets


def study_t1_thrust_ratios() -> dict[int, float]:
    """T1's mean thrust in cases 1-3 over greedy case 4 (Table 3): the derating to impose."""
    f = STUDY_CASE_MEAN_THRUST_N
    return {c: f[c][0] / f[4][0] for c in (1, 2, 3)}


def study_wake_table3(
    params: WakeParams,
    t1_points: Mapping[int, tuple[float, float]],
    greedy_curve: GreedyCurve | Mapping[str, object] | None = None,
    total_power_w: float = STUDY_GREEDY_TOTAL_POWER_W,
) -> dict:
    """The model's values of ``study_wake_targets`` and the relative residuals.

    ``t1_points`` maps cases 1-3 to T1's settled ``(power_w, ct)`` at its Table 3 thrust ratio
    (the controller's, e.g. ``windfarm-apc calibrate-wakes``); T2 and T3 run greedy.
    Residuals are ``model / target - 1``.
    """
    if sorted(t1_points) != [1, 2, 3]:
        raise ValueError(f"t1_points must give cases 1, 2, 3, got {sorted(t1_points)}")
    curve = as_greedy_curve(greedy_curve)
    x, y = study_row_layout()

    def solve(point=None) -> SteadyFarm:
        points = None if point is None else {0: lambda _u, p=point: (float(p[0]), float(p[1]))}
        return steady_state_farm(
            x,
            y,
            STUDY_WIND_SPEED_M_S,
            STUDY_TURBULENCE_INTENSITY,
            params,
            curve,
            operating_points=points,
        )

    def thrust(steady: SteadyFarm) -> np.ndarray:  # / (0.5 rho A): ratios only
        return steady.ct * steady.rotor_wind_speed_m_s**2

    greedy = solve()
    f_greedy = thrust(greedy)
    values = {
        "greedy_total_power_mw": greedy.total_power_w / 1e6,
        "case4_t3_over_t2_thrust": float(f_greedy[2] / f_greedy[1]),
    }
    cases = {}
    for c in (1, 2, 3):
        steady = solve(t1_points[c])
        f = thrust(steady)
        values[f"case{c}_t2_thrust_vs_greedy"] = float(f[1] / f_greedy[1])
        values[f"case{c}_t3_thrust_vs_greedy"] = float(f[2] / f_greedy[2])
        u = steady.rotor_wind_speed_m_s
        cases[c] = {
            "t1_ct": float(steady.ct[0]),
            "t1_power_mw": float(steady.power_w[0]) / 1e6,
            "rotor_wind_speed_m_s": [float(v) for v in u],
            "turbulence_intensity": [float(v) for v in steady.turbulence_intensity],
            "u2_change": float(u[1] / greedy.rotor_wind_speed_m_s[1] - 1.0),
            "u3_change": float(u[2] / greedy.rotor_wind_speed_m_s[2] - 1.0),
            "total_power_mw": steady.total_power_w / 1e6,
            "gain_vs_greedy_mw": (steady.total_power_w - greedy.total_power_w) / 1e6,
        }
    targets = study_wake_targets(total_power_w)
    residuals = {name: values[name] / target - 1.0 for name, target, _ in targets}
    r = np.array(list(residuals.values()))
    return {
        "params": {k.name: float(getattr(params, k.name)) for k in STUDY_WAKE_KNOBS},
        "values": values,
        "residuals": residuals,
        "rms_residual": float(np.sqrt(np.mean(r * r))),
        "greedy": {
            "rotor_wind_speed_m_s": [float(v) for v in greedy.rotor_wind_speed_m_s],
            "power_mw": [float(v) / 1e6 for v in greedy.power_w],
            "turbulence_intensity": [float(v) for v in greedy.turbulence_intensity],
        },
        "cases": cases,
    }


def fit_study_wake_table3(
    t1_points: Mapping[int, tuple[float, float]],
    greedy_curve: GreedyCurve | Mapping[str, object] | None = None,
    total_power_w: float = STUDY_GREEDY_TOTAL_POWER_W,
    base: WakeParams = wk.FLORIS_WAKE,
    knobs: tuple[WakeKnob, ...] = STUDY_WAKE_KNOBS,
    exclude: tuple[str, ...] = (),
) -> dict:
    """Bounded least squares of ``knobs`` on all of ``study_wake_targets`` (equal weights on
    the relative residuals), from a 3 x 3 grid of starts over the first two knobs' bounds (the
    problem has several local minima); returns the best, as ``study_wake_table3`` plus the
    knobs' bounds, which ones end at a bound, and the Jacobian of the residuals. Targets named
    in ``exclude`` are left out of the fit (their residuals are still reported)."""
    from scipy.optimize import least_squares

    curve = as_greedy_curve(greedy_curve)
    lower = np.array([k.lower for k in knobs])
    upper = np.array([k.upper for k in knobs])
    all_names = [name for name, _, _ in study_wake_targets(total_power_w)]
    unknown = sorted(set(exclude) - set(all_names))
    if unknown:
        raise ValueError(f"exclude: unknown targets {unknown}; valid: {all_names}")
    names = [n for n in all_names if n not in exclude]

    def params_of(v: np.ndarray) -> WakeParams:
        return replace(
            base, **{k.name: float(np.clip(x, k.lower, k.upper)) for k, x in zip(knobs, v)}
        )

    def residual(v: np.ndarray) -> np.ndarray:
        res = study_wake_table3(params_of(v), t1_points, curve, total_power_w)["residuals"]
        return np.array([res[n] for n in names])

    best = None
    minima = []
    for f0 in (0.15, 0.5, 0.85):
        for f1 in (0.15, 0.5, 0.85):
            start = lower + (upper - lower) * np.array([f0, f1] + [0.5] * (len(knobs) - 2))
            sol = least_squares(residual, start, bounds=(lower, upper), x_scale=upper - lower)
            minima.append(
                {
                    "start": [float(v) for v in start],
                    "knobs": [float(v) for v in sol.x],
                    "rms_residual": float(np.sqrt(2.0 * sol.cost / len(names))),
                }
            )
            if best is None or sol.cost < best.cost:
                best = sol
    result = study_wake_table3(params_of(best.x), t1_points, curve, total_power_w)
    span = upper - lower
    result["knobs"] = [
        {
            "name": k.name,
            "value": float(x),
            "lower": k.lower,
            "upper": k.upper,
            "at_bound": bool(min(x - k.lower, k.upper - x) < 1e-3 * s),
            "reason": k.reason,
        }
        for k, x, s in zip(knobs, best.x, span)
    ]
    result["excluded_targets"] = list(exclude)
    result["starts"] = minima  # each start's minimum: the problem has several
    result["jacobian"] = {
        n: {k.name: float(best.jac[i, j]) for j, k in enumerate(knobs)} for i, n in enumerate(names)
    }
    return result


def rotor_difference(
    steady_greedy_total_w: float,
    greedy_curve: GreedyCurve | Mapping[str, object] | None = None,
    rotor: RotorParams | None = None,
) -> dict:
    """What the LES rotor's Cp (0.495 against ours) and air density mean for the calibration
    target: the greedy total our wakes would give with the LES's rotor (all three turbines at
    their optimum in region 2, so every power scales by rho Cp), the total for our rotor that
    is consistent with the LES's 9.834 MW, and whether Table 3's thrusts close with one rotor."""
    curve = as_greedy_curve(greedy_curve)
    rotor = rotor if rotor is not None else RotorParams()
    u = STUDY_WIND_SPEED_M_S
    half_rho_area = 0.5 * rotor.air_density_kg_m3 * math.pi * rotor.rotor_radius_m**2
    cp_ours = float(curve.power_at(u)) / (half_rho_area * u**3)
    ct_ours = float(curve.ct_at(u))
    cp_scale = LES_ROTOR_CP_MAX / cp_ours
    rho_scale = LES_AIR_DENSITY_KG_M3 / rotor.air_density_kg_m3
    f = np.array(STUDY_GREEDY_MEAN_THRUST_N)
    # with one rotor at one Ct in region 2, P_i ~ U_i^3 ~ F_i^1.5: T1's share of 9.834 MW
    t1_share_mw = STUDY_GREEDY_TOTAL_POWER_W / 1e6 * f[0] ** 1.5 / np.sum(f**1.5)
    les_half_rho_area = half_rho_area * rho_scale
    return {
        "cp_max_ours": cp_ours,
        "cp_max_les": LES_ROTOR_CP_MAX,
        "cp_scale": cp_scale,
        "air_density_scale": rho_scale,
        "greedy_total_same_wakes_les_cp_mw": steady_greedy_total_w * cp_scale / 1e6,
        "greedy_total_same_wakes_les_cp_and_density_mw": steady_greedy_total_w
        * cp_scale
        * rho_scale
        / 1e6,
        "rotor_consistent_target_mw": STUDY_GREEDY_TOTAL_POWER_W / cp_scale / 1e6,
        "rotor_consistent_target_with_density_mw": STUDY_GREEDY_TOTAL_POWER_W
        / (cp_scale * rho_scale)
        / 1e6,
        "t1_greedy_thrust_ours_n": half_rho_area * ct_ours * u**2,
        "t1_greedy_thrust_les_n": float(f[0]),
        "t1_ct_implied_by_les_thrust": float(f[0]) / (les_half_rho_area * u**2),
        "t1_ct_ours": ct_ours,
        "les_t1_power_if_one_rotor_mw": float(t1_share_mw),
        "les_t1_cp_if_one_rotor": float(t1_share_mw * 1e6 / (les_half_rho_area * u**3)),
    }
