"""Farm layouts: where the turbines stand, from a CSV file or a named layout.

One home for layout parsing: the scenarios (``layout:``), ``windfarm-apc up --layout``,
``windfarm-apc simulate --layout`` and ``windfarm-apc steady-farm --layout`` all read a layout
here. Pure: no I/O beyond reading the file a layout names.

A layout is given as

- ``row:N``: N turbines one behind the other along the inflow (downwind of the first), at
  ``ROW_SPACING_D`` (5 rotor diameters, the study's spacing) unless told otherwise: every
  turbine is waked by the one before it, whatever the wind direction;
- ``grid:RxC``: R rows of C turbines, at ``GRID_SPACING_D`` (7 rotor diameters) unless told
  otherwise. The grid is fixed on the map, as a farm's foundations are: a row runs west to
  east (along +x), the rows follow each other south to north (along +y). Turbine (r, c)
  (from 0) stands at ``x = c s``, ``y = r s`` and is ``T{r C + c + 1}``: T1 in the south-west
  corner, the ids counting along the rows. With the default inflow (from the west, 270 deg)
  the wind blows along the rows and every turbine but the first of its row is waked; from the
  south (180 deg) it blows along the columns instead;
- ``staggered:RxC``: the grid with every second row (r odd) shifted east by half a spacing;
- a CSV file: a header naming the columns ``x_m`` and ``y_m`` [m] and optionally ``id``
  (other columns are ignored, blank lines and lines starting with ``#`` skipped); without an
  ``id`` column the turbines are T1..TN in the file's order.

Every layout is checked: at least one turbine and at most ``MAX_TURBINES``, finite
coordinates, unique ids, and no two turbines closer than ``MIN_SEPARATION_D`` rotor
diameters (their rotors would overlap); a ``ValueError`` names the problem and where it is
(the file's line, the two turbines).
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from windfarm_apc.base import dtu10mw, quantities

__all__ = [
    "GRID_SPACING_D",
    "LAYOUT_KINDS",
    "MAX_TURBINES",
    "MIN_SEPARATION_D",
    "ROW_SPACING_D",
    "TURBINE_ID_PATTERN",
    "Layout",
    "LayoutSpec",
    "grid_layout",
    "layout_from_spec",
    "parse_layout_csv",
    "parse_layout_spec",
    "read_layout_csv",
    "row_layout",
]

TURBINE_ID_PATTERN = r"^[A-Za-z0-9_-]+$"
TURBINE_ID_MAX_LENGTH = 32
# Every turbine is its own process with its own certificate and access-control rule, and the
# plant couples every pair: 500 is well above the largest farms (200-odd turbines) and keeps a
# mistyped spec (grid:100x100) from starting ten thousand processes.
MAX_TURBINES = 500
MIN_SEPARATION_D = 1.0  # closer than one rotor diameter, two rotors overlap
ROW_SPACING_D = 5.0  # row:N, as the study's three turbines
GRID_SPACING_D = 7.0  # grid and staggered: a usual spacing of offshore farms
LAYOUT_KINDS = ("row", "grid", "staggered")
POSITION_DECIMALS = 6  # generated positions rounded to the micrometre (clean files)
_SPEC_FORMS = "row:N, grid:RxC, staggered:RxC (e.g. grid:10x10) or a CSV file with x_m,y_m"


@dataclass(frozen=True)
class Layout:
    """Turbine ids and positions [m], checked (see the module docstring)."""

    ids: tuple[str, ...]
    x_m: tuple[float, ...]
    y_m: tuple[float, ...]
    source: str = "layout"  # what it came from, as messages name it

    def __post_init__(self) -> None:
        _check(self.ids, self.x_m, self.y_m, [f"{i}" for i in self.ids], self.source)

    @property
    def n_turbines(self) -> int:
        return len(self.ids)

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """(x_m, y_m) as arrays."""
        return np.array(self.x_m, dtype=float), np.array(self.y_m, dtype=float)

    def sites(self) -> list[dict]:
        """``[{id, x_m, y_m}, ...]``: a scenario's ``turbines:`` list."""
        return [
            {"id": i, "x_m": float(x), "y_m": float(y)}
            for i, x, y in zip(self.ids, self.x_m, self.y_m)
        ]


