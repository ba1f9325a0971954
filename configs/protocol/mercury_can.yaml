# Mercury's CAN deployment: its buses, one joint board per actuated joint (CAN ids, MIT field
# ranges per actuator profile) and the boards' firmware settings (schema: services/config/can.py;
# read by bridge.config.can_config_for for the bridge and the emulated boards alike).
# The shipped buses are python-can `virtual` (boards and bridge in one process; they become
# loopback udp_multicast across processes). For a real bus, copy this file, set `interface` and
# `channel` per bus (socketcan can0, slcan /dev/ttyACM0, pcan ...) and pass it with
# `wblc-hil run bridge --robot mercury --can FILE` (`up` forwards --can).
# configs/protocol/mit_sea.dbc describes these frames for standard CAN tools and is generated
# from this file: python -m wblc_hil.bridge.dbc configs/protocol/mercury_can.yaml configs/protocol/mit_sea.dbc
can:
  master_id: 0                 # id of every MIT reply (byte 0 names the board)
  load_limit: 0.8              # refuse a deployment loading any bus above 80 %
  reply_timeout_s: 0.0005      # real-time mode: wait at most this for a tick's replies
  firmware: {watchdog_s: 0.025, watchdog_mode: damp, watchdog_kd: 10.0}
  # MIT field ranges, joint-referred. Resolution: p 0.12 mrad, v 15 mrad/s, kp 0.98 N m/rad,
  # kd 0.024 N m s/rad, t 0.1 N m (abduct, hip), 0.12 N m (knee). t covers each torque limit.
  profiles:
    abduct: {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 4000.0], kd: [0.0, 100.0], t: [-200.0, 200.0]}
    hip:    {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 4000.0], kd: [0.0, 100.0], t: [-200.0, 200.0]}
    knee:   {p: [-4.0, 4.0], v: [-30.0, 30.0], kp: [0.0, 4000.0], kd: [0.0, 100.0], t: [-250.0, 250.0]}
  # At 1.5 kHz a joint costs 135 + 115 + 115 = 365 bit per tick worst case (command, reply,
  # SEA frame): 547.5 kbit/s, 54.75 % of a 1 Mbit/s bus. Two joints (109.5 %) do not fit,
  # so Mercury needs one classic CAN bus per joint (bridge.busload). Swap `interface` for
  # socketcan/pcan/... on a real robot; udp_multicast for boards in another process.
  buses:
    - {name: can0, interface: virtual, channel: mercury_can0, bitrate: 1000000}
    - {name: can1, interface: virtual, channel: mercury_can1, bitrate: 1000000}
    - {name: can2, interface: virtual, channel: mercury_can2, bitrate: 1000000}
    - {name: can3, interface: virtual, channel: mercury_can3, bitrate: 1000000}
    - {name: can4, interface: virtual, channel: mercury_can4, bitrate: 1000000}
    - {name: can5, interface: virtual, channel: mercury_can5, bitrate: 1000000}
  boards:
    - {joint: right_abduct, bus: can0, can_id: 1, sea_id: 0x101, profile: abduct}
    - {joint: right_hip,    bus: can1, can_id: 2, sea_id: 0x102, profile: hip}
    - {joint: right_knee,   bus: can2, can_id: 3, sea_id: 0x103, profile: knee}
    - {joint: left_abduct,  bus: can3, can_id: 4, sea_id: 0x104, profile: abduct}
    - {joint: left_hip,     bus: can4, can_id: 5, sea_id: 0x105, profile: hip}
    - {joint: left_knee,    bus: can5, can_id: 6, sea_id: 0x106, profile: knee}
