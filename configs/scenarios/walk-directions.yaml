# Paper Fig. 9: the reference frame moves forward, left, right and back; the robot follows.
name: walk-directions
description: step in place, then walk forward, left, right and back at 0.1 m/s
duration_s: 28.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
  - {t: 5.0, mode: velocity, velocity: [0.1, 0.0]}
  - {t: 10.0, mode: velocity, velocity: [0.0, 0.1]}
  - {t: 15.0, mode: velocity, velocity: [0.0, -0.1]}
  - {t: 20.0, mode: velocity, velocity: [-0.1, 0.0]}
  - {t: 25.0, mode: velocity, velocity: [0.0, 0.0]}
disturbances: []
fall: {min_base_height_m: 0.5, max_tilt_rad: 0.6}
expect: {velocity_error_m_s: 0.05, tracking_error_m: 0.3, tail_s: 2.0}
