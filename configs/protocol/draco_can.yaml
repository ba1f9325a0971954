# DRACO's CAN deployment: its buses, one joint board per actuated joint (CAN ids, MIT field
# ranges per actuator profile) and the boards' firmware settings (schema: services/config/can.py;
# read by bridge.config.can_config_for for the bridge and the emulated boards alike). Same MIT +
# SEA-extension protocol as Mercury (configs/protocol/mercury_can.yaml, which says how to point
# it at a real bus). The DBC for these ids:
# python -m wblc_hil.bridge.dbc configs/protocol/draco_can.yaml draco.dbc
can:
  master_id: 0
  load_limit: 0.8
  reply_timeout_s: 0.0005
  firmware: {watchdog_s: 0.025, watchdog_mode: damp, watchdog_kd: 10.0}
  # MIT field ranges, joint-referred; t covers each torque limit. The ankle's +/-5 N m
  # quasi-passive range gets its own profile so its 12-bit torque keeps 2.4 mN m resolution.
  profiles:
    hip_yaw: {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 4000.0], kd: [0.0, 100.0], t: [-100.0, 100.0]}
    hip:     {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 4000.0], kd: [0.0, 100.0], t: [-200.0, 200.0]}
    knee:    {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 4000.0], kd: [0.0, 100.0], t: [-250.0, 250.0]}
    ankle:   {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 100.0], kd: [0.0, 10.0], t: [-5.0, 5.0]}
  # At 1 kHz a joint costs 365 bit per tick worst case (command, reply, SEA frame): 365 kbit/s,
  # 36.5 % of a 1 Mbit/s bus, so two joints share a bus (73 %, under the 80 % limit).
  buses:
    - {name: can0, interface: virtual, channel: draco_can0, bitrate: 1000000}
    - {name: can1, interface: virtual, channel: draco_can1, bitrate: 1000000}
    - {name: can2, interface: virtual, channel: draco_can2, bitrate: 1000000}
    - {name: can3, interface: virtual, channel: draco_can3, bitrate: 1000000}
    - {name: can4, interface: virtual, channel: draco_can4, bitrate: 1000000}
  boards:
    - {joint: right_hip_yaw,   bus: can0, can_id: 1,  sea_id: 0x101, profile: hip_yaw}
    - {joint: right_hip_roll,  bus: can0, can_id: 2,  sea_id: 0x102, profile: hip}
    - {joint: right_hip_pitch, bus: can1, can_id: 3,  sea_id: 0x103, profile: hip}
    - {joint: right_knee,      bus: can1, can_id: 4,  sea_id: 0x104, profile: knee}
    - {joint: right_ankle,     bus: can2, can_id: 5,  sea_id: 0x105, profile: ankle}
    - {joint: left_hip_yaw,    bus: can2, can_id: 6,  sea_id: 0x106, profile: hip_yaw}
    - {joint: left_hip_roll,   bus: can3, can_id: 7,  sea_id: 0x107, profile: hip}
    - {joint: left_hip_pitch,  bus: can3, can_id: 8,  sea_id: 0x108, profile: hip}
    - {joint: left_knee,       bus: can4, can_id: 9,  sea_id: 0x109, profile: knee}
    - {joint: left_ankle,      bus: can4, can_id: 10, sea_id: 0x10A, profile: ankle}
