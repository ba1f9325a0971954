# DRACO: 10-DoF lower-body humanoid with viscoelastic actuators and quasi-passive ankles
# (Kim et al., IJRR 2020, section 7.3; shared/robots/draco.md). Lengths m, masses kg,
# angles rad, torques N m. The leg is given for the LEFT side and mirrored for the right.
# Inertia tensors are not published: they are estimated from the link masses and lengths
# (rods and boxes) and marked as such.
# Status (scenario draco-balance, truth state, python -m wblc_hil.services.analysis.closed_loop): no fall in
# 20 s, 50 steps, landing error p50 1.8 cm / max 5.4 cm, base drift <= 0.15 m, heading drift
# 0.04 rad (8 s: p50 1.7 cm / max 3.7 cm, tests/services/test_draco.py); on the single-process
# stack with the estimator: 8 s p50 2.3 cm / max 6.1 cm, drift 0.12 m; 20 s p50 2.5 cm, drift
# 0.17 m, no fall. Before the swing changes below
# (planner.swing default_target, height, end_velocity_z; wbc.swing_tilt_velocity) it
# balanced but landed p50 6 cm (8 s) / 17 cm (20 s) from its TVR points with 1.5 m of
# wander, and 34 cm / 1.1 m on the stack: the heavy swing leg trailed its late mid-swing
# re-plan and pitched the light torso back (see planner.swing). draco-balance is recorded with
# the paper's uniform W_qdd (its scenario sets w_qdd_base null); the numbers above are that.
# Walking and turning (issue 14, scenario draco-walk: 10 s forward at 0.1 m/s, 10 s sideways
# at 0.1 m/s, a 90-degree turn in place, 10 s forward, 60 s), with wbc.heading_joints,
# wbc.w_qdd_base and swing_tilt_velocity 0 below: truth state no fall, 164 steps, landing p50
# 1.05 cm / max 4.3 cm, heading 0.44 deg off the plan at the end; single-process stack no
# fall, 167 steps, landing p50 1.28 cm / max 3.9 cm, heading within 0.43 deg of the plan at
# the end of every segment; the multi-process stack (lockstep) the same, to the bit. Before
# w_qdd_base, forward walking landed p50 2.7 cm (12 s truth).
name: draco
seed: 0

