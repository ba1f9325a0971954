"""With no estimator (or no planner) the wblc holds a safe posture, never
crashes, and every command it sends says so."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from wblc_hil.services import msgs
from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.launch.run import resolve
from wblc_hil.services.runtime.service import run_in_process

STACK = ("plant", "bridge", "estimator", "planner", "wblc")


@pytest.mark.parametrize("missing", ["estimator", "planner"])
def test_wblc_holds_when_a_peer_is_missing(missing: str) -> None:
    names = [n for n in STACK if n != missing]
    services = run_in_process(
        [resolve(n) for n in names],
        robot_name="mercury",
        deployment=load_deployment(None),
        options={"scenario": "step-in-place", "duration": 0.1, "robot_path": "mercury"},
    )
    by = {s.ctx.name: s for s in services}
    wblc, plant = by["wblc"], by["plant"]
    assert plant.k == 150  # the plant ran the whole 0.1 s
    assert wblc.errors == 0
    reason = "no estimate" if missing == "estimator" else "no plan"
    # it kept commanding, every command a hold (in one process the bounded waits of the plant
    # and of the wblc expire in the same quiescent round, so about every other tick is held
    # and the other one is a plant miss)
    assert sum(wblc.holds.values()) >= 50 and wblc.holds[reason] > 0, dict(wblc.holds)
    assert wblc.last_tick >= 140
    assert set(wblc.sent) == {msgs.CommandMode.COMMAND_SAFE_HOLD}, dict(wblc.sent)


KNEE = 2  # right_knee in Mercury's joint order


def _stand_with(monkeypatch) -> tuple[dict, list[msgs.JointCommand]]:
    """The whole stack in one process, standing for 0.1 s; every JointCommand the wblc sent."""
    from wblc_hil.services.wbc import service as W

    sent: list[msgs.JointCommand] = []
    publish = W.WblcService._publish

    def record(self, k, js, cmd, mode, stamp, *timing):
        publish(self, k, js, cmd, mode, stamp, *timing)
        sent.append((mode, np.array(cmd[0]), np.array(cmd[3])))

    monkeypatch.setattr(W.WblcService, "_publish", record)
    services = run_in_process(
        [resolve(n) for n in STACK],
        robot_name="mercury",
        deployment=load_deployment(None),
        options={"scenario": "stand", "duration": 0.1, "robot_path": "mercury"},
    )
    return {s.ctx.name: s for s in services}, sent


def test_a_board_that_never_answers_is_held_limp_not_driven_to_zero(monkeypatch):
    """The knee board takes commands but its answers never arrive (a wrong reply id, a broken
    RX path): the bridge reports it never measured (age_s -1, position 0.0). The hold must not
    PD the knee toward that placeholder: kp 0 on it, and the knee stays where it was."""
    from wblc_hil.firmware_sim import board as B

    replies = B.JointBoard.replies
    monkeypatch.setattr(
        B.JointBoard, "replies", lambda b: [] if b.cfg.joint == "right_knee" else replies(b)
    )
    by, sent = _stand_with(monkeypatch)
    knee0 = by["plant"].robot.plant.initial_joints["right_knee"]
    assert sent and all(mode == msgs.CommandMode.COMMAND_SAFE_HOLD for mode, _, _ in sent)
    assert all(kp[KNEE] == 0.0 and (kp[:KNEE] > 0).all() for _, _, kp in sent)
    assert abs(by["plant"].plant.joint_position()[KNEE] - knee0) < 0.05  # was driven to 0.12


def test_an_encoder_fault_makes_the_wblc_hold(monkeypatch):
    """The knee's joint-side encoder reads NaN from t = 0.05 s: its board latches ENCODER and
    says so, and the wblc goes from walking control to a hold, kp 0 on the knee."""
    from wblc_hil.firmware_sim import plant as P

    encoders = P.Plant.encoders  # what the boards read

    def failing(self):
        q_m, qd_m, q_j = encoders(self)
        if self.time >= 0.05:
            q_j = list(q_j)
            q_j[KNEE] = math.nan
        return q_m, qd_m, q_j

    monkeypatch.setattr(P.Plant, "encoders", failing)
    by, sent = _stand_with(monkeypatch)
    modes = [mode for mode, _, _ in sent]
    first_hold = modes.index(msgs.CommandMode.COMMAND_SAFE_HOLD)
    assert set(modes[:first_hold]) == {msgs.CommandMode.COMMAND_NORMAL} and first_hold >= 70
    assert set(modes[first_hold:]) == {msgs.CommandMode.COMMAND_SAFE_HOLD}
    assert all(kp[KNEE] == 0.0 for _, _, kp in sent[first_hold:])
    assert by["wblc"].holds["unmeasured joints"] == len(modes) - first_hold


def _realtime_wblc():
    from wblc_hil.services.runtime import keys as K
    from wblc_hil.services.runtime.keys import Keys
    from wblc_hil.services.runtime.service import ServiceContext
    from wblc_hil.services.runtime.transport import LocalBus, LocalHub
    from wblc_hil.services.wbc.service import WblcService

    dep, hub = load_deployment(None), LocalHub()
    keys = Keys("mercury", dep.prefix)
    svc = WblcService(
        ServiceContext("wblc", "mercury", dep, LocalBus(hub, dep, keys, "wblc"), "realtime", False)
    )
    svc.setup()
    other = LocalBus(hub, dep, keys, "stack")
    cmds = other.subscribe(K.JOINT_COMMAND, depth=1000, max_age_s=None)
    return svc, other, cmds


def _joint_state(k: int, n: int) -> msgs.JointState:
    js = msgs.JointState(tick=k, fresh=[True] * n, fault=[0] * n)
    for f in (js.q, js.qd, js.motor_q, js.motor_qd, js.tau, js.age_s):
        f.extend([0.0] * n)
    return js


def test_realtime_dead_estimator_gets_a_hold_before_the_watchdog():
    """Real time, no estimate ever: joint states wake the wblc every tick (so its idle timeout
    never fires). Once the newest joint state is max_joint_age_s (15 ticks) past the last
    command, it holds, well inside the boards' 25 ms watchdog; unmatched inputs stay bounded."""
    from wblc_hil.services.runtime import keys as K

    svc, other, cmds = _realtime_wblc()
    pub = other.publisher(K.JOINT_STATE)
    for k in range(1, 3001):
        pub.publish(_joint_state(k, svc.n), k * 666_667)
        svc.step()
    got = list(cmds.drain())
    assert [c.tick for c in got[:3]] == [15, 31, 47]
    assert all(b.tick - a.tick == 16 for a, b in itertools.pairwise(got))  # 10.7 ms apart
    assert all(c.mode == msgs.CommandMode.COMMAND_SAFE_HOLD for c in got)
    assert svc.holds["no estimate"] == len(got) and len(svc._states) <= 16


