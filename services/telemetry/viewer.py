"""What the farm looks like in rerun: entity paths, series styling, the blueprint, and
functions that take values and log them.

Every function here takes a ``rerun.RecordingStream`` and plain values (numpy columns), so the
live telemetry service, the ``report`` command and the tests log through one code path.
Batches of ticks go out with ``send_columns`` (one call per entity for many ticks), which keeps
a viewer fed at several thousand ticks per second.

Entities (one value per tick unless said otherwise):

- ``farm/power_mw``: reference in force, total power, available power (three series);
- ``farm/tracking_error_mw``, ``farm/integrator_mw``, ``farm/n_saturated``;
- ``turbines/<id>/power_mw`` (P_dem, P_gen), ``saturated`` (0/1), ``mode`` (code, see
  ``MODE_CODES``), ``pitch_deg``, ``rotor_speed_rpm``, ``rotor_wind_speed_m_s``, ``thrust_kn``;
- ``map/turbines``: the turbines as points coloured by state (tracking / saturated / offline),
  labelled, one frame per tick; ``map/wind_speed``: the hub-height wind speed with its wakes,
  an image placed in metres, about once a second. The map is north up: rerun's 2D views have
  +y pointing down, so the map's y is ``-y_m``.

Timelines: ``tick`` (sequence), ``sim_time`` (simulated seconds) and, for live data,
``wall_time`` (when the plant published the tick).

Rerun's usage analytics: rerun 0.41 has no environment switch for them; its native analytics
pipeline stays off when the ``CI`` environment variable is set (or after
``rerun analytics disable``). :func:`disable_rerun_analytics` sets ``CI`` for the processes the
project starts (the telemetry service and the viewer it spawns), unless the user opts in.
"""

from __future__ import annotations

import logging
import math
import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

__all__ = [
    "APPLICATION_ID",
    "FARM_ERROR",
    "FARM_INTEGRATOR",
    "FARM_POWER",
    "FARM_SATURATED",
    "MAP",
    "MAP_TURBINES",
    "MAP_WIND",
    "MODE_CODES",
    "STATE_COLORS",
    "TIMELINE_SIM",
    "TIMELINE_TICK",
    "TIMELINE_WALL",
    "TURBINE_QUANTITIES",
    "VIEWER_MODES",
    "FarmColumns",
    "MapBounds",
    "TurbineColumns",
    "ViewerSession",
    "blueprint",
    "default_viewer_mode",
    "disable_rerun_analytics",
    "farm_columns_from_trace",
    "log_farm",
    "log_styling",
    "log_trace",
    "log_turbine",
    "log_turbine_map",
    "log_wind_field",
    "map_bounds",
    "open_viewer",
    "serve_web_viewer_page",
    "speed_colors",
    "turbine_columns_from_trace",
    "turbine_entity",
]

APPLICATION_ID = "windfarm-apc"

TIMELINE_TICK = "tick"
TIMELINE_SIM = "sim_time"
TIMELINE_WALL = "wall_time"

FARM_POWER = "farm/power_mw"
FARM_ERROR = "farm/tracking_error_mw"
FARM_INTEGRATOR = "farm/integrator_mw"
FARM_SATURATED = "farm/n_saturated"
MAP = "map"
MAP_TURBINES = "map/turbines"
MAP_WIND = "map/wind_speed"

# turbines/<id>/<quantity>: (panel title, series names, colours)
TURBINE_QUANTITIES: dict[str, tuple[str, tuple[str, ...], tuple[tuple[int, int, int], ...]]] = {
    "power_mw": ("power [MW]", ("P_dem", "P_gen"), ((120, 120, 120), (31, 119, 180))),
    "saturated": ("saturated", ("saturated",), ((214, 39, 40),)),
    "mode": ("mode (0 tracking, 1 saturated, 2 other)", ("mode",), ((148, 103, 189),)),
    "pitch_deg": ("pitch [deg]", ("pitch",), ((44, 160, 44),)),
    "rotor_speed_rpm": ("rotor speed [rpm]", ("rotor speed",), ((255, 127, 14),)),
    "rotor_wind_speed_m_s": ("rotor wind speed [m/s]", ("rotor wind speed",), ((23, 190, 207),)),
    "thrust_kn": ("thrust [kN]", ("thrust",), ((140, 86, 75),)),
}
MODE_CODES = {"tracking": 0, "saturated": 1}
MODE_OTHER = 2

