# Faults and a TSO command scripted on the default farm of `windfarm-apc up`, so that
# `windfarm-apc simulate` reproduces in process what the real-time farm does, and a lockstep run
# through Zenoh gives the same trace (tests/test_scripted_faults.py):
# - T2's agent is gone from 20 s to 35 s (killed, then a fresh agent joins the running farm); the
#   plant holds its last commands for 5 s, then its local controller keeps the power it made
#   (its lost-agent handling);
# - T1's statuses stop reaching the farm controller from 45 s to 48 s (older than the farm
#   controller's 1 s status age after 46 s: T1 offline, measured by the plant, until it is heard
#   again);
# - the TSO asks for 7 MW at 55 s;
# - T3's link is cut from 60 s to 64 s (its token lives on for the 1.5 s lease; the plant holds
#   its commands once they stop; back, its agent restarts from the turbine as it is).
name: scripted-faults
description: "Default farm (closed_loop_aw, case 3 alpha, 9 MW): T2's agent lost 20-35 s, T1's statuses frozen 45-48 s, a 7 MW setpoint at 55 s, T3's link cut 60-64 s"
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
  max_pitch_rate_deg_s: 10.0
farm_controller:
  law: closed_loop_aw
  alpha: [0.166666666667, 0.333333333333, 0.5]
reference:
  kind: constant
  power_mw: 9.0
events:
  - {kind: agent_lost, turbine: T2, at_s: 20.0, until_s: 35.0}
  - {kind: status_frozen, turbine: T1, at_s: 45.0, until_s: 48.0}
  - {kind: setpoint, at_s: 55.0, function: absolute, power_mw: 7.0}
  - {kind: link_cut, turbine: T3, at_s: 60.0, until_s: 64.0}
duration_s: 80.0
warmup_s: 5.0
seed: 2
