"""The wblc process: every tick, sample the current plan and run KinWBC + DynWBC
(services.wbc.walking.WalkingController), publish the joint command (with its timing).

Tick k needs the bridge's JointState(k), the estimator's BaseEstimate(k) and, in lockstep,
the planner's `clock/planner`(k) with the plan it names: then exactly one JointCommand(k)
goes out. In real time it runs on each new estimate with the newest joint state and plan.

Safe hold: with no plan yet, no estimate within the bounded wait, joints
too stale, a joint never measured or reporting an encoder or watchdog fault, or a controller
failure, the command holds the last measured joint posture with the boards' gains and no
feedforward (mode SAFE_HOLD), and the reason is counted. A joint without a valid measurement
(never answered: age_s < 0; ENCODER or WATCHDOG fault) is held with kp = 0, damping only:
its reported position is a placeholder, and a PD toward it would drive the joint there. A
dead wblc sends nothing: the boards' watchdog takes over. Real time, where joint states keep
waking the service so the bounded wait never expires: a hold goes out whenever the newest
joint state is validation.max_joint_age_s past the last command and the newest estimate
(a dead or lagging estimator), inside the boards' watchdog time.
"""

from __future__ import annotations

import time
from collections import Counter

import numpy as np

from wblc_hil.bridge.gateway import MODE_LOST
from wblc_hil.bridge.protocol import Fault
from wblc_hil.services import msgs
from wblc_hil.services.planner.messages import PlanDecodeError, plan_from_msg
from wblc_hil.services.planner.plan import Plan
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.service import Service, ServiceContext
from wblc_hil.services.wbc.walking import WalkingController


def floating_base_state(
    est: msgs.BaseEstimate, js: msgs.JointState
) -> tuple[np.ndarray, np.ndarray]:
    """(q, v) in the control model's convention: free-flyer origin, quaternion (x, y, z, w),
    joints; base twist in the base frame (pinocchio's free-flyer velocity)."""
    o, w = est.orientation, est.angular_velocity
    x, y, z, qw = o.x, o.y, o.z, o.w
    # R = Eigen's Quaternion::toRotationMatrix, on Python floats (numpy on 3-vectors costs
    # more than the arithmetic): its columns dotted with a world vector give R' times it
    tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
    twx, twy, twz = tx * qw, ty * qw, tz * qw
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    c0 = (1.0 - (tyy + tzz), txy + twz, txz - twy)
    c1 = (txy - twz, 1.0 - (txx + tzz), tyz + twx)
    c2 = (txz + twy, tyz - twx, 1.0 - (txx + tyy))
    p, vw = est.origin_position, est.origin_velocity
    lin, ang = (vw.x, vw.y, vw.z), (w.x, w.y, w.z)
    base_v = [c[0] * a[0] + c[1] * a[1] + c[2] * a[2] for a in (lin, ang) for c in (c0, c1, c2)]
    q = np.array([p.x, p.y, p.z, x, y, z, qw, *js.q])
    v = np.array([*base_v, *js.qd])
    return q, v


# the joint's values are not valid (ENCODER, WATCHDOG), or it is limp while we think it is
# driven (the bridge's MODE_LOST: a board left motor mode unasked)
_UNUSABLE = int(Fault.ENCODER | Fault.WATCHDOG) | MODE_LOST


def unmeasured_joints(js: msgs.JointState) -> np.ndarray:
    """Joints whose reported position is not a measurement, or that are not driven: never
    answered (age_s < 0), an ENCODER / WATCHDOG fault bit, or MODE_LOST."""
    age = np.asarray(js.age_s, dtype=float)
    fault = np.asarray(js.fault, dtype=np.int64) if len(js.fault) else np.zeros(len(age), int)
    return (age < 0) | ((fault & _UNUSABLE) != 0)


def any_unmeasured(js: msgs.JointState) -> bool:
    """`unmeasured_joints(js).any()` for the per-tick test: plain Python, ~5x cheaper on a
    few joints than building the arrays."""
    return any(a < 0 for a in js.age_s) or any(f & _UNUSABLE for f in js.fault)


