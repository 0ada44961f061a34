# Start-up of the farm controller: the default farm of scenarios/study-realtime.yaml (three
# DTU 10 MW turbines in a row at 5 D, 9 m/s, TI 5 %, case-3 alpha, constant 9 MW), run for
# 300 s from tick 0 with no warm-up. The plant initialises at its greedy operating point
# (about 9.8 MW waked) and the farm controller starts from rest (integrator at zero), as when
# the plant and its controller come up together. The control benchmark scores the start-up
# settling time and overshoot on it.
name: startup
description: "Study farm, case-3 alpha, constant 9 MW from tick 0 (no warm-up): the farm controller starting from rest"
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
  law: closed_loop
  alpha: [0.166666666667, 0.333333333333, 0.5]
reference:
  kind: constant
  power_mw: 9.0
duration_s: 300.0
warmup_s: 0.0
seed: 1
