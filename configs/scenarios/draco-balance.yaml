# Paper Fig. 13 (section 7.3): DRACO balancing unsupported by stepping in place, "with the same
# WBLC and TVR algorithms from Mercury". Its ankles are soft (the +/-5 N m quasi-passive ankle of
# configs/robots/draco.yaml) and the hip yaw joints are held by a joint task in WBLC; the body
# task is (R_x, R_y, z) as on Mercury. t' = [0.21, 0.2], kappa = [0.08, 0.13] (the robot
# config's values, as in the paper). Run with `--robot draco`.
name: draco-balance
description: DRACO steps in place, hip yaw held, soft ankles
robot_name: draco
duration_s: 20.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
disturbances: []
robot:
  wbc: {body_yaw: false, held_joints: {right_hip_yaw: 0.0, left_hip_yaw: 0.0}}
fall: {min_base_height_m: 0.6, max_tilt_rad: 0.6}
