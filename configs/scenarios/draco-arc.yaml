# Issue 14 part 0: DRACO walks backward at 0.1 m/s, then forward at 0.1 m/s along an arc
# (yaw rate 0.1 rad/s for 12 s: 1.2 rad over a 1 m radius); velocities in the heading frame
# (services.config.scenario). Run with `--robot draco`. Truth state (python -m
# wblc_hil.services.analysis.closed_loop --robot draco --scenario draco-arc --duration 30): no
# fall, 79 steps, landing p50 0.86 cm / max 6.7 cm, heading at most 0.084 rad behind the plan,
# 0.003 rad off at the end. On the single-process stack it falls at 16.4 s, 2.4 s into the
# arc: the lateral gait diverges (the leading foot steps ever wider, the trailing one stays,
# from the in-place pause at 13 s on; the estimate is within 1 mm / 9 mm/s of the truth), as
# sideways walking at 0.1 m/s does in draco-walk. Tried on the stack: step_limits y max 0.4
# fell at 18.4 s; kappa [0.08, 0.2] at 26.5 s; kappa [0.13, 0.2] passed (p50 1.1 cm), but on
# truth state that one nearly fell (a 57 cm landing error, heading 0.56 rad off), so it is no
# fix. An open item (README, known gaps); the bars below are the ones to meet.
name: draco-arc
description: DRACO walks backward at 0.1 m/s, then forward along an arc at 0.1 m/s and 0.1 rad/s
robot_name: draco
duration_s: 30.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
  - {t: 4.0, mode: velocity, velocity: [-0.1, 0.0]}
  - {t: 12.0, mode: velocity, velocity: [0.0, 0.0]}
  - {t: 14.0, mode: velocity, velocity: [0.1, 0.0], yaw_rate: 0.1}
  - {t: 26.0, mode: velocity, velocity: [0.0, 0.0]}
disturbances: []
fall: {min_base_height_m: 0.6, max_tilt_rad: 0.6}
expect: {landing_error_p50_m: 0.02, min_steps: 60, heading_error_rad: 0.1745, tail_s: 2.0}
