# Paper Fig. 11: continuous gentle pushes of varying direction while stepping in place.
name: push
description: 0.5 s pushes of 15-20 N on the body from four directions
duration_s: 16.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
disturbances:
  - {kind: force, t: 5.0, duration_s: 0.5, body: body, point: [0.0, 0.0, 0.22], force: [15.0, 0.0, 0.0]}
  - {kind: force, t: 7.5, duration_s: 0.5, body: body, point: [0.0, 0.0, 0.22], force: [0.0, 15.0, 0.0]}
  - {kind: force, t: 10.0, duration_s: 0.5, body: body, point: [0.0, 0.0, 0.22], force: [-15.0, 0.0, 0.0]}
  - {kind: force, t: 12.5, duration_s: 0.5, body: body, point: [0.0, 0.0, 0.22], force: [10.0, -15.0, 0.0]}
fall: {min_base_height_m: 0.5, max_tilt_rad: 0.6}
expect: {recovery_steps: 4, landing_error_p50_m: 0.02}
