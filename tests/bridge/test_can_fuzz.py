"""Seeded fuzzing: 10^5 random frames each to the boards and to the bridge, random encoder
readings and random commands. Nothing crashes, no torque leaves its limit, nothing is NaN."""

from __future__ import annotations

import math

import can
import numpy as np

from wblc_hil.bridge import protocol as P
from wblc_hil.bridge.gateway import Bridge, JointCommand
from wblc_hil.firmware_sim.board import BoardRack, LockedLinkBench

N_FRAMES = 100_000


def _random_frames(rng, ids, n):
    """Frames with ids mostly from `ids`, random lengths and bytes, some mode frames and
    some odd flags."""
    for _ in range(n):
        u = rng.random()
        arb = int(rng.choice(ids)) if u < 0.8 else int(rng.integers(0, 0x800))
        length = 8 if rng.random() < 0.5 else int(rng.integers(0, 9))
        data = rng.bytes(length)
        if rng.random() < 0.02 and length == 8:
            data = P.mode_frame(P.Mode(int(rng.choice([0xFC, 0xFD, 0xFE]))))
        ext = rng.random() < 0.01
        remote = rng.random() < 0.01
        yield can.Message(
            arbitration_id=arb, data=b"" if remote else data, dlc=length,
            is_extended_id=ext, is_remote_frame=remote,
        )  # fmt: skip


def _reading(rng, x):
    u = rng.random()
    if u < 0.005:
        return math.nan
    if u < 0.01:
        return math.inf if rng.random() < 0.5 else -math.inf
    if u < 0.02:
        return float(rng.uniform(-1e6, 1e6))
    return x


def test_boards_survive_random_frames(mercury, mercury_can):
    rng = np.random.default_rng(7)
    bench = LockedLinkBench(mercury)
    rack = BoardRack(mercury, mercury_can, bench)
    buses = [b.name for b in mercury_can.buses]
    ids = [b.can_id for b in mercury_can.boards] + [0, 0x101]
    limits = [mercury.actuator_of(j).torque_limit for j in mercury.joint_names]
    replies = 0
    for k, msg in enumerate(_random_frames(rng, ids, N_FRAMES)):
        for arb, data in rack.handle(buses[int(rng.integers(len(buses)))], msg):
            i = next(b for b in rack.boards if arb in (0, b.cfg.sea_id) and
                     (arb != 0 or b.cfg.can_id == data[0]))  # fmt: skip
            if arb == 0:
                P.decode_reply(data, i.ranges)
            else:
                P.decode_sea(data, i.ranges)
            replies += 1
        if k % 10 == 0:
            q_m, qd_m, q_j = bench.motor_position(), bench.motor_velocity(), bench.joint_position()
            for i, b in enumerate(rack.boards):
                tau = b.update(_reading(rng, q_m[i]), _reading(rng, qd_m[i]),
                               _reading(rng, q_j[i]), bench.time)  # fmt: skip
                assert math.isfinite(tau) and limits[i][0] <= tau <= limits[i][1]
                b.q_m_raw = q_m[i] if not math.isfinite(b.q_m_raw) else b.q_m_raw
            bench.set_motor_torque(np.array([b.tau for b in rack.boards]))
            bench.step()
            for b in rack.boards:  # a latched encoder fault is cleared by the next ENTER
                if rng.random() < 0.01:
                    b.on_frame(P.mode_frame(P.Mode.ENTER), bench.time)
    total = sum(b.counters.commands for b in rack.boards)
    rejected = sum(sum(b.counters.rejected.values()) for b in rack.boards)
    assert total > 1000 and rejected > 1000 and replies > 1000  # every path was exercised
    assert rack.counters.rejected["unknown_id"] > 1000 and rack.counters.rejected["flags"] > 100


def test_bridge_survives_random_frames_and_commands(mercury, mercury_can):
    rng = np.random.default_rng(8)
    buses = {
        b.name: can.Bus(interface="virtual", channel=f"fuzz_{b.name}") for b in mercury_can.buses
    }
    bridge = Bridge(mercury, mercury_can, buses=buses)
    names = list(buses)
    ids = [0, *(b.sea_id for b in mercury_can.boards), *(b.can_id for b in mercury_can.boards)]
    n = 6
    ranges = [mercury_can.ranges_of(j) for j in mercury.joint_names]
    try:
        for k, msg in enumerate(_random_frames(rng, ids, N_FRAMES)):
            bus = names[int(rng.integers(len(names)))]
            if k % 50 == 0:  # commands around and beyond the frame ranges, some NaN
                wild = [
                    np.array([rng.uniform(1.2 * getattr(r, f)[0] - 0.1, 1.2 * getattr(r, f)[1])
                              for r in ranges])
                    for f in ("p", "v", "kp", "kd", "t")
                ]  # fmt: skip
                for a in wild:
                    a[rng.random(n) < 0.05] = np.nan
                sent = bridge.send(JointCommand(*wild))
                assert sent.dtype == bool
            if k % 50 == 49:
                bridge._finish_tick()
            if k % 4 == 0:  # a plausible answer: reply + SEA frame, counter often right
                i = int(rng.integers(n))
                b = bridge.boards[i]
                expect = int(bridge._n_sent[i] + bridge._offset[i]) & 0xFF
                sea = bytearray(rng.bytes(6))
                sea[3] &= 0xF3 if rng.random() < 0.9 else 0xFF
                sea[4] &= 0x0F if rng.random() < 0.9 else 0xFF
                sea[5] = expect if rng.random() < 0.7 else sea[5]
                bridge.handle(
                    b.bus,
                    can.Message(
                        arbitration_id=0,
                        is_extended_id=False,
                        data=bytes([b.can_id]) + rng.bytes(5),
                    ),
                )
                msg = can.Message(arbitration_id=b.sea_id, data=bytes(sea), is_extended_id=False)
                bus = b.bus
            accepted = bridge.counters.accepted
            bridge.handle(bus, msg)
            if bridge.counters.accepted == accepted and k % 100:
                continue  # the state changes only on acceptance: check then (and every 100)
            s = bridge.state
            for a in (s.q_motor, s.qd_motor, s.tau_motor, s.q_joint, s.tau_spring):
                assert np.all(np.isfinite(a[s.age >= 0]))
            for a, r in ((s.q_joint, "p"), (s.tau_spring, "t")):
                lo = np.array([getattr(x, r)[0] for x in ranges])
                hi = np.array([getattr(x, r)[1] for x in ranges])
                seen = s.age >= 0
                assert np.all((a[seen] >= lo[seen] - 1e-9) & (a[seen] <= hi[seen] + 1e-9))
        c = bridge.counters
        assert sum(c.rejected_frame.values()) > 1000 and sum(c.rejected_command.values()) > 100
        assert c.sent > 1000 and c.late > 100 and c.accepted > 100
    finally:
        for b in buses.values():
            b.shutdown()