# map point colour per state
STATE_TRACKING, STATE_SATURATED, STATE_OFFLINE = 0, 1, 2
STATE_NAMES = ("tracking", "saturated", "offline")
STATE_COLORS = np.array([(44, 160, 44), (214, 39, 40), (150, 150, 150)], dtype=np.uint8)

# up to this many turbines, each gets its own panels and its label on the map; a larger farm
# gets one panel per quantity over all its turbines and a map with no labels (see blueprint())
MAX_TURBINE_PANELS = 12

_RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
# viridis at five stops, enough for a wind-speed map
_VIRIDIS = np.array(
    [(68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37)], dtype=float
)


def turbine_entity(turbine_id: str, quantity: str) -> str:
    if quantity not in TURBINE_QUANTITIES:
        raise ValueError(f"quantity must be one of {list(TURBINE_QUANTITIES)}, got {quantity!r}")
    return f"turbines/{turbine_id}/{quantity}"


def mode_code(mode: str | None) -> float:
    if mode is None:
        return math.nan
    return float(MODE_CODES.get(mode, MODE_OTHER))


# ---------------------------------------------------------------------------- analytics


def disable_rerun_analytics(environ: dict | None = None) -> bool:
    """Turn rerun's usage analytics off for this process and the viewers it starts.

    Sets ``CI`` (rerun's analytics pipeline skips itself when it is set) unless the user asked
    for analytics with ``WINDFARM_APC_RERUN_ANALYTICS=1``. Returns True if analytics are off.
    """
    env = os.environ if environ is None else environ
    if env.get("WINDFARM_APC_RERUN_ANALYTICS", "").strip().lower() in ("1", "true", "yes", "on"):
        return False
    env.setdefault("CI", "1")
    return True


# ---------------------------------------------------------------------------- columns


@dataclass
class FarmColumns:
    """Farm values over a batch of ticks (arrays of one length; NaN where unknown)."""

    tick: np.ndarray
    time_s: np.ndarray
    reference_w: np.ndarray
    total_power_w: np.ndarray
    available_power_w: np.ndarray
    error_w: np.ndarray
    integrator_w: np.ndarray
    n_saturated: np.ndarray
    wall_time_s: np.ndarray | None = None


@dataclass
class TurbineColumns:
    """One turbine's values over a batch of ticks (NaN where unknown)."""

    turbine_id: str
    tick: np.ndarray
    time_s: np.ndarray
    p_dem_w: np.ndarray
    p_gen_w: np.ndarray
    saturated: np.ndarray  # 0/1 (NaN unknown)
    mode: np.ndarray  # MODE_CODES
    pitch_deg: np.ndarray
    rotor_speed_rad_s: np.ndarray
    rotor_wind_speed_m_s: np.ndarray
    thrust_n: np.ndarray
    wall_time_s: np.ndarray | None = None


def _indexes(tick, time_s, wall_time_s) -> list[rr.TimeColumn]:
    indexes = [
        rr.TimeColumn(TIMELINE_TICK, sequence=np.asarray(tick, dtype=np.int64)),
        rr.TimeColumn(TIMELINE_SIM, duration=np.asarray(time_s, dtype=float)),
    ]
    if wall_time_s is not None:
        indexes.append(rr.TimeColumn(TIMELINE_WALL, timestamp=np.asarray(wall_time_s, dtype=float)))
    return indexes


def _f(values) -> np.ndarray:
    return np.asarray(values, dtype=float)


