# The study's Table 3, case 3, TI 0 %.
name: paper-case3-ti0
description: "Case 3: closed loop, alpha favouring the downstream turbine; 3 x DTU 10 MW at 5 D, 9 m/s, TI 0 %, constant 10 MW reference"
farm_id: study
turbines:
  - {id: T1, x_m: 0.0, y_m: 0.0}
  - {id: T2, x_m: 891.5, y_m: 0.0}
  - {id: T3, x_m: 1783.0, y_m: 0.0}
inflow:
  wind_speed_m_s: 9.0
  wind_direction_deg: 270.0
  turbulence_intensity: 0.00
plant:
  dt_s: 0.1
  wake_preset: study
  wake_advection_factor: 1.0
  max_pitch_rate_deg_s: 10.0
turbine_controller:
  torque_mode: II
farm_controller:
  law: closed_loop
  alpha: [0.166666666667, 0.333333333333, 0.5]
reference:
  kind: constant
  power_mw: 10.0
duration_s: 1200.0
warmup_s: 300.0
seed: 1
