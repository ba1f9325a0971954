"""`wblc-hil bench can`: the CAN side's costs, microseconds p50/p99/max, JSON.

- codec: encode + decode of one command frame (host encode, board decode) and of one answer
  (board encodes reply + SEA frame, host decodes both), per frame;
- board step: one JointBoard.update (eq. 19, limits, watchdog) per joint;
- bridge tick, Mercury's 6 joints on virtual buses: the bridge's own work per tick (encode and
  send 6 commands, then receive and decode 12 answers), the emulated boards' handling of the
  frames excluded; and the whole in-process round trip (bridge + boards) for reference;
- robot process: the plant and bridge services co-located in real-time mode (boards and bridge
  on virtual buses) on an in-process hub, driven as the runner does (plant step, then every
  woken service) with a stand-in controller answering each JointState with a hold command:
  the loop work of one tick, per service and stage (services.runtime.stages), without Zenoh's
  threads and the runner's spin to the deadline (the base is held, as at bring-up: `free` lets
  it fall).
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from wblc_hil.bridge import protocol as P
from wblc_hil.bridge.buses import close_buses, open_buses
from wblc_hil.bridge.config import can_config_for, service_can_config
from wblc_hil.bridge.gateway import Bridge, JointCommand
from wblc_hil.firmware_sim.board import BoardRack, LockedLinkBench, make_boards
from wblc_hil.services.config import load_robot
from wblc_hil.services.util.stats import format_us, percentiles_us, write_result

ROBOT_WARMUP = 300  # robot-process ticks before the measurement (start-up, first answers)

_runs = itertools.count()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="mercury")
    p.add_argument("--n", type=int, default=20_000, help="samples per measurement")
    p.add_argument("--robot-ticks", type=int, default=5_000, help="robot-process ticks")
    p.add_argument("--json", action="store_true", help="print the JSON result")
    p.add_argument("--out", default=None, help="JSON file (default bench-results/can.json)")


def _timed(fn, n: int) -> np.ndarray:
    clock = time.perf_counter
    out = np.empty(n)
    for i in range(n):
        t0 = clock()
        fn(i)
        out[i] = clock() - t0
    return out


def bench_codec(robot, can, n: int) -> dict:
    rng = np.random.default_rng(0)
    b = can.boards[0]
    r = can.profiles[b.profile]
    cmds = [
        P.Command(*(float(rng.uniform(*getattr(r, f))) for f in ("p", "v", "kp", "kd", "t")))
        for _ in range(256)
    ]

    def command(i):
        P.decode_command(P.encode_command(cmds[i & 255], r), r)

    def answer(i):
        c = cmds[i & 255]
        P.decode_reply(P.encode_reply(b.can_id, c.p, c.v, c.t, r), r)
        P.decode_sea(P.encode_sea(c.p, c.t, 1, 0, i & 255, r), r)

    return {
        "command_frame_us": percentiles_us(_timed(command, n)),
        "answer_frames_us": percentiles_us(_timed(answer, n) / 2),  # per frame (reply + SEA)
    }


def bench_board(robot, can, n: int) -> dict:
    board = make_boards(robot, can)[0]
    board.on_frame(P.mode_frame(P.Mode.ENTER), 0.0)
    board.on_frame(P.encode_command(P.Command(0.1, 0.0, 500.0, 5.0, 1.0), board.ranges), 0.0)
    # at the command's own time, so the watchdog never trips: the PD path is what is timed
    return {"board_step_us": percentiles_us(_timed(lambda i: board.update(0.1, 0.0, 0.1, 0.0), n))}


def bench_bridge(robot, can, n: int) -> dict:
    can = service_can_config(robot, can, in_process=True, tag=f"bench{next(_runs)}")
    board_buses, host_buses = open_buses(can), open_buses(can)
    bench = LockedLinkBench(robot)
    rack = BoardRack(robot, can, bench, board_buses)
    acts = [robot.actuator_of(j) for j in robot.joint_names]
    k = len(acts)
    z = np.zeros(k)
    cmd = JointCommand(
        z + 0.1, z, np.array([a.kp for a in acts]), np.array([a.kd for a in acts]), z
    )
    clock = time.perf_counter
    own, trip = np.empty(n), np.empty(n)
    try:
        with Bridge(robot, can, buses=host_buses) as bridge:
            bridge.start()
            rack.poll()
            bridge.collect(0.0)
            for i in range(n):
                t0 = clock()
                bridge.send(cmd)
                t1 = clock()
                rack.poll()
                t2 = clock()
                s = bridge.collect(0.0)
                t3 = clock()
                if not s.fresh.all():
                    raise RuntimeError(f"tick {i}: a board did not answer")
                own[i], trip[i] = (t1 - t0) + (t3 - t2), t3 - t0
                rack.step(robot.substeps)
    finally:
        close_buses(board_buses)
        close_buses(host_buses)
    return {
        "joints": k,
        "bridge_tick_us": percentiles_us(own),
        "round_trip_in_process_us": percentiles_us(trip),
    }


def bench_robot_process(robot_name: str, n: int) -> dict:
    from wblc_hil.bridge.service import BridgeService
    from wblc_hil.firmware_sim.service import PlantService
    from wblc_hil.services import msgs
    from wblc_hil.services.config.deployment import load_deployment
    from wblc_hil.services.runtime import keys as K
    from wblc_hil.services.runtime.keys import Keys
    from wblc_hil.services.runtime.service import ServiceContext, _Stepper, robot_info
    from wblc_hil.services.runtime.stages import STAGES
    from wblc_hil.services.runtime.transport import LocalBus, LocalHub

    dep, hub = load_deployment(), LocalHub()
    keys = Keys(robot_name, dep.prefix)
    opts = {"scenario": "stand", "duration": 1e6, "support_s": 1e6}

    def service(cls, name: str, other: str):
        bus = LocalBus(hub, dep, keys, name)
        return cls(ServiceContext(name, robot_name, dep, bus, "realtime", False, opts, (other,)))

    plant, bridge = (
        service(PlantService, "plant", "bridge"),
        service(BridgeService, "bridge", "plant"),
    )
    svcs = (plant, bridge)
    ctl = LocalBus(hub, dep, keys, "wblc")
    try:
        for s in svcs:
            s.setup()
            s.bus.declare_token(s.ctx.name)
        steppers = {s.ctx.name: _Stepper(s, lambda: 0) for s in svcs}
        robot = plant.robot
        acts = [robot.actuator_of(j) for j in robot.joint_names]
        q0 = [robot.plant.initial_joints.get(j, 0.0) for j in robot.joint_names]
        zero = [0.0] * len(acts)
        cmd = msgs.JointCommand(
            q_des=q0, qd_des=zero, kp=[a.kp for a in acts], kd=[a.kd for a in acts], tau_ff=zero
        )
        pub, states = ctl.publisher(K.JOINT_COMMAND), ctl.subscribe(K.JOINT_STATE, depth=8)
        ctl.publisher(K.ROBOT_INFO).publish(robot_info(robot_name, "realtime", robot), 0)

        def serve() -> None:  # as services.runtime.service._loop: until nobody is woken
            for _ in range(64):
                woken = [s for s in svcs if s._wake.is_set()]
                if not woken:
                    return
                for s in woken:
                    s._wake.clear()
                    fn = s._safe_input if s.period_s is not None else s._safe_step
                    steppers[s.ctx.name].guarded(fn)

        def tick() -> None:
            steppers["plant"].guarded(plant._safe_step)  # the periodic step at its deadline
            serve()
            for m in states.drain():  # the controller's answer to this tick's joint state
                cmd.tick = m.tick
                pub.publish(cmd, m.tick * plant.period_ns)
            serve()

        for _ in range(ROBOT_WARMUP):
            tick()
        for name in ("plant", "bridge"):
            STAGES.row(name)[:] = [0] * len(STAGES.row(name))
        stale = bridge.gw.counters.stale
        cpu0, out, clock = time.process_time(), np.empty(n), time.perf_counter
        for i in range(n):
            t0 = clock()
            tick()
            out[i] = clock() - t0
        cpu = time.process_time() - cpu0
        stages = {
            name: {k: round(v / n, 2) for k, v in STAGES.of(name).items()}
            for name in ("plant", "bridge")
        }
        return {
            "robot_process_tick_us": percentiles_us(out),
            "robot_process_cpu_us_per_tick": cpu / n * 1e6,
            "robot_process_stages_us": stages,
            "robot_process_stale_joint_ticks": bridge.gw.counters.stale - stale,
        }
    finally:
        for s in reversed(svcs):
            s.teardown()
            s.bus.close()
        ctl.close()


def run(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot)
    can = can_config_for(robot)
    result: dict = {"benchmark": "can", "robot": args.robot, "n": args.n}
    for part in (bench_codec, bench_board, bench_bridge):
        result.update(part(robot, can, args.n))
    if args.robot_ticks > 0:
        result.update(bench_robot_process(args.robot, args.robot_ticks))
    if not args.json:
        for key, label in (
            ("command_frame_us", "encode+decode, command frame"),
            ("answer_frames_us", "encode+decode, reply/SEA frame"),
            ("board_step_us", "board step, one joint"),
            ("bridge_tick_us", f"bridge tick, {result['joints']} joints"),
            ("round_trip_in_process_us", "bridge + boards round trip"),
            ("robot_process_tick_us", "robot process tick (plant + bridge)"),
        ):
            if key in result:
                print(format_us(label, result[key]))
        if "robot_process_stages_us" in result:
            print(f"robot process CPU {result['robot_process_cpu_us_per_tick']:.1f} us per tick;",
                  ", ".join(f"{n} {st['total']:.1f} us (can {st['can']:.1f})"
                            for n, st in result["robot_process_stages_us"].items()))  # fmt: skip
    write_result(result, args.out, args.json, "can")
    return 0
