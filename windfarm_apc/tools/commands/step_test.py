"""``windfarm-apc step-test``: the study's section 3.2 single-turbine demand-step test."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _ti(text: str) -> float:
    value = float(text)
    if value not in (0.0, 0.05):
        raise argparse.ArgumentTypeError(f"--ti must be 0 or 0.05 (the study's cases), got {text}")
    return value


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "step-test",
        help="the study's single-turbine demand-step test at 9 m/s",
        description="Apply a sequence of demand steps (within and beyond what 9 m/s allows) to "
        "one turbine under the power-tracking controller, and measure the fastest demand ramps "
        "it follows as a pure one-sample delay. Writes DIR/step_test.json and DIR/step_test.png.",
    )
    parser.add_argument(
        "--mode",
        choices=["I", "II"],
        required=True,
        help="torque mode: I = P_dem/omega, II = min(greedy, P_dem/omega)",
    )
    parser.add_argument("--ti", type=_ti, required=True, help="turbulence intensity: 0 or 0.05")
    parser.add_argument("--seed", type=int, default=1, help="turbulence seed (default 1)")
    parser.add_argument(
        "--pitch-rate",
        type=float,
        default=10.0,
        metavar="DEG_S",
        help="maximum pitch rate [deg/s]: 10 (study's table, default) or 2.5 (the authors' code)",
    )
    parser.add_argument(
        "--speed-margin",
        type=float,
        default=0.05,
        metavar="FRACTION",
        help="pitch loop regulates this fraction above the table's speed "
        "reference (default 0.05; 0 = the study's law taken literally)",
    )
    parser.add_argument(
        "--mode-i-latch",
        action="store_true",
        help="run the saturation latch in mode I too (this code's earlier mode I; the study's "
        "mode I is forced tracking, the latch is mode II's)",
    )
    parser.add_argument(
        "--turbine-controller",
        choices=["study", "rosco"],
        default="study",
        help="the study's power-tracking controller (default) or NREL ROSCO (the rosco extra; "
        "--mode then only picks the study's figures to print beside it)",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from windfarm_apc.tools.plotting import plt, shade_true
    from windfarm_apc.tools.single_turbine import step_test

    if not 0.0 < args.pitch_rate <= 20.0:
        raise ValueError(f"--pitch-rate must be in (0, 20] deg/s, got {args.pitch_rate}")
    result = step_test(
        args.mode,
        args.ti,
        seed=args.seed,
        max_pitch_rate_deg_s=args.pitch_rate,
        speed_reference_margin=args.speed_margin,
        saturation_latch_in_mode_i=args.mode_i_latch,
        turbine_controller=args.turbine_controller,
    )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "step_test.json").write_text(json.dumps(result.summary, indent=1))
    if args.turbine_controller == "rosco":
        from windfarm_apc.tools.commands.rosco_comparison import compare

        comparison = compare(args.ti, args.seed)
        (args.out / "step_comparison.json").write_text(json.dumps(comparison, indent=1))
        _print_comparison(comparison)

    t = result.time_s
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    axes[0].plot(t, result.p_dem_w / 1e6, label="P_dem", drawstyle="steps-post")
    axes[0].plot(t, result.p_gen_w / 1e6, label="P_gen")
    axes[0].set_ylabel("power [MW]")
    axes[1].plot(t, result.generator_speed_rad_s * 60 / (2 * 3.141592653589793), color="tab:green")
    axes[1].set_ylabel("generator speed [rpm]")
    axes[2].plot(t, result.pitch_deg, color="tab:purple")
    axes[2].set_ylabel("pitch [deg]")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        shade_true(ax, t, result.saturated)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    who = "ROSCO" if args.turbine_controller == "rosco" else f"mode {args.mode}"
    fig.suptitle(f"Demand steps at 9 m/s, {who}, TI {args.ti:.0%}")
    fig.tight_layout()
    fig.savefig(args.out / "step_test.png", dpi=110)
    plt.close(fig)

    s = result.summary
    print(f"{'':18}{'ours':>10}{'study':>10}")
    print(f"{'rate up [kW/s]':18}{s['rate_up_kw_s']:>10.0f}{s['study_rate_up_kw_s']:>10.0f}")
    print(f"{'rate down [kW/s]':18}{s['rate_down_kw_s']:>10.0f}{s['study_rate_down_kw_s']:>10.0f}")
    rms = s["delay_fit_rms_w"]
    print(
        f"delay-fit RMS {rms / 1e3:.1f} kW, saturated {s['saturated_fraction']:.1%} of the time"
        if rms is not None
        else "always saturated"
    )
    if s["stalled_at_s"] is not None:
        print(
            f"stalled at {s['stalled_at_s']:.1f} s (forced tracking beyond the wind); delay-fit "
            f"RMS before it {s['delay_fit_rms_before_stall_w'] / 1e3:.1f} kW"
        )
    return 0


def _cell(value) -> str:
    return f"{value:>10.1f}" if value is not None else f"{'-':>10}"


def _print_comparison(comparison: dict) -> None:
    study, rosco = comparison["study"], comparison["rosco"]
    print(f"step sequence at 9 m/s, TI {comparison['ti']:.0%}: {'study':>10}{'ROSCO':>10}")
    for key in (
        "settling_median_s",
        "settling_worst_s",
        "overshoot_worst_kw",
        "pitch_travel_deg",
        "del_thrust_m4_kn",
        "del_thrust_m10_kn",
        "del_shaft_torque_m4_knm",
        "del_shaft_torque_m10_knm",
    ):
        print(f"{key:32}{_cell(study[key])}{_cell(rosco[key])}")
