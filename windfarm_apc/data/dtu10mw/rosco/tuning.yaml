# ROSCO 2.10 tuning parameters for our DTU 10 MW plant (services/plant/rotor.py).
# scripts/tune_rosco_dtu10mw.py reads this file, builds ROSCO's Turbine from it and from the
# constants and tables the plant itself uses (windfarm_apc/base/dtu10mw.py, Cp_Ct_Cq.DTU10MW.txt),
# runs ROSCO's own tuning (rosco.toolbox.controller.Controller.tune_controller) and writes
# DISCON.IN and the Cp surface beside this file (README.md here: provenance and command).
# Keys and meanings are ROSCO's tuning-yaml schema (rosco/toolbox/inputs/toolbox_schema.yaml);
# what the plant fixes is taken from dtu10mw.py by the script, not restated here.
turbine_params:
  v_min: 4.0                # cut-in [m/s] (dtu10mw.CUT_IN_WIND_SPEED_M_S)
  v_rated: 11.4             # rated wind speed [m/s], DTU 10 MW RWT report
  v_max: 25.0               # cut-out [m/s] (dtu10mw.CUT_OUT_WIND_SPEED_M_S)
  bld_edgewise_freq: 5.84   # first blade edgewise frequency [rad/s] (0.93 Hz, DTU 10 MW RWT report)
  bld_flapwise_freq: 3.83   # first blade flapwise frequency [rad/s] (0.61 Hz, same)
  TSR_operational: 8.0      # the tables' Cp-maximising tip-speed ratio (README of the data folder)
controller_params:
  LoggingLevel: 0           # no .dbg files: the agents call the library 10 times a second
  F_LPFType: 1              # first-order speed filter, as the plant's own controller
  F_NotchType: 0            # no tower or blade modes in the 1-DOF plant
  IPC_ControlMode: 0
  VS_ControlMode: 2         # WSE TSR-tracking PI torque control (ROSCO's default)
  VS_ConstPower: 0          # constant torque above rated
  PC_ControlMode: 1         # PI blade pitch control
  Y_ControlMode: 0
  SS_Mode: 1                # setpoint smoother
  WE_Mode: 2                # ROSCO's extended Kalman filter wind speed estimator
  PS_Mode: 1                # pitch saturation on: ROSCO applies R_Pitch's minimum pitch only then
  ps_percent: 1.0           # ... with no peak shaving (100 % of the peak thrust): greedy curve as ours
  SD_Mode: 0
  Fl_Mode: 0
  Flp_Mode: 0
  PA_Mode: 0                # the plant has its own pitch actuator (rate limit)
  PRC_Mode: 2               # power reference control through the rating R
  zeta_pc: 0.7              # pitch PI damping
  omega_pc: 0.2             # pitch PI natural frequency [rad/s]
  zeta_vs: 0.7              # torque PI damping
  omega_vs: 0.2             # torque PI natural frequency [rad/s]
  DISCON:
    PRC_Comm: 0             # constant R from this file: the agent rewrites it (docs/rosco.md)
    PRC_R_Torque: 1.0
    PRC_R_Speed: 1.0
    PRC_R_Pitch: 0.999      # not 1.0: at exactly 1 ROSCO does not read the R -> pitch table
    PRC_Table_n: 30
