# Stand still on both feet: no walking target, no disturbance.
name: stand
description: stand in double support for the whole run
duration_s: 10.0
seed: 0
targets:
  - {t: 0.0, mode: stop}
disturbances: []
fall: {min_base_height_m: 0.5, max_tilt_rad: 0.6}
