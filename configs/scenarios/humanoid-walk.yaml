# Paper section 7 (Atlas, Fig. 14): a humanoid with actuated ankles steps in place on TVR
# footsteps, then walks forward at 0.1 m/s; surface contacts (contact wrench cone) and the
# Atlas task set of configs/robots/talos.yaml (foot position and orientation, pelvis height and
# orientation, torso orientation, an upper-body joint-position task).
name: humanoid-walk
description: Talos steps in place for 8 s, then walks forward at 0.1 m/s
robot_name: talos
duration_s: 20.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
  - {t: 8.0, mode: velocity, velocity: [0.1, 0.0]}
disturbances: []
fall: {min_base_height_m: 0.7, max_tilt_rad: 0.5}
# Issue 14's bars: >= 20 steps, landing p50 < 2 cm, < 0.3 m of drift stepping in place, and
# forward progress within 20 % of the 1.2 m commanded (12 s at 0.1 m/s): >= 0.96 m.
expect: {min_steps: 20, landing_error_p50_m: 0.02, in_place_drift_m: 0.3, progress_m: 0.96}
