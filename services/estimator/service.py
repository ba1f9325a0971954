"""The estimator service: IMU, MoCap, contact switches and joint state in, BaseEstimate out.

Lockstep contract (robot time only; no wall clock in the math):
- For tick k the plant publishes one SENSORS frame (the IMU, the latest frame of the 500 Hz
  MoCap with its frame number and capture stamp, the contact switches) and the bridge
  JOINT_STATE, both stamped t_k. Inputs are buffered by stamp; when both streams of a stamp
  are in, that tick is processed and exactly one BASE_ESTIMATE stamped t_k is published (if
  safe, below).
  Ticks are processed in stamp order; an input for a stamp already processed is counted
  `late` and dropped. Same inputs -> same outputs, whatever the arrival order of the streams:
  nothing is decided by which message came first.
- Real time: only the newest complete tick is processed; older ones still waiting are
  dropped (`skipped`), the filter predicting over the longer step.
- An incomplete tick is processed with what it has (a missing stream, or a SensorFrame without
  one of its sensors, is held: the IMU sample, the switch readings and the joint values;
  missing joints give no kinematic measurement) when
  a newer tick is complete, when more than `max_pending_ticks` wait, or when no tick completed
  for `input_wait_s` of wall time (lockstep: at least deployment.runtime.lockstep_wait_s, the
  plant's own bounded wait) in multi-process / the system is quiescent (single process).
  Counted `incomplete_<stream>`.
- MoCap frames: a frame is used once, at its capture time (`capture_stamp_ns`); a message
  whose `frame` number is not newer than the last one used (re-published, or 0: no frame yet)
  brings no new measurement.
- Stale joints (JointState.fresh False) are not used as new: their leg gives no kinematic
  measurement that tick (their held value still enters q).
- Ride-through: the filter runs on every tick, but the estimate is published only while it is
  safe (cfg.estimator.streams): the IMU, the switches and every joint read within their gap
  bounds, a MoCap LED seen within `max_mocap_gap_s`, and the position and velocity 1-sigma
  under their bounds. Otherwise it is withheld (counted, logged at each change), so the wblc,
  missing its estimate, holds a safe posture. Publishing resumes when all of it holds again.

BaseEstimate: position/velocity of the base point (the CoM stand-in), the free-flyer origin
too (pinocchio q[0:3]), orientation base->world (x, y, z, w), angular velocity (world),
covariance 6x6 row-major of [position; velocity], stance foot (the side in contact longest),
contacts, and the LEDs used from the latest MoCap frame.
"""

from __future__ import annotations

import logging
import math
import struct
from collections import Counter

from google.protobuf.message import Message

from wblc_hil.services import msgs
from wblc_hil.services.estimator.pipeline import StateEstimator
from wblc_hil.services.estimator.state import StateValues
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.service import Service, ServiceContext

log = logging.getLogger("wblc.estimator")

SENSORS, JOINTS = "sensors", "joints"
STREAMS = {SENSORS: K.SENSORS, JOINTS: K.JOINT_STATE}
REQUIRED = frozenset(STREAMS)
# What a missing stream leaves out (held values stand in), by the names of the bounds
IMU, MOCAP, CONTACTS = "imu", "mocap", "contacts"
_SIDE = {"right": msgs.Side.SIDE_RIGHT, "left": msgs.Side.SIDE_LEFT}
_NO_SIDE = msgs.Side.SIDE_NONE  # (an enum attribute read costs 1.3 us)


def _part(frame: msgs.SensorFrame | None, name: str):
    """One sensor of a SensorFrame, None if the frame is missing or came without it (a sensor
    process that lost its IMU sends the frame with that part unset)."""
    return getattr(frame, name) if frame is not None and frame.HasField(name) else None


