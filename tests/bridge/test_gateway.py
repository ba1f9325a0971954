"""Bridge core: motor mode, per-joint freshness, late answers, rejection counters, CAN logs."""

from __future__ import annotations

import itertools

import can
import numpy as np
import pytest

from tests.bridge.conftest import with_buses
from wblc_hil.bridge import protocol as P
from wblc_hil.bridge.busload import BusLoadError
from wblc_hil.bridge.gateway import Bridge, JointCommand
from wblc_hil.firmware_sim.board import BoardRack, LockedLinkBench

_ids = itertools.count()


class Rig:
    """Bridge and boards in one process on fresh virtual buses."""

    def __init__(self, robot, can_cfg, **bridge_kw):
        tag = next(_ids)
        self.robot = robot
        self.bench = LockedLinkBench(robot)
        chan = {b.name: f"gw{tag}_{b.name}" for b in can_cfg.buses}
        self.board_buses = {n: can.Bus(interface="virtual", channel=c) for n, c in chan.items()}
        self.bridge_buses = {n: can.Bus(interface="virtual", channel=c) for n, c in chan.items()}
        self.rack = BoardRack(robot, can_cfg, self.bench, self.board_buses)
        self.bridge = Bridge(robot, can_cfg, buses=self.bridge_buses, **bridge_kw)
        acts = [robot.actuator_of(j) for j in robot.joint_names]
        self.kp = np.array([a.kp for a in acts])
        self.kd = np.array([a.kd for a in acts])

    def cmd(self, q=0.0, tau=0.0):
        n = len(self.kp)
        return JointCommand(np.full(n, q), np.zeros(n), self.kp, self.kd, np.full(n, tau))

    def start(self):
        self.bridge.start()
        self.rack.poll()
        return self.bridge.collect(0.0)

    def tick(self, **kw):
        self.bridge.send(self.cmd(**kw))
        self.rack.poll()
        s = self.bridge.collect(0.0)
        self.rack.step(self.robot.substeps)
        return s

    def close(self):
        self.bridge.close()
        for b in (*self.board_buses.values(), *self.bridge_buses.values()):
            b.shutdown()


@pytest.fixture
def rig(mercury, mercury_can):
    r = Rig(mercury, mercury_can)
    yield r
    r.close()


def test_motor_mode_on_start_and_off_on_stop(rig):
    s = rig.start()
    assert s.fresh.all() and all(b.motor_mode for b in rig.rack.boards)
    assert np.all(s.status & P.Status.MOTOR_MODE)
    for _ in range(5):
        assert rig.tick(q=0.1, tau=5.0).fresh.all()
    rig.bridge.stop()
    rig.rack.poll()
    s = rig.bridge.collect(0.0)
    assert s.fresh.all() and not any(b.motor_mode for b in rig.rack.boards)
    assert not np.any(s.status & P.Status.MOTOR_MODE)
    c = rig.bridge.counters
    assert c.sent == 6 * 7 and c.accepted == 6 * 7 and c.late == 0 and not c.rejected_frame


