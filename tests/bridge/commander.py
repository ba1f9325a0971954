"""Test-only command source for the plant and bridge services (not part of the product).

`Commander` plays the wblc in lockstep: for tick k it waits for the plant's SensorFrame(k) and
JOINT_STATE(k),
then sends JOINT_COMMAND(k): the initial posture plus a small sine, the actuator gains, and a
feedforward that depends on the measured spring torque (so the trajectory runs through the
whole CAN loop). It records every JointState and GroundTruth; option `record` saves them
(npz) at teardown. Option `silent_from` / `silent_until`: ticks without any command (a dead
controller, then a standby taking over). Option `die_at`: the process kills itself (SIGKILL, no
teardown) on SensorFrame(die_at), before commanding it: a controller crash at an exact tick. It
finishes once the done tick's JointState and GroundTruth are both in, or after idle_timeout_s.
"""

from __future__ import annotations

import os
import signal

import numpy as np

from wblc_hil.services import msgs
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.service import Service, ServiceContext

AMPLITUDE = 0.05  # rad
FREQUENCY = 2.0  # Hz
TAU_GAIN = 0.05  # feedforward = TAU_GAIN * measured spring torque


class Commander(Service):
    name = "commander"

    def __init__(self, ctx: ServiceContext):
        super().__init__(ctx)
        r = ctx.robot
        self.joints = list(r.joint_names)
        acts = [r.actuator_of(j) for j in self.joints]
        self.kp = [a.kp for a in acts]
        self.kd = [a.kd for a in acts]
        self.q0 = np.array([r.plant.initial_joints.get(j, 0.0) for j in self.joints])
        self.phase = np.linspace(0.0, np.pi, len(self.joints))
        self.silent = (ctx.options.get("silent_from"), ctx.options.get("silent_until"))
        self.die_at = ctx.options.get("die_at")
        self.bad = {int(k): v for k, v in (ctx.options.get("bad") or {}).items()}
        self.ticks_seen: dict[int, int] = {}
        self.states: dict[int, msgs.JointState] = {}
        self.truth: dict[int, msgs.GroundTruth] = {}
        self.sent = -1
        self.done_tick: int | None = None

    def setup(self) -> None:
        self.tick_q = self.queue(K.SENSORS, 100_000)
        self.state_q = self.queue(K.JOINT_STATE, 100_000)
        if self.ctx.options.get("truth", True):
            self.truth_q = self.queue(K.GROUND_TRUTH, 100_000)
        self.pub = self.publisher(K.JOINT_COMMAND)

    def _silent(self, k: int) -> bool:
        a, b = self.silent
        return a is not None and k >= a and (b is None or k < b)

    idle_timeout_s = 2.0

    def step(self) -> bool:
        for t in self.tick_q.drain():
            self.ticks_seen[int(t.tick)] = int(t.header.stamp_ns)
            if t.done:
                self.done_tick = int(t.tick)
        done = self.done_tick is not None
        for s in self.state_q.drain():
            self.states[int(s.tick)] = s
        for g in self.truth_q.drain() if hasattr(self, "truth_q") else ():
            self.truth[int(g.header.stamp_ns)] = g
        worked = False
        k = max(self.ticks_seen, default=-1)
        if self.die_at is not None and k >= self.die_at:
            os.kill(os.getpid(), signal.SIGKILL)
        if k > self.sent and k in self.states and not done and not self._silent(k):
            self._command(k, self.states[k], self.ticks_seen[k])
            worked = True
        if done and self._last_in():
            self.finish()
        return worked

    def _last_in(self) -> bool:
        """The done tick's joint state and ground truth are both in. Across processes they come
        from different publishers (bridge, plant), so either may arrive last."""
        if self.done_tick not in self.states:
            return False
        return not hasattr(self, "truth_q") or self.ticks_seen[self.done_tick] in self.truth

    def on_idle(self) -> None:
        if self.done_tick is not None:
            self.finish()

    def _command(self, k: int, s: msgs.JointState, stamp: int) -> None:
        kind = self.bad.get(k)
        if kind == "repeat":
            self.pub.publish(self._make(k, s, stamp), stamp)
        elif kind is not None:
            m = self._make(k - 1 if kind == "stale" else k, s, stamp)
            if kind == "length":
                del m.q_des[-1]
            elif kind == "range":
                m.kp[0] = 1e6
            elif kind == "nan":
                m.tau_ff[1] = float("nan")
            self.pub.publish(m, stamp)
        self.pub.publish(self._make(k, s, stamp), stamp)
        self.sent = k

    def _make(self, k: int, s: msgs.JointState, stamp: int) -> msgs.JointCommand:
        t = stamp * 1e-9
        q = self.q0 + AMPLITUDE * np.sin(2 * np.pi * FREQUENCY * t + self.phase)
        cmd = msgs.JointCommand(tick=k, sensor_stamp_ns=stamp)
        cmd.q_des.extend(q.tolist())
        cmd.qd_des.extend([0.0] * len(q))
        cmd.kp.extend(self.kp)
        cmd.kd.extend(self.kd)
        cmd.tau_ff.extend((TAU_GAIN * np.asarray(s.tau)).tolist())
        return cmd

    def arrays(self) -> dict[str, np.ndarray]:
        ticks = sorted(self.states)
        st = [self.states[k] for k in ticks]
        stamps = sorted(self.truth)
        return {
            "ticks": np.array(ticks),
            "q": np.array([list(s.q) for s in st]),
            "motor_q": np.array([list(s.motor_q) for s in st]),
            "tau": np.array([list(s.tau) for s in st]),
            "fresh": np.array([list(s.fresh) for s in st]),
            "fault": np.array([list(s.fault) for s in st]),
            "truth_stamps": np.array(stamps),
            "truth_q": np.array([list(self.truth[t].q) for t in stamps]),
            "ticks_seen": np.array(sorted(self.ticks_seen)),
        }

    def teardown(self) -> None:
        path = self.ctx.options.get("record")
        if path:
            np.savez(path, **self.arrays())