def test_realtime_estimator_silent_the_idle_timeout_holds():
    """Real time: the joint states are pulled, they wake nothing; with no estimate the
    runner's idle timeout (max_joint_age_s, inside the boards' watchdog) holds on the newest
    joint state."""
    from wblc_hil.services.runtime import keys as K

    svc, other, cmds = _realtime_wblc()
    assert svc.idle_timeout_s == svc.max_joint_age_s < 0.025
    pub = other.publisher(K.JOINT_STATE)
    for k in range(1, 6):
        pub.publish(_joint_state(k, svc.n), k * 666_667)
    assert not svc._wake.is_set()  # pulled: no wake per sample
    svc.on_idle()
    got = list(cmds.drain())
    assert [(c.tick, c.mode) for c in got] == [(5, msgs.CommandMode.COMMAND_SAFE_HOLD)]
    assert svc.holds["no estimate"] == 1


def test_realtime_tick_naming_a_plan_not_received_holds_instead_of_failing():
    """Real time: no plan ever arrived (lost, or rejected), though the planner's lockstep clock
    names one: the wblc holds ('no plan') every tick; it used to raise KeyError each tick
    until it died."""
    from wblc_hil.services.runtime import keys as K

    svc, other, cmds = _realtime_wblc()
    pubs = [other.publisher(t) for t in (K.PLANNER_TICK, K.JOINT_STATE, K.BASE_ESTIMATE)]
    period = 666_667
    for k in range(1, 6):
        js = _joint_state(k, svc.n)
        est = msgs.BaseEstimate()
        est.orientation.w = 1.0
        for pub, m in zip(pubs, (msgs.TickClock(tick=k, plan_id=1), js, est), strict=True):
            pub.publish(m, k * period)
        svc.step()
    got = list(cmds.drain())
    assert len(got) == 5 and svc.errors == 0
    assert all(c.mode == msgs.CommandMode.COMMAND_SAFE_HOLD for c in got)
    assert svc.holds["no plan"] == 5


def test_the_per_tick_check_agrees_with_the_mask():
    """`any_unmeasured` (the cheap per-tick test) equals `unmeasured_joints(...).any()`."""
    from wblc_hil.services.wbc.service import any_unmeasured, unmeasured_joints

    rng = np.random.default_rng(0)
    for _ in range(500):
        js = msgs.JointState(
            age_s=rng.choice([-1.0, 0.0, 0.002], 6).tolist(),
            fault=rng.choice([0, 1, 2, 4, 8, 10], 6).tolist(),
        )
        assert any_unmeasured(js) == bool(unmeasured_joints(js).any())