body:
  base:
    name: torso
    # 0.2 x 0.3 x 0.3 m box estimate
    inertial: {mass: 9.67, com: [0.0, 0.0, 0.15], inertia: [0.145, 0.105, 0.105]}
    boxes:
      - {half_size: [0.1, 0.15, 0.15], pos: [0.0, 0.0, 0.17]}
    # Paper 6.3: the torso point used as CoM stand-in, at the CoM of the standing pose
    # (plant.initial_joints, feet under the CoM): the control model puts it at
    # [0.0233, 0, -0.2309] from the torso origin (was [0.024, 0, -0.225]).
    base_point: [0.023, 0.0, -0.231]
    imu_pos: [0.0, 0.0, 0.1]
    mocap_leds: [[0.08, 0.1, 0.3], [0.08, -0.1, 0.3], [-0.08, 0.0, 0.32]]
  leg:
    hip_mount: [-0.0222, 0.087, 0.0]
    links:
      - name: hip_yaw_link
        joint: {name: hip_yaw, axis: [0, 0, 1], pos: [0, 0, 0], range: [-0.5, 0.5], actuator: hip_yaw}
        inertial: {mass: 2.962, com: [0.0, 0.0, -0.04], inertia: [0.01, 0.01, 0.008]}
      - name: hip_roll_link
        joint: {name: hip_roll, axis: [1, 0, 0], pos: [0, 0, -0.07], range: [-0.5, 0.7], actuator: hip_roll}
        inertial: {mass: 0.408, com: [0.0, 0.0, 0.0], inertia: [0.001, 0.001, 0.001]}
      - name: thigh
        joint: {name: hip_pitch, axis: [0, 1, 0], pos: [0, 0, 0], range: [-1.6, 1.2], actuator: hip_pitch}
        # 0.48 m rod estimate
        inertial: {mass: 6.0, com: [0.0, 0.0, -0.2], inertia: [0.115, 0.115, 0.01]}
        capsules: [{radius: 0.04, start: [0, 0, -0.06], end: [0, 0, -0.42]}]
      - name: shank
        joint: {name: knee, axis: [0, 1, 0], pos: [0, 0, -0.48], range: [0.0, 2.13], actuator: knee}
        inertial: {mass: 3.5, com: [0.0, 0.0, -0.2], inertia: [0.067, 0.067, 0.005]}
        capsules: [{radius: 0.03, start: [0, 0, -0.05], end: [0, 0, -0.43]}]
      - name: foot
        # Quasi-passive: actuated but soft, +/-5 N m (the paper emulates a passive ankle).
        joint: {name: ankle, axis: [0, 1, 0], pos: [0, 0, -0.48], range: [-1.0, 1.0], actuator: ankle}
        inertial: {mass: 0.7, com: [0.0, 0.0, -0.03], inertia: [0.002, 0.002, 0.002]}
    foot:
      # Two lateral capsules per foot at x = +0.07 and -0.06 m; the controller's point
      # contact is the ankle pin, 0.055 m above the capsules' bottom.
      contact_point: [0.0, 0.0, 0.0]
      contact_height: 0.055
      # The switch (touch sensor on a 1.5 cm sphere, services/robot/description.py) at the
      # front capsule's bottom. MuJoCo's touch sensor counts a contact only if the ray from
      # the contact point along the normal, pointing away from the foot, meets the sphere:
      # at the capsule's axis (z = -0.04, as before) it never fired, so no swing ever ended
      # on contact and the bring-up never saw the feet loaded.
      contact_switch: [0.07, 0.0, -0.055]
      switch_threshold_n: 5.0
      # A capsule on a plane touches at its two segment ends. The capsules' lateral extent
      # is not published; at +/-0.03 m (as before) the ends lie outside the switch sphere,
      # so it is +/-0.01 m here (the foot 5 cm wide at the capsule surfaces): both ends of
      # the front capsule are in the switch, and the foot is closer to the point foot the
      # controller assumes (no ankle roll joint).
      capsules:
        - {radius: 0.015, start: [0.07, -0.01, -0.04], end: [0.07, 0.01, -0.04]}
        - {radius: 0.015, start: [-0.06, -0.01, -0.04], end: [-0.06, 0.01, -0.04]}
      friction: 1.0
  # Viscoelastic actuators (elastomer springs, so damped): stiffness, damping and rotor
  # inertia are not published; plausible values.
  # Hardware low-level joint gains were kp [30, 70, 70, 70, 9], kd [2, 4, 4, 4, 0.4] on a
  # different (joint-side, normalized) scale; these are motor-position gains in N m/rad.
  # Paper 7.3: DRACO's joint position gains differ from Mercury's. The legs are 74 % of
  # the mass (13.6 kg each, torso 9.7 kg): with Mercury-like board gains (kp 2000, kd 40)
  # the board PD, not WBLC, moved the swing leg (0.1 rad tracking error -> 80-90 N m at
  # the swing hip that tau_ff did not carry), the unmodelled reaction pitched the torso
  # 0.05-0.14 rad each swing, the base point (0.23 m below the torso) then read +/-0.5 m/s
  # of spurious velocity and TVR threw the feet 0.4 m sideways: fell at 3.6-4.2 s. Softer
  # board gains leave the leg to WBLC's tau_ff (with wbc kp_joint 400 below). 10 s of
  # draco-balance: kp 2000 fell (4.2 s), kp 1000 / kd 25 fell (7.2 s; 4.5 s with wbc
  # kp_joint 200), kp 600 / kd 20 walks (landing p50 5.9 cm), kp 300 / kd 12 (wbc kp_joint
  # 600) no fall but landing p50 16 cm, heading drift 2.2 rad.
  actuators:
    hip_yaw:   {spring_stiffness: 5000.0, spring_damping: 2.0, rotor_inertia: 0.1, gear_ratio: 50.0,
                viscous_friction: 1.0, coulomb_friction: 1.0, torque_limit: [-100.0, 100.0],
                kp: 400.0, kd: 12.0}
    hip_roll:  {spring_stiffness: 6000.0, spring_damping: 2.0, rotor_inertia: 0.2, gear_ratio: 50.0,
                viscous_friction: 1.0, coulomb_friction: 1.5, torque_limit: [-200.0, 200.0],
                kp: 600.0, kd: 20.0}
    hip_pitch: {spring_stiffness: 6000.0, spring_damping: 2.0, rotor_inertia: 0.2, gear_ratio: 50.0,
                viscous_friction: 1.0, coulomb_friction: 1.5, torque_limit: [-200.0, 200.0],
                kp: 600.0, kd: 20.0}
    knee:      {spring_stiffness: 6000.0, spring_damping: 2.0, rotor_inertia: 0.2, gear_ratio: 50.0,
                viscous_friction: 1.0, coulomb_friction: 1.5, torque_limit: [-250.0, 250.0],
                kp: 600.0, kd: 20.0}
    ankle:     {spring_stiffness: 1000.0, spring_damping: 0.5, rotor_inertia: 0.02, gear_ratio: 50.0,
                viscous_friction: 0.1, coulomb_friction: 0.1, torque_limit: [-5.0, 5.0],
                kp: 9.0, kd: 0.4}