def log_farm(rec: rr.RecordingStream, farm: FarmColumns) -> None:
    """The farm's series for a batch of ticks."""
    if len(farm.tick) == 0:
        return
    indexes = _indexes(farm.tick, farm.time_s, farm.wall_time_s)
    power = (
        np.column_stack([_f(farm.reference_w), _f(farm.total_power_w), _f(farm.available_power_w)])
        / 1e6
    )
    rec.send_columns(FARM_POWER, indexes, rr.Scalars.columns(scalars=power))
    rec.send_columns(FARM_ERROR, indexes, rr.Scalars.columns(scalars=_f(farm.error_w) / 1e6))
    rec.send_columns(
        FARM_INTEGRATOR, indexes, rr.Scalars.columns(scalars=_f(farm.integrator_w) / 1e6)
    )
    rec.send_columns(FARM_SATURATED, indexes, rr.Scalars.columns(scalars=_f(farm.n_saturated)))


def log_turbine(rec: rr.RecordingStream, turbine: TurbineColumns) -> None:
    """One turbine's series for a batch of ticks."""
    if len(turbine.tick) == 0:
        return
    indexes = _indexes(turbine.tick, turbine.time_s, turbine.wall_time_s)
    values = {
        "power_mw": np.column_stack([_f(turbine.p_dem_w), _f(turbine.p_gen_w)]) / 1e6,
        "saturated": _f(turbine.saturated),
        "mode": _f(turbine.mode),
        "pitch_deg": _f(turbine.pitch_deg),
        "rotor_speed_rpm": _f(turbine.rotor_speed_rad_s) * _RAD_S_TO_RPM,
        "rotor_wind_speed_m_s": _f(turbine.rotor_wind_speed_m_s),
        "thrust_kn": _f(turbine.thrust_n) / 1e3,
    }
    for quantity, column in values.items():
        rec.send_columns(
            turbine_entity(turbine.turbine_id, quantity),
            indexes,
            rr.Scalars.columns(scalars=column),
        )


def log_turbine_map(
    rec: rr.RecordingStream,
    *,
    tick,
    time_s,
    turbine_ids: Sequence[str],
    x_m,
    y_m,
    state,
    p_gen_w,
    wall_time_s=None,
) -> None:
    """The map's turbine points for a batch of ticks: ``state`` and ``p_gen_w`` have shape
    (n_ticks, n_turbines); ``state`` holds STATE_TRACKING / STATE_SATURATED / STATE_OFFLINE."""
    tick = np.atleast_1d(np.asarray(tick, dtype=np.int64))
    n_ticks, n = tick.size, len(turbine_ids)
    if n_ticks == 0 or n == 0:
        return
    state = np.asarray(state, dtype=np.int64).reshape(n_ticks, n)
    p_gen = _f(p_gen_w).reshape(n_ticks, n)
    positions = np.tile(np.column_stack([_f(x_m), -_f(y_m)]), (n_ticks, 1))
    colors = STATE_COLORS[np.clip(state, 0, len(STATE_COLORS) - 1)].reshape(-1, 3)
    labels = [
        f"{tid} {STATE_NAMES[s] if 0 <= s < 3 else '?'}"
        + ("" if not math.isfinite(p) else f" {p / 1e6:.1f} MW")
        for row_state, row_p in zip(state, p_gen)
        for tid, s, p in zip(turbine_ids, row_state, row_p)
    ]
    columns = rr.Points2D.columns(positions=positions, colors=colors, labels=labels)
    rec.send_columns(
        MAP_TURBINES,
        _indexes(
            tick, np.atleast_1d(time_s), None if wall_time_s is None else np.atleast_1d(wall_time_s)
        ),
        columns.partition([n] * n_ticks),
    )


