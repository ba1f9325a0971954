# Every service on this host. The "robot" process is the design card's robot: the MuJoCo
# plant, its emulated joint boards and the bridge, talking CAN over python-can `virtual` buses
# (in-process); the control side is one process per service. Zenoh peers on loopback, no
# router, no multicast scouting: each process listens on its endpoint and connects to all the
# others (full mesh). Port 0: `wblc-hil up` picks free ports for each run, so two runs on one
# host never collide nor hear each other (configs/deployments/pinned.yaml pins them;
# split-bridge.yaml puts the bridge in a process of its own).
name: one-host
prefix: wblc
zenoh: {mode: peer, multicast_scouting: false, gossip_scouting: false, connect_timeout_ms: -1}
processes:
  recorder:  [recorder]
  robot:     [plant, bridge]
  estimator: [estimator]
  planner:   [planner]
  wblc:      [wblc]
endpoints:
  launcher:  tls/127.0.0.1:0
  recorder:  tls/127.0.0.1:0
  robot:     tls/127.0.0.1:0
  estimator: tls/127.0.0.1:0
  planner:   tls/127.0.0.1:0
  wblc:      tls/127.0.0.1:0
# Mutual TLS, one certificate per process, and the access-control list (who may put what:
# services/runtime/security.py); `up` makes fresh keys for each run. For debugging only:
# `security: {mode: off}` with tcp/ endpoints (every process then logs that it is unprotected).
security: {mode: mtls, keys: auto}
# Real-time mode only (lockstep ignores it): the robot process (the plant's clock and the CAN
# cycle) alone on CPU 0 at SCHED_FIFO 80; the estimator and the wblc, which run one after the
# other on each tick's state, share CPU 1 at SCHED_FIFO 70, the planner above them at 75 (at a
# time-sharing priority the two left it under 600 of 15 000 ticks, and it planned no steps);
# the recorder takes what is left. Measured on this 2-core machine, 10 s of step-in-place at
# 1.5 kHz (wblc-hil bench stack, misses as the boards see them): unscheduled 78 % misses,
# latency p50 4.5 ms; FIFO unpinned 76 %; as here 65 %, p50 2.8-5.3 ms. Pinning halved the
# robot process's CPU per tick (1453 -> 713 us: no migrations between the cores). The robot
# still falls in most such runs: see the README. Without root or CAP_SYS_NICE each process
# says what was refused and runs on without it.
scheduling:
  robot:     {policy: fifo, priority: 80, cpus: [0]}
  estimator: {policy: fifo, priority: 70, cpus: [1]}
  wblc:      {policy: fifo, priority: 70, cpus: [1]}
  planner:   {policy: fifo, priority: 75, cpus: [1]}
  # The recorder time-shared at nice 10. The stack saturates both CPUs, so it runs mostly in
  # the 50 ms of each second that Linux >= 6.12's fair server gives a starved SCHED_OTHER task
  # above every FIFO thread (services/runtime/scheduling.py): each such stall trips the boards'
  # watchdog. At SCHED_FIFO 1 there are no such stalls (quiet machine, two 10 s runs: trips 6,
  # 6 -> 0, 0; the longest command gap 59 -> 14-16 ms) but the recorder gets no CPU at all and
  # its log ends at 1.3-1.7 s of 10 (at nice 10: complete, and 7.5 s). The log comes first
  # here; the summary says what it misses (recorder_gaps, log_complete).
  recorder:  {nice: 10}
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
  # Real time only: streams no control stage needs per tick go out slower (each message a
  # process receives costs a Zenoh hop of CPU, tens of us here). Measured, 10 s step-in-place
  # at 1.5 kHz, A/B in one run: misses 62-64 % -> 51-60 %, planner 126 -> 73-91 us/tick.
  realtime_truth_rate_hz: 250.0    # GroundTruth: only logged (fall and landing checks)
  realtime_planner_rate_hz: 500.0  # estimate/planner: phase switches up to 2 ms late
  startup_timeout_s: 30.0
  stop_timeouts_s: [5.0, 3.0]
recorder:
  chunk_size: 32768     # ~20 ms of the full stack's traffic: what a crash can lose
  compression: zstd
  queue_depth: 200000
  viz_rate_hz: 50.0     # derived Foxglove transforms/scene, robot time
