# Paper Fig. 12: walking forward over foam mats (2.5 cm height variations, low friction),
# kappa_x at least the paper's raised 0.25 (Mercury already walks at 0.30; see below).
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
# Robot tuning for this terrain (paper section 7: for Fig. 12 the authors raised kappa_x from
# Table 1's 0.16 to 0.25):
# - kappa: Mercury already walks at kappa_x = 0.30 (configs/robots/mercury.yaml: with the
#   base point as CoM stand-in the x modes must decay fast), above the paper's 0.25, so it is
#   kept; lowering it to 0.25 here fell on the short form (CI) 3.5 s into the blocks.
# - swing.descend_speed 0.5 m/s (default 0.1, the authors' slow search for the ground): a foot
#   that lifts off a block aims at the block's height, and stepping down 2.5 cm at 0.1 m/s
#   lands 0.25 s late, by which time the CoM has run away from the stance foot. 0.5 m/s is the
#   swing's own end velocity (end_velocity_z), so the descent is also C1.
# - estimator.leg.foot_slip_noise 0.02 m/sqrt(s) (default 0.002): a foot landing on a block
#   edge slides 2 cm in 0.15 s; with the default the filter took the slide for base motion
#   (0.07 m/s of y-velocity error at the next TVR decision).
# - swing.default_lateral 0.2 m (default 0.11, the authors' code): the first half of a swing
#   aims at +/-0.11 m from the base, but the TVR lands at ~0.2 m, so every swing is re-planned
#   ~10 cm sideways in its second half. The terrain perturbs the gait and makes those late
#   re-plans larger, and through the series-elastic legs the foot lagged them: landing p50
#   2.5 cm on this terrain, 6 mm aimed at 0.2 m. (On flat ground 0.2 m made forward walking
#   drift left at 0.06 m/s, so Mercury's default stays the authors'.)
robot:
  planner: {swing: {descend_speed: 0.5, default_lateral: 0.2}}
  estimator: {leg: {foot_slip_noise: 0.02}}
fall: {min_base_height_m: 0.45, max_tilt_rad: 0.6}
expect: {progress_m: 1.0, landing_error_p50_m: 0.02}
