# Talos (PAL Robotics), a 32-DoF full-size humanoid with actuated ankles, from a public URDF:
# example-robot-data's talos_reduced_box.urdf (PyPI example-robot-data 6, the optional extra
# `pip install -e ".[humanoid]"`). An Atlas/Valkyrie-class robot for the paper's section 7.
# Lengths m, masses kg, angles rad, torques N m.
#
# The URDF gives the base inertia, the legs (joints, axes, ranges, link inertias with their
# products), the sole boxes and the upper-body limbs (services.robot.urdf). Of the upper
# body the torso (2), left shoulder and elbow (4) and head (2) stay joints; the right arm,
# the left wrist and the grippers are welded at Talos's "half-sitting" posture
# (`body.urdf.welded`): 12 leg + 8 upper-body joints, 6 + 20 DoF. The left leg is read and
# mirrored for the right one, as for the hand-written robots; the URDF's own right leg is
# its mirror to 0.4 mm in three link CoMs (tests/services/robot/test_urdf.py).
# Status (wblc-hil up --single-process --robot talos, 20 s): humanoid-walk no fall, 53 steps,
# landing p50 1.34 cm / max 1.95 cm, drift in place 0.03 m, 1.05 m walked of 1.2 m;
# humanoid-locomanipulation: see README.md (Results). The swing foot lands ~1 cm inside its
# TVR point laterally (touchdowns early, the foot trailing its trajectory).
name: talos
seed: 0