def test_missing_reply_is_stale_not_new(rig):
    rig.start()
    s0 = rig.tick(q=0.1, tau=5.0)
    # the boards go silent for one tick: nothing is reported as new
    rig.bridge.send(rig.cmd(q=0.2))
    s1 = rig.bridge.collect(0.0)
    assert not s1.fresh.any() and np.all(s1.age == 1)
    assert np.array_equal(s1.q_motor, s0.q_motor)
    # the late answers to that tick arrive after the next command was sent: dropped as late,
    # and the next tick's own answers are the ones reported
    rig.rack.step(rig.robot.substeps)  # the motor moves, so an old answer would differ
    rig.bridge.send(rig.cmd(q=0.3))
    frames = {n: [] for n in rig.board_buses}
    for n, bus in rig.board_buses.items():
        while (m := bus.recv(timeout=0)) is not None:
            frames[n].append(m)
    assert all(len(f) == 2 for f in frames.values())  # tick 1's and tick 2's command
    late = rig.bridge.counters.late
    for n, (old, _) in frames.items():  # answer only the old command first
        for arb, data in rig.rack.handle(n, old):
            rig.bridge.handle(n, can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    assert not rig.bridge.state.fresh.any()
    assert rig.bridge.counters.late == late + 6  # each SEA counter named the earlier frame
    for n, (_, new) in frames.items():
        for arb, data in rig.rack.handle(n, new):
            rig.bridge.handle(n, can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    s2 = rig.bridge.collect(0.0)
    assert s2.fresh.all() and np.all(s2.age == 0)


def test_one_joint_silent(rig):
    rig.start()
    rig.tick()
    silent = rig.robot.joint_names.index("left_hip")
    bus = rig.bridge.boards[silent].bus
    rig.bridge.send(rig.cmd(q=0.1))
    rig.board_buses[bus].recv(timeout=0)  # the frame to left_hip is lost
    rig.rack.poll()
    s = rig.bridge.collect(0.0)
    expect = np.ones(6, bool)
    expect[silent] = False
    assert np.array_equal(s.fresh, expect)
    s = rig.tick(q=0.1)
    assert not s.fresh[silent]  # its SEA counter is one behind: stale until resynced
    assert rig.tick(q=0.1).fresh.all()


def test_bad_commands_are_rejected_and_counted(rig):
    rig.start()
    cmd = rig.cmd(q=0.1)
    cmd.q_des[0] = np.nan
    cmd.kp[1] = -5.0
    cmd.tau_ff[2] = 1e6
    cmd.kd[3] = np.inf
    sent = rig.bridge.send(cmd)
    assert sent.tolist() == [False, False, False, False, True, True]
    rig.rack.poll()
    s = rig.bridge.collect(0.0)
    assert s.fresh.tolist() == [False, False, False, False, True, True]
    assert rig.bridge.counters.rejected_command == {"nan": 2, "range": 2}
    assert all(b.counters.commands == 0 for b in rig.rack.boards[:4])
    with pytest.raises(ValueError, match="shape"):
        rig.bridge.send(JointCommand(np.zeros(5), *([np.zeros(6)] * 4)))


def test_bad_frames_are_rejected_and_counted(rig):
    s0 = rig.start()
    bus0 = rig.bridge.boards[0].bus
    br = rig.bridge
    bad = [
        can.Message(arbitration_id=0, data=bytes(5), is_extended_id=False),  # length
        can.Message(arbitration_id=0, data=bytes([99, 0, 0, 0, 0, 0]), is_extended_id=False),
        can.Message(arbitration_id=0x7AB, data=bytes(8), is_extended_id=False),  # unknown id
        can.Message(arbitration_id=0x101, data=bytes([0, 0, 0, 0xC, 0, 0]), is_extended_id=False),
        can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=False),  # SEA length
        can.Message(arbitration_id=0, data=bytes(6), is_extended_id=True),
        can.Message(arbitration_id=0, is_remote_frame=True, dlc=6, is_extended_id=False),
    ]
    for m in bad:
        br.handle(bus0, m)
    assert br.counters.rejected_frame == {"length": 2, "foreign": 2, "reserved": 1, "flags": 2}
    assert np.array_equal(br.state.q_motor, s0.q_motor) and br.counters.late == 0


def test_overloaded_deployment_is_refused(mercury, mercury_can):
    one = with_buses(
        mercury_can,
        [{"name": "can0", "interface": "virtual", "channel": "x", "bitrate": 1_000_000}],
        {j: "can0" for j in mercury.joint_names},
    )
    with pytest.raises(BusLoadError, match="bus 'can0'"):
        Bridge(mercury, one, buses={})


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_raw_can_log(mercury, mercury_can, tmp_path, suffix):
    path = tmp_path / f"traffic{suffix}"
    rig = Rig(mercury, mercury_can, log_path=path)
    rig.start()
    for _ in range(10):
        rig.tick(q=0.1)
    rig.close()
    frames = list(can.LogReader(str(path)))
    c = rig.bridge.counters
    assert len(frames) == c.sent + c.received == 6 * 11 * 3
    cmds = [f for f in frames if f.arbitration_id == 1 and len(f.data) == 8]
    assert len(cmds) == 11 and bytes(cmds[0].data) == P.mode_frame(P.Mode.ENTER)


class _FailingBus(can.BusABC):
    """A bus whose every receive fails, as a CAN interface that went down does (after 50
    calls it reports an empty queue instead, so a poll that retried would end, and fail the
    test, rather than hang it)."""

    def __init__(self):
        super().__init__(channel="failing")
        self.calls = 0

    def _recv_internal(self, timeout):
        self.calls += 1
        if self.calls > 50:
            return None, False
        raise can.CanOperationError("interface down")

    def send(self, msg, timeout=None):
        raise can.CanOperationError("interface down")


def test_a_failing_bus_is_counted_and_cannot_hang_a_poll(rig):
    """Each poll takes one error per failing bus, counts it, and goes on with the others."""
    rig.start()
    name = next(iter(rig.bridge.buses))
    dead_bridge, dead_rack = _FailingBus(), _FailingBus()
    rig.bridge.buses[name], rig.rack.buses[name] = dead_bridge, dead_rack
    for k in range(1, 4):
        rig.bridge.poll()
        rig.rack.poll()
        assert dead_bridge.calls == k and dead_rack.calls == k
        assert rig.bridge.counters.rejected_frame["bus"] == k
        assert rig.rack.counters.rejected["bus"] == k


def test_an_answer_after_its_window_is_a_tick_old_not_fresh(rig):
    """A board that answers each command just after the bridge's window closed (USB-CAN
    latency): the next tick reports that answer as one tick old (fresh false, age 1), never as
    the new tick's fresh answer, and the SEA counters stay aligned (no resync)."""
    rig.start()
    n = len(rig.kp)
    for k in range(1, 7):
        rig.bridge.send(rig.cmd(tau=10.0 * k))
        s = rig.bridge.collect(0.0)  # the window closes before the boards answered
        rig.rack.poll()  # they answer now
        rig.rack.step(rig.robot.substeps)
        assert not s.fresh.any()
        assert (s.age == (k if k == 1 else 1)).all(), (k, s.age)
    rig.bridge.poll()  # the last tick's answers: taken as after-window too
    c = rig.bridge.counters
    assert c.after_window == 6 * n and c.resyncs == 0 and c.late == 0


def test_state_as_lists_is_the_state_as_arrays(rig):
    """finish_tick(lists=True) (what the service turns into a message) carries the same
    values as the arrays, stale and never-answered joints included."""
    rig.start()
    rig.tick(q=0.1, tau=2.0)
    rig.bridge.send(rig.cmd(q=0.2))
    for n, bus in rig.board_buses.items():  # joint 0's board answers, the others do not
        while (m := bus.recv(timeout=0)) is not None:
            if rig.rack._by_id.get((n, m.arbitration_id)) == 0:
                for arb, data in rig.rack.handle(n, m):
                    msg = can.Message(arbitration_id=arb, data=data, is_extended_id=False)
                    rig.bridge.handle(n, msg)
    a = rig.bridge.state
    s = rig.bridge.finish_tick(lists=True)
    assert s.fresh == [True] + [False] * 5 and type(s.q_motor) is list
    for f in ("fresh", "age", "q_motor", "qd_motor", "tau_motor", "q_joint", "tau_spring"):
        assert np.array_equal(np.asarray(getattr(s, f)), getattr(a, f)), f
    assert s.faults[1] & 0x100 and not s.faults[0] & 0x100  # NO_ANSWER on the silent ones
    s.q_motor[0] = 99.0  # a copy: the bridge's own state is not written through it
    assert rig.bridge.state.q_motor[0] != 99.0
