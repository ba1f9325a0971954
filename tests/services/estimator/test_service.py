"""EstimatorService in single-process mode (services.runtime.service.run_in_process) against a
fake robot that replays recorded plant sensor frames in lockstep: SENSORS (IMU, MoCap, contact
switches) and JOINT_STATE stamped t_k for tick k, then a (bounded) wait for BASE_ESTIMATE t_k.
A test drops a stream ("joints", "sensors") or one sensor of the frame ("imu", "mocap",
"contacts": the frame goes out without it)."""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest

from tests.services.estimator._plant_run import HeldPlant, truth_of
from wblc_hil.services import msgs
from wblc_hil.services.config import load_robot
from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.estimator.service import EstimatorService
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.service import Service, ServiceContext, run_in_process

CFG = load_robot("mercury")
PERIOD_NS = round(1e9 / CFG.wbc.rate_hz)
STREAM_ORDER = ("sensors", "joints")
PARTS = ("imu", "mocap", "contacts")


@functools.lru_cache(maxsize=1)
def recording(n_ticks: int = 1800):
    """Sensor frames and ground truth of the held, swayed plant, one per tick."""
    robot = HeldPlant(CFG, seed=3, duration=n_ticks * robot_period() + 0.1)
    return [robot.tick() for _ in range(n_ticks)]


def robot_period() -> float:
    return 1.0 / CFG.wbc.rate_hz


def _vec3(v, a) -> None:
    v.x, v.y, v.z = (float(x) for x in a)


@functools.lru_cache(maxsize=1)
def mocap_frames() -> list[tuple[int, int]]:
    """(frame number, capture stamp) of the latest MoCap frame at each tick of the recording."""
    out, n, ns = [], 0, 0
    for k, (frame, _) in enumerate(recording()):
        if frame.mocap.new:
            n, ns = n + 1, k * PERIOD_NS
        out.append((n, ns))
    return out


def sensor_messages(k: int, frame) -> dict[str, msgs.Message]:
    """What the plant and the bridge publish for tick k (as firmware_sim.service: the latest
    MoCap frame every tick, with its number and capture stamp; occluded LEDs flagged, value 0).
    `out["imu"]` etc. are the SensorFrame's parts (a test mutates them in place)."""
    sensors = msgs.SensorFrame(tick=k, period_ns=PERIOD_NS)
    imu = sensors.imu
    _vec3(imu.gyro, frame.imu.gyro)
    _vec3(imu.accel, frame.imu.accel)
    n, capture_ns = mocap_frames()[k]
    mocap = sensors.mocap
    mocap.frame, mocap.capture_stamp_ns = n, capture_ns
    for p, occ in zip(frame.mocap.positions, frame.mocap.occluded, strict=True):
        led = mocap.leds.add(occluded=bool(occ))
        _vec3(led.position, np.zeros(3) if occ else p)
    contacts = sensors.contacts
    contacts.closed.extend(bool(c) for c in frame.contacts)
    e = frame.encoders
    n = len(e.q_joint)
    joints = msgs.JointState(tick=k, q=e.q_joint, qd=e.qd_motor, motor_q=e.q_motor,
                             motor_qd=e.qd_motor, tau=np.zeros(n), fresh=[True] * n,
                             age_s=np.zeros(n), fault=[0] * n)  # fmt: skip
    return {"sensors": sensors, "imu": imu, "mocap": mocap, "contacts": contacts, "joints": joints}


Mutate = Callable[[int, dict[str, msgs.Message]], dict[str, msgs.Message]]
TOPIC = {"sensors": K.SENSORS, "joints": K.JOINT_STATE}