def _varint(v: int) -> bytes:
    out = bytearray()
    while v > 0x7F:
        out.append(v & 0x7F | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


def _tag(field: int, wire_type: int) -> bytes:
    return _varint(field << 3 | wire_type)


class _EstimateWire:
    """A BaseEstimate's protobuf encoding from its floats, to fill the message with one
    ParseFromString: ~4 us where setting its ~60 fields one by one costs ~14 (each upb setter
    and submessage access ~0.1 us). Every double of a Vec3 / Quat goes in as (bytes before it,
    double), so the floats drop into a template's odd slots with one slice assignment. The
    covariance (packed repeated double) is the 6x6 of [position; velocity] with equal axes
    (BaseState.covariance): its 24 zeros are the struct's pad bytes (0.0 is eight zero bytes),
    so only its 12 non-zero entries are arguments. The few integer fields follow as a tail.
    Parsed back, the message is the one the setters would build."""

    # (field, doubles) in the order of the floats `encode` takes
    _VEC3 = ((2, 3), (3, 3), (10, 3), (11, 3), (12, 3), (9, 4))
    # row-major 6x6 with each 3x3 block (pp, pv / vp, vv) times I: "d" an entry, "x" a zero byte
    _COV = ("d16xd16x" + "8xd16xd8x" + "16xd16xd") * 2

    def __init__(self, n_feet: int):
        before: list[bytes] = []
        for field, n in self._VEC3 + ((20, 3),) * n_feet:  # Vec3 / Quat submessages
            before += [_tag(field, 2) + _varint(9 * n) + _tag(1, 1)]
            before += [_tag(i, 1) for i in range(2, n + 1)]
        cov = _tag(5, 2) + _varint(36 * 8)
        fmt = "".join(f"{len(b)}sd" for b in before) + f"{len(cov)}s" + self._COV
        self._struct = struct.Struct("<" + fmt)
        self._args: list = [x for b in before for x in (b, 0.0)] + [cov] + [0.0] * 12
        self._n = 2 * len(before)
        self._tails: dict[tuple, bytes] = {}  # the integer fields: few combinations

    def encode(
        self, floats: list[float], cov: tuple, stance: int, contacts: tuple, leds_used: int
    ) -> bytes:
        """`floats`: position, velocity, angular velocity, origin position and velocity,
        orientation, the feet; `cov`: the per-axis 2x2 (pp, pv, vp, vv); the Side, the
        contacts and the LEDs used."""
        args = self._args[:]
        n = self._n
        args[1:n:2] = floats
        pp, pv, vp, vv = cov
        args[n + 1 :] = (pp, pv, pp, pv, pp, pv, vp, vv, vp, vv, vp, vv)
        key = (stance, contacts, leds_used)
        tail = self._tails.get(key)
        if tail is None:
            tail = self._tails[key] = b"".join((
                _tag(4, 0), _varint(6), _tag(6, 0), _varint(stance), _tag(7, 2),
                _varint(len(contacts)), bytes(contacts), _tag(8, 0), _varint(leds_used),
            ))  # fmt: skip
        return self._struct.pack(*args) + tail


_WIRE: dict[int, _EstimateWire] = {}  # by number of feet


def base_estimate(
    b: StateValues, feet: list, m: msgs.BaseEstimate | None = None
) -> msgs.BaseEstimate:
    """The message of one estimate (header stamped by the publisher), written into `m` if
    given (parsing replaces all of it); `feet`: the contact points from leg kinematics at the
    estimated base pose, world, per side."""
    m = msgs.BaseEstimate() if m is None else m
    wire = _WIRE.get(len(feet))
    if wire is None:
        wire = _WIRE[len(feet)] = _EstimateWire(len(feet))
    floats = [
        *b.base_point_position, *b.base_point_velocity, *b.angular_velocity_world,
        *b.position, *b.velocity, *b.quat_xyzw,
    ]  # fmt: skip
    for f in feet:
        floats += f
    stance = _SIDE.get(b.stance_foot, _NO_SIDE)
    m.ParseFromString(wire.encode(floats, b.covariance_axis, stance, b.contacts, b.mocap_leds_used))
    return m


class EstimatorService(Service):
    """Thin shell around `StateEstimator` (module docstring: the lockstep contract)."""

    name = "estimator"

    def __init__(self, ctx: ServiceContext):
        super().__init__(ctx)
        cfg = ctx.robot
        self.cfg = cfg
        self.bounds = cfg.estimator.streams
        self.lockstep = ctx.mode == "lockstep"
        # Lockstep: give up on a missing stream no sooner than the plant gives up on a command
        # (a loaded machine must not turn a slow tick into a different input).
        wait = ctx.deployment.runtime.lockstep_wait_s if self.lockstep else 0.0
        self.idle_timeout_s = max(self.bounds.input_wait_s, wait)
        # The bridge reports motor rates joint-referred (JointState.motor_qd).
        self.math = StateEstimator(cfg, motor_velocity_is_joint_referred=True)
        self._model_com = cfg.planner.com_estimate == "model"
        n, n_sides = len(cfg.joint_names), len(cfg.sides)
        self.n_joints, self.n_leds = n, len(cfg.body.base.mocap_leds)
        self._pending: dict[int, dict[str, Message]] = {}
        self._done_ns: int | None = None
        # Held inputs (used when a stream is missing) and last-fresh times (robot s), as plain
        # lists and tuples of floats: the math takes them so (StateEstimator.step_values)
        self._gyro: tuple[float, float, float] | None = None
        self._accel: tuple[float, float, float] | None = None
        self._closed = [False] * n_sides  # no switch reading yet: no contact
        self._q = [math.nan] * n
        self._motor_qd = [0.0] * n
        self._tau = [math.nan] * n  # SEA spring torques: the force test behind the switches
        self._seen = {IMU: -math.inf, CONTACTS: -math.inf}
        self._joint_seen = [-math.inf] * n
        self._last_frame = 0  # number of the last MoCap frame used
        self.counts: Counter[str] = Counter()  # published, withheld, late, incomplete_<stream>
        self.withholding: dict[str, str] = {}  # why the latest estimate was withheld
        self.last: msgs.BaseEstimate | None = None

    def setup(self) -> None:
        # real time: the joint state (sent after the CAN cycle that follows each sensor frame,
        # on the same link, so after it) wakes the estimator; the sensor frames are pulled
        pulled = set() if self.lockstep else {K.SENSORS}
        self.inputs = {s: self.queue(t, pull=t in pulled) for s, t in STREAMS.items()}
        self.pub = self.publisher(K.BASE_ESTIMATE)
        if not self.lockstep:  # real time: the planner's own, slower stream
            rt, rate = self.ctx.deployment.runtime, self.cfg.wbc.rate_hz
            self._period_ns = msgs.period_ns(rate)
            self._planner_every = max(1, round(rate / rt.realtime_planner_rate_hz))
            self._planner_next = 0  # the first tick that goes to the planner
            self.pub_planner = self.publisher(K.PLANNER_ESTIMATE)

    # -- input ----------------------------------------------------------------------------
    def _reject(self, stream: str, reason: str, detail: str = "") -> None:
        topic = STREAMS.get(stream, K.SENSORS)  # imu / mocap / contacts: parts of SENSORS
        part = "" if stream in STREAMS else f"{stream}: "
        self.bus.rejects.add(self.bus.keys.key(topic), reason, part + detail)

    def _collect(self) -> None:
        for s, q in self.inputs.items():
            for m in q.drain():
                stamp = m.header.stamp_ns
                if self._done_ns is not None and stamp <= self._done_ns:
                    self._reject(s, "late", f"stamp {stamp} <= processed {self._done_ns}")
                    self.counts["late"] += 1
                elif s in self._pending.setdefault(stamp, {}):
                    self._reject(s, "duplicate", f"second message for stamp {stamp}")
                else:
                    self._pending[stamp][s] = m

    def _ready(self, upto: int | None) -> int | None:
        """The next stamp to process, or None to keep waiting. Stamps <= `upto` are due."""
        if not self._pending:
            return None
        oldest = min(self._pending)
        if REQUIRED <= self._pending[oldest].keys() or (upto is not None and oldest <= upto):
            return oldest
        newer_complete = any(REQUIRED <= v.keys() for v in self._pending.values())
        too_many = len(self._pending) > self.bounds.max_pending_ticks
        return oldest if newer_complete or too_many else None

    def _process(self, upto: int | None = None) -> int:
        n = 0
        while (stamp := self._ready(upto)) is not None:
            self._tick(stamp, self._pending.pop(stamp))
            self._done_ns = stamp
            n += 1
        return n

    def _skip_behind(self) -> None:
        """Real time: only the newest complete tick matters; the older ones still waiting are
        dropped (counted `skipped`), so a late estimator catches up instead of falling behind."""
        complete = [t for t, got in self._pending.items() if REQUIRED <= got.keys()]
        for t in [t for t in self._pending if complete and t < max(complete)]:
            del self._pending[t]
            self.counts["skipped"] += 1

    def step(self) -> bool:
        self._collect()
        if not self.lockstep:
            self._skip_behind()
        n = self._process()
        self.ticks += max(n - 1, 0)  # the runner counts one
        return n > 0

    def on_idle(self) -> None:
        """No input within the bounded wait: process what waited with what it has."""
        self._collect()
        if self._pending:
            self.ticks += self._process(upto=max(self._pending))

    # -- one tick -------------------------------------------------------------------------
    # Repeated fields are read with [:]: one list in one call, where iterating the protobuf
    # container costs 3x.
    def _imu(self, m: msgs.Imu | None, t: float) -> None:
        if m is not None:
            g, a = m.gyro, m.accel
            self._gyro = (g.x, g.y, g.z)
            self._accel = (a.x, a.y, a.z)
            self._seen[IMU] = t

    def _contacts(self, m: msgs.ContactSwitches | None, t: float) -> None:
        if m is None:
            return
        closed = m.closed[:]
        if len(closed) != len(self._closed):
            self._reject(CONTACTS, "schema", f"{len(closed)} switches")
            return
        self._closed = closed
        self._seen[CONTACTS] = t

    def _joints(self, m: msgs.JointState | None, t: float) -> list[bool] | None:
        """Update the held joint state; the per-joint fresh mask of this tick (None: every
        joint fresh, as StateEstimator.step_values takes it)."""
        n = self.n_joints
        if m is None:
            return [False] * n
        q, motor_qd, flags, tau = m.q[:], m.motor_qd[:], m.fresh[:], m.tau[:]
        if len(q) != n or len(motor_qd) != n or len(flags) not in (0, n) or len(tau) not in (0, n):
            self._reject(JOINTS, "schema", f"{len(q)} positions, {len(tau)} torques for {n} joints")
            return [False] * n
        self._q, self._motor_qd = q, motor_qd
        # A JointState without torques (a bridge without SEA frames) leaves the switches alone.
        self._tau = tau if tau else [math.nan] * n
        if not flags or all(flags):
            self._joint_seen = [t] * n
            return None
        self._reject(JOINTS, "stale", f"{flags.count(False)} joints not fresh")
        seen = self._joint_seen
        for i, f in enumerate(flags):
            if f:
                seen[i] = t
        return flags

    def _mocap(self, m: msgs.Mocap | None) -> tuple[float, list, list] | None:
        """A new frame as (capture time, LED positions, visible) lists, or None if absent or
        the previous frame held (module docstring)."""
        if m is None:
            return None
        leds = m.leds
        if len(leds) != self.n_leds:
            self._reject(MOCAP, "schema", f"{len(leds)} LEDs")
            return None
        if m.frame <= self._last_frame:
            return None
        self._last_frame = m.frame
        positions, visible = [], []
        for led in leds:
            p = led.position
            positions.append([p.x, p.y, p.z])
            visible.append(not led.occluded)
        return msgs.seconds(m.capture_stamp_ns), positions, visible

    def _tick(self, stamp: int, got: dict[str, Message]) -> None:
        t = msgs.seconds(stamp)
        sensors = got.get(SENSORS)
        imu, mocap, contacts = _part(sensors, IMU), _part(sensors, MOCAP), _part(sensors, CONTACTS)
        if imu is None or mocap is None or contacts is None or JOINTS not in got:
            for p, m in zip((IMU, MOCAP, CONTACTS), (imu, mocap, contacts), strict=True):
                if m is None:
                    self.counts[f"incomplete_{p}"] += 1
            for p in sorted(REQUIRED - got.keys() - {SENSORS}):
                self.counts[f"incomplete_{p}"] += 1
        self._imu(imu, t)
        self._contacts(contacts, t)
        fresh = self._joints(got.get(JOINTS), t)
        frame = self._mocap(mocap)
        est = self.math.step_values(
            t, self._q, self._motor_qd, self._gyro, self._accel, self._closed, frame, fresh,
            self._tau,
        )  # fmt: skip
        why = self._unsafe(t, est[0] if est is not None else None)
        # log changes of cause, not every tick
        if (why or self.withholding) and list(why) != list(self.withholding):
            if why:
                text = "; ".join(why.values())
                log.warning("%s: withholding estimates at t=%.4f s: %s", self.ctx.name, t, text)
                self.last_error = f"withholding estimates: {text}"
            else:
                log.info("%s: publishing estimates again at t=%.4f s", self.ctx.name, t)
        self.withholding = why
        if why:
            self.counts["withheld"] += 1
            return
        self.last = base_estimate(*est)  # (a new message: parsing into a reused one costs more)
        if self._model_com:  # planner.com_estimate: the model's CoM replaces the base point
            c, vc = self.math.robot.com_state(*self.math.configuration())
            for dst, val in ((self.last.position, c), (self.last.velocity, vc)):
                dst.x, dst.y, dst.z = val.tolist()
        self.pub.publish(self.last, stamp)
        self.counts["published"] += 1
        if not self.lockstep:
            k = stamp // self._period_ns
            if k >= self._planner_next:  # the first estimate at or past the planner's due tick
                self.pub_planner.publish(self.last, stamp)
                self._planner_next = k + self._planner_every

    def _unsafe(self, t: float, b: StateValues | None) -> dict[str, str]:
        """Why an estimate at t may not be published, cause -> text (empty: it may)."""
        if b is None:
            return {"start": "not started (no MoCap frame with 3 LEDs, or a joint never read)"}
        c, seen = self.bounds, self._seen
        g0, g1 = t - seen[IMU], t - seen[CONTACTS]
        g2, g3 = t - min(self._joint_seen), t - b.mocap_t
        var_p, _, _, var_v = b.covariance_axis
        sd_p, sd_v = math.sqrt(max(var_p, 0.0)), math.sqrt(max(var_v, 0.0))
        if not (
            g0 > c.max_imu_gap_s or g1 > c.max_contacts_gap_s or g2 > c.max_joint_gap_s
            or g3 > c.max_mocap_gap_s or sd_p > c.max_position_std or sd_v > c.max_velocity_std
        ):  # fmt: skip
            return {}  # the usual tick: nothing to say
        why = {}
        gaps = (
            (IMU, g0, c.max_imu_gap_s),
            (CONTACTS, g1, c.max_contacts_gap_s),
            (JOINTS, g2, c.max_joint_gap_s),
            (MOCAP, g3, c.max_mocap_gap_s),
        )
        for s, gap, bound in gaps:
            if gap > bound:
                why[s] = f"no fresh {s} for {gap:.3g} s"
        if sd_p > c.max_position_std:
            why["position"] = f"position sigma {sd_p:.3g} m"
        if sd_v > c.max_velocity_std:
            why["velocity"] = f"velocity sigma {sd_v:.3g} m/s"
        return why

    # -- health ---------------------------------------------------------------------------
    def health(self) -> msgs.Health:
        h = super().health()
        for reason, n in sorted(self.math.rejected.items()):
            h.rejects.add(key="estimator/input", reason=reason, count=n)
        for what, n in sorted(self.counts.items()):
            if what != "published":
                h.rejects.add(key="estimator/ticks", reason=what, count=n)
        return h
