# PJM regulation test on the study's farm: 3 x DTU 10 MW in a row at 5 D, 9 m/s, TI 5 %,
# closed loop with the study's best distribution (case 3), following r = P_base + R s(t) with
# s the shipped PJM RegA signal of 1 August 2017 (2 s samples, held).
#
# Base point and capacity, as an operator would offer them: the waked farm makes about 9.8 MW
# in greedy operation at 9 m/s (the study: 9.834 MW) and turbulence moves that by a few
# hundred kW, so the top of the band, P_base + R = 9 MW, stays about 0.8 MW (8 %) below the
# available power; a symmetric band of R = 2 MW around P_base = 7 MW keeps the bottom at
# 5 MW, half the farm's greedy output, where every turbine still runs derated well above
# cut-in power. A larger R would have to eat the headroom (saturation), a higher base the same.
#
# The window: the 40 minutes scored start at 22:45 (signal_start_s + warmup_s = 24,300 s after
# 16:00), the evening's most active stretch of RegA (it spans -1 .. +0.88, std 0.65); the
# 5-minute warm-up before it follows the signal too but is not scored.
name: pjm-rega
description: "PJM RegA test: study farm (case 3 alpha), 9 m/s, TI 5 %, r = 7 MW + 2 MW s(t), 40 min scored"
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
  kind: regulation
  base_point_mw: 7.0
  capacity_mw: 2.0
  signal_day: "8/1/2017"
  signal_start_s: 24000.0
duration_s: 2700.0
warmup_s: 300.0
seed: 1
