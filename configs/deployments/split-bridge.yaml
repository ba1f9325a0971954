# one-host with the bridge in a process of its own: the emulated boards (in the plant's
# process) and the bridge then talk CAN over loopback udp_multicast, bus i on a port block
# picked per run (can_udp_base_port: 0). Based on one-host:
#
# Every service on this host. The "robot" process is the design card's robot: the MuJoCo
# plant, its emulated joint boards and the bridge, talking CAN over python-can `virtual` buses
# (in-process); the control side is one process per service. Zenoh peers on loopback, no
# router, no multicast scouting: each process listens on its endpoint and connects to all the
# others (full mesh). Port 0: `wblc-hil up` picks free ports for each run, so two runs on one
# host never collide nor hear each other (configs/deployments/pinned.yaml pins them).
name: split-bridge
prefix: wblc
zenoh: {mode: peer, multicast_scouting: false, gossip_scouting: false, connect_timeout_ms: -1}
processes:
  recorder:  [recorder]
  robot:     [plant]
  bridge:    [bridge]
  estimator: [estimator]
  planner:   [planner]
  wblc:      [wblc]
endpoints:
  launcher:  tls/127.0.0.1:0
  recorder:  tls/127.0.0.1:0
  robot:     tls/127.0.0.1:0
  bridge:    tls/127.0.0.1:0
  estimator: tls/127.0.0.1:0
  planner:   tls/127.0.0.1:0
  wblc:      tls/127.0.0.1:0
# Mutual TLS, one certificate per process, and the access-control list (who may put what:
# services/runtime/security.py); `up` makes fresh keys for each run. For debugging only:
# `security: {mode: off}` with tcp/ endpoints (every process then logs that it is unprotected).
security: {mode: mtls, keys: auto}
can_udp_base_port: 0
validation:
  # A periodic stream (sensors, joint state/command, estimate) older than this, relative to the
  # newest robot time the receiver has seen, is stale: 15 ticks at 1.5 kHz.
  max_age_s: 0.01
  # A periodic message this far ahead of that robot time is refused unless a second source
  # confirms the jump (a stray wall-clock stamp must not make every later message stale).
  max_future_s: 1.0
  check_sequence: true
  max_joint_age_s: 0.01   # the wblc holds if a joint's last fresh reply is older (15 ticks)
runtime:
  health_period_s: 0.5
  queue_depth: 64
  lockstep_wait_s: 0.5
  dead_peer_misses: 20    # misses in a row: the controller is presumed dead ...
  dead_peer_wait_s: 0.002 # ... and the plant waits only this per tick (watchdog in seconds)
  startup_timeout_s: 30.0
  stop_timeouts_s: [5.0, 3.0]
recorder:
  chunk_size: 32768     # ~20 ms of the full stack's traffic: what a crash can lose
  compression: zstd
  queue_depth: 200000
  viz_rate_hz: 50.0     # derived Foxglove transforms/scene, robot time