plant:
  # 0.5 ms: two plant steps per 1 kHz control tick. Stiffest mode sqrt(k_s / J) ~ 224 rad/s
  # (ankle: 224, hips/knee: 173), omega * dt ~ 0.11.
  timestep_s: 5.0e-04
  integrator: implicitfast
  solref: [0.002, 1.0]
  initial_clearance: 0.001
  # The standing pose at wbc.body_height (1.0 m above the ankle pins) with the ankle pins
  # 4.5 cm ahead of the hips, i.e. under the CoM (x offset 0.5 mm), feet level. The old pose
  # (-0.35, 0.7, -0.35) was lifted to a symmetric one with the feet under the hips, 3.5 cm
  # behind the CoM: released, the robot fell forward onto its first step.
  initial_joints: {right_hip_pitch: -0.2944, right_knee: 0.4921, right_ankle: -0.1977,
                   left_hip_pitch: -0.2944, left_knee: 0.4921, left_ankle: -0.1977}
  model_error:
    base_com_offset: [0.005, 0.0, 0.0]
    mass_scale: 1.02
    joint_offsets: {}
  terrain: {kind: flat, friction: 1.0}

sensors:
  encoders: {joint_bits: 14, motor_counts_per_rev: 8192}
  imu:
    rate_hz: 1000.0
    gyro_noise_density: 4.4e-5
    gyro_bias_instability: 2.4e-6
    gyro_bias_walk: 1.0e-7
    accel_noise_density: 1.0e-3
    accel_bias_instability: 5.0e-4
    accel_bias_walk: 1.0e-5
  mocap: {rate_hz: 500.0, position_noise: 0.005, occlusion_rate: 0.05, occlusion_mean_duration_s: 0.04}
  contact_switch: {debounce_s: 0.0}

