"""DTU 10 MW reference turbine: constants and the shipped data tables.

One home for the turbine's numbers (docs/physics.md, "DTU 10 MW parameters") and for loading
the tables in
``windfarm_apc/data/dtu10mw`` (provenance and licences in that folder's README.md). Everything
here is plain data: no simulation, no I/O beyond reading the package's own files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np

RPM_TO_RAD_S = 2.0 * math.pi / 60.0

# --- geometry and drivetrain (DTU 10 MW RWT report, ElastoDyn, ROSCO DISCON.IN) ---
ROTOR_DIAMETER_M = 178.3
ROTOR_RADIUS_M = ROTOR_DIAMETER_M / 2.0  # 89.15 m; ElastoDyn's tip radius is 89.2 m
HUB_HEIGHT_M = 119.0
RATED_POWER_W = 10.0e6
GEARBOX_RATIO = 50.0
GENERATOR_EFFICIENCY = 1.0
# Total drivetrain inertia on the low-speed shaft (DISCON.IN WE_Jtot): rotor 1.5635e8 plus the
# generator's 1500.5 kg m^2 seen through the 50:1 gearbox. The LES of the study used 1.41e8.
DRIVETRAIN_INERTIA_KG_M2 = 1.601e8
AIR_DENSITY_KG_M3 = 1.225
CUT_IN_WIND_SPEED_M_S = 4.0
CUT_OUT_WIND_SPEED_M_S = 25.0

# --- generator torque law (study's Table 1, WF_APC SSC.m) ---
K_GREEDY_N_M_S2 = 79.43986  # N m / (rad/s)^2, generator side
REGION_1_5_START_RPM = 200.0
REGION_2_START_RPM = 300.0
REGION_2_5_START_RPM = 405.0
REGION_2_5_SLIP_PCT = 10.0
REGION_3_START_FRACTION = 0.95  # of the rated generator speed
RATED_GENERATOR_SPEED_RPM = 445.67  # derived in SSC.m, see docs/physics.md
MAX_GENERATOR_TORQUE_N_M = 218_840.1472
MAX_TORQUE_RATE_N_M_S = 15_000.0

# --- pitch (study's Table 1 and DISCON.IN) ---
FINE_PITCH_DEG = 0.75
SWITCH_PITCH_DEG = 1.0
MAX_PITCH_DEG = 90.0
MAX_PITCH_RATE_TABLE_DEG_S = 10.0  # the study's table
MAX_PITCH_RATE_CODE_DEG_S = 2.5  # what the authors' code used
GENERATOR_SPEED_FILTER_CORNER_RAD_S = 1.12975  # 0.1798 Hz, DISCON.IN F_LPFCornerFreq


def data_dir() -> Path:
    """Folder of the shipped DTU 10 MW tables."""
    return Path(str(resources.files("windfarm_apc") / "data" / "dtu10mw"))


@dataclass(frozen=True)
class RotorPerformanceTables:
    """Cp, Ct, Cq on a regular (tip-speed ratio, pitch) grid, ROSCO text format.

    Arrays are indexed ``[tsr_index, pitch_index]``.
    """

    pitch_deg: np.ndarray
    tip_speed_ratio: np.ndarray
    cp: np.ndarray
    ct: np.ndarray
    cq: np.ndarray


def parse_rotor_performance_text(text: str, source: str = "<text>") -> RotorPerformanceTables:
    """Parse a ROSCO ``Cp_Ct_Cq`` file; raises ValueError naming what is wrong."""
    lines = text.splitlines()

    def values_after(header: str) -> list[list[float]]:
        for i, line in enumerate(lines):
            if line.strip().startswith("#") and header.lower() in line.lower():
                rows = []
                for row in lines[i + 1 :]:
                    if row.strip().startswith("#"):
                        break
                    if row.strip():
                        rows.append([float(v) for v in row.split()])
                return rows
        raise ValueError(f"{source}: no '{header}' section")

    pitch = np.array(values_after("Pitch angle vector")[0])
    tsr = np.array(values_after("TSR vector")[0])
    blocks = {}
    for name in ("Power coefficient", "Thrust coefficient", "Torque coefficient"):
        block = np.array(values_after(name))
        if block.shape != (tsr.size, pitch.size):
            raise ValueError(
                f"{source}: '{name}' block is {block.shape}, expected {(tsr.size, pitch.size)}"
            )
        blocks[name] = block
    for name, axis in (("pitch", pitch), ("tip-speed ratio", tsr)):
        steps = np.diff(axis)
        if not np.allclose(steps, steps[0]):
            raise ValueError(f"{source}: the {name} axis is not evenly spaced")
    return RotorPerformanceTables(
        pitch_deg=pitch,
        tip_speed_ratio=tsr,
        cp=blocks["Power coefficient"],
        ct=blocks["Thrust coefficient"],
        cq=blocks["Torque coefficient"],
    )


@cache
def rotor_performance_tables() -> RotorPerformanceTables:
    path = data_dir() / "Cp_Ct_Cq.DTU10MW.txt"
    return parse_rotor_performance_text(path.read_text(), str(path))


def _read_csv_columns(path: Path, n_columns: int) -> np.ndarray:
    data = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
    if data.shape[1] != n_columns:
        raise ValueError(f"{path}: {data.shape[1]} columns, expected {n_columns}")
    return data


@cache
def rotor_speed_reference_table(variant: str = "constt") -> tuple[np.ndarray, np.ndarray]:
    """The authors' demanded power [W] -> rotor-speed reference [rad/s] table.

    ``constt`` (constant torque above rated, the default, consistent with the torque law here)
    or ``constp`` (constant power).
    """
    if variant not in ("constt", "constp"):
        raise ValueError(f"speed-reference table variant {variant!r}: use 'constt' or 'constp'")
    data = _read_csv_columns(data_dir() / f"WF_APC_rotorSpeedRef_vs_Pdem_{variant}.csv", 2)
    order = np.argsort(data[:, 0], kind="stable")
    power_w, speed = data[order, 0], data[order, 1]
    keep = np.concatenate(([True], np.diff(power_w) > 0))  # np.interp needs increasing x
    return power_w[keep], speed[keep]


@cache
def pitch_gain_schedule() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 27-point pitch PI schedule as (pitch_deg, Kp_s, Ki) on the **rotor-speed** error.

    The file is in ROSCO's generator-side sign convention; multiplying by -GEARBOX_RATIO gives
    positive gains on the rotor-speed error (the study's "Kp 0.039-1.41 s, Ki 0.067-0.28").
    """
    data = _read_csv_columns(data_dir() / "WF_APC_gainSchedulingPitch_DTU10MW_ROSCO.csv", 4)
    pitch_deg = np.degrees(data[:, 0])
    kp = -GEARBOX_RATIO * data[:, 1]
    ki = -GEARBOX_RATIO * data[:, 2]
    return pitch_deg, kp, ki


@cache
def greedy_power_curve() -> dict[str, np.ndarray]:
    """The greedy steady states of our turbine under its own controller, 4-25 m/s.

    Made by ``windfarm-apc power-curve`` (closed loop, not solved from the tables) and shipped
    as ``data/greedy_power_curve.json``; a test checks it still matches a fresh run. Keys:
    wind_speed_m_s, power_w, ct, pitch_deg, rotor_speed_rad_s, tip_speed_ratio,
    generator_torque_n_m, thrust_n (arrays, increasing wind speed).
    """
    import json

    points = json.loads((data_dir().parent / "greedy_power_curve.json").read_text())
    keys = (
        "wind_speed_m_s",
        "power_w",
        "ct",
        "pitch_deg",
        "rotor_speed_rad_s",
        "tip_speed_ratio",
        "generator_torque_n_m",
        "thrust_n",
    )
    return {key: np.array([p[key] for p in points], dtype=float) for key in keys}
