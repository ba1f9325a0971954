"""Joint-board firmware: eq. (19) PD + feedforward, eq. (20) compensation, limits, watchdog."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wblc_hil.bridge import protocol as P
from wblc_hil.bridge.config import can_config_for
from wblc_hil.bridge.gateway import Bridge, JointCommand, motor_setpoint
from wblc_hil.firmware_sim.board import BoardRack, JointBoard, LockedLinkBench, make_boards


@pytest.fixture(scope="module")
def can_cfg(mercury):
    return can_config_for(mercury)


def _board(mercury, can_cfg, joint="right_hip") -> JointBoard:
    return make_boards(mercury, can_cfg)[mercury.joint_names.index(joint)]


def _enter(b: JointBoard, t=0.0):
    return b.on_frame(P.mode_frame(P.Mode.ENTER), t)


def test_pd_feedforward_by_hand(mercury, can_cfg):
    """Eq. (19): tau = t_ff + kp (p - q_m) + kd (v - qd_m). With the decoded command
    p 0.5, v 1.0, kp 1500, kd 30, t_ff 10 and q_m 0.45, qd_m 0.8:
    10 + 1500 * 0.05 + 30 * 0.2 = 91 N m. Truncation lowers each field by < 1 LSB, so the
    decoded law is below 91 by at most
    LSB_t + kp LSB_p + kd LSB_v + LSB_kp * 0.05 + LSB_kd * 0.2
    = 0.0977 + 1500 * 1.22e-4 + 30 * 0.01465 + 0.977 * 0.05 + 0.0244 * 0.2 = 0.775 N m."""
    b = _board(mercury, can_cfg)
    r = b.ranges
    _enter(b)
    b.on_frame(P.encode_command(P.Command(0.5, 1.0, 1500.0, 30.0, 10.0), r), 0.0)
    c = b.command
    tau = b.update(0.45, 0.8, 0.44, 0.001)
    assert tau == pytest.approx(c.t + c.kp * (c.p - 0.45) + c.kd * (c.v - 0.8), abs=1e-12)
    bound = (
        P.lsb(*r.t, 12) + 1500 * P.lsb(*r.p, 16) + 30 * P.lsb(*r.v, 12)
        + 0.05 * P.lsb(*r.kp, 12) + 0.2 * P.lsb(*r.kd, 12)
    )  # fmt: skip
    assert bound == pytest.approx(0.775, abs=1e-3)
    assert 91.0 - bound <= tau <= 91.0
    assert not b.saturated
    # saturates at the hip limit (+/-100 N m): 10 + 1500 * 0.5 + 30 = 790 -> 100
    assert b.update(0.0, 0.0, 0.0, 0.002) == 100.0 and b.saturated
    assert b.update(1.5, 0.0, 0.0, 0.003) == -100.0
    # reply reports what it measured and applied
    reply = P.decode_reply(b.replies()[0][1], r)
    assert reply.board_id == b.cfg.can_id
    assert reply.p == pytest.approx(1.5, abs=P.lsb(*r.p, 16))
    assert reply.t == pytest.approx(-100.0, abs=P.lsb(*r.t, 12))


def test_knee_limit_is_asymmetric(mercury, can_cfg):
    b = _board(mercury, can_cfg, "left_knee")  # knee limit (-200, 100)
    _enter(b)
    b.on_frame(P.encode_command(P.Command(0.0, 0.0, 0.0, 0.0, -240.0), b.ranges), 0.0)
    assert b.update(0.0, 0.0, 0.0, 0.001) == -200.0
    b.on_frame(P.encode_command(P.Command(0.0, 0.0, 0.0, 0.0, 240.0), b.ranges), 0.001)
    assert b.update(0.0, 0.0, 0.0, 0.002) == 100.0


def test_motor_mode_zero_and_encoder_fault(mercury, can_cfg):
    b = _board(mercury, can_cfg)
    r = b.ranges
    cmd = P.encode_command(P.Command(0.0, 0.0, 0.0, 0.0, 50.0), r)
    assert len(b.on_frame(cmd, 0.0)) == 2  # answered (reply + SEA) even out of motor mode
    assert b.update(0.1, 0.0, 0.0, 0.001) == 0.0 and b.counters.ignored == 1
    b.on_frame(P.mode_frame(P.Mode.ZERO), 0.001)  # position 0.1 becomes zero
    reply = P.decode_reply(b.replies()[0][1], r)
    assert reply.p == pytest.approx(0.0, abs=P.lsb(*r.p, 16))
    sea = P.decode_sea(b.replies()[1][1], r)
    assert sea.status & P.Status.ZEROED and not sea.status & P.Status.MOTOR_MODE
    _enter(b, 0.002)
    assert b.update(0.1, 0.0, 0.0, 0.003) == 0.0  # ENTER zeroes the command
    b.on_frame(P.encode_command(P.Command(0.0, 0.0, 100.0, 0.0, 0.0), r), 0.003)
    # with the offset, motor at raw 0.2 is at 0.1: tau = 100 * (0 - 0.1) = -10
    assert b.update(0.2, 0.0, 0.0, 0.004) == pytest.approx(-10.0, abs=0.1)
    assert b.update(math.nan, 0.0, 0.0, 0.005) == 0.0
    assert b.faults & P.Fault.ENCODER
    assert b.update(0.2, 0.0, 0.0, 0.006) == 0.0  # latched until ENTER
    _, sea_frame = b.replies()[1]
    assert P.decode_sea(sea_frame, r).faults & P.Fault.ENCODER
    b.on_frame(P.mode_frame(P.Mode.EXIT), 0.007)
    assert b.update(0.2, 5.0, 0.0, 0.008) == 0.0 and not b.motor_mode


def test_a_failed_joint_encoder_is_an_encoder_fault(mercury, can_cfg):
    """A NaN joint-side reading on an SEA board latches ENCODER (output zero) and the SEA
    frame carries it, instead of a fault-free placeholder 0.0 rad."""
    b = _board(mercury, can_cfg)
    r = b.ranges
    _enter(b)
    b.on_frame(P.encode_command(P.Command(0.0, 0.0, 100.0, 0.0, 5.0), r), 0.0)
    assert b.update(0.1, 0.0, 0.1, 0.001) != 0.0 and not b.faults & P.Fault.ENCODER
    assert b.update(0.1, 0.0, math.nan, 0.002) == 0.0
    assert b.faults & P.Fault.ENCODER
    assert P.decode_sea(b.replies()[1][1], r).faults & P.Fault.ENCODER
    assert b.update(0.1, 0.0, 0.1, 0.003) == 0.0  # latched until ENTER


def test_wrong_length_is_rejected_and_flagged(mercury, can_cfg):
    b = _board(mercury, can_cfg)
    _enter(b)
    assert b.on_frame(bytes(7), 0.0) == []
    assert b.counters.rejected == {"length": 1}
    sea = P.decode_sea(b.replies()[1][1], b.ranges)
    assert sea.faults & P.Fault.BAD_FRAME
    assert not P.decode_sea(b.replies()[1][1], b.ranges).faults & P.Fault.BAD_FRAME


def test_spring_compensation_on_a_locked_link(mercury, can_cfg):
    """Eq. (20) (bridge) + eq. (19) (board): with the link locked at q_j^d, the motor settles
    where tau_ff + kp (q_m^d - q_m) = k_s (q_m - q_j^d); with q_m^d = q_j^d + tau_ff / k_s
    the solution is q_m = q_m^d, so the spring carries exactly tau_ff.
    Knee: q_j^d 0.8, tau_ff 40 -> q_m = 0.8 + 40 / 2006.21 = 0.819938 rad, spring 40 N m."""
    q_des = np.array([0.1, -0.4, 0.8, -0.1, -0.5, 0.9])
    tau_ff = np.array([20.0, -30.0, 40.0, -20.0, 30.0, 60.0])
    k_s = np.array([mercury.actuator_of(j).spring_stiffness for j in mercury.joint_names])
    q_m_des = motor_setpoint(q_des, tau_ff, k_s)
    assert q_m_des[2] == pytest.approx(0.8 + 40 / 2006.21, rel=1e-12)
    assert q_m_des[2] == pytest.approx(0.819938, abs=1e-6)

    bench = LockedLinkBench(mercury, q_link=q_des)
    import can as pycan

    buses = {
        b.name: pycan.Bus(interface="virtual", channel=f"comp_{b.name}") for b in can_cfg.buses
    }
    rack_buses = {
        b.name: pycan.Bus(interface="virtual", channel=f"comp_{b.name}") for b in can_cfg.buses
    }
    rack = BoardRack(mercury, can_cfg, bench, rack_buses)
    kp = np.array([mercury.actuator_of(j).kp for j in mercury.joint_names])
    kd = np.array([mercury.actuator_of(j).kd for j in mercury.joint_names])
    with Bridge(mercury, can_cfg, buses=buses) as bridge:
        bridge.start()
        rack.poll()
        bridge.collect(0.0)
        for _ in range(1500):  # 1 s
            bridge.send(JointCommand(q_des, np.zeros(6), kp, kd, tau_ff))
            rack.poll()
            state = bridge.collect(0.0)
            rack.step(mercury.substeps)
    r = [can_cfg.ranges_of(j) for j in mercury.joint_names]
    # Truncation lowers p, t and v_des = 0 (to -7.3 mrad/s, a kd * 7.3e-3 = 0.22 N m bias)
    # by < 1 LSB each: q_m - q_m^d is bounded by (kp LSB_p + LSB_t + kd LSB_v) / (kp + k_s).
    tol_q = np.array([
        (kp[i] * P.lsb(*x.p, 16) + P.lsb(*x.t, 12) + kd[i] * P.lsb(*x.v, 12)) / (kp[i] + k_s[i])
        for i, x in enumerate(r)
    ]) + 1e-6  # fmt: skip
    assert np.all(np.abs(bench.q_m - q_m_des) <= tol_q)
    assert np.all(np.abs(k_s * (bench.q_m - q_des) - tau_ff) <= k_s * tol_q)
    assert state.fresh.all()
    assert np.allclose(state.tau_spring, tau_ff, atol=0.5)
    assert np.allclose(state.q_joint, q_des, atol=2e-4)
    for bus in (*buses.values(), *rack_buses.values()):
        bus.shutdown()


def _watchdog_run(mercury, can_cfg, plant, hold_s=0.1):
    """Command every plant step for hold_s, then stop; return (t_last, trip time, rack)."""
    rack = BoardRack(mercury, can_cfg, plant)
    for b in rack.boards:
        b.on_frame(P.mode_frame(P.Mode.ENTER), plant.time)
    q0 = plant.motor_position()
    t_last = None
    while plant.time < hold_s - 1e-12:
        for i, b in enumerate(rack.boards):
            cmd = P.Command(q0[i], 0.0, mercury.actuator_of(b.cfg.joint).kp, 30.0, 0.0)
            b.on_frame(P.encode_command(cmd, b.ranges), plant.time)
        t_last = plant.time
        rack.step()
    trip = [None] * 6
    kd_safe = can_cfg.firmware.watchdog_kd
    while plant.time < t_last + 0.1:
        qd = plant.motor_velocity()
        t = plant.time
        tau = rack.control()
        for i, b in enumerate(rack.boards):
            if b.tripped and trip[i] is None:
                trip[i] = t
            if b.tripped:  # the safe state: damping only, within the limits
                lo, hi = b.tau_lo, b.tau_hi
                assert tau[i] == pytest.approx(min(max(-kd_safe * qd[i], lo), hi), abs=1e-12)
            else:
                assert t - t_last < can_cfg.firmware.watchdog_s
        plant.step()
    return t_last, trip, rack


def _check_watchdog(can_cfg, t_last, trip, rack, dt):
    timeout = can_cfg.firmware.watchdog_s
    for i, t in enumerate(trip):
        assert t is not None, f"board {i} never tripped"
        assert timeout - 1e-9 <= t - t_last <= timeout + dt + 1e-9
    for b in rack.boards:
        assert b.faults & P.Fault.WATCHDOG and b.counters.trips == 1
        # tripped boards ignore commands until ENTER re-arms them
        n = b.counters.ignored
        b.on_frame(P.encode_command(P.Command(0.0, 0.0, 100.0, 1.0, 5.0), b.ranges), 1.0)
        assert b.counters.ignored == n + 1 and b.tripped
        b.on_frame(P.mode_frame(P.Mode.ENTER), 1.0)
        assert not b.tripped and not b.faults & P.Fault.WATCHDOG


def test_watchdog_on_the_bench(mercury, can_cfg):
    bench = LockedLinkBench(mercury)
    t_last, trip, rack = _watchdog_run(mercury, can_cfg, bench)
    _check_watchdog(can_cfg, t_last, trip, rack, bench.dt)


def test_watchdog_and_pd_on_the_plant(mercury, can_cfg):
    """The same watchdog on the MuJoCo plant; and there, each step, the torque the plant
    applies is eq. (19) of the board's command on the plant's own encoders."""
    from wblc_hil.firmware_sim.plant import Plant

    plant = Plant(mercury)
    rack = BoardRack(mercury, can_cfg, plant)
    q0 = plant.motor_position()
    for i, b in enumerate(rack.boards):
        b.on_frame(P.mode_frame(P.Mode.ENTER), 0.0)
        cmd = P.Command(q0[i] + 0.01, 0.5, 800.0, 20.0, 5.0)
        b.on_frame(P.encode_command(cmd, b.ranges), 0.0)
    for _ in range(20):
        q, qd = plant.motor_position(), plant.motor_velocity()
        tau = rack.control()
        for i, b in enumerate(rack.boards):
            c = b.command
            ref = c.t + c.kp * (c.p - q[i]) + c.kd * (c.v - qd[i])
            assert tau[i] == pytest.approx(min(max(ref, b.tau_lo), b.tau_hi), abs=1e-9)
        plant.step()
        assert np.allclose(plant.motor_torque(), tau, atol=1e-9)

    plant = Plant(mercury)
    t_last, trip, rack = _watchdog_run(mercury, can_cfg, plant)
    _check_watchdog(can_cfg, t_last, trip, rack, plant.dt)