body:
  urdf:
    package: example-robot-data
    path: talos_data/robots/talos_reduced_box.urdf
    leg_joints: [leg_left_1_joint, leg_left_2_joint, leg_left_3_joint, leg_left_4_joint,
                 leg_left_5_joint, leg_left_6_joint]
    right_leg_joints: [leg_right_1_joint, leg_right_2_joint, leg_right_3_joint,
                       leg_right_4_joint, leg_right_5_joint, leg_right_6_joint]
    joint_names: [hip_yaw, hip_roll, hip_pitch, knee, ankle_pitch, ankle_roll]
    link_names: [hip_yaw_link, hip_roll_link, thigh, shank, ankle_link, foot]
    actuators: [hip_yaw, hip_roll, hip_pitch, knee, ankle_pitch, ankle_roll]
    # The upper body kept as joints (paper section 7: the torso, hand and head tasks): the
    # torso (yaw, pitch), the left arm's shoulder and elbow (4 joints: the hand's position
    # task needs 3; wrist and gripper welded) and the head (2). Task frames: the torso and
    # head link origins, the left hand 0.1 m beyond the gripper's base.
    limbs:
      - name: torso
        joints: [torso_1_joint, torso_2_joint]
        link_names: [torso_1_link, torso]
        actuators: [torso_yaw, torso_pitch]
        sites: {torso_frame: [torso_2_link, [0.0, 0.0, 0.0]]}
      - name: left_arm
        joints: [arm_left_1_joint, arm_left_2_joint, arm_left_3_joint, arm_left_4_joint]
        link_names: [l_arm_1, l_arm_2, l_arm_3, l_forearm]
        actuators: [shoulder_1, shoulder_2, shoulder_3, elbow]
        sites: {left_hand: [gripper_left_base_link, [0.0, 0.0, -0.1]]}
      - name: head
        joints: [head_1_joint, head_2_joint]
        link_names: [head_1_link, head]
        actuators: [head_1, head_2]
        sites: {head_frame: [head_2_link, [0.0, 0.0, 0.0]]}
    # The posture of the other joints, welded there: PAL's half-sitting (right arm, left
    # wrist); the limbs' joints start at plant.initial_joints.
    welded: {torso_2_joint: 0.006761,
             arm_left_1_joint: 0.25847, arm_left_2_joint: 0.173046, arm_left_3_joint: -0.0002,
             arm_left_4_joint: -0.525366, arm_left_7_joint: 0.1,
             arm_right_1_joint: -0.25847, arm_right_2_joint: -0.173046,
             arm_right_3_joint: 0.0002, arm_right_4_joint: -0.525366, arm_right_7_joint: 0.1}
  base:
    name: base_link
    # Paper 6.3: the base point stands in for the CoM; here the whole-robot CoM in the
    # half-sitting pose, in the base frame (model: [-0.0032, 0.0012, -0.1426]).
    base_point: [-0.003, 0.0, -0.143]
    # the URDF's imu_link (on torso_2, welded): [0.04925, 0, 0.078] above the torso joint
    imu_pos: [0.049, 0.0, 0.150]
    # not in the URDF: a triad on the chest and head, as on Mercury
    mocap_leds: [[0.1, 0.12, 0.45], [0.1, -0.12, 0.45], [-0.05, 0.0, 0.6]]
  leg:
    foot:
      # The sole: the URDF's foot collision box (0.21 x 0.13 x 0.02 m, centre 0.1 m below the
      # ankle roll axis), its bottom 0.11 m below the ankle (the URDF's sole frame is at
      # 0.107 m, inside the box). The controller's contact point and surface frame are on the
      # box bottom.
      contact_point: [0.0, 0.0, -0.11]
      contact_height: 0.0
      contact_switch: [0.0, 0.0, -0.11]
      # the box's contacts are its corners, 0.124 m from the centre (see Foot.switch_radius)
      switch_radius: 0.13
      switch_threshold_n: 20.0
      friction: 1.0
      # The contact wrench cone's rectangle (services.wbc.contacts.SurfaceContact): the box,
      # less 1.5 cm at each edge, so a CoP the QP puts at the bound is still inside the sole.
      surface: {center: [0.0, 0.0, -0.11], half_length: 0.09, half_width: 0.05}
  # Rigid actuators (Talos: brushless motors with harmonic drives, no series springs). The
  # plant keeps the rotor of every actuator (reflected inertia, drivetrain friction) coupled to
  # its link through the harmonic drive's torsional stiffness (k ~ 2e4 N m/rad, the order of
  # the CSD-25/32 datasheets' k3), which eq. (20) compensates like an SEA's (tau / k_s: 5 mrad
  # at 100 N m). Rotor inertias and friction are not in the URDF: plausible values.
  # torque_limit: the URDF's effort limits.
  actuators:
    hip_yaw:     {spring_stiffness: 20000.0, spring_damping: 5.0, rotor_inertia: 0.1, gear_ratio: 100.0,
                  viscous_friction: 0.5, coulomb_friction: 0.5, torque_limit: [-100.0, 100.0],
                  kp: 1000.0, kd: 20.0}
    hip_roll:    {spring_stiffness: 20000.0, spring_damping: 5.0, rotor_inertia: 0.1, gear_ratio: 100.0,
                  viscous_friction: 0.5, coulomb_friction: 0.5, torque_limit: [-160.0, 160.0],
                  kp: 1000.0, kd: 20.0}
    hip_pitch:   {spring_stiffness: 20000.0, spring_damping: 5.0, rotor_inertia: 0.1, gear_ratio: 100.0,
                  viscous_friction: 0.5, coulomb_friction: 0.5, torque_limit: [-160.0, 160.0],
                  kp: 1000.0, kd: 20.0}
    knee:        {spring_stiffness: 20000.0, spring_damping: 5.0, rotor_inertia: 0.1, gear_ratio: 100.0,
                  viscous_friction: 0.5, coulomb_friction: 0.5, torque_limit: [-300.0, 300.0],
                  kp: 1000.0, kd: 20.0}
    ankle_pitch: {spring_stiffness: 20000.0, spring_damping: 5.0, rotor_inertia: 0.05, gear_ratio: 100.0,
                  viscous_friction: 0.5, coulomb_friction: 0.5, torque_limit: [-160.0, 160.0],
                  kp: 1000.0, kd: 20.0}
    ankle_roll:  {spring_stiffness: 20000.0, spring_damping: 5.0, rotor_inertia: 0.05, gear_ratio: 100.0,
                  viscous_friction: 0.5, coulomb_friction: 0.5, torque_limit: [-100.0, 100.0],
                  kp: 1000.0, kd: 20.0}
    # the upper body: URDF effort limits; the arm and head links are light, so their drive
    # stiffness is lower (the plant's stiffest mode sqrt(k (1/J_rotor + 1/J_link)) x the 0.5 ms
    # step stays below ~1)
    torso_yaw:   {spring_stiffness: 20000.0, spring_damping: 5.0, rotor_inertia: 0.1, gear_ratio: 100.0,
                  viscous_friction: 0.5, coulomb_friction: 0.5, torque_limit: [-78.0, 78.0],
                  kp: 1000.0, kd: 20.0}
    torso_pitch: {spring_stiffness: 20000.0, spring_damping: 5.0, rotor_inertia: 0.1, gear_ratio: 100.0,
                  viscous_friction: 0.5, coulomb_friction: 0.5, torque_limit: [-78.0, 78.0],
                  kp: 1000.0, kd: 20.0}
    shoulder_1:  {spring_stiffness: 5000.0, spring_damping: 2.0, rotor_inertia: 0.05, gear_ratio: 100.0,
                  viscous_friction: 0.2, coulomb_friction: 0.2, torque_limit: [-44.0, 44.0],
                  kp: 300.0, kd: 6.0}
    shoulder_2:  {spring_stiffness: 5000.0, spring_damping: 2.0, rotor_inertia: 0.05, gear_ratio: 100.0,
                  viscous_friction: 0.2, coulomb_friction: 0.2, torque_limit: [-22.0, 22.0],
                  kp: 300.0, kd: 6.0}
    shoulder_3:  {spring_stiffness: 5000.0, spring_damping: 2.0, rotor_inertia: 0.05, gear_ratio: 100.0,
                  viscous_friction: 0.2, coulomb_friction: 0.2, torque_limit: [-17.0, 17.0],
                  kp: 300.0, kd: 6.0}
    elbow:       {spring_stiffness: 5000.0, spring_damping: 2.0, rotor_inertia: 0.05, gear_ratio: 100.0,
                  viscous_friction: 0.2, coulomb_friction: 0.2, torque_limit: [-17.0, 17.0],
                  kp: 300.0, kd: 6.0}
    head_1:      {spring_stiffness: 2000.0, spring_damping: 1.0, rotor_inertia: 0.02, gear_ratio: 100.0,
                  viscous_friction: 0.1, coulomb_friction: 0.1, torque_limit: [-8.0, 8.0],
                  kp: 100.0, kd: 2.0}
    head_2:      {spring_stiffness: 2000.0, spring_damping: 1.0, rotor_inertia: 0.02, gear_ratio: 100.0,
                  viscous_friction: 0.1, coulomb_friction: 0.1, torque_limit: [-4.0, 4.0],
                  kp: 100.0, kd: 2.0}

