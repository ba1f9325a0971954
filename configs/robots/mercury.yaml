# Mercury: 6-DoF passive-ankle biped (Kim et al., IJRR 2020, section 3; shared/robots/mercury.md).
# Every number of the robot, its plant, sensors, controller and planner lives here.
# Lengths m, masses kg, angles rad, torques N m. The leg is given for the LEFT side and
# mirrored for the right (y -> -y).
name: mercury
seed: 0

body:
  base:
    name: body
    inertial: {mass: 9.0, com: [-0.01, 0.0, 0.22524], inertia: [0.3006, 0.2384, 0.0969]}
    boxes:
      - {half_size: [0.08, 0.13, 0.16], pos: [-0.01, 0.0, 0.22]}
    # Paper 6.3: the torso point used as CoM stand-in, chosen (as the authors did
    # empirically) where the CoM sits in the standing pose: 2 cm ahead, 1.2 cm below.
    # Checked in sim stepping in place (truth state, 20 s): the least-squares torso point
    # R r = CoM - base over the swing phases is [0.0175, 0, -0.0117], and no point r makes
    # the mid-swing TVR footstep error (from base-point vs CoM position and velocity, eq. 26
    # through the LIP prediction) smaller than here (0.8 cm x, 1.7 cm y rms): that error is
    # the swing leg's momentum, which no torso point removes. A causal average of the
    # velocity over 20-150 ms (with or without the LIP correction) made it worse, 1.2-5 cm:
    # the swing-leg bias is -0.1 m/s a quarter into the swing and crosses 0 at mid-swing.
    base_point: [0.02, 0.0, -0.012]
    imu_pos: [-0.02, -0.07, 0.22]
    mocap_leds: [[0.06, 0.1, 0.3], [0.06, -0.1, 0.3], [-0.08, 0.0, 0.38]]
  leg:
    hip_mount: [0.0, 0.1397, 0.0]
    links:
      - name: abduct
        joint: {name: abduct, axis: [1, 0, 0], pos: [0, 0, 0], range: [-0.27, 0.27], actuator: abduct}
        inertial: {mass: 2.1656, com: [-0.03416, 0.00075, 0.04293], inertia: [0.003735, 0.01391, 0.01355]}
      - name: thigh
        joint: {name: hip, axis: [0, 1, 0], pos: [0, 0, -0.03535], range: [-1.5, 1.5], actuator: hip}
        inertial: {mass: 3.6, com: [-0.00396, 0.0, -0.175], inertia: [0.038482, 0.039835, 0.0042934]}
        capsules: [{radius: 0.03, start: [0, 0, -0.05], end: [0.0181, 0, -0.42]}]
      - name: shank
        joint: {name: knee, axis: [0, 1, 0], pos: [0.0181, 0, -0.4575], range: [0.0, 2.0], actuator: knee}
        inertial: {mass: 0.649, com: [0.0, 0.0, -0.235], inertia: [0.00338, 0.00338, 1.1e-5]}
        capsules: [{radius: 0.018, start: [0, 0, -0.04], end: [0.005, 0, -0.43]}]
      - name: foot
        # Passive pin ankle with a weak spring that holds the foot roughly level in swing
        # (authors' simulator: 0.02 N m/rad, 0.005 N m s/rad, toward -0.5 rad).
        joint: {name: ankle, axis: [0, 1, 0], pos: [0.005, 0, -0.47], range: [-1.3, 0.6],
                stiffness: 0.02, spring_ref: -0.47, damping: 0.005}
        inertial: {mass: 0.123, com: [0, 0, 0], inertia: [1.0e-5, 1.0e-5, 1.0e-5]}
    foot:
      # A short line foot (Fig. 2e): thin prism, contact switch at its front.
      contact_point: [0.0, 0.0, 0.0]
      contact_height: 0.015
      contact_switch: [0.04, 0.0, -0.015]
      switch_threshold_n: 5.0
      capsules: [{radius: 0.005, start: [-0.05, 0, -0.01], end: [0.05, 0, -0.01]}]
      friction: 1.0
  # Ball-screw SEAs. Gear ratios and rotor inertias are not published; these are plausible
  # values (reflected rotor inertia 0.1-0.2 kg m^2 at the joint, shared/robots/mercury.md).
  actuators:
    abduct: {spring_stiffness: 4006.21, rotor_inertia: 0.2, gear_ratio: 60.0,
             viscous_friction: 1.0, coulomb_friction: 1.5, torque_limit: [-150.0, 150.0],
             kp: 1500.0, kd: 30.0}
    hip:    {spring_stiffness: 2006.21, rotor_inertia: 0.15, gear_ratio: 60.0,
             viscous_friction: 1.0, coulomb_friction: 1.5, torque_limit: [-100.0, 100.0],
             kp: 1500.0, kd: 30.0}
    knee:   {spring_stiffness: 2006.21, rotor_inertia: 0.15, gear_ratio: 60.0,
             viscous_friction: 1.0, coulomb_friction: 1.5, torque_limit: [-200.0, 100.0],
             kp: 1500.0, kd: 30.0}

