# Issue 14 part 0: DRACO walks backward at 0.1 m/s, then forward at 0.1 m/s along an arc
# (yaw rate 0.1 rad/s for 12 s: 1.2 rad over a 1 m radius); velocities in the heading frame
# (services.config.scenario). Run with `--robot draco`. Single-process stack (`wblc-hil up
# --single-process --robot draco --scenario draco-arc`): no fall, 80 steps, landing p50
# 1.29 cm / max 3.2 cm, heading within 0.44 deg of the plan at the end of every segment.
# Truth state (python -m wblc_hil.services.analysis.closed_loop --robot draco --scenario
# draco-arc --duration 30): no fall, 79 steps, p50 1.38 cm but max 10.3 cm, and the heading
# up to 0.135 rad behind the plan during the arc (0.001 rad at the end). With
# draco.yaml's earlier wbc.swing_tilt_velocity 0.25 truth state walked it (p50 0.86 cm) but the
# stack fell 2.4 s into the arc: the lateral gait diverged (the leading foot stepping ever
# wider, the trailing one staying; step_limits y max 0.4 and kappa_y 0.2 did not cure it).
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
