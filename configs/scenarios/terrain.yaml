# Paper Fig. 12: walking forward over foam mats (2.5 cm height variations, low friction),
# with kappa_x raised to 0.25 as in the paper.
name: terrain
description: walk forward at 0.1 m/s over 2.5 cm blocks with friction 0.5
duration_s: 20.0
seed: 0
targets:
  - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}
  - {t: 4.0, mode: velocity, velocity: [0.1, 0.0]}
disturbances: []
terrain: {kind: blocks, height_variation: 0.025, block_size: 0.3, friction: 0.5,
          start_clearance: 0.5, seed: 3}
robot: {planner: {kappa: [0.25, 0.16]}}
fall: {min_base_height_m: 0.45, max_tilt_rad: 0.6}
expect: {progress_m: 1.0, landing_error_p50_m: 0.02}
