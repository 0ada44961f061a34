"""``windfarm-apc steady-farm``: the settled wake field of a farm in greedy operation.

Reads a layout (CSV with a header naming the columns ``x_m`` and ``y_m``; other columns are
ignored, blank lines and lines starting with ``#`` skipped), solves the steady state with
``windfarm_apc_services.plant.farm.steady_state_farm`` (the sorted-sequential FLORIS-like solver, not a
dynamic run) and writes ``DIR/steady.json``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from windfarm_apc.base.wake import WAKE_PRESETS


def parse_layout_csv(text: str, source: str = "<layout>") -> tuple[np.ndarray, np.ndarray]:
    """(x_m, y_m) from CSV text; ValueError naming ``source``, the line and the problem."""
    rows = []
    for line_number, line in enumerate(text.splitlines(), start=1):
        if line.strip() and not line.lstrip().startswith("#"):
            rows.append((line_number, line))
    if not rows:
        raise ValueError(f"{source}: empty layout (no header 'x_m,y_m', no turbines)")
    header_line, header_text = rows[0]
    header = [name.strip() for name in next(csv.reader(io.StringIO(header_text)))]
    for name in ("x_m", "y_m"):
        if name not in header:
            raise ValueError(
                f"{source}: line {header_line}: missing column {name!r} in the header "
                f"(found {', '.join(repr(h) for h in header)})"
            )
    if len(set(header)) != len(header):
        raise ValueError(f"{source}: line {header_line}: a column name appears twice")
    columns = {name: header.index(name) for name in ("x_m", "y_m")}
    x, y, seen = [], [], {}
    for line_number, line in rows[1:]:
        fields = [field.strip() for field in next(csv.reader(io.StringIO(line)))]
        if len(fields) != len(header):
            raise ValueError(
                f"{source}: line {line_number}: {len(fields)} fields, the header has {len(header)}"
            )
        values = []
        for name, column in columns.items():
            try:
                value = float(fields[column])
            except ValueError:
                raise ValueError(
                    f"{source}: line {line_number}: {name} {fields[column]!r} is not a number"
                ) from None
            if not math.isfinite(value):
                raise ValueError(
                    f"{source}: line {line_number}: {name} {fields[column]!r} is not finite"
                )
            values.append(value)
        position = (values[0], values[1])
        if position in seen:
            raise ValueError(
                f"{source}: line {line_number}: turbine at ({position[0]:g}, {position[1]:g}) m "
                f"duplicates the one on line {seen[position]}"
            )
        seen[position] = line_number
        x.append(values[0])
        y.append(values[1])
    if not x:
        raise ValueError(f"{source}: no turbines after the header")
    return np.array(x), np.array(y)


def read_layout_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        text = Path(path).read_text()
    except OSError as error:
        raise ValueError(f"{path}: cannot read the layout: {error.strerror}") from None
    return parse_layout_csv(text, str(path))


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
        type=Path,
        required=True,
        metavar="FILE",
        help="CSV with a header naming the columns x_m and y_m [m]",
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
    x, y = read_layout_csv(args.layout)
    steady = steady_state_farm(
        x, y, args.wind_speed, args.ti, args.preset, wind_direction_deg=args.wind_direction
    )
    result = {
        "method": "steady_state_farm: sorted-sequential steady wake solver (greedy operation)",
        "layout": str(args.layout),
        "wake_preset": args.preset,
        "wind_speed_m_s": args.wind_speed,
        "turbulence_intensity": args.ti,
        "wind_direction_deg": args.wind_direction,
        "total_power_w": steady.total_power_w,
        "turbines": [
            {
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