wbc:
  rate_hz: 1000.0
  svd_threshold: 1.0e-3
  body_height: 1.0
  body_pitch: 0.0
  kp_body: 200.0
  # kd_body 28: critically damped, 2 sqrt(kp), as Mercury's (at 10 the torso pitch rang).
  kd_body: 28.0
  # kp_joint, kd_joint: stiffer joint-space feedback in eq. (17) than Mercury's, so that
  # the swing leg's tracking torque is in WBLC's tau_ff (and the stance leg compensates its
  # reaction) rather than in the softened board PD (see actuators).
  kp_joint: 400.0
  kd_joint: 40.0
  w_qdd: 100.0
  # w_qdd_base: eq. (11)'s W_qdd on the 6 floating-base rows (the joints keep w_qdd). With a
  # point foot the stance contact cannot hold the moments the heavy swing leg's acceleration
  # asks of the base (eq. 15), so the QP relaxes some qdd: with the paper's uniform weight it
  # took most of it from the swing leg (the leg is 74 % of the mass), tau_ff lacked ~10 N m at
  # the swing hip at the end of each swing and the board PD held the foot 2-2.5 cm ahead of
  # its trajectory (q_des - q 0.02 rad at the hip pitch; it did not move with kp_joint, kd_joint,
  # a time lead of the swing target, or the base's linear velocity subtracted as
  # swing_tilt_velocity does the rotation). A cheaper base acceleration makes the QP let the
  # torso take it. Truth state (python -m wblc_hil.services.analysis.closed_loop), landing
  # error p50 / max: draco-balance 20 s: uniform 1.8 / 5.4 cm, w_qdd_base 10 0.62 / 1.6 cm, 1
  # 0.45 / 4.8 cm (heading drift 0.13 rad); 12 s forward at 0.1 m/s: uniform 2.7 cm (mean
  # 2.4 cm ahead), 30 1.7 cm, 10 0.82 cm, 3 0.81, 1 0.75, 0.1 0.73 cm; 1000 fell at 7 s;
  # draco-walk 60 s: 10 0.85 / 4.1 cm, 1 0.67 / 3.4 cm. 10: most of the gain, the torso
  # still weighted.
  w_qdd_base: 10.0
  stance: {w_r: [1.0, 1.0, 0.01], w_c: 1000.0, fz_max: 500.0}
  swing:  {w_r: [5.0, 5.0, 0.5], w_c: 0.001, fz_max: 0.0}
  mu: 0.3
  qp_torque_limit: 200.0
  # daqp (dual active set, exact at convergence): `wblc-hil bench wblc --robot draco
  # --solvers daqp piqp`, quiet machine (reference kernel p50 x1.03): tick p50 185 / 213 us
  # (double support / swing), its QP call 22-27 us (1 iteration); piqp 261 / 270 us, 86-98
  # us (11-14 interior-point iterations, stopping at its tolerance).
  solver: daqp
  body_yaw: true  # DRACO's body task also holds yaw (paper section 7, simulation)
  # Turning (issue 14; the paper's future work): the hip yaw joints turn the body to the planned
  # heading through the planted feet and the swing foot to the heading planned for its landing
  # (services.wbc.walking). The body task alone cannot turn DRACO: its point feet do not resist
  # yaw in the controller's model, so the body yaw row with the hip yaws held fell at 10.9 s of
  # forward walking (truth state, heading 0.36 rad off). draco-balance holds the hip yaws
  # (held_joints win). draco-walk 60 s truth state, with body_yaw on / off: landing p50 0.83 /
  # 0.85 cm, heading error after the 90-degree turn 0.3 / 0.5 deg, no fall either way.
  heading_joints: {right: right_hip_yaw, left: left_hip_yaw}
  # The swing foot task's Jacobian has its floating-base columns zeroed (paper 6.2), so
  # KinWBC's joint velocity for the swing leg (eq. 9) is the one that would move the foot along
  # its world trajectory if the body stood still, and eq. (17)'s kd_joint term damps the swing
  # leg toward it. DRACO's light torso pitches and rolls at ~0.5 rad/s while the heavy leg
  # swings; the joint motion that keeps the foot on its trajectory then differs from that
  # velocity by w x r (r: base to foot, ~0.9 m), the damping resists it, and the foot trails by
  # kd_joint / kp_joint x 0.5 m/s ~ 5 cm (with default_target tvr below, ~2 cm). On: the
  # desired foot velocity less 0.25 w_xy x r. Roll and pitch only: with yaw too the swing hip
  # yaw chased the free torso yaw (hip yaw is held, body yaw is not controlled in
  # draco-balance) and it fell at 6.6 s (20 s truth state: p50 0.96 cm until then); with the
  # base's linear velocity as well it fell at 14.8 s. A quarter of it: the full term (20 s
  # truth state p50 1.1 cm, drift 0.22 m) made the 8 s stack run (estimated state, a tick or
  # two of latency) fall, 0.5 (truth 1.6 cm) the 20 s stack run at ~15 s. 20 s, landing p50
  # truth / stack: 0 (the paper) 1.8 / 2.9 cm, 0.25 1.8 / 2.5 cm (stack drift 0.12 -> 0.17 m);
  # 8 s: 0 1.8 / 2.8 cm, 0.25 1.7 / 2.3 cm. That was with the uniform W_qdd (draco-balance keeps
  # 0.25 with it). With w_qdd_base 10 (above) it is 0, the paper: the term reads the base's
  # angular velocity, which on the stack comes from the estimator (the gyro), and at 0.25 the
  # lateral gait diverged there (the leading foot stepping ever wider, the trailing one
  # staying): sideways at 0.1 m/s fell 6.6 s into it (20 s, single-process stack), draco-arc
  # 2.4 s into its arc, while truth state walked both. At 0: sideways 20 s no fall, landing
  # p50 1.3 cm / max 3.0 cm; draco-walk (sideways at 0.1 m/s) truth p50 1.05 cm (0.25: 0.77
  # cm), stack 1.28 cm / max 3.9 cm; draco-arc stack 1.29 cm / max 3.2 cm, no fall.
  swing_tilt_velocity: 0.0