plant:
  timestep_s: 5.0e-04
  integrator: implicitfast
  solref: [0.002, 1.0]
  initial_clearance: 0.001
  # half-sitting legs (PAL): the base 1.022 m above the sole, CoM 6 mm ahead of the ankles
  # upper body: the torso upright, the left hand 0.35 m ahead of, 0.2 m left of and 0.25 m
  # above the pelvis, in front of the chest (the arm's inverse kinematics)
  initial_joints: {right_hip_pitch: -0.411354, right_knee: 0.859395, right_ankle_pitch: -0.448041,
                   left_hip_pitch: -0.411354, left_knee: 0.859395, left_ankle_pitch: -0.448041,
                   torso_2_joint: 0.006761, arm_left_1_joint: 0.3981, arm_left_2_joint: 0.2281,
                   arm_left_3_joint: -0.6416, arm_left_4_joint: -2.1823}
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
  body_height: 1.022
  body_pitch: 0.0
  kp_body: 200.0
  kd_body: 28.0
  kp_joint: 200.0
  kd_joint: 28.0
  w_qdd: 100.0
  stance: {w_r: [1.0, 1.0, 0.01], w_c: 1000.0, fz_max: 1500.0}
  swing:  {w_r: [5.0, 5.0, 0.5], w_c: 0.001, fz_max: 0.0}
  mu: 0.5
  qp_torque_limit: 300.0
  solver: daqp
  body_yaw: true
  # The Atlas task set (paper section 7), after the pelvis and the swing foot: the torso
  # orientation, then (lowest) a joint-position task on the upper body at its start posture.
  tasks:
    - {name: torso, frame: torso_frame, kind: orientation, target: [0.0, 0.0, 0.0]}
  held_joints: {torso_1_joint: 0.0, torso_2_joint: 0.006761, arm_left_1_joint: 0.3981,
                arm_left_2_joint: 0.2281, arm_left_3_joint: -0.6416, arm_left_4_joint: -2.1823,
                head_1_joint: 0.0, head_2_joint: 0.0}
  # the Atlas task set: the swing foot task holds the foot flat (an actuated ankle)
  swing_foot_orientation: true
  # The joint task holds no leg joint: the foot (6 rows), pelvis (height, orientation: 4) and
  # stance contact (6) leave the legs 2 directions, the pelvis's horizontal position over the
  # stance foot. A joint task on the legs fills them: it holds the stance leg's posture, so
  # the ankle torque pulls the CoM back over the stance foot against the LIP that TVR plans
  # on (5 s stepping in place, truth state, upper body welded: landing p50 16 mm, max 0.36 m,
  # 1.3 m drift, 4 clipped steps; without it 5 mm, 20 mm, 0.03 m, none).

