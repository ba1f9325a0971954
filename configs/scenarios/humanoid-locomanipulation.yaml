# Paper section 7 (Valkyrie, Fig. 14): loco-manipulation. Talos steps in place, then walks
# forward at 0.1 m/s, as in humanoid-walk, while its left hand tracks a target moving 15 cm
# from side to side in front of the chest (0.35 m ahead of, 0.2 m left of and 0.25 m above
# the pelvis, +/-7.5 cm laterally, 4 s period) and the head holds its orientation: the
# Valkyrie task set (foot, pelvis, torso orientation, left hand, head orientation, joints).
name: humanoid-locomanipulation
description: Talos steps in place for 8 s, then walks at 0.1 m/s; the left hand tracks a moving target
robot_name: talos
duration_s: 20.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
  - {t: 8.0, mode: velocity, velocity: [0.1, 0.0]}
disturbances: []
fall: {min_base_height_m: 0.7, max_tilt_rad: 0.5}
robot:
  wbc:
    tasks:
      - {name: torso, frame: torso_frame, kind: orientation, target: [0.0, 0.0, 0.0]}
      - {name: left_hand, frame: left_hand, kind: relative_position, target: [0.35, 0.2, 0.25],
         motion: {amplitude: [0.0, 0.075, 0.0], period_s: 4.0}}
      - {name: head, frame: head_frame, kind: orientation, target: [0.0, 0.0, 0.0]}
expect: {min_steps: 20, landing_error_p50_m: 0.02, in_place_drift_m: 0.3, progress_m: 0.96,
         task_tracking: {task: left_hand, p50_m: 0.02, max_m: 0.05}}
