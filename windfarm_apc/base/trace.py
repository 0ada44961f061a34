"""The trace of a run: one row per turbine per tick, plus one farm row per tick.

Both the in-process simulator and the networked recorder build rows with ``turbine_row`` and
``farm_row``, so the two traces have one schema and can be compared value for value.
Turbine rows leave the farm columns empty and farm rows leave the turbine columns empty.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

FARM_ROW_ID = "farm"

TRACE_SCHEMA = pa.schema(
    [
        ("tick", pa.int64()),
        ("time_s", pa.float64()),
        ("turbine_id", pa.string()),  # FARM_ROW_ID on farm rows
        # turbine rows; on farm rows p_dem_w / p_gen_w / available_power_w / thrust_n are totals
        ("p_dem_w", pa.float64()),
        ("p_gen_w", pa.float64()),
        ("saturated", pa.bool_()),
        ("mode", pa.string()),
        ("pitch_deg", pa.float64()),
        ("rotor_speed_rad_s", pa.float64()),
        ("rotor_wind_speed_m_s", pa.float64()),
        ("generator_torque_n_m", pa.float64()),
        ("thrust_n", pa.float64()),
        ("available_power_w", pa.float64()),
        # farm rows only
        ("reference_w", pa.float64()),
        ("error_w", pa.float64()),
        ("integrator_w", pa.float64()),
        ("n_saturated", pa.int64()),
        # what the controllers estimate, beside the truth above (rotor_wind_speed_m_s,
        # available_power_w: the plant's): on turbine rows the agent's estimates, on farm rows
        # the farm controller's estimate of the farm's greedy power
        ("rotor_wind_speed_est_m_s", pa.float64()),
        ("available_power_est_w", pa.float64()),
        # farm rows: the true greedy farm power of the tick (every turbine greedy in the farm's
        # settled greedy wakes and the turbulence it sees now: what the farm could make at once;
        # available_power_w is the sum of each turbine's greedy power at its present, waked,
        # inflow)
        ("greedy_farm_power_w", pa.float64()),
    ]
)
COLUMNS = TRACE_SCHEMA.names


def turbine_row(
    tick: int,
    time_s: float,
    turbine_id: str,
    *,
    p_dem_w: float,
    p_gen_w: float,
    saturated: bool,
    mode: str,
    pitch_deg: float,
    rotor_speed_rad_s: float,
    rotor_wind_speed_m_s: float,
    generator_torque_n_m: float,
    thrust_n: float,
    available_power_w: float,
    rotor_wind_speed_est_m_s: float | None = None,
    available_power_est_w: float | None = None,
) -> tuple:
    return (
        tick,
        time_s,
        turbine_id,
        p_dem_w,
        p_gen_w,
        saturated,
        mode,
        pitch_deg,
        rotor_speed_rad_s,
        rotor_wind_speed_m_s,
        generator_torque_n_m,
        thrust_n,
        available_power_w,
        None,
        None,
        None,
        None,
        rotor_wind_speed_est_m_s,
        available_power_est_w,
        None,
    )


def farm_row(
    tick: int,
    time_s: float,
    *,
    reference_w: float,
    total_p_dem_w: float,
    total_p_gen_w: float,
    total_available_power_w: float,
    total_thrust_n: float,
    error_w: float,
    integrator_w: float,
    n_saturated: int,
    available_power_est_w: float | None = None,
    greedy_farm_power_w: float | None = None,
) -> tuple:
    return (
        tick,
        time_s,
        FARM_ROW_ID,
        total_p_dem_w,
        total_p_gen_w,
        None,
        None,
        None,
        None,
        None,
        None,
        total_thrust_n,
        total_available_power_w,
        reference_w,
        error_w,
        integrator_w,
        n_saturated,
        None,
        available_power_est_w,
        greedy_farm_power_w,
    )


class TraceBuffer:
    """Rows kept in memory; ``table()`` turns them into an Arrow table with the schema."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def append(self, row: tuple) -> None:
        self.rows.append(row)

    def extend(self, rows) -> None:
        self.rows.extend(rows)

    def table(self) -> pa.Table:
        columns = list(zip(*self.rows)) if self.rows else [[] for _ in COLUMNS]
        return pa.Table.from_arrays(
            [pa.array(list(col), type=field.type) for col, field in zip(columns, TRACE_SCHEMA)],
            schema=TRACE_SCHEMA,
        )


def sort_trace(table: pa.Table) -> pa.Table:
    """Canonical order: by tick, farm row first, then turbines by id."""
    is_turbine = pc.not_equal(table["turbine_id"], FARM_ROW_ID)
    table = table.append_column("_is_turbine", is_turbine)
    table = table.sort_by(
        [("tick", "ascending"), ("_is_turbine", "ascending"), ("turbine_id", "ascending")]
    )
    return table.drop_columns(["_is_turbine"])


def write_trace(table: pa.Table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(sort_trace(table), path)


def read_trace(path: Path) -> pa.Table:
    table = pq.read_table(path)
    missing = [name for name in COLUMNS if name not in table.column_names]
    if missing:
        raise ValueError(f"{path}: not a windfarm-apc trace (missing columns {missing})")
    return table


def farm_series(table: pa.Table, column: str) -> np.ndarray:
    mask = pc.equal(table["turbine_id"], FARM_ROW_ID)
    rows = sort_trace(table.filter(mask))
    return rows[column].to_numpy(zero_copy_only=False)


def turbine_series(table: pa.Table, turbine_id: str, column: str) -> np.ndarray:
    rows = sort_trace(table.filter(pc.equal(table["turbine_id"], turbine_id)))
    return rows[column].to_numpy(zero_copy_only=False)


def turbine_ids(table: pa.Table) -> list[str]:
    ids = set(table["turbine_id"].to_pylist()) - {FARM_ROW_ID}
    return sorted(ids)
