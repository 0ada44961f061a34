# The study's Table 3, case 0 (baseline), TI 5 %.
name: paper-case0-ti5
description: "Case 0 (baseline): open loop, uniform distribution, no feedback; 3 x DTU 10 MW at 5 D, 9 m/s, TI 5 %, constant 10 MW reference"
farm_id: study
turbines:
  - {id: T1, x_m: 0.0, y_m: 0.0}
  - {id: T2, x_m: 891.5, y_m: 0.0}
  - {id: T3, x_m: 1783.0, y_m: 0.0}
inflow:
  wind_speed_m_s: 9.0
  wind_direction_deg: 270.0
  turbulence_intensity: 0.05
plant:
  dt_s: 0.1
  wake_preset: study
  wake_advection_factor: 1.0
  max_pitch_rate_deg_s: 10.0
turbine_controller:
  torque_mode: II
farm_controller:
  law: open_loop
reference:
  kind: constant
  power_mw: 10.0
duration_s: 1200.0
warmup_s: 300.0
seed: 1