planner:
  # LIP height: the CoM (base point) above the controller's contact point, the ankle pin
  # (0.769 m in the standing pose). 1.0 m is the body (torso origin) height, 0.23 m above
  # the CoM: with it omega was 3.13 instead of 3.57 1/s.
  height: 0.77
  # Paper 7.3: t' = [0.21, 0.2], kappa = [0.08, 0.13].
  t_prime: [0.21, 0.2]
  kappa: [0.08, 0.13]
  # Nominal foot distance stepping in place (services/planner/tvr.py, as Mercury's), about
  # the hip spacing (0.174 m).
  step_width: 0.2
  step_limits: {x: [-0.5, 0.5], y: [0.11, 0.75]}
  # DRACO's phase times are not published ("similar planner parameters to Mercury"):
  # Table 2's 0.33 s swing makes a step T = 0.40 s = 2 t'_y, where the lateral period-2
  # mode of eq. (27) is neutral (|eig| = 1.00, as on Mercury) and the step-width offset is
  # singular (I + A + BK). A 0.29 s swing (T = 0.36 s) keeps the paper's t' and kappa:
  # |eig| x 0.91 / 0.67, y 0.86 / 0.76 (h = 0.77 m). Departs from Table 2.
  phases: {double_stance_s: 0.01, transition_s: 0.03, swing_s: 0.29, lift_s: 2.0, initial_hold_s: 0.5}
  # Swing (Table 2 has none). DRACO's legs are 74 % of its mass (13.6 kg each, torso 9.7 kg):
  # whatever the swing leg does to the torso shows up at touchdown, the foot landing off by
  # the torso's tilt times the 0.9 m leg, so the swing is shaped to disturb the torso little.
  # - default_target tvr: the first half of the swing aims at the TVR footstep computed at
  #   lift-off instead of the paper's default location below the base. With the default
  #   location the mid-swing decision re-planned every swing by 5-10 cm in its last 0.145 s
  #   (the TVR steps ~5 cm behind the base point, whose velocity at mid-swing reads 0.1 m/s
  #   slower than the true CoM's: the swing leg carries the CoM forward). DynWBC could not
  #   give the heavy leg that late acceleration without pitching the torso back (it relaxed
  #   the swing hip's commanded acceleration by up to 37 rad/s^2): the foot trailed its
  #   trajectory, the torso was 0.03-0.10 rad back and 0.03 rad rolled toward the swing side
  #   at touchdown, and the feet landed 5 cm ahead of and 2.5 cm inside the TVR point (truth
  #   state, landing error p50 6 cm over 8 s, 17 cm over 20 s with 1.5 m of wander). Aimed
  #   at the lift-off TVR point the mid-swing re-plan is what the CoM did in the first half
  #   (the decision, and so the landing point, is still the paper's mid-swing one).
  # - height 0.04 m (was 0.08; Mercury's 0.12) and end_velocity_z -0.15 m/s (was -0.5): the
  #   standing knee is nearly straight (0.49 rad), so an 8 cm lift folds the knee by 0.47 rad
  #   in 0.145 s (~100 rad/s^2 on the heavy shank), which pitches the torso too. 20 s truth
  #   state with default_target tvr: height 0.08 p50 4.8 cm, 0.06 2.9 cm, 0.05 2.8 cm, 0.04
  #   2.5 cm; a slower landing took it to 2.2 cm (-0.25 m/s) and 1.8 cm (-0.15 m/s); with the
  #   full swing_tilt_velocity (wbc above) 1.1 cm at -0.15 m/s, 1.5 cm at -0.5.
  swing: {height: 0.04, default_lateral: 0.1, landing_depth: 0.002, end_velocity_z: -0.15,
          end_acceleration_z: 5.0, descend_speed: 0.1, min_fraction_before_contact: 0.5,
          default_target: tvr}
  first_swing: right
  prediction_transition_fraction: 0.5

estimator:
  # Paper 6.3: Kalman filter on MoCap LEDs, stance-leg kinematics and the IMU (services/estimator).
  # Noise levels the filter assumes (they include model errors the sensor figures do not).
  accel_noise_density: 0.05        # m/s^2/sqrt(Hz): accelerometer input incl. lever-arm/tilt error
  mocap: {occlusion: skip, max_age_s: 0.01, orientation_time_constant_s: 2.0}
  leg: {position_noise: 0.002, foot_slip_noise: 0.002}
  # Innovation gate (services/estimator/gate.py; the numbers are Mercury's, whose LEDs and
  # noise DRACO shares: synthetic DRACO walks give LED d^2 mean 3.0-3.1, max 28.5, legs
  # max 3.7): chi-square(3 dof) 1 - 1e-6 for LEDs, feet and the rigid triad test, acting
  # 100 frames (0.2 s) after a start from one triad; reset after 25 frames (50 ms) of refused
  # LEDs, a foot re-anchored after 15 refused ticks.
  gate: {enabled: true, mocap_chi2: 30.66, leg_chi2: 30.66, rigid_chi2: 30.66, arm_frames: 100,
         mocap_recovery_frames: 25, leg_recovery_ticks: 15}
  contact: {method: switch}
  # The service rides through a missing stream this long, then withholds estimates (safe hold).
  streams: {max_imu_gap_s: 0.01, max_contacts_gap_s: 0.01, max_joint_gap_s: 0.01,
            max_mocap_gap_s: 1.0, max_position_std: 0.02, max_velocity_std: 0.1}
