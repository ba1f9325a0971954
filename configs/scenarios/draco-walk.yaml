# Issue 14 part 0: DRACO walks forward, sideways, turns 90 degrees in place and walks forward
# again (paper Fig. 14b walks DRACO; the turn is the paper's future work, which DRACO's hip yaw
# makes possible). Velocities are in the heading frame (forward, left), which starts along
# world x and turns at each target's yaw_rate (services.config.scenario): after the turn,
# "forward" is world +y. TVR plans in the heading frame (services.planner.tvr); the hip yaw
# joints turn the body and the swing foot to the planned heading (wbc.heading_joints,
# services.wbc.walking). Run with `--robot draco`.
name: draco-walk
description: DRACO walks forward and sideways at 0.1 m/s, turns 90 degrees in place, walks forward
robot_name: draco
duration_s: 60.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
  - {t: 5.0, mode: velocity, velocity: [0.1, 0.0]}
  - {t: 15.0, mode: velocity, velocity: [0.0, 0.0]}
  # sideways at 0.1 m/s: with draco.yaml's earlier swing_tilt_velocity 0.25 the lateral gait
  # diverged here on the stack (fell 9.6 s into it); see draco.yaml wbc.swing_tilt_velocity
  - {t: 17.0, mode: velocity, velocity: [0.0, 0.1]}
  - {t: 27.0, mode: velocity, velocity: [0.0, 0.0]}
  # pi / 2 in 10 s
  - {t: 29.0, mode: velocity, velocity: [0.0, 0.0], yaw_rate: 0.15707963267948966}
  - {t: 39.0, mode: velocity, velocity: [0.0, 0.0]}
  - {t: 42.0, mode: velocity, velocity: [0.1, 0.0]}
  - {t: 52.0, mode: velocity, velocity: [0.0, 0.0]}
disturbances: []
fall: {min_base_height_m: 0.6, max_tilt_rad: 0.6}
# Bars (issue 14): landing p50 under 2 cm; the heading within 10 degrees (0.1745 rad) of the
# planned one at the end of every segment, the turn's included.
expect: {landing_error_p50_m: 0.02, min_steps: 120, heading_error_rad: 0.1745, tail_s: 2.0}
