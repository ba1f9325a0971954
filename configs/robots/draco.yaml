# DRACO: 10-DoF lower-body humanoid with viscoelastic actuators and quasi-passive ankles
# (Kim et al., IJRR 2020, section 7.3; shared/robots/draco.md). Lengths m, masses kg,
# angles rad, torques N m. The leg is given for the LEFT side and mirrored for the right.
# Inertia tensors are not published: they are estimated from the link masses and lengths
# (rods and boxes) and marked as such.
name: draco
seed: 0

body:
  base:
    name: torso
    # 0.2 x 0.3 x 0.3 m box estimate
    inertial: {mass: 9.67, com: [0.0, 0.0, 0.15], inertia: [0.145, 0.105, 0.105]}
    boxes:
      - {half_size: [0.1, 0.15, 0.15], pos: [0.0, 0.0, 0.17]}
    base_point: [0.024, 0.0, -0.225]  # the standing CoM (paper 6.3)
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
      # contact is the ankle pin.
      contact_point: [0.0, 0.0, 0.0]
      contact_height: 0.055
      contact_switch: [0.07, 0.0, -0.04]
      switch_threshold_n: 5.0
      capsules:
        - {radius: 0.015, start: [0.07, -0.03, -0.04], end: [0.07, 0.03, -0.04]}
        - {radius: 0.015, start: [-0.06, -0.03, -0.04], end: [-0.06, 0.03, -0.04]}
      friction: 1.0
  # Viscoelastic actuators (elastomer springs, so damped): stiffness, damping and rotor
  # inertia are not published; plausible values.
  # Hardware low-level joint gains were kp [30, 70, 70, 70, 9], kd [2, 4, 4, 4, 0.4] on a
  # different (joint-side, normalized) scale; these are motor-position gains in N m/rad.
  actuators:
    hip_yaw:   {spring_stiffness: 5000.0, spring_damping: 2.0, rotor_inertia: 0.1, gear_ratio: 50.0,
                viscous_friction: 1.0, coulomb_friction: 1.0, torque_limit: [-100.0, 100.0],
                kp: 800.0, kd: 18.0}
    hip_roll:  {spring_stiffness: 6000.0, spring_damping: 2.0, rotor_inertia: 0.2, gear_ratio: 50.0,
                viscous_friction: 1.0, coulomb_friction: 1.5, torque_limit: [-200.0, 200.0],
                kp: 2000.0, kd: 40.0}
    hip_pitch: {spring_stiffness: 6000.0, spring_damping: 2.0, rotor_inertia: 0.2, gear_ratio: 50.0,
                viscous_friction: 1.0, coulomb_friction: 1.5, torque_limit: [-200.0, 200.0],
                kp: 2000.0, kd: 40.0}
    knee:      {spring_stiffness: 6000.0, spring_damping: 2.0, rotor_inertia: 0.2, gear_ratio: 50.0,
                viscous_friction: 1.0, coulomb_friction: 1.5, torque_limit: [-250.0, 250.0],
                kp: 2000.0, kd: 40.0}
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
  initial_joints: {right_hip_pitch: -0.35, right_knee: 0.7, right_ankle: -0.35,
                   left_hip_pitch: -0.35, left_knee: 0.7, left_ankle: -0.35}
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
  kd_body: 10.0
  kp_joint: 200.0
  kd_joint: 10.0
  w_qdd: 100.0
  stance: {w_r: [1.0, 1.0, 0.01], w_c: 1000.0, fz_max: 500.0}
  swing:  {w_r: [5.0, 5.0, 0.5], w_c: 0.001, fz_max: 0.0}
  mu: 0.3
  qp_torque_limit: 200.0
  solver: piqp
  body_yaw: true  # DRACO's body task also holds yaw (paper section 7, simulation)

planner:
  height: 1.0
  t_prime: [0.21, 0.2]
  kappa: [0.08, 0.13]
  step_limits: {x: [-0.5, 0.5], y: [0.11, 0.75]}
  phases: {double_stance_s: 0.01, transition_s: 0.03, swing_s: 0.33, lift_s: 2.0, initial_hold_s: 0.5}
  swing: {height: 0.12, default_lateral: 0.1, landing_depth: 0.002, end_velocity_z: -0.5,
          end_acceleration_z: 5.0, descend_speed: 0.1, min_fraction_before_contact: 0.5}
  first_swing: right
  prediction_transition_fraction: 0.5

estimator:
  # Paper 6.3: Kalman filter on MoCap LEDs, stance-leg kinematics and the IMU (services/estimator).
  # Noise levels the filter assumes (they include model errors the sensor figures do not).
  accel_noise_density: 0.05        # m/s^2/sqrt(Hz): accelerometer input incl. lever-arm/tilt error
  mocap: {occlusion: skip, max_age_s: 0.01, orientation_time_constant_s: 2.0}
  leg: {position_noise: 0.002, foot_slip_noise: 0.002}
  contact: {method: switch}
  # The service rides through a missing stream this long, then withholds estimates (safe hold).
  streams: {max_imu_gap_s: 0.01, max_contacts_gap_s: 0.01, max_joint_gap_s: 0.01,
            max_mocap_gap_s: 1.0, max_position_std: 0.02, max_velocity_std: 0.1}