class WblcService(Service):
    """The controller. `standby` (StandbyWblcService): a second one that computes every
    command warm from the same inputs and sends none, until the active one's liveliness token
    is gone or the bridge reports it silent for runtime.failover_ticks: then it takes over with
    a higher epoch, first sending the command it holds for the newest tick. Either one steps
    down when the bridge says a higher epoch commands (a restarted old primary never commands
    again)."""

    name = "wblc"
    standby = False

    def __init__(self, ctx: ServiceContext):
        super().__init__(ctx)
        cfg = ctx.robot
        self.cfg = cfg
        self.ctrl = WalkingController(cfg)
        self.n = len(cfg.joint_names)
        self.period_ns = msgs.period_ns(cfg.wbc.rate_hz)
        acts = [cfg.actuator_of(j) for j in cfg.joint_names]
        self.kp = np.array([a.kp for a in acts])
        self.kd = np.array([a.kd for a in acts])
        self.lockstep = ctx.mode == "lockstep"
        self.max_joint_age_s = ctx.deployment.validation.max_joint_age_s
        # real time: estimates wake this service (the joint states are pulled), so with no
        # estimate for max_joint_age_s the idle timeout fires and it holds, well inside the
        # boards' 25 ms watchdog; a wake without a new command holds once the newest joint
        # state is this many ticks past the last command or estimate; and at most a second of
        # unmatched inputs is kept
        self.idle_timeout_s = (
            0.5 * ctx.deployment.runtime.lockstep_wait_s if self.lockstep else self.max_joint_age_s
        )
        self._rt_hold_ticks = max(1, round(self.max_joint_age_s * cfg.wbc.rate_hz))
        self._rt_window_ticks = round(cfg.wbc.rate_hz)
        self.plan: Plan | None = None
        self._plans: dict[int, Plan] = {}
        self._states: dict[int, msgs.JointState] = {}
        self._estimates: dict[int, msgs.BaseEstimate] = {}
        self._planner_ticks: dict[int, int] = {}
        self._hold_q: np.ndarray | None = None
        self.holds: Counter[str] = Counter()
        self.plan_missing = 0  # real time: ticks whose named plan had not arrived
        self.sent: Counter[int] = Counter()  # commands by CommandMode
        self.last_tick = -1
        self.last_mode = msgs.CommandMode.COMMAND_SAFE_HOLD
        self._cmd_msg = msgs.JointCommand()
        self._cmd_msg.kd.extend(self.kd.tolist())
        self.active = not self.standby
        self.epoch = int(ctx.options.get("epoch", 0))
        self._bound: tuple[str, int] | None = None  # the controller the bridge takes, its epoch
        self._silent = 0  # ticks the bridge has been without a command from it
        self._gone: set[str] = set()  # controllers whose liveliness token disappeared
        self._warm: tuple[int, msgs.JointState] | None = None  # computed, not sent
        self.failovers = 0

    def setup(self) -> None:
        # real time: the estimate of tick k (computed from the joint state of tick k, which the
        # bridge sent here at the same time) wakes the wblc; the joint states are pulled
        self.states = self.queue(K.JOINT_STATE, pull=not self.lockstep)
        self.estimates = self.queue(K.BASE_ESTIMATE)
        self.plan_q = self.queue(K.PLAN)
        if self.lockstep:  # real time runs on the newest plan, never waiting for the planner
            self.planner_ticks = self.queue(K.PLANNER_TICK)
        self.pub_cmd = self.publisher(K.JOINT_COMMAND)
        self.bus.watch_liveliness(self._on_live)

    # -- input bookkeeping --------------------------------------------------------------------
    def _take_inputs(self) -> None:
        for m in self.plan_q.drain():
            try:
                p = plan_from_msg(m)
            except PlanDecodeError as e:
                self.bus.rejects.add(self.keys.key(K.PLAN), "schema", str(e))
                continue
            self._plans[p.seq] = p
        for js in self.states.drain():
            if (
                len(js.q) != self.n
                or len(js.qd) != self.n
                or len(js.fresh) != self.n
                or len(js.age_s) != self.n
                or len(js.fault) not in (0, self.n)
            ):
                self.bus.rejects.add(self.keys.key(K.JOINT_STATE), "schema", "joint count")
                continue
            self._watch(js)
            if js.tick > self.last_tick:
                self._states[js.tick] = js
        for est in self.estimates.drain():
            self._estimates[self._tick_of(est.header.stamp_ns)] = est
        if self.lockstep:
            for pt in self.planner_ticks.drain():
                self._planner_ticks[pt.tick] = pt.plan_id

    def _tick_of(self, stamp_ns: int) -> int:
        return msgs.tick_of(stamp_ns, self.period_ns)

    def _ready_ticks(self) -> list[int]:
        ticks = sorted(set(self._states) & set(self._estimates))
        if not self.lockstep:
            return ticks[-1:]  # real time: only the newest matters
        return [
            k for k in ticks if k in self._planner_ticks and self._planner_ticks[k] in self._plans
        ]

    # -- who commands -------------------------------------------------------------------------
    def _on_live(self, name: str, up: bool) -> None:
        if not up:
            self._gone.add(name)
            self._wake.set()
        else:
            self._gone.discard(name)

    def _watch(self, js: msgs.JointState) -> None:
        """The bridge's binding, as each joint state reports it."""
        if not js.controller:
            return
        self._bound, self._silent = (js.controller, int(js.epoch)), int(js.controller_silent_ticks)
        if self.active and js.controller != self.ctx.name and js.epoch >= self.epoch:
            self.active = False  # the bridge takes someone else's commands: step down
            who = f"{js.controller} (epoch {js.epoch})"
            self.event("WARNING", f"stepping down at tick {js.tick}: the bridge takes {who}")

    def _take_over_if_due(self) -> None:
        b = self._bound
        if self.active or not self.standby or b is None or b[0] == self.ctx.name:
            return
        gone = b[0] in self._gone
        if not (gone or self._silent >= self.ctx.deployment.runtime.failover_ticks):
            return
        self.epoch = max(self.epoch, b[1]) + 1
        self.active = True
        self.failovers += 1
        why = "its liveliness token is gone" if gone else f"silent {self._silent} ticks"
        tick = self._warm[0] if self._warm else self.last_tick
        self.event("ERROR", f"failover at tick {tick}: taking over from {b[0]} (epoch {b[1]}, "
                   f"{why}) as epoch {self.epoch}")  # fmt: skip
        if self._warm is not None:  # the command computed warm for the newest tick, now
            _, js = self._warm
            self._warm = None
            self._cmd_msg.epoch = self.epoch
            self.pub_cmd.publish(self._cmd_msg, js.header.stamp_ns)

    def step(self) -> bool:
        self._take_inputs()
        self._take_over_if_due()
        worked = False
        for k in self._ready_ticks():
            plan_id = self._planner_ticks.get(k)
            if plan_id in self._plans:
                self.plan = self._plans[plan_id]
            elif self._plans:
                # real time: the named plan is late or was lost (a plan is sent once, on
                # change); the newest one received stands in, and the miss is counted
                if plan_id is not None:
                    self.plan_missing += 1
                self.plan = self._plans[max(self._plans)]
            self._command(k, self._states[k], self._estimates[k])
            worked = True
        if worked:
            self._forget(self.last_tick)
        elif not self.lockstep and self._states:
            worked = self._realtime_watch()
        return worked

    def _realtime_watch(self) -> bool:
        """Real time, no command this wake: hold if the newest joint state is more than
        `_rt_hold_ticks` past the last command and the newest estimate (the estimator is dead
        or late); drop inputs older than a second, which no estimate will match any more."""
        k = max(self._states)
        newest = max(self.last_tick, max(self._estimates, default=-1))
        self._forget(k - self._rt_window_ticks)
        if k - newest <= self._rt_hold_ticks:
            return False
        js = self._states[k]
        self._publish(k, js, self._hold(js, "no estimate"), msgs.CommandMode.COMMAND_SAFE_HOLD, 0)
        self._forget(k)
        return True

    def _forget(self, upto: int) -> None:
        for d in (self._states, self._estimates, self._planner_ticks):
            for k in [k for k in d if k <= upto]:
                del d[k]
        if self.plan is not None:
            for seq in [s for s in self._plans if s < self.plan.seq]:
                del self._plans[seq]

    def on_idle(self) -> None:
        """The bounded wait expired with joint states but no estimate/plan: hold safely."""
        self._take_inputs()
        if not self._states:
            return
        k = max(self._states)
        js = self._states[k]
        reason = "no estimate" if k not in self._estimates else "no plan"
        self._publish(k, js, self._hold(js, reason), msgs.CommandMode.COMMAND_SAFE_HOLD, 0)
        self._forget(k)

    # -- one tick -----------------------------------------------------------------------------
    def _hold(self, js: msgs.JointState, reason: str) -> tuple[np.ndarray, ...]:
        """(q_des, qd_des, tau_ff, kp): the posture at the first hold of a run of holds,
        kp = 0 on the joints without a valid measurement now."""
        self.holds[reason] += 1
        if self._hold_q is None:
            self._hold_q = np.array(js.q)
        z = np.zeros(self.n)
        return self._hold_q, z, z, np.where(unmeasured_joints(js), 0.0, self.kp)

    def _command(self, k: int, js: msgs.JointState, est: msgs.BaseEstimate) -> None:
        t0 = time.perf_counter()
        mode = msgs.CommandMode.COMMAND_NORMAL
        timing: dict[str, float] = {}
        if self.plan is None:
            cmd, mode = self._hold(js, "no plan"), msgs.CommandMode.COMMAND_SAFE_HOLD
        elif any_unmeasured(js):
            cmd, mode = self._hold(js, "unmeasured joints"), msgs.CommandMode.COMMAND_SAFE_HOLD
        elif max(js.age_s, default=0.0) > self.max_joint_age_s:
            cmd, mode = self._hold(js, "stale joints"), msgs.CommandMode.COMMAND_SAFE_HOLD
        else:
            q, v = floating_base_state(est, js)
            try:
                out = self.ctrl.step(msgs.seconds(est.header.stamp_ns), q, v, self.plan)
                ok = out.ok
            except (ValueError, np.linalg.LinAlgError) as e:
                self.last_error = f"controller: {e}"
                ok = False
            if ok:
                cmd = (out.q_des, out.qd_des, out.tau_ff, self.kp)
                timing = self.ctrl.last.timing_us
                self._hold_q = None
            else:
                cmd, mode = self._hold(js, "controller failed"), msgs.CommandMode.COMMAND_SAFE_HOLD
        self._publish(k, js, cmd, mode, est.header.stamp_ns, timing, t0)

    def _publish(self, k, js, cmd, mode, sensor_stamp_ns: int, timing=None, t0=None) -> None:
        """One JointCommand, written into the same message object every tick (no allocation),
        with what computing it took."""
        q_des, qd_des, tau_ff, kp = cmd
        m = self._cmd_msg
        m.tick, m.mode, m.sensor_stamp_ns = k, mode, sensor_stamp_ns
        m.q_des[:] = q_des.tolist()
        m.qd_des[:] = qd_des.tolist()
        m.kp[:] = kp.tolist()
        m.tau_ff[:] = tau_ff.tolist()
        tm = m.timing
        timing = timing or {}
        tm.model_update_us = timing.get("model_us", 0.0)
        tm.kin_wbc_us = timing.get("kinwbc_us", 0.0)
        tm.dyn_wbc_us = timing.get("dynwbc_us", 0.0)
        tm.qp_us = timing.get("dynwbc_solve_us", 0.0)
        tm.total_us = 0.0 if t0 is None else (time.perf_counter() - t0) * 1e6
        m.epoch = self.epoch
        if not self.active:  # a standby: warm, never sent unless it takes over
            self._warm = (k, js)
            self.last_tick, self.last_mode = k, mode
            return
        self._warm = None
        self.pub_cmd.publish(m, js.header.stamp_ns)
        self.last_tick, self.last_mode = k, mode
        self.sent[mode] += 1


class StandbyWblcService(WblcService):
    """The hot standby (WblcService's docstring): `wblc-hil up --standby`."""

    name = "wblc-standby"
    standby = True
