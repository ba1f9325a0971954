# Paper Fig. 10: a 0.32 kg ball at 9 m/s hits the body laterally while the robot steps in place.
name: ball-impact
description: 0.32 kg ball at 9 m/s on the body from the left at t = 8 s, then from the right
duration_s: 16.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
disturbances:
  - {kind: impulse, t: 8.0, body: body, point: [0.0, 0.13, 0.22], mass: 0.32, speed: 9.0,
     direction: [0.0, -1.0, 0.0]}
  - {kind: impulse, t: 12.0, body: body, point: [0.0, -0.13, 0.22], mass: 0.32, speed: 9.0,
     direction: [0.0, 1.0, 0.0]}
fall: {min_base_height_m: 0.5, max_tilt_rad: 0.6}
expect: {recovery_steps: 4, landing_error_p50_m: 0.02}
