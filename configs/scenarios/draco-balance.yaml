# Paper Fig. 13 (section 7.3): DRACO balancing unsupported by stepping in place, "with the same
# WBLC and TVR algorithms from Mercury". Its ankles are soft (the +/-5 N m quasi-passive ankle of
# configs/robots/draco.yaml) and the hip yaw joints are held by a joint task in WBLC; the body
# task is (R_x, R_y, z) as on Mercury. t' = [0.21, 0.2], kappa = [0.08, 0.13] (the robot
# config's values, as in the paper), kept: they work once the step period is T = 0.36 s
# (draco.yaml planner.phases: at Table 2's T = 0.40 s = 2 t'_y the lateral mode is neutral).
# Run with `--robot draco`. Truth state (python -m wblc_hil.services.analysis.closed_loop), 20 s: no fall, 50
# steps, landing error p50 1.8 cm / max 5.4 cm, base drift <= 0.15 m; single-process stack
# with the estimator: 8 s p50 2.3 cm / max 6.1 cm, drift 0.12 m, 16 steps; 20 s p50 2.5 cm /
# max 6.1 cm, drift 0.17 m, 50 steps, no fall. That is with draco.yaml's
# swing for heavy legs (planner.swing default_target tvr, 4 cm high, slow landing;
# wbc.swing_tilt_velocity): with the paper's default swing target the feet trailed the late
# mid-swing re-plan and the torso pitched back, landing p50 17 cm over 20 s with 1.5 m of wander.
name: draco-balance
description: DRACO steps in place, hip yaw held, soft ankles
robot_name: draco
duration_s: 20.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
disturbances: []
# w_qdd_base null and swing_tilt_velocity 0.25: the paper's uniform W_qdd and the swing
# velocity these results were recorded with (draco.yaml's walking values are w_qdd_base 10 and
# 0: w_qdd_base 10 alone lands this scenario p50 0.62 / max 1.6 cm in 20 s on truth, but drifts
# 0.19 m instead of 0.15 m). The held hip yaws win over draco.yaml's heading_joints.
robot:
  wbc: {body_yaw: false, held_joints: {right_hip_yaw: 0.0, left_hip_yaw: 0.0}, w_qdd_base: null,
        swing_tilt_velocity: 0.25}
fall: {min_base_height_m: 0.6, max_tilt_rad: 0.6}
# Bars from what this plant does now (tests/services/test_draco.py, README): the stack lands
# p50 2.3 cm (8 s) / 2.5 cm (20 s) from its TVR points and drifts 0.12 / 0.17 m.
expect: {landing_error_p50_m: 0.03, base_drift_m: 0.3, min_steps: 12}