plant:
  # 1/1500 s: one plant step per 1.5 kHz control tick. The stiffest modes are the
  # motor-spring mode sqrt(k_s / J) <= 142 rad/s and the board PD sqrt(kp / J) <= 100 rad/s,
  # so omega * dt < 0.1; implicitfast integrates the board's damping implicitly, and
  # ARCHITECTURE.md found this SEA model stable from 1/1500 to 1/6000 s. Contact solref
  # time constant 3 ms (4.5 dt): at 2 ms (3 dt) the light passive foot (0.12 kg) bounced on
  # its heel/toe contacts, the stance normal force alternating tick by tick between 0 and
  # ~850 N (93 jumps > 100 N per s of single stance) while the link torques (spring
  # deflections) and tau_ff stayed smooth, i.e. a plant artifact; 3 ms: ~1 per s, peak
  # 360 N. It keeps a 0.3 m drop of the robot within 4 mm of floor penetration (4 ms: 8 mm).
  # A finer step costs real-time factor. Friction cone: elliptic (services/robot/description).
  timestep_s: 6.666666666666667e-04
  integrator: implicitfast
  solref: [0.003, 1.0]
  initial_clearance: 0.001
  initial_joints: {right_abduct: 0.0, right_hip: -0.44, right_knee: 0.82,
                   left_abduct: 0.0, left_hip: -0.44, left_knee: 0.82}
  model_error:
    # The authors' controller and simulator URDFs differ by ~1 cm of CoM and a few mrad of
    # hip mounting; default to a smaller, realistic mismatch. Zero it with --model-error 0.
    base_com_offset: [0.005, 0.0, 0.0]
    mass_scale: 1.02
    joint_offsets: {right_hip: 0.002, left_hip: -0.002}
  terrain: {kind: flat, friction: 1.0}

sensors:
  encoders: {joint_bits: 14, motor_counts_per_rev: 8192}
  imu:
    # STIM-300 class: ARW 0.15 deg/sqrt(h), bias instability 0.0087 rad/h (shared/robots),
    # accel VRW 0.06 m/s/sqrt(h), bias 0.05 mg.
    rate_hz: 1500.0
    gyro_noise_density: 4.4e-5
    gyro_bias_instability: 2.4e-6
    gyro_bias_walk: 1.0e-7
    accel_noise_density: 1.0e-3
    accel_bias_instability: 5.0e-4
    accel_bias_walk: 1.0e-5
  mocap: {rate_hz: 500.0, position_noise: 0.005, occlusion_rate: 0.05, occlusion_mean_duration_s: 0.04}
  contact_switch: {debounce_s: 0.0}

wbc:
  rate_hz: 1500.0
  svd_threshold: 1.0e-3
  body_height: 0.9
  body_pitch: 0.0
  kp_body: 200.0
  # kd_body, kd_joint: critically damped, 2 sqrt(kp). At 10 (damping ratio 0.35) the swing
  # foot rang +/-2 cm about its trajectory and the stance foot unloaded; 60 s stepping in
  # place, landing error p50 / max: 6.5 / 26 mm with both at 10, 5.8 / 19 mm with kd_joint
  # 28, 7.1 / 14 mm with both at 28, which also ends the lateral step clipping (42 -> 0 of
  # 144 steps) and keeps the stance normal force above 140 N. Stiffer (kp_joint 400,
  # kd_joint 40) destabilised the stance contact.
  kd_body: 28.0
  kp_joint: 200.0
  kd_joint: 28.0
  w_qdd: 100.0
  stance: {w_r: [1.0, 1.0, 0.01], w_c: 1000.0, fz_max: 250.0}
  swing:  {w_r: [5.0, 5.0, 0.5], w_c: 0.001, fz_max: 0.0}
  mu: 0.3
  qp_torque_limit: 100.0
  # daqp (dual active set, exact at convergence): `wblc-hil bench wblc --robot mercury` on
  # the shared 2-core machine, quiet (reference kernel p50 x1.03-1.07): tick p50 191-230 us,
  # p99 231-335 us, its QP call 24-30 us (1 iteration); piqp 238-279 / 280-413 us, 73-82 us
  # (10-11 interior-point iterations, stopping at its tolerance). The 100-trial ball-impact
  # sweep came out trial for trial equal with either.
  solver: daqp

