# Issue 14 part 0: DRACO walks forward, sideways, turns 90 degrees in place and walks forward
# again (paper Fig. 14b walks DRACO; the turn is the paper's future work, which DRACO's hip yaw
# makes possible). Velocities are in the heading frame (forward, left), which starts along
# world x and turns at each target's yaw_rate (services.config.scenario): after the turn,
# "forward" is world +y. TVR plans in the heading frame (services.planner.tvr); the hip yaw
# joints turn the body and the swing foot to the planned heading (wbc.heading_joints,
# services.wbc.walking). Run with `--robot draco`.
name: draco-walk
description: DRACO walks forward at 0.1 m/s and sideways at 0.05 m/s, turns 90 degrees in place, walks forward
robot_name: draco
duration_s: 60.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
  - {t: 5.0, mode: velocity, velocity: [0.1, 0.0]}
  - {t: 15.0, mode: velocity, velocity: [0.0, 0.0]}
  # sideways at 0.05 m/s: at 0.1 m/s the truth-state loop walks it (landing p50 0.7 cm over
  # 16 s), but on the single-process stack the lateral gait diverged (the leading foot
  # stepped ever wider, the trailing one stayed: feet 0.65 m apart, knee straight) and DRACO
  # fell 6.6 s (side only, 20 s) or 9.6 s (this scenario) into it; with the uniform W_qdd
  # (w_qdd_base 100) 1.5 s into it, with kappa_y 0.2 / 0.3 no fall / a fall at 14 s. At
  # 0.05 m/s this scenario passes on the stack (see below).
  - {t: 17.0, mode: velocity, velocity: [0.0, 0.05]}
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