@dataclass(frozen=True)
class LayoutSpec:
    """A parsed layout spec: a named layout (kind, rows, columns) or a CSV file (path)."""

    text: str
    kind: str  # row | grid | staggered | file
    rows: int = 1
    columns: int = 0
    path: Path | None = None

    @property
    def n_turbines(self) -> int | None:
        """How many turbines a named layout has; None for a file (read it to know)."""
        return None if self.kind == "file" else self.rows * self.columns

    @property
    def default_spacing_d(self) -> float | None:
        return {"row": ROW_SPACING_D, "grid": GRID_SPACING_D, "staggered": GRID_SPACING_D}.get(
            self.kind
        )


# --- specs ---
def parse_layout_spec(text: str, base_dir: str | Path | None = None) -> LayoutSpec:
    """``row:N``, ``grid:RxC``, ``staggered:RxC`` or the path of a CSV file (relative to
    ``base_dir`` if given, else to the working directory); a ValueError names what is wrong.
    A file is only checked to exist here (``read_layout_csv`` reads it)."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"empty layout: give {_SPEC_FORMS}")
    text = text.strip()
    path = Path(text)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    match = re.fullmatch(r"([A-Za-z]+):(.*)", text)
    if match is None or path.is_file():
        if not path.is_file():
            raise ValueError(f"layout {text!r}: no such file ({path}); a layout is {_SPEC_FORMS}")
        return LayoutSpec(text=text, kind="file", path=path)
    kind, body = match.group(1).lower(), match.group(2).strip()
    if kind not in LAYOUT_KINDS:
        raise ValueError(f"layout {text!r}: unknown kind {kind!r}; a layout is {_SPEC_FORMS}")
    if kind == "row":
        rows, columns = 1, _count(text, "N (turbines)", body, "row:N")
    else:
        parts = body.lower().split("x")
        if len(parts) != 2:
            raise ValueError(
                f"layout {text!r}: expected {kind}:RxC, R rows of C turbines (e.g. {kind}:4x5)"
            )
        rows = _count(text, "R (rows)", parts[0], f"{kind}:RxC")
        columns = _count(text, "C (columns)", parts[1], f"{kind}:RxC")
    n = rows * columns
    if n > MAX_TURBINES:
        raise ValueError(
            f"layout {text!r}: {n} turbines, more than the {MAX_TURBINES} a farm may have here"
        )
    return LayoutSpec(text=text, kind=kind, rows=rows, columns=columns)


def _count(text: str, name: str, value: str, form: str) -> int:
    value = value.strip()
    if not value.isdigit() or not value.isascii():
        raise ValueError(f"layout {text!r}: {name} {value!r} is not a whole number ({form})")
    count = int(value)
    if count < 1:
        raise ValueError(f"layout {text!r}: {name} must be >= 1, got {count} ({form})")
    return count


def layout_from_spec(
    spec: str | LayoutSpec,
    *,
    spacing_d: float | None = None,
    wind_direction_deg: float = 270.0,
    origin_m: tuple[float, float] = (0.0, 0.0),
    base_dir: str | Path | None = None,
    rotor_diameter_m: float = dtu10mw.ROTOR_DIAMETER_M,
) -> Layout:
    """The layout a spec names. ``spacing_d`` [rotor diameters] for a named layout (default: its
    kind's, ``ROW_SPACING_D`` or ``GRID_SPACING_D``), an error for a file; ``wind_direction_deg``
    (meteorological) orients a row; ``origin_m`` is where T1 stands in a named layout."""
    if not isinstance(spec, LayoutSpec):
        spec = parse_layout_spec(spec, base_dir)
    if spec.kind == "file":
        if spacing_d is not None:
            raise ValueError(
                f"layout {spec.text!r}: a spacing applies to a named layout, not to a file "
                "(its positions are as written)"
            )
        return read_layout_csv(spec.path)
    spacing = spec.default_spacing_d if spacing_d is None else spacing_d
    if spec.kind == "row":
        return row_layout(
            spec.columns,
            spacing_d=spacing,
            wind_direction_deg=wind_direction_deg,
            origin_m=origin_m,
            rotor_diameter_m=rotor_diameter_m,
            source=spec.text,
        )
    return grid_layout(
        spec.rows,
        spec.columns,
        spacing_d=spacing,
        staggered=spec.kind == "staggered",
        origin_m=origin_m,
        rotor_diameter_m=rotor_diameter_m,
        source=spec.text,
    )


# --- named layouts ---
def row_layout(
    n_turbines: int,
    *,
    spacing_d: float = ROW_SPACING_D,
    wind_direction_deg: float = 270.0,
    origin_m: tuple[float, float] = (0.0, 0.0),
    rotor_diameter_m: float = dtu10mw.ROTOR_DIAMETER_M,
    source: str | None = None,
) -> Layout:
    """N turbines T1..TN from ``origin_m`` downwind, ``spacing_d`` rotor diameters apart: a row
    along the inflow (meteorological ``wind_direction_deg``: 270, from the west, runs along
    +x; 0, from the north, along -y)."""
    n = _turbine_count("n_turbines", n_turbines)
    spacing_m = _spacing_m(spacing_d, rotor_diameter_m)
    direction = quantities.finite("wind_direction_deg", wind_direction_deg)
    towards_rad = math.radians(270.0 - direction)  # wind from 270 deg blows towards +x
    x0, y0 = (quantities.finite("origin_m", v) for v in origin_m)
    step_x, step_y = spacing_m * math.cos(towards_rad), spacing_m * math.sin(towards_rad)
    return Layout(
        ids=tuple(f"T{i + 1}" for i in range(n)),
        x_m=tuple(round(x0 + i * step_x, POSITION_DECIMALS) for i in range(n)),
        y_m=tuple(round(y0 + i * step_y, POSITION_DECIMALS) for i in range(n)),
        source=source or f"row:{n}",
    )


def grid_layout(
    rows: int,
    columns: int,
    *,
    spacing_d: float = GRID_SPACING_D,
    staggered: bool = False,
    origin_m: tuple[float, float] = (0.0, 0.0),
    rotor_diameter_m: float = dtu10mw.ROTOR_DIAMETER_M,
    source: str | None = None,
) -> Layout:
    """``rows`` rows of ``columns`` turbines on the map (see the module docstring): turbine
    (r, c) at ``(c s, r s)`` from ``origin_m``, shifted east by ``s / 2`` in the odd rows if
    ``staggered``; ids T1..TN row after row."""
    n_rows = _turbine_count("rows", rows)
    n_columns = _turbine_count("columns", columns)
    name = "staggered" if staggered else "grid"
    source = source or f"{name}:{n_rows}x{n_columns}"
    if n_rows * n_columns > MAX_TURBINES:
        raise ValueError(
            f"{source}: {n_rows * n_columns} turbines, more than the {MAX_TURBINES} a farm may "
            "have here"
        )
    s = _spacing_m(spacing_d, rotor_diameter_m)
    x0, y0 = (quantities.finite("origin_m", v) for v in origin_m)
    ids, x, y = [], [], []
    for r in range(n_rows):
        shift = 0.5 * s if staggered and r % 2 == 1 else 0.0
        for c in range(n_columns):
            ids.append(f"T{len(ids) + 1}")
            x.append(round(x0 + c * s + shift, POSITION_DECIMALS))
            y.append(round(y0 + r * s, POSITION_DECIMALS))
    return Layout(ids=tuple(ids), x_m=tuple(x), y_m=tuple(y), source=source)


# --- CSV files ---
def parse_layout_csv(text: str, source: str = "<layout>") -> Layout:
    """The layout in CSV text; a ValueError names ``source``, the line and the problem."""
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
    id_column = header.index("id") if "id" in header else None
    ids, x, y, labels, seen = [], [], [], [], {}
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
        turbine_id = fields[id_column] if id_column is not None else f"T{len(ids) + 1}"
        if id_column is not None:
            _check_id(turbine_id, f"{source}: line {line_number}: id")
        ids.append(turbine_id)
        labels.append(f"{turbine_id} (line {line_number})")
        x.append(values[0])
        y.append(values[1])
    if not x:
        raise ValueError(f"{source}: no turbines after the header")
    _check(ids, x, y, labels, source)
    return Layout(ids=tuple(ids), x_m=tuple(x), y_m=tuple(y), source=source)


def read_layout_csv(path: str | Path) -> Layout:
    """The layout in a CSV file (see ``parse_layout_csv``); a ValueError names the file."""
    try:
        text = Path(path).read_text()
    except OSError as error:
        raise ValueError(f"{path}: cannot read the layout: {error.strerror}") from None
    return parse_layout_csv(text, str(path))


# --- checks ---
def _check(ids, x_m, y_m, labels, source: str) -> None:
    n = len(ids)
    if n < 1:
        raise ValueError(f"{source}: no turbines (a layout needs at least one)")
    if n > MAX_TURBINES:
        raise ValueError(
            f"{source}: {n} turbines, more than the {MAX_TURBINES} a farm may have here"
        )
    if len(x_m) != n or len(y_m) != n:
        raise ValueError(f"{source}: {n} ids for {len(x_m)} x_m and {len(y_m)} y_m")
    for label, x, y in zip(labels, x_m, y_m):
        for name, value in (("x_m", x), ("y_m", y)):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise ValueError(f"{source}: turbine {label}: {name} {value!r} is not a number")
            if not math.isfinite(value):
                raise ValueError(f"{source}: turbine {label}: {name} {value!r} is not finite")
    seen: dict[str, str] = {}
    for turbine_id, label in zip(ids, labels):
        _check_id(turbine_id, f"{source}: turbine {label}: id")
        if turbine_id in seen:
            raise ValueError(f"{source}: turbines {seen[turbine_id]} and {label} share the id")
        seen[turbine_id] = label
    too_close = MIN_SEPARATION_D * dtu10mw.ROTOR_DIAMETER_M
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    distance = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    pairs = np.argwhere(np.triu(distance < too_close, k=1))
    if pairs.size:
        i, j = (int(v) for v in pairs[0])
        raise ValueError(
            f"{source}: turbines {labels[i]} and {labels[j]} overlap: {distance[i, j]:.1f} m "
            f"apart, closer than {MIN_SEPARATION_D:g} rotor diameter ({too_close:.1f} m)"
        )


def _check_id(turbine_id, where: str) -> None:
    if (
        not isinstance(turbine_id, str)
        or re.fullmatch(TURBINE_ID_PATTERN, turbine_id) is None
        or len(turbine_id) > TURBINE_ID_MAX_LENGTH
    ):
        raise ValueError(
            f"{where} {turbine_id!r}: letters, digits, '_' and '-' only, 1 to "
            f"{TURBINE_ID_MAX_LENGTH} characters"
        )


def _turbine_count(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    if value > MAX_TURBINES:
        raise ValueError(
            f"{name}: {value} turbines, more than the {MAX_TURBINES} a farm may have here"
        )
    return int(value)


def _spacing_m(spacing_d, rotor_diameter_m: float) -> float:
    spacing_d = quantities.finite("spacing_d", spacing_d)
    if spacing_d <= 0.0:
        raise ValueError(f"spacing_d must be > 0 rotor diameters, got {spacing_d:g}")
    return spacing_d * quantities.finite("rotor_diameter_m", rotor_diameter_m)