def speed_colors(speed_m_s: np.ndarray, vmin_m_s: float, vmax_m_s: float) -> np.ndarray:
    """RGB uint8 of a wind-speed array, viridis from ``vmin_m_s`` (dark) to ``vmax_m_s``."""
    if not (vmax_m_s > vmin_m_s):
        raise ValueError(f"vmax_m_s must exceed vmin_m_s, got {vmin_m_s} and {vmax_m_s}")
    u = np.clip((np.asarray(speed_m_s, dtype=float) - vmin_m_s) / (vmax_m_s - vmin_m_s), 0.0, 1.0)
    stops = np.linspace(0.0, 1.0, len(_VIRIDIS))
    rgb = np.stack([np.interp(u, stops, _VIRIDIS[:, c]) for c in range(3)], axis=-1)
    return np.rint(rgb).astype(np.uint8)


def log_wind_field(
    rec: rr.RecordingStream,
    *,
    tick: int,
    time_s: float,
    x0_m: float,
    y0_m: float,
    dx_m: float,
    dy_m: float,
    speed_m_s: np.ndarray,
    free_stream_m_s: float | None = None,
    wall_time_s: float | None = None,
) -> None:
    """The hub-height wind speed (ny, nx) on the grid ``x0 + i dx``, ``y0 + j dy`` as a
    coloured image placed in metres under the turbine points (north up)."""
    speed = np.asarray(speed_m_s, dtype=float)
    if speed.ndim != 2:
        raise ValueError(f"speed_m_s must be 2-D (ny, nx), got shape {speed.shape}")
    ny, nx = speed.shape
    vmax = float(free_stream_m_s) if free_stream_m_s else float(np.max(speed))
    vmax = vmax if vmax > 0.0 else 1.0
    rgb = speed_colors(speed[::-1], 0.4 * vmax, vmax)  # top row = largest y (north up)
    y_top = y0_m + (ny - 1) * dy_m
    rec.set_time(TIMELINE_TICK, sequence=int(tick))
    rec.set_time(TIMELINE_SIM, duration=float(time_s))
    if wall_time_s is not None:
        rec.set_time(TIMELINE_WALL, timestamp=float(wall_time_s))
    rec.log(
        MAP_WIND,
        rr.Image(rgb, draw_order=-10.0),
        rr.Transform3D(
            translation=[x0_m - dx_m / 2.0, -y_top - dy_m / 2.0, 0.0], scale=[dx_m, dy_m, 1.0]
        ),
    )


# ---------------------------------------------------------------------------- styling, layout


def log_styling(rec: rr.RecordingStream, turbine_ids: Sequence[str]) -> None:
    """Series names and colours, logged once as static. More than ``MAX_TURBINE_PANELS``
    turbines at once get no per-turbine styling: 7 static entities a turbine (700 at N = 100)
    arriving before the blueprint keep rerun's web viewer busy with its automatic layout for
    minutes; their names and colours come from the blueprint's defaults instead, and the map
    hides their labels (they would cover each other)."""
    rec.log(
        FARM_POWER,
        rr.SeriesLines(
            names=["reference", "total power", "available power"],
            colors=[(0, 0, 0), (31, 119, 180), (160, 160, 160)],
            widths=[1.5, 1.5, 1.0],
        ),
        static=True,
    )
    rec.log(FARM_ERROR, rr.SeriesLines(names="tracking error", colors=(214, 39, 40)), static=True)
    rec.log(
        FARM_INTEGRATOR, rr.SeriesLines(names="integrator", colors=(148, 103, 189)), static=True
    )
    rec.log(
        FARM_SATURATED,
        rr.SeriesLines(names="saturated turbines", colors=(255, 127, 14)),
        static=True,
    )
    for turbine_id in turbine_ids if len(turbine_ids) <= MAX_TURBINE_PANELS else ():
        for quantity, (_, names, colors) in TURBINE_QUANTITIES.items():
            rec.log(
                turbine_entity(turbine_id, quantity),
                rr.SeriesLines(names=[f"{turbine_id} {n}" for n in names], colors=colors),
                static=True,
            )
    if turbine_ids:  # a large farm's labels would cover each other
        rec.log(
            MAP_TURBINES,
            rr.Points2D.from_fields(
                radii=rr.Radius.ui_points(8.0),
                show_labels=len(turbine_ids) <= MAX_TURBINE_PANELS,
            ),
            static=True,
        )


