# Step in place, unsupported: zero walking velocity, TVR keeps balance.
name: step-in-place
description: step in place at zero target velocity, no disturbance
duration_s: 60.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
disturbances: []
fall: {min_base_height_m: 0.5, max_tilt_rad: 0.6}
expect: {landing_error_p50_m: 0.01, base_drift_m: 0.3}