planner:
  # LIP height: the CoM above the sole in half-sitting (0.877 m)
  height: 0.877
  # Paper section 7 (Atlas, Valkyrie simulations): t' = 0.2, kappa = 0.16. With t'_y = 0.2 a
  # step (swing + 2 transitions + double stance) must be shorter than 2 t' = 0.4 s or the
  # lateral TVR loop (eq. 27) is unstable (T = 0.40: the sway mode is neutral; 0.43: max
  # |eig| 1.19); T = 0.37 s (0.30 s swing): 0.85. Sagittally the paper's values left a
  # standing period-2 scissor (feet +0.13 / -0.19 m in x, landing max 11 cm, 12 s stepping
  # in place, truth state): t'_x = 0.3, kappa_x = 0.3 as Mercury's (|eig| 0.38) give, 10 s,
  # landing p50 3.3 mm / max 5.4 mm, drift 0.04 m, heading 0.003 rad.
  t_prime: [0.3, 0.2]
  kappa: [0.6, 0.16]
  step_width: 0.2
  step_limits: {x: [-0.4, 0.4], y: [0.16, 0.5]}
  phases: {double_stance_s: 0.01, transition_s: 0.03, swing_s: 0.30, lift_s: 1.0, initial_hold_s: 0.5}
  swing: {height: 0.05, default_lateral: 0.1, landing_depth: 0.002, end_velocity_z: -0.15,
          end_acceleration_z: 5.0, descend_speed: 0.1, min_fraction_before_contact: 0.5}
  first_swing: right
  # The CoM TVR plans on: the control model's at the estimated state, not the paper's base
  # point (6.3). Talos's legs are 39 % of its mass, so a swinging leg moves the CoM ~4 cm
  # against the pelvis. On the base point it walked with a limp (one foot ~0.2 m ahead of
  # the other, lateral steps clipped at the 0.16 m minimum: 16 of 52 in 20 s of
  # humanoid-walk, truth state); on the model's CoM evenly, none clipped.
  com_estimate: model
  prediction_transition_fraction: 0.5

estimator:
  accel_noise_density: 0.05
  mocap: {occlusion: skip, max_age_s: 0.01, orientation_time_constant_s: 2.0}
  leg: {position_noise: 0.002, foot_slip_noise: 0.002}
  gate: {enabled: true, mocap_chi2: 30.66, leg_chi2: 30.66, rigid_chi2: 30.66, arm_frames: 100,
         mocap_recovery_frames: 25, leg_recovery_ticks: 15}
  contact: {method: switch}
  streams: {max_imu_gap_s: 0.01, max_contacts_gap_s: 0.01, max_joint_gap_s: 0.01,
            max_mocap_gap_s: 1.0, max_position_std: 0.02, max_velocity_std: 0.1}
