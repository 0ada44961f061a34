# The farm `windfarm-apc up` runs by default: the study's three DTU 10 MW turbines in a row at
# 5 D, 9 m/s, TI 5 %, with the alpha of the study's best closed loop (Table 3, case 3: favouring
# the downstream turbine) under the farm law without windup (closed_loop_aw), tracking a constant
# 9 MW, a little below what the waked farm can make in greedy operation (9.83 MW in the study),
# so it is not power-limited. The shares follow each turbine's available power (alpha_mode:
# available; alpha is then the share of a turbine with no estimate): with the fixed case-3 alpha
# T3 is asked for 4.5 MW where it makes about 2.6 and two turbines sit saturated
# (benchmarks/results/control-shares/shares.md).
# In real time the services run until stopped: the duration here is the period of the
# (periodic) turbulence series and of the reference; in lockstep it is the run's length.
name: study-realtime
description: "Study farm, closed_loop_aw (the operator law), shares following the available power (case 3 alpha as fallback), constant 9 MW; the default of `windfarm-apc up`"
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
  alpha_mode: available
  alpha_time_constant_s: 10.0
reference:
  kind: constant
  power_mw: 9.0
duration_s: 3600.0
warmup_s: 300.0
seed: 1
