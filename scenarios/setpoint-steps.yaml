# An operator's setpoint sequence on the study's farm: 9 -> 6 -> 8 -> 4 -> 7.5 -> 5 -> 9 MW,
# 150 s apart (down- and up-steps, inside what the waked farm can make, ~9.8 MW greedy),
# TI 5 %, the study's case-3 alpha. The control benchmark scores settling and overshoot on it.
name: setpoint-steps
description: "Study farm, setpoint steps 9 -> 6 -> 8 -> 4 -> 7.5 -> 5 -> 9 MW every 150 s, case-3 alpha, TI 5 %"
farm_id: farm1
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
  law: closed_loop_aw
  alpha: [0.166666666667, 0.333333333333, 0.5]
reference:
  kind: steps
  points: [[0, 9.0], [150, 6.0], [300, 8.0], [450, 4.0], [600, 7.5], [750, 5.0], [900, 9.0]]
duration_s: 1050.0
warmup_s: 0.0
seed: 1