class FakeRobot(Service):
    """Plant + bridge stand-in: replays the recording; lockstep on BASE_ESTIMATE."""

    name = "robot"

    def __init__(self, ctx: ServiceContext, n_ticks: int, mutate: Mutate | None, order):
        super().__init__(ctx)
        self.frames = recording()[:n_ticks]
        self.mutate, self.order = mutate, order
        self.k = -1
        self.waiting = False
        self.estimates: dict[int, msgs.BaseEstimate] = {}

    def setup(self) -> None:
        self.pubs = {s: self.publisher(t) for s, t in TOPIC.items()}
        self.replies = self.queue(K.BASE_ESTIMATE)

    def _emit(self) -> None:
        self.k += 1
        if self.k >= len(self.frames):
            self.finish()
            return
        out = sensor_messages(self.k, self.frames[self.k][0])
        if self.mutate:
            out = self.mutate(self.k, out)
        stamp = self.k * PERIOD_NS
        self.bus.clock.observe(stamp)
        for part in PARTS:  # a part the test dropped goes out unset
            if part not in out and "sensors" in out:
                out["sensors"].ClearField(part)
        for s in self.order:
            if s in out:
                self.pubs[s].publish(out[s], stamp)
        self.waiting = True

    def _answered(self) -> bool:
        got = False
        for m in self.replies.drain():
            self.estimates[m.header.stamp_ns // PERIOD_NS] = m
            got = got or m.header.stamp_ns == self.k * PERIOD_NS
        return got

    def step(self) -> bool:
        if not self.go:
            return False
        if not self.waiting or self._answered():
            self._emit()
            return True
        return False

    def on_idle(self) -> None:
        if self.go and self.waiting:
            if not self._answered():
                self.misses += 1  # the bounded wait expired
            self._emit()


def run(n_ticks: int, *, mutate=None, order=STREAM_ORDER, cfg=CFG):
    def estimator(ctx: ServiceContext) -> EstimatorService:
        ctx._robot = cfg
        return EstimatorService(ctx)

    def robot(ctx: ServiceContext) -> FakeRobot:
        ctx._robot = cfg
        return FakeRobot(ctx, n_ticks, mutate, order)

    estimator.name, robot.name = "estimator", "robot"  # type: ignore[attr-defined]
    est, fake = run_in_process(
        [estimator, robot], robot_name="mercury", deployment=load_deployment(None)
    )
    return est, fake


def _vec(v) -> np.ndarray:
    return np.array((v.x, v.y, v.z))


def test_lockstep_one_estimate_per_tick_tracks_truth():
    n = 1200
    est, fake = run(n)
    assert fake.misses == 0
    assert sorted(fake.estimates) == list(range(n))  # tick 0 has a full MoCap frame
    assert est.counts["published"] == n and est.counts["withheld"] == 0
    assert est.rejected == 0 and not est.math.rejected
    errs = []
    for k in range(450, n):  # after 0.3 s
        m, tr = fake.estimates[k], truth_of(CFG, recording()[k][1])
        o = m.orientation
        R = pin.Quaternion(o.w, o.x, o.y, o.z).toRotationMatrix()
        errs.append([
            np.linalg.norm(_vec(m.position) - tr.base_point),
            np.linalg.norm(_vec(m.velocity) - tr.base_point_velocity),
            np.linalg.norm(pin.log3(R.T @ tr.rotation)),
            np.linalg.norm(_vec(m.angular_velocity) - tr.angular_velocity),
            np.linalg.norm(_vec(m.origin_position) - tr.origin),
        ])  # fmt: skip
        assert m.state_dim == 6 and len(m.covariance) == 36 and len(m.contacts) == 2
    e = np.array(errs).max(axis=0)
    assert e[0] < 0.005 and e[1] < 0.03 and np.degrees(e[2]) < 0.5 and e[3] < 0.03, e
    assert e[4] < 0.005


def test_same_inputs_same_outputs_whatever_the_arrival_order():
    n = 300
    _, a = run(n)
    _, b = run(n, order=("joints", "sensors"))  # joints first
    assert sorted(a.estimates) == sorted(b.estimates) == list(range(n))
    for k in range(n):
        x, y = a.estimates[k], b.estimates[k]
        for m in (x, y):
            m.header.Clear()
        assert x.SerializeToString() == y.SerializeToString(), k


def _drop(windows: dict[str, tuple[int, int]]) -> Mutate:
    def mutate(k, out):
        gone = {s for s, (a, b) in windows.items() if a <= k < b}
        return {s: m for s, m in out.items() if s not in gone}

    return mutate


def test_missing_streams_ride_through_then_withhold_then_resume():
    b = CFG.estimator.streams
    # IMU gone 6 ticks (< 15-tick bound): ridden through. Joints gone 40 ticks: published
    # while the held joints are younger than max_joint_gap_s, then withheld, then resumed.
    # MoCap gone 0.2 s: ridden through on the legs and the IMU.
    est, fake = run(900, mutate=_drop({"imu": (300, 306), "joints": (400, 440),
                                       "mocap": (600, 900)}))  # fmt: skip
    gap = b.max_joint_gap_s / robot_period()
    withheld = [k for k in range(900) if k not in fake.estimates]
    assert withheld and min(withheld) >= 400 + int(gap) - 1 and max(withheld) < 440, withheld
    assert len(withheld) == 40 - int(gap) or len(withheld) == 40 - int(gap) + 1
    assert all(k in fake.estimates for k in range(300, 306))
    assert all(k in fake.estimates for k in range(600, 900))
    assert est.counts["incomplete_imu"] == 6 and est.counts["incomplete_joints"] == 40
    assert est.counts["incomplete_mocap"] == 300  # processed with the last frame held
    assert fake.misses == len(withheld)  # the wblc would hold a safe posture meanwhile
    tr = truth_of(CFG, recording()[899][1])
    assert np.linalg.norm(_vec(fake.estimates[899].position) - tr.base_point) < 0.005
    assert fake.estimates[899].mocap_leds_used == 0


def test_stops_publishing_when_mocap_is_gone_too_long():
    cfg = load_robot("mercury", {"estimator": {"streams": {"max_mocap_gap_s": 0.1}}})
    est, fake = run(600, mutate=_drop({"mocap": (300, 600)}), cfg=cfg)
    last = max(fake.estimates)
    assert 300 + 0.1 / robot_period() - 5 <= last <= 300 + 0.1 / robot_period() + 1, last
    assert est.counts["withheld"] == 599 - last
    assert "mocap" in est.last_error


def test_a_future_mocap_capture_stamp_is_refused():
    """One frame stamped far after now (ticks 300-302, 1e9 s ahead), then MoCap is gone: the
    bad frames are refused ('mocap_future'), real frames keep being taken, and the MoCap-gap
    limit still trips (a taken future stamp made every later frame stale and the gap
    negative, so the estimator published on leg odometry for good)."""
    cfg = load_robot("mercury", {"estimator": {"streams": {"max_mocap_gap_s": 0.1}}})

    def mutate(k, out):
        if 300 <= k < 303:
            out["mocap"].capture_stamp_ns = 10**18
        elif k >= 400:
            out.pop("mocap", None)
        return out

    est, fake = run(700, mutate=mutate, cfg=cfg)
    assert est.math.rejected["mocap_future"] >= 1 and not est.math.rejected["mocap_stale"]
    last = max(fake.estimates)
    assert 400 + 0.1 / robot_period() - 5 <= last <= 400 + 0.1 / robot_period() + 1, last


def test_a_start_up_frame_with_coincident_leds_is_rejected_not_raised():
    """The first 30 MoCap frames report every LED at one point: no triad, so the filter waits
    (counted 'mocap_triad') instead of raising from step(); it starts on the first good one."""

    def mutate(k, out):
        if k < 30:
            for led in out["mocap"].leds:
                led.position.x = led.position.y = 0.0
                led.position.z = 0.9
        return out

    est, fake = run(100, mutate=mutate)
    assert est.errors == 0 and est.math.rejected["mocap_triad"] >= 1
    assert 30 <= min(fake.estimates) and max(fake.estimates) == 99


@pytest.mark.parametrize(("field", "axis", "value"), [("accel", "z", 1e6), ("gyro", "x", 1e4)])
def test_an_impossible_imu_sample_is_refused(field, axis, value):
    """One finite but impossible IMU sample (tick 400) is refused ('imu_range') and the last
    valid one held: the estimate stays within 1.5 cm of the truth (taken, 1e6 m/s^2 put it
    7.8 m off with a reported sigma of 0.5 mm, and 1e4 rad/s 193 m)."""

    def mutate(k, out):
        if k == 400:
            setattr(getattr(out["imu"], field), axis, value)
        return out

    est, fake = run(700, mutate=mutate)
    assert est.math.rejected["imu_range"] == 1
    for k in range(400, 700):
        truth = truth_of(CFG, recording()[k][1]).base_point
        assert np.linalg.norm(_vec(fake.estimates[k].position) - truth) < 0.015, k


def test_bad_input_rejected_counted_never_propagated():
    def mutate(k, out):
        j = out["joints"]
        if k == 200:
            j.q[2] = float("nan")  # the transport rejects the whole message (nonfinite)
        if 300 <= k < 310:
            j.fresh[3:] = [False] * 3  # left leg boards did not answer: stale
        if k == 400:
            out["imu"].accel.z = float("inf")
        if k == 450:
            del j.tau[:]
            j.tau.extend([1.0] * 5)  # a torque missing: the whole message is refused
        return out

    est, fake = run(500, mutate=mutate)
    assert sorted(fake.estimates) == list(range(500))  # short faults are ridden through
    reasons = est.bus.rejects.by_reason()
    assert reasons["nonfinite"] == 2 and reasons["stale"] == 10, reasons
    assert reasons["schema"] == 1, reasons
    # + the 6 joints of each of the two refused messages
    assert est.math.rejected["joint_stale"] == 30 + 6 + 6
    assert est.counts["incomplete_joints"] == 1 and est.counts["incomplete_imu"] == 1
    for m in fake.estimates.values():
        assert msgs.BaseEstimate.FromString(m.SerializeToString()) == m
    tr = truth_of(CFG, recording()[499][1])
    assert np.linalg.norm(_vec(fake.estimates[499].position) - tr.base_point) < 0.005
    h = est.health()
    assert any(r.reason == "joint_stale" and r.count == 42 for r in h.rejects)


@pytest.mark.parametrize("stream", ["imu", "mocap", "contacts", "joints"])
def test_never_started_without_a_stream_publishes_nothing(stream):
    est, fake = run(40, mutate=_drop({stream: (0, 40)}))
    assert not fake.estimates and est.counts["withheld"] == 40


def test_realtime_the_planner_gets_every_nth_estimate():
    """Real time: every estimate goes out on estimate/base, and the first one at or past each
    planner period also on estimate/planner (deployment.runtime.realtime_planner_rate_hz), the
    same message; the sensor frames are pulled and the joint state wakes the estimator."""
    from wblc_hil.services.runtime.keys import Keys
    from wblc_hil.services.runtime.transport import LocalBus, LocalHub

    dep, hub = load_deployment(None), LocalHub()
    keys = Keys("mercury", dep.prefix)
    ctx = ServiceContext("estimator", "mercury", dep, LocalBus(hub, dep, keys, "estimator"),
                         "realtime", False)  # fmt: skip
    ctx._robot = CFG
    svc = EstimatorService(ctx)
    svc.setup()
    other = LocalBus(hub, dep, keys, "robot")
    every = round(CFG.wbc.rate_hz / dep.runtime.realtime_planner_rate_hz)
    assert every == 3
    base = other.subscribe(K.BASE_ESTIMATE, depth=100, max_age_s=None)
    slow = other.subscribe(K.PLANNER_ESTIMATE, depth=100, max_age_s=None)
    pubs = {s: other.publisher(t) for s, t in TOPIC.items()}
    for k, (frame, _) in enumerate(recording()[:30]):
        out, stamp = sensor_messages(k, frame), k * PERIOD_NS
        other.clock.observe(stamp)
        pubs["sensors"].publish(out["sensors"], stamp)
        assert not svc._wake.is_set()  # pulled
        pubs["joints"].publish(out["joints"], stamp)
        assert svc._wake.is_set()
        svc._wake.clear()
        svc.step()
    sent = {m.header.stamp_ns // PERIOD_NS: m for m in base.drain()}
    assert list(sent) == list(range(30))
    copies = {m.header.stamp_ns // PERIOD_NS: m for m in slow.drain()}
    assert list(copies) == list(range(0, 30, every))
    for k, m in copies.items():  # the same estimate (its own header: another stream)
        m.ClearField("header")
        sent[k].ClearField("header")
        assert m == sent[k]


def _estimate_by_setters(b, feet) -> msgs.BaseEstimate:
    """A BaseEstimate written field by field: what `base_estimate`'s one parse must equal."""
    m = msgs.BaseEstimate(state_dim=6, mocap_leds_used=b.mocap_leds_used)
    for dst, v in ((m.position, b.base_point_position), (m.velocity, b.base_point_velocity),
                   (m.angular_velocity, b.angular_velocity_world), (m.origin_position, b.position),
                   (m.origin_velocity, b.velocity)):  # fmt: skip
        dst.x, dst.y, dst.z = v
    pp, pv, vp, vv = b.covariance_axis
    cov = [0.0] * 36  # row-major [p; v], each 3x3 block its axis value times I
    for i in range(3):
        cov[i * 6 + i], cov[i * 6 + 3 + i] = pp, pv
        cov[(3 + i) * 6 + i], cov[(3 + i) * 6 + 3 + i] = vp, vv
    m.covariance[:] = cov
    m.stance_foot = {"right": msgs.Side.SIDE_RIGHT, "left": msgs.Side.SIDE_LEFT}.get(
        b.stance_foot, msgs.Side.SIDE_NONE
    )
    m.contacts[:] = b.contacts
    m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = b.quat_xyzw
    for f in feet:
        m.foot_positions.add(x=f[0], y=f[1], z=f[2])
    return m


@pytest.mark.parametrize("seed", range(6))
def test_base_estimate_is_the_message_its_fields_make(seed):
    """The message filled by one ParseFromString of its encoding (service._EstimateWire) is
    the one the setters build, to the byte: zeros, -0.0, any side, an LED count past one
    varint byte, reused message (the previous fields all replaced)."""
    from wblc_hil.services.estimator.service import base_estimate
    from wblc_hil.services.estimator.state import StateValues

    rng = np.random.default_rng(seed)

    def v(n):
        a = rng.normal(size=n) * 10.0 ** rng.integers(-6, 3)
        a[rng.random(n) < 0.2] = 0.0
        a[rng.random(n) < 0.1] = -0.0
        return tuple(a.tolist())

    out = msgs.BaseEstimate()
    for _ in range(20):
        b = StateValues(v(3), v(3), v(4), v(3), v(4), v(3), v(3),
                        tuple(bool(c) for c in rng.random(2) < 0.5),
                        [None, "right", "left"][rng.integers(3)],
                        int(rng.choice([0, 1, 3, 200])), 1.0)  # fmt: skip
        feet = [v(3), v(3)]
        got = base_estimate(b, feet, out)
        want = _estimate_by_setters(b, feet)
        assert got.SerializeToString() == want.SerializeToString()
        assert base_estimate(b, feet).SerializeToString() == want.SerializeToString()
