"""``windfarm-apc steady-farm``: the settled wake field of a farm in greedy operation.

Reads a layout (``windfarm_apc.base.layouts``: a CSV file with a header naming the columns
``x_m`` and ``y_m``, other columns ignored, blank lines and lines starting with ``#`` skipped;
or a named layout, ``grid:RxC``, ``staggered:RxC``, ``row:N``), solves the steady state with
``windfarm_apc_services.plant.farm.steady_state_farm`` (the sorted-sequential FLORIS-like solver, not a
dynamic run) and writes ``DIR/steady.json``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from windfarm_apc.base.layouts import LayoutSpec, layout_from_spec
from windfarm_apc.base.wake import WAKE_PRESETS
from windfarm_apc.tools.commands.simulate import SPACING_HELP, layout_spec, positive_float


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "steady-farm",
        help="settled wakes of a farm in greedy operation (steady wake model)",
        description="Solve the steady state of a farm in greedy operation with the plant's "
        "wake model (FLORIS-like gauss deficits, sorted-sequential solver) and write "
        "DIR/steady.json: per turbine its position, rotor-effective wind speed, power and Ct.",
    )
    parser.add_argument(
        "--layout",
        type=layout_spec,
        required=True,
        metavar="SPEC",
        help="CSV with a header naming the columns x_m and y_m [m], or a named layout: "
        "grid:RxC, staggered:RxC, row:N (along the wind)",
    )
    parser.add_argument(
        "--spacing-d", type=positive_float, metavar="D", dest="spacing_d", help=SPACING_HELP
    )
    parser.add_argument(
        "--wind-speed",
        type=float,
        default=9.0,
        metavar="U",
        help="free-stream hub-height wind speed [m/s] (default 9)",
    )
    parser.add_argument(
        "--ti",
        type=float,
        default=0.05,
        metavar="TI",
        help="ambient turbulence intensity as a fraction (default 0.05)",
    )
    parser.add_argument(
        "--wind-direction",
        type=float,
        default=270.0,
        metavar="DEG",
        help="where the wind comes from, deg clockwise from north (default "
        "270: from the west, blowing towards +x)",
    )
    parser.add_argument(
        "--preset",
        default="study",
        choices=sorted(WAKE_PRESETS),
        help="wake model parameters (default study)",
    )
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="output folder (created if missing)"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from windfarm_apc_services.plant.farm import steady_state_farm

    if not (math.isfinite(args.wind_speed) and args.wind_speed > 0.0):
        raise ValueError(f"--wind-speed must be > 0 m/s, got {args.wind_speed}")
    if not (math.isfinite(args.ti) and 0.0 <= args.ti < 1.0):
        raise ValueError(f"--ti is a fraction in [0, 1) (0.05 for 5 %), got {args.ti}")
    if not math.isfinite(args.wind_direction):
        raise ValueError(f"--wind-direction must be finite, got {args.wind_direction}")
    spec = args.layout if isinstance(args.layout, LayoutSpec) else str(args.layout)
    layout = layout_from_spec(
        spec, spacing_d=getattr(args, "spacing_d", None), wind_direction_deg=args.wind_direction
    )
    x, y = layout.positions()
    steady = steady_state_farm(
        x, y, args.wind_speed, args.ti, args.preset, wind_direction_deg=args.wind_direction
    )
    result = {
        "method": "steady_state_farm: sorted-sequential steady wake solver (greedy operation)",
        "layout": spec.text if isinstance(spec, LayoutSpec) else spec,
        "wake_preset": args.preset,
        "wind_speed_m_s": args.wind_speed,
        "turbulence_intensity": args.ti,
        "wind_direction_deg": args.wind_direction,
        "total_power_w": steady.total_power_w,
        "turbines": [
            {
                "id": layout.ids[i],
                "x_m": float(steady.x_m[i]),
                "y_m": float(steady.y_m[i]),
                "rotor_wind_speed_m_s": float(steady.rotor_wind_speed_m_s[i]),
                "power_w": float(steady.power_w[i]),
                "ct": float(steady.ct[i]),
                "turbulence_intensity": float(steady.turbulence_intensity[i]),
            }
            for i in range(steady.x_m.size)
        ],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "steady.json"
    path.write_text(json.dumps(result, indent=1))
    print(
        f"wrote {path}: {steady.x_m.size} turbines, {steady.total_power_w / 1e6:.3f} MW "
        f"(preset {args.preset}, {args.wind_speed:g} m/s, TI {args.ti:g})"
    )
    return 0