@dataclass(frozen=True)
class MapBounds:
    """The map's visible area in map coordinates (x east, y = -north)."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float


def map_bounds(
    x_m, y_m, rotor_diameter_m: float, margin_d: float = 2.0, downstream_d: float = 6.0
) -> MapBounds:
    x, y = _f(x_m), _f(y_m)
    d = float(rotor_diameter_m)
    return MapBounds(
        float(x.min() - margin_d * d),
        float(x.max() + downstream_d * d),
        float(-y.max() - 1.25 * margin_d * d),
        float(-y.min() + 1.25 * margin_d * d),
    )


def blueprint(
    turbine_ids: Sequence[str],
    bounds: MapBounds | None = None,
    *,
    live: bool = False,
    live_window_s: float | None = None,
) -> rrb.Blueprint:
    """What a person wants to see first: farm power vs reference and the map on top, the farm
    controller's terms below, then one tabbed panel per turbine. ``live``: the time cursor
    follows the newest data; ``live_window_s`` scrolls the time series over the last seconds
    of simulated time.

    A farm of more than ``MAX_TURBINE_PANELS`` turbines (a ``grid:10x10``) gets, instead of
    seven panels per turbine (700 views at N = 100: side by side a few pixels wide each, and
    more than rerun's web viewer keeps up with), one tabbed panel per quantity showing every
    turbine (P_gen of all 100 in one plot; no legend, a line's entity names its turbine; a
    single turbine's panel can be added from the blueprint panel, its data is all logged).
    The map gets half the width (its labels are hidden by :func:`log_styling`).
    """
    large = len(turbine_ids) > MAX_TURBINE_PANELS
    time_ranges = None
    axis_x = rrb.TimeAxis(link="LinkToGlobal")  # every plot zooms and pans together
    if live_window_s is not None:
        window = rr.TimeRange(
            start=rrb.TimeRangeBoundary.cursor_relative(seconds=-float(live_window_s)),
            end=rrb.TimeRangeBoundary.cursor_relative(),
        )
        time_ranges = rrb.VisibleTimeRange(TIMELINE_SIM, range=window)
        axis_x = rrb.TimeAxis(view_range=window)

    def series(name: str, origin: str, **kwargs) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(
            name=name, origin=origin, time_ranges=time_ranges, axis_x=axis_x, **kwargs
        )

    visual_bounds = None
    if bounds is not None:
        visual_bounds = rrb.VisualBounds2D(
            x_range=[bounds.x_min, bounds.x_max], y_range=[bounds.y_min, bounds.y_max]
        )
    farm_row = rrb.Horizontal(
        series(
            "Farm power vs reference [MW]",
            FARM_POWER,
            plot_legend=rrb.PlotLegend(corner="LeftBottom"),
        ),
        rrb.Spatial2DView(
            name="Farm map: turbines and hub-height wind speed",
            origin=MAP,
            visual_bounds=visual_bounds,
            background=(30, 30, 30),
        ),
        column_shares=[1, 1] if large else [3, 2],
    )
    controller_row = rrb.Horizontal(
        series("Tracking error [MW]", FARM_ERROR),
        series("Integrator [MW]", FARM_INTEGRATOR),
        series("Saturated turbines", FARM_SATURATED),
    )
    if large:
        turbine_tabs = [
            rrb.Tabs(
                *[
                    series(
                        f"all {len(turbine_ids)} turbines: {title}",
                        "turbines",
                        contents=[f"/{turbine_entity(tid, quantity)}" for tid in turbine_ids],
                        plot_legend=rrb.PlotLegend(visible=False),
                        defaults=[rr.SeriesLines.from_fields(names=names, colors=colors)],
                    )
                    for quantity, (title, names, colors) in TURBINE_QUANTITIES.items()
                ],
                name="Turbines",
            )
        ]
    else:
        turbine_tabs = [
            rrb.Tabs(
                *[
                    series(f"{tid} {title}", turbine_entity(tid, quantity))
                    for quantity, (title, _, _) in TURBINE_QUANTITIES.items()
                ],
                name=tid,
            )
            for tid in turbine_ids
        ]
    turbine_row = rrb.Horizontal(*turbine_tabs)
    parts = (
        [
            rrb.Vertical(
                farm_row, controller_row, turbine_row, row_shares=[6, 2, 3] if large else [4, 2, 3]
            )
        ]
        if turbine_tabs
        else [rrb.Vertical(farm_row, controller_row, row_shares=[3, 2])]
    )
    return rrb.Blueprint(
        *parts,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # live: follow the newest data instead of replaying from the start
        rrb.TimePanel(
            state="collapsed", timeline=TIMELINE_SIM, play_state="following" if live else None
        ),
    )


# ---------------------------------------------------------------------------- traces


def farm_columns_from_trace(table) -> FarmColumns:
    from windfarm_apc.base import trace

    def col(name):
        return trace.farm_series(table, name).astype(float)

    return FarmColumns(
        tick=trace.farm_series(table, "tick").astype(np.int64),
        time_s=col("time_s"),
        reference_w=col("reference_w"),
        total_power_w=col("p_gen_w"),
        available_power_w=col("available_power_w"),
        error_w=col("error_w"),
        integrator_w=col("integrator_w"),
        n_saturated=col("n_saturated"),
    )


def turbine_columns_from_trace(table, turbine_id: str) -> TurbineColumns:
    from windfarm_apc.base import trace

    def col(name):
        values = trace.turbine_series(table, turbine_id, name)
        return (
            np.array([math.nan if v is None else float(v) for v in values])
            if values.dtype == object
            else values.astype(float)
        )

    modes = trace.turbine_series(table, turbine_id, "mode")
    return TurbineColumns(
        turbine_id=turbine_id,
        tick=trace.turbine_series(table, turbine_id, "tick").astype(np.int64),
        time_s=col("time_s"),
        p_dem_w=col("p_dem_w"),
        p_gen_w=col("p_gen_w"),
        saturated=col("saturated"),
        mode=np.array([mode_code(m) for m in modes]),
        pitch_deg=col("pitch_deg"),
        rotor_speed_rad_s=col("rotor_speed_rad_s"),
        rotor_wind_speed_m_s=col("rotor_wind_speed_m_s"),
        thrust_n=col("thrust_n"),
    )


def log_trace(
    rec: rr.RecordingStream,
    table,
    *,
    layout: Mapping[str, tuple[float, float]] | None = None,
    rotor_diameter_m: float | None = None,
) -> list[str]:
    """A whole trace (``windfarm_apc.base.trace`` schema): styling, blueprint, every series and,
    with the turbines' ``layout`` ({id: (x_m, y_m)}), the map's points. Returns the ids."""
    from windfarm_apc.base import dtu10mw, trace

    ids = trace.turbine_ids(table)
    bounds = None
    if layout:
        d = rotor_diameter_m or dtu10mw.ROTOR_DIAMETER_M
        bounds = map_bounds([layout[i][0] for i in ids], [layout[i][1] for i in ids], d)
    rec.send_blueprint(blueprint(ids, bounds))
    log_styling(rec, ids)
    farm = farm_columns_from_trace(table)
    log_farm(rec, farm)
    turbines = [turbine_columns_from_trace(table, i) for i in ids]
    for columns in turbines:
        log_turbine(rec, columns)
    if layout and all(len(c.tick) == len(farm.tick) for c in turbines):
        state = np.column_stack(
            [np.where(c.saturated > 0.5, STATE_SATURATED, STATE_TRACKING) for c in turbines]
        )
        p_gen = np.column_stack([c.p_gen_w for c in turbines])
        log_turbine_map(
            rec,
            tick=farm.tick,
            time_s=farm.time_s,
            turbine_ids=ids,
            x_m=[layout[i][0] for i in ids],
            y_m=[layout[i][1] for i in ids],
            state=state,
            p_gen_w=p_gen,
        )
    return ids


# ---------------------------------------------------------------------------- sinks


VIEWER_MODES = ("auto", "spawn", "web", "none")


def default_viewer_mode() -> str:
    """``spawn`` where a display is (X11, Wayland, macOS, Windows), ``web`` elsewhere."""
    if sys.platform in ("darwin", "win32"):
        return "spawn"
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return "spawn"
    return "web"


@dataclass
class ViewerSession:
    """An open recording and where it goes; ``url`` is what a person opens (web mode)."""

    recording: rr.RecordingStream
    mode: str
    url: str | None = None
    grpc_uri: str | None = None
    record_path: Path | None = None
    page_server: subprocess.Popen | None = None  # web mode: the rerun CLI serving the page

    def close(self) -> None:
        """Flush everything logged, then drop the sinks (a file sink writes its footer) and
        stop the web viewer's page server. A viewer that is gone is logged, not raised: what
        was logged to a file is kept."""
        try:
            self.recording.flush(timeout_sec=2.0)
        except Exception as error:  # rerun raises RuntimeError for an unreachable viewer
            logging.getLogger(__name__).warning("rerun flush at close failed: %s", error)
        finally:
            self.recording.disconnect()
            if self.page_server is not None:
                _stop(self.page_server)


def rerun_executable() -> str | None:
    """The native viewer: ``rerun`` on the PATH, else the one installed beside this Python
    (a virtualenv that is not activated), else None (rerun's own lookup)."""
    import shutil

    found = shutil.which("rerun")
    if found:
        return found
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.is_file() else None


def _check_port_free(host: str, port: int, what: str = "rerun gRPC port") -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as error:
            raise OSError(f"{what} {host}:{port} is taken ({error})") from None


# ---------------------------------------------------------------------------- the web page

PAGE_SERVER_START_S = 10.0  # the rerun CLI gets this long to listen on the web port
PAGE_SERVER_STOP_S = 3.0  # after SIGTERM, before SIGKILL


def rerun_cli_binary() -> str | None:
    """The rerun CLI binary of the ``rerun-sdk`` wheel (``rerun_cli/rerun``), else
    :func:`rerun_executable`. The wheel's ``rerun`` script runs the binary as its own child;
    started directly, the process we stop is the one that listens."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        name = "rerun.exe" if sys.platform == "win32" else "rerun"
        binary = Path(spec.origin).parent / name
        if binary.is_file():
            return str(binary)
    return rerun_executable()


def _local_host(bind_ip: str) -> str:
    """Where this machine reaches a server bound to ``bind_ip`` (any address: loopback)."""
    return "127.0.0.1" if bind_ip in ("0.0.0.0", "", "::") else bind_ip  # noqa: S104


def _parent_death_signal():
    """A preexec function asking Linux to SIGTERM the child when the thread that starts it
    ends (a telemetry service killed outright leaves no page server behind), else None."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes
    import signal

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, not after fork
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig, sigterm = 1, int(signal.SIGTERM)

    def preexec() -> None:
        prctl(pr_set_pdeathsig, sigterm)

    return preexec


def _stop(process: subprocess.Popen, grace_s: float = PAGE_SERVER_STOP_S) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(grace_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(grace_s)


def serve_web_viewer_page(
    bind_ip: str, web_port: int, grpc_uri: str, *, start_s: float = PAGE_SERVER_START_S
) -> subprocess.Popen:
    """Serve rerun's web viewer (its HTML, JS and Wasm; the data comes from ``grpc_uri``) on
    ``bind_ip:web_port`` and return the server process once it listens.

    ``rr.serve_web_viewer`` of rerun 0.41 binds 0.0.0.0 and takes no address; the rerun CLI
    takes one (``rerun --serve-web --bind IP --web-viewer-port PORT URL``: given a URL, it
    hosts the page only, no gRPC server). Stop the process with ``terminate()``
    (:meth:`ViewerSession.close` does)."""
    import socket
    import time

    _check_port_free(bind_ip, web_port, "web viewer port")
    binary = rerun_cli_binary()
    if binary is None:
        raise OSError("the rerun CLI (rerun_cli/rerun of rerun-sdk) is not installed")
    argv = [binary, "--serve-web", "--bind", bind_ip, "--web-viewer-port", str(web_port)]
    process = subprocess.Popen(
        [*argv, grpc_uri],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,  # stdout may carry the service's JSON events; logs: stderr
        preexec_fn=_parent_death_signal(),
    )
    deadline = time.monotonic() + start_s
    while True:
        code = process.poll()
        if code is not None:
            raise OSError(f"the web viewer's page server exited with code {code}")
        try:
            with socket.create_connection((_local_host(bind_ip), web_port), timeout=0.5):
                return process
        except OSError:
            pass
        if time.monotonic() > deadline:
            _stop(process)
            raise OSError(f"the web viewer's page server did not listen within {start_s} s")
        time.sleep(0.05)


def open_viewer(
    mode: str = "auto",
    *,
    record_path: str | Path | None = None,
    recording_id: str | None = None,
    web_port: int = 9090,
    grpc_port: int = 9876,
    bind_ip: str = "127.0.0.1",
    server_memory_limit: str = "1GiB",
    spawn_port: int = 9876,
) -> ViewerSession | None:
    """A recording stream sent where ``mode`` says, and also saved to ``record_path``.

    - ``spawn``: start the native viewer (``rerun``) and stream to it;
    - ``web``: host a gRPC server (``bind_ip:grpc_port``) and rerun's web viewer page on
      ``bind_ip:web_port`` (:func:`serve_web_viewer_page`); ``url`` is the page to open;
    - ``none``: no viewer (the recording still goes to ``record_path`` if given);
    - ``auto``: ``spawn`` with a display, ``web`` without.

    Returns None when there is nothing to log to (mode none, no record path).
    """
    if mode not in VIEWER_MODES:
        raise ValueError(f"viewer mode must be one of {VIEWER_MODES}, got {mode!r}")
    if mode == "auto":
        mode = default_viewer_mode()
    if mode == "none" and record_path is None:
        return None
    disable_rerun_analytics()
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    sinks: list = []
    url = grpc_uri = None
    if mode == "web":
        _check_port_free(bind_ip, grpc_port)  # rerun would only log a taken port
        _check_port_free(bind_ip, web_port, "web viewer port")  # before the gRPC server starts
        server = rr.GrpcServerSink(bind_ip, grpc_port, server_memory_limit=server_memory_limit)
        sinks.append(server)
        grpc_uri = server.uri
    elif mode == "spawn":
        rr.spawn(
            port=spawn_port,
            connect=False,
            hide_welcome_screen=True,
            recording=rec,
            executable_path=rerun_executable(),
        )
        grpc_uri = f"rerun+http://127.0.0.1:{spawn_port}/proxy"
        sinks.append(rr.GrpcSink(grpc_uri))
    if record_path is not None:
        record_path = Path(record_path)
        record_path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(record_path)))
    rec.set_sinks(*sinks)
    page_server = None
    if mode == "web":
        try:
            page_server = serve_web_viewer_page(bind_ip, web_port, grpc_uri)
        except BaseException:
            rec.disconnect()  # drop the sinks of the session that did not open
            raise
        url = f"http://{_local_host(bind_ip)}:{web_port}/?url={grpc_uri}"
    return ViewerSession(
        rec, mode, url=url, grpc_uri=grpc_uri, record_path=record_path, page_server=page_server
    )
