"""``windfarm-apc power-curve``: the greedy turbine's steady states, found in closed loop."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "power-curve",
        help="steady states of the greedy turbine from 4 to 25 m/s",
        description="Run the DTU 10 MW rotor under its own controller (demand = rated power, "
        "i.e. greedy) at constant wind speeds from 4 to 25 m/s in 0.5 m/s steps until it "
        "settles, and write DIR/power_curve.json and DIR/power_curve.png.",
    )
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="output folder (created if missing)"
    )
    parser.add_argument(
        "--turbine-controller",
        choices=["study", "rosco"],
        default="study",
        help="the study's controller (default) or NREL ROSCO (the rosco extra); with rosco "
        "the curve is compared with the shipped one (DIR/power_curve_vs_study.json)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from windfarm_apc.tools.plotting import plt
    from windfarm_apc.tools.single_turbine import greedy_power_curve

    args.out.mkdir(parents=True, exist_ok=True)
    curve = (
        greedy_power_curve(turbine_controller="rosco")
        if args.turbine_controller == "rosco"
        else greedy_power_curve()
    )
    (args.out / "power_curve.json").write_text(json.dumps(curve, indent=1))
    if args.turbine_controller == "rosco":
        _compare_with_study(curve, args.out)

    speeds = [p["wind_speed_m_s"] for p in curve]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for ax, key, label, scale in (
        (axes[0, 0], "power_w", "generator power [MW]", 1e-6),
        (axes[0, 1], "ct", "thrust coefficient [-]", 1.0),
        (axes[1, 0], "pitch_deg", "pitch [deg]", 1.0),
        (axes[1, 1], "tip_speed_ratio", "tip-speed ratio [-]", 1.0),
    ):
        ax.plot(speeds, [p[key] * scale for p in curve], "o-", ms=3)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("wind speed [m/s]")
    who = "NREL ROSCO" if args.turbine_controller == "rosco" else "its own controller"
    fig.suptitle(f"DTU 10 MW, greedy operation under {who} (closed loop)")
    fig.tight_layout()
    fig.savefig(args.out / "power_curve.png", dpi=110)
    plt.close(fig)
    at9 = next(p for p in curve if p["wind_speed_m_s"] == 9.0)
    print(
        f"wrote {args.out / 'power_curve.json'} ({len(curve)} points); at 9 m/s: "
        f"{at9['power_w'] / 1e6:.3f} MW, TSR {at9['tip_speed_ratio']:.2f}, "
        f"pitch {at9['pitch_deg']:.2f} deg, Ct {at9['ct']:.3f}"
    )
    return 0


def _compare_with_study(curve: list[dict], out: Path) -> None:
    """ROSCO's greedy power against the shipped curve (the study's controller), 5-11 m/s."""
    from windfarm_apc.base import dtu10mw

    ours = dtu10mw.greedy_power_curve()
    rows = []
    for point in curve:
        u = point["wind_speed_m_s"]
        if 5.0 <= u <= 11.0:
            study = float(np.interp(u, ours["wind_speed_m_s"], ours["power_w"]))
            rows.append(
                {
                    "wind_speed_m_s": u,
                    "rosco_power_w": point["power_w"],
                    "study_power_w": study,
                    "relative_difference": point["power_w"] / study - 1.0,
                }
            )
    worst = max(rows, key=lambda r: abs(r["relative_difference"]))
    (out / "power_curve_vs_study.json").write_text(
        json.dumps({"points": rows, "worst": worst}, indent=1)
    )
    print(
        f"ROSCO vs the study's controller, 5-11 m/s: worst {worst['relative_difference']:+.2%} "
        f"at {worst['wind_speed_m_s']} m/s"
    )
