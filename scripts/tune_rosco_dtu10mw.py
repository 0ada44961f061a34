"""Tune NREL ROSCO 2.10 for our DTU 10 MW plant and write its DISCON.IN and Cp surface.

    .venv/bin/python scripts/tune_rosco_dtu10mw.py [--out windfarm_apc/data/dtu10mw/rosco]

ROSCO's own toolbox does the tuning (``rosco.toolbox.controller.Controller.tune_controller``)
and writes the files (``rosco.toolbox.utilities.write_DISCON``, ``write_rotor_performance``);
this script only builds ROSCO's ``Turbine`` from what the plant uses: the constants of
``windfarm_apc/base/dtu10mw.py`` (rotor radius, drivetrain inertia, gearbox, generator
efficiency, rated power and speed, the actuators' rate limits) and the Cp/Ct/Cq tables
``Cp_Ct_Cq.DTU10MW.txt``, and the parameters ROSCO asks for that the plant does not fix from
``tuning.yaml`` in the output folder. Needs the ``rosco`` extra (``pip install -e .[rosco]``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import shutil
from pathlib import Path

import yaml

from windfarm_apc.base import dtu10mw

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "windfarm_apc" / "data" / "dtu10mw" / "rosco"
CP_FILE = "Cp_Ct_Cq.DTU10MW.txt"


def plant_turbine_params() -> dict:
    """ROSCO's turbine parameters that the plant fixes (windfarm_apc/base/dtu10mw.py)."""
    rated_gen_speed = dtu10mw.RATED_GENERATOR_SPEED_RPM * dtu10mw.RPM_TO_RAD_S
    return {
        # the plant's one drivetrain inertia on the low-speed shaft (generator's included)
        "rotor_inertia": dtu10mw.DRIVETRAIN_INERTIA_KG_M2,
        "rated_rotor_speed": rated_gen_speed / dtu10mw.GEARBOX_RATIO,
        "max_pitch_rate": math.radians(dtu10mw.MAX_PITCH_RATE_TABLE_DEG_S),
        "max_torque_rate": dtu10mw.MAX_TORQUE_RATE_N_M_S,
        "rated_power": dtu10mw.RATED_POWER_W,
    }


def build_turbine(turbine_params: dict):
    """ROSCO's Turbine with the plant's rotor, drivetrain and tables (what load_from_fast would
    read from an OpenFAST deck, here from dtu10mw.py)."""
    from rosco.toolbox import turbine as rosco_turbine
    from rosco.toolbox.utilities import load_from_txt

    turbine = rosco_turbine.Turbine(turbine_params)
    turbine.TurbineName = "DTU10MW_windfarm_apc"
    turbine.TipRad = dtu10mw.ROTOR_RADIUS_M
    turbine.rotor_radius = dtu10mw.ROTOR_RADIUS_M
    turbine.Rhub = 2.8  # DTU 10 MW hub radius [m]; ROSCO's tuning does not use it
    turbine.hubHt = dtu10mw.HUB_HEIGHT_M
    turbine.NumBl = 3
    turbine.rho = dtu10mw.AIR_DENSITY_KG_M3
    turbine.Ng = dtu10mw.GEARBOX_RATIO
    turbine.GenEff = 100.0 * dtu10mw.GENERATOR_EFFICIENCY  # ROSCO: percent
    turbine.GBoxEff = 100.0
    turbine.generator_inertia = 0.0  # included in rotor_inertia (one inertia, as the plant)
    turbine.J = turbine.rotor_inertia
    turbine.rated_torque = turbine.rated_power / (
        turbine.GenEff / 100.0 * turbine.rated_rotor_speed * turbine.Ng
    )
    turbine.max_torque = dtu10mw.MAX_GENERATOR_TORQUE_N_M
    cp_path = dtu10mw.data_dir() / CP_FILE
    (
        turbine.pitch_initial_rad,
        turbine.TSR_initial,
        turbine.Cp_table,
        turbine.Ct_table,
        turbine.Cq_table,
    ) = load_from_txt(str(cp_path))
    turbine.Cp = rosco_turbine.RotorPerformance(
        turbine.Cp_table, turbine.pitch_initial_rad, turbine.TSR_initial
    )
    turbine.Ct = rosco_turbine.RotorPerformance(
        turbine.Ct_table, turbine.pitch_initial_rad, turbine.TSR_initial
    )
    turbine.Cq = rosco_turbine.RotorPerformance(
        turbine.Cq_table, turbine.pitch_initial_rad, turbine.TSR_initial
    )
    if not turbine.TSR_operational:
        turbine.TSR_operational = turbine.Cp.TSR_opt
    turbine.Cp_operational = turbine.Cp.interp_surface(
        turbine.Cp.pitch_opt, turbine.TSR_operational
    )
    return turbine


def tune(out_dir: Path) -> Path:
    from rosco.toolbox import controller as rosco_controller
    from rosco.toolbox.inputs.validation import load_rosco_yaml
    from rosco.toolbox.utilities import write_DISCON, write_rotor_performance

    params = yaml.safe_load((out_dir / "tuning.yaml").read_text())
    overlap = set(params["turbine_params"]) & set(plant_turbine_params())
    if overlap:
        raise ValueError(
            f"tuning.yaml restates what the plant fixes (dtu10mw.py): {sorted(overlap)}"
        )
    params["turbine_params"].update(plant_turbine_params())
    # ROSCO's schema wants the paths of an OpenFAST deck; there is none (build_turbine reads
    # the plant's constants), only the Cp file, named relative to DISCON.IN
    # (the schema requires the deck's two fields: they say there is none, nothing reads them)
    params["path_params"] = {
        "FAST_InputFile": "none (windfarm_apc/base/dtu10mw.py)",
        "FAST_directory": "none",
        "rotor_performance_filename": CP_FILE,
    }
    inputs = load_rosco_yaml(params)
    # fine pitch: the plant's controller's (dtu10mw.FINE_PITCH_DEG), ROSCO's PC_MinPit
    inputs["controller_params"]["min_pitch"] = math.radians(dtu10mw.FINE_PITCH_DEG)
    # the plant's generator torque limit (dtu10mw.MAX_GENERATOR_TORQUE_N_M), not ROSCO's 1.1 x rated
    inputs["controller_params"]["DISCON"]["VS_MaxTq"] = dtu10mw.MAX_GENERATOR_TORQUE_N_M
    turbine = build_turbine(inputs["turbine_params"])
    controller = rosco_controller.Controller(inputs["controller_params"])
    log = io.StringIO()
    with contextlib.redirect_stdout(log):
        controller.tune_controller(turbine)
        write_rotor_performance(turbine, txt_filename=str(out_dir / CP_FILE))
        write_DISCON(
            turbine,
            controller,
            param_file=str(out_dir / "DISCON.IN"),
            txt_filename=CP_FILE,
        )
    return out_dir / "DISCON.IN"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder with tuning.yaml")
    args = parser.parse_args(argv)
    out_dir = args.out.resolve()
    if not (out_dir / "tuning.yaml").is_file():
        if out_dir != DEFAULT_OUT.resolve():
            out_dir.mkdir(parents=True, exist_ok=True)
            shutil.copy(DEFAULT_OUT / "tuning.yaml", out_dir / "tuning.yaml")
        else:
            raise SystemExit(f"no tuning.yaml in {out_dir}")
    discon = tune(out_dir)
    print(f"wrote {discon} and {out_dir / CP_FILE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