planner:
  height: 0.9
  # Table 1 has t' = 0.2 s for its T = 0.33 s. Here a step lasts swing + 2 transitions +
  # double stance = 0.40 s = 2 t', which makes the period-2 (sway) mode of eq. (27) neutral,
  # |eig| = 1: the lateral sway grew until steps clipped (t' = 0.25 s: |eig| 0.79, 0.51 at
  # T = 0.40 s, `wblc-hil uncertainty --robot mercury --step-time 0.4 --json`). Stepping in
  # place on the base point (paper 6.3), its mid-swing velocity differs from the CoM's by
  # ~0.03 m/s rms (swing-leg momentum), a footstep error of 1-2 cm rms through the TVR gain
  # (with the true CoM it walked, on the base point it fell at 29 s). t' = 0.30 s lowers
  # that gain (coth(omega t') / omega 0.45 -> 0.40 s) and kappa_x = 0.30 makes the x modes
  # decay faster (|eig| 0.38, 0.03) so the errors do not add up to drift; y keeps kappa 0.16
  # (|eig| 0.73, 0.18).
  t_prime: [0.30, 0.30]
  kappa: [0.30, 0.16]
  # Nominal foot distance stepping in place (services/planner/tvr.py): without it the sway
  # decays until the 0.10 m lateral limit holds the feet apart and every estimation error
  # clips (28 of 68 steps in 30 s) and the robot fell at ~26 s.
  step_width: 0.2
  step_limits: {x: [-0.3, 0.3], y: [0.10, 0.5]}
  phases: {double_stance_s: 0.01, transition_s: 0.03, swing_s: 0.33, lift_s: 2.0, initial_hold_s: 0.5}
  swing: {height: 0.12, default_lateral: 0.11, landing_depth: 0.002, end_velocity_z: -0.5,
          end_acceleration_z: 5.0, descend_speed: 0.1, min_fraction_before_contact: 0.5}
  first_swing: right
  prediction_transition_fraction: 0.5
  # Late TVR re-decisions (not in the paper; services/config/control.py Redecide): a ball that
  # hits just after the swing foot's mid-swing decision used to leave that foot landing where
  # the undisturbed state sent it, and the next step would have had to cross the stance leg
  # (clipped at the 0.10 m minimum width): 14 of 100 seeded ball impacts fell, all in those
  # phases. Until 0.9 of the swing, a landing point that moved more than 5 cm outward re-plans
  # the swing that much wider (the undisturbed gait's late decisions move it at most 3 cm).
  redecide: {until_fraction: 0.9, lateral_m: 0.05}

estimator:
  # Paper 6.3: Kalman filter on MoCap LEDs, stance-leg kinematics and the IMU (services/estimator).
  # Noise levels the filter assumes (they include model errors the sensor figures do not).
  accel_noise_density: 0.05        # m/s^2/sqrt(Hz): accelerometer input incl. lever-arm/tilt error
  mocap: {occlusion: skip, max_age_s: 0.01, orientation_time_constant_s: 2.0}
  leg: {position_noise: 0.002, foot_slip_noise: 0.002}
  # Innovation gate (services/estimator/gate.py): an LED or a stance foot whose innovation
  # d^2 = |y|^2 / s exceeds chi-square(3 dof) 1 - 1e-6 (30.66) is refused. Nominal LED d^2
  # is chi-square as the model says (20 s stepping in place on the plant: mean 2.99, p99
  # 11.4, max 27.2 of 28,393 LEDs; the legs, whose 2 mm noise is conservative, max 0.2 of
  # 34,946), so at 30.66 the gate refused none there, while an LED read 0.3 m off scores
  # ~3000 (it had moved the estimate 5.1-5.9 cm in 20 frames; now 1.3 mm). A frame is a
  # consistent triad (rigid-body fit residual, same quantile) or it never starts nor resets
  # the filter. The gate acts 100 frames (0.2 s) after a start from one triad: until the
  # triad's running mean has settled the filter is overconfident (position error up to 30
  # sigma in seeded walks). Recovery: 25 frames (50 ms at 500 Hz) with every LED refused,
  # then the next consistent frame resets the base: a burst of outliers shorter than that is
  # ridden through on the legs and IMU (a 48 ms burst of every LED 10 cm off left the error
  # at its 1-2 mm in seeded walks), a drifted or moved filter is back within ~52 ms (10 cm
  # knock: 47 ms, tested). A foot refused 15 ticks (10 ms) running is re-anchored, as at
  # touchdown (a real slip; a clone moves no estimate).
  gate: {enabled: true, mocap_chi2: 30.66, leg_chi2: 30.66, rigid_chi2: 30.66, arm_frames: 100,
         mocap_recovery_frames: 25, leg_recovery_ticks: 15}
  # The switch is at the front of the line foot (Fig. 2e): a heel-first landing on the edge of a
  # foam block carried up to 870 N with it open for 90 ms, the swing kept descending and pushed
  # the robot off the ground (terrain at friction 0.7). A leg whose SEA torques imply more than
  # 80 N of normal force for 20 ms is in contact too (services/estimator/contact.py). In swing
  # that estimate is p99 35 N, but the leg's oscillation reads as up to 130 N for up to 9 ms:
  # without the hold a swing ended mid-air and the truth-state loop fell at 3.6 s.
  contact: {method: switch, force_threshold_n: 80.0, force_hold_s: 0.02}
  # The service rides through a missing stream this long, then withholds estimates (safe hold).
  streams: {max_imu_gap_s: 0.01, max_contacts_gap_s: 0.01, max_joint_gap_s: 0.01,
            max_mocap_gap_s: 1.0, max_position_std: 0.02, max_velocity_std: 0.1}
