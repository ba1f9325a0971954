# Talos's CAN deployment (schema: services/config/can.py; bridge.config.can_config_for): one
# MIT-mode joint board per leg joint. Talos's actuators are rigid (harmonic drives, no series
# spring: configs/robots/talos.yaml), so the boards send no SEA extension frame (no sea_id):
# per 1 kHz tick a board costs a command (135 bit worst case) and a reply (115 bit), 250
# kbit/s, 25 % of a 1 Mbit/s bus (bridge.busload). Three boards share a bus (75 %, under the
# 80 % limit; four would be 100 %): the 12 leg joints need four buses (one per hip, one per
# knee-ankle group), the 8 upper-body joints three more (torso and left shoulder, shoulder and
# elbow, head): seven 1 Mbit/s buses for the 20-joint humanoid at 1 kHz. DBC: python -m wblc_hil.bridge.dbc configs/protocol/talos_can.yaml talos.dbc
can:
  master_id: 0
  load_limit: 0.8
  reply_timeout_s: 0.0005
  firmware: {watchdog_s: 0.025, watchdog_mode: damp, watchdog_kd: 10.0}
  # MIT field ranges, joint-referred; t covers each joint's URDF effort limit.
  profiles:
    t100: {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 4000.0], kd: [0.0, 100.0], t: [-100.0, 100.0]}
    t160: {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 4000.0], kd: [0.0, 100.0], t: [-160.0, 160.0]}
    t300: {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 4000.0], kd: [0.0, 100.0], t: [-300.0, 300.0]}
    t78:  {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 4000.0], kd: [0.0, 100.0], t: [-78.0, 78.0]}
    t44:  {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 1000.0], kd: [0.0, 50.0], t: [-44.0, 44.0]}
    t22:  {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 1000.0], kd: [0.0, 50.0], t: [-22.0, 22.0]}
    t17:  {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 1000.0], kd: [0.0, 50.0], t: [-17.0, 17.0]}
    t8:   {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 500.0], kd: [0.0, 20.0], t: [-8.0, 8.0]}
    t4:   {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 500.0], kd: [0.0, 20.0], t: [-4.0, 4.0]}
  buses:
    - {name: can0, interface: virtual, channel: talos_can0, bitrate: 1000000}
    - {name: can1, interface: virtual, channel: talos_can1, bitrate: 1000000}
    - {name: can2, interface: virtual, channel: talos_can2, bitrate: 1000000}
    - {name: can3, interface: virtual, channel: talos_can3, bitrate: 1000000}
    - {name: can4, interface: virtual, channel: talos_can4, bitrate: 1000000}
    - {name: can5, interface: virtual, channel: talos_can5, bitrate: 1000000}
    - {name: can6, interface: virtual, channel: talos_can6, bitrate: 1000000}
  boards:
    - {joint: right_hip_yaw,     bus: can0, can_id: 1,  profile: t100}
    - {joint: right_hip_roll,    bus: can0, can_id: 2,  profile: t160}
    - {joint: right_hip_pitch,   bus: can0, can_id: 3,  profile: t160}
    - {joint: right_knee,        bus: can1, can_id: 4,  profile: t300}
    - {joint: right_ankle_pitch, bus: can1, can_id: 5,  profile: t160}
    - {joint: right_ankle_roll,  bus: can1, can_id: 6,  profile: t100}
    - {joint: left_hip_yaw,      bus: can2, can_id: 7,  profile: t100}
    - {joint: left_hip_roll,     bus: can2, can_id: 8,  profile: t160}
    - {joint: left_hip_pitch,    bus: can2, can_id: 9,  profile: t160}
    - {joint: left_knee,         bus: can3, can_id: 10, profile: t300}
    - {joint: left_ankle_pitch,  bus: can3, can_id: 11, profile: t160}
    - {joint: left_ankle_roll,   bus: can3, can_id: 12, profile: t100}
    - {joint: torso_1_joint,     bus: can4, can_id: 13, profile: t78}
    - {joint: torso_2_joint,     bus: can4, can_id: 14, profile: t78}
    - {joint: arm_left_1_joint,  bus: can4, can_id: 15, profile: t44}
    - {joint: arm_left_2_joint,  bus: can5, can_id: 16, profile: t22}
    - {joint: arm_left_3_joint,  bus: can5, can_id: 17, profile: t17}
    - {joint: arm_left_4_joint,  bus: can5, can_id: 18, profile: t17}
    - {joint: head_1_joint,      bus: can6, can_id: 19, profile: t8}
    - {joint: head_2_joint,      bus: can6, can_id: 20, profile: t4}
