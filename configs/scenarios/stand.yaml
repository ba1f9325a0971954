# Stand on both feet with the bring-up support holding the base for the whole run: no walking
# target, no disturbance. A passive-ankle biped cannot stand still on its own (Mercury falls
# ~2 s after an unsupported stand); to balance it must step (step-in-place.yaml).
name: stand
description: stand in double support, the bring-up support holding the base, for the whole run
duration_s: 10.0
seed: 0
support_release_s: 1.0e9
targets:
  - {t: 0.0, mode: stop}
disturbances: []
fall: {min_base_height_m: 0.5, max_tilt_rad: 0.6}
