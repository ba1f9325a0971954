"""The plant service: the "robot" process (MuJoCo plant, sensors, joint boards on CAN).

A thin shell over firmware_sim.plant.Plant, firmware_sim.sensors.SensorSuite and
firmware_sim.board.BoardRack. Tick k is robot time t_k = k dt, dt = 1 / wbc.rate_hz, stamps
are integer ns k * period_ns.

Lockstep (the default; deterministic):
  after `go`, at tick k with the plant at t_k: apply the scenario's disturbances due at t_k
  (DISTURBANCE events), publish IMU, MOCAP (when the MoCap has a new frame), CONTACTS,
  GROUND_TRUTH stamped t_k, then TICK(k). Then wait until every board took a command frame
  for this tick (CAN frames are handled in step(), never in a callback), bounded by
  deployment.runtime.lockstep_wait_s of wall time (in one process: until the system is
  quiescent); a miss is counted in `misses` and the plant steps on with whatever the boards
  hold, their watchdog acting in sim time. Stepping runs every board's PD at each plant
  substep; then the answers owed to this tick's commands go out on CAN (encoders at
  t_{k+1}), then tick k+1 is published. At the scenario's end: TICK(done) and finish().
Real time: the plant is paced by the wall clock (period_s), boards answer at once, nothing
  waits; the runner counts deadline misses.

Options (ServiceContext.options): scenario, duration, can (CAN section override: CanConfig,
dict or YAML), peers (services whose liveliness the plant sees before tick 0 in
multi-process mode; default ["bridge"]), support_s (hold the base with the bring-up support
for the first S sim seconds; default: the scenario's support release time, 0 without one).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from bridge.buses import BusWatcher, close_buses, open_buses, settle
from bridge.config import service_can_config
from bridge.service import PeerWatch
from firmware_sim.board import BoardRack
from firmware_sim.plant import ForceWindow, Plant, ball_impulse, quat_xyzw_to_matrix
from firmware_sim.sensors import SensorFrame, SensorSuite
from services import keys as K
from services import msgs
from services.runtime import Service, ServiceContext

log = logging.getLogger("wblc.plant")

# Scenario impulses are a mass hitting the body and staying with it (restitution 0): the body
# receives mass * speed along `direction` (firmware_sim.plant.ball_impulse).
IMPULSE_RESTITUTION = 0.0
SETTLE_S = 5e-4  # multi-process: the rest of a tick's command burst is this close behind


def vec3(v) -> msgs.Vec3:
    return msgs.Vec3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def ground_truth_msg(g) -> msgs.GroundTruth:
    """firmware_sim.plant.GroundTruth -> message (angular velocity to the world frame)."""
    R = quat_xyzw_to_matrix(g.base_quat)
    q = g.base_quat
    m = msgs.GroundTruth(
        base_position=vec3(g.base_pos),
        base_orientation=msgs.Quat(x=q[0], y=q[1], z=q[2], w=q[3]),
        base_linear_velocity=vec3(g.base_lin_vel),
        base_angular_velocity=vec3(R @ g.base_ang_vel),
        com_position=vec3(g.com),
        com_velocity=vec3(g.com_vel),
    )
    m.foot_positions.extend(vec3(p) for p in g.contact_points)
    m.contact_forces.extend(vec3(f) for f in g.contact_forces)
    m.q.extend(g.q_joint.tolist())
    m.qd.extend(g.qd_joint.tolist())
    return m


def sensor_msgs(f: SensorFrame) -> tuple[msgs.Imu, msgs.Mocap | None, msgs.ContactSwitches]:
    """IMU, MoCap (None without a new frame) and contact switches of one sample. An occluded
    LED is flagged with a zero position (a message carries no NaN)."""
    imu = msgs.Imu(gyro=vec3(f.imu.gyro), accel=vec3(f.imu.accel))
    mocap = None
    if f.mocap.new:
        mocap = msgs.Mocap()
        for p, occ in zip(f.mocap.positions, f.mocap.occluded, strict=True):
            mocap.leds.add(position=vec3((0.0, 0.0, 0.0) if occ else p), occluded=bool(occ))
    contacts = msgs.ContactSwitches(closed=[bool(c) for c in f.contacts])
    return imu, mocap, contacts


class PlantService(Service):
    name = "plant"

    def __init__(self, ctx: ServiceContext):
        super().__init__(ctx)
        opts = ctx.options
        self.scenario = ctx.scenario  # the robot config carries its overrides (terrain, ...)
        robot = self.robot = ctx.robot
        duration = opts.get("duration") or (self.scenario.duration_s if self.scenario else None)
        self.period_ns = round(msgs.NS_PER_S / robot.wbc.rate_hz)
        self.n_ticks = None if duration is None else round(duration * robot.wbc.rate_hz)
        self.lockstep = ctx.mode == "lockstep"
        self.wait_s = ctx.deployment.runtime.lockstep_wait_s
        if self.lockstep:
            self.idle_timeout_s = self.wait_s
        else:
            self.period_s = 1.0 / robot.wbc.rate_hz
        self.peers = [] if ctx.single_process else list(opts.get("peers") or ["bridge"])
        if opts.get("support_s") is not None:
            self.support_s = float(opts["support_s"])
        else:
            self.support_s = self.scenario.support_release_time(robot) if self.scenario else 0.0
        self.k = -1  # last tick published (-1: not started)
        self.deadline = 0.0
        self.buses: dict = {}
        self.watcher: BusWatcher | None = None

    def setup(self) -> None:
        r = self.robot
        self.plant = Plant(r)
        self.sensors = SensorSuite(self.plant, r.sensors, r.seed, 1.0 / r.wbc.rate_hz)
        tag = str(id(getattr(self.bus, "hub", self.bus)))
        can = service_can_config(r, self.ctx.options.get("can"), self.ctx.single_process, tag)
        self.buses = open_buses(can)
        self.rack = BoardRack(r, can, self.plant, self.buses, defer=self.lockstep)
        self.watcher = BusWatcher(self.buses.values(), self._wake.set)
        self.pubs = {t: self.publisher(t) for t in (K.IMU, K.MOCAP, K.CONTACTS, K.GROUND_TRUTH)}
        self.tick_pub = self.publisher(K.TICK)
        self.dist_pub = self.publisher(K.DISTURBANCE)
        self.peer_watch = PeerWatch(self, self.peers) if self.peers else None
        self._pending = sorted(
            self.scenario.disturbances if self.scenario else [], key=lambda d: d.t
        )
        self._n_dist = 0
        self.plant.set_support(self.support_s > 0)

    # --- loop ----------------------------------------------------------------------------
    def step(self) -> bool:
        self.rack.poll()  # the boards are powered before `go`: mode frames are answered
        self.watcher.rearm()
        if not self.go:
            return False
        if self.k < 0:
            if self.peer_watch is not None and not self.peer_watch.ready():
                return False
            self._publish()
            return True
        c = self.rack.commanded
        if self.lockstep and c.any() and not c.all() and not self.ctx.single_process:
            settle(self.buses.values(), self.rack.poll, c.all, SETTLE_S)
        if not self.lockstep or c.all():
            self._advance()
            return True
        if not self.ctx.single_process and time.monotonic() >= self.deadline:
            self.misses += 1
            self._advance()
            return True
        return False

    def on_idle(self) -> None:
        """The bounded wait expired (in one process: the system is quiescent): a miss."""
        if self.go and self.k >= 0 and self.lockstep and not self.done:
            self.misses += 1
            self._advance()
        elif self.go and self.k < 0:
            log.warning("plant: still waiting for peers %s", self.peers)

    def _advance(self) -> None:
        """Step the plant (boards at every substep) from t_k to t_{k+1}; answer; publish."""
        self.rack.step(self.robot.substeps)
        self.rack.flush_replies()
        self.rack.new_tick()
        if self.support_s and self.plant.time >= self.support_s - 1e-9:
            self.plant.set_support(False)
            self.support_s = 0.0
        self._publish()

    def _publish(self) -> None:
        self.k += 1
        stamp = self.k * self.period_ns
        self.bus.clock.observe(stamp)
        self._disturb(stamp)
        imu, mocap, contacts = sensor_msgs(self.sensors.sample())
        self.pubs[K.IMU].publish(imu, stamp)
        if mocap is not None:
            self.pubs[K.MOCAP].publish(mocap, stamp)
        self.pubs[K.CONTACTS].publish(contacts, stamp)
        self.pubs[K.GROUND_TRUTH].publish(ground_truth_msg(self.plant.ground_truth()), stamp)
        done = self.n_ticks is not None and self.k >= self.n_ticks
        self.tick_pub.publish(
            msgs.TickClock(tick=self.k, period_ns=self.period_ns, done=done), stamp
        )
        self.deadline = time.monotonic() + self.wait_s
        if done:
            trips = [b.counters.trips for b in self.rack.boards]
            log.info("plant: %d ticks, %d misses, watchdog trips %s", self.k, self.misses, trips)
            self.finish()

    def _disturb(self, stamp_ns: int) -> None:
        """Scenario disturbances due at this tick: applied, then announced."""
        while self._pending and msgs.to_ns(self._pending[0].t) <= stamp_ns:
            d = self._pending.pop(0)
            self._n_dist += 1
            m = msgs.Disturbance(
                id=self._n_dist, body=d.body, point=vec3(d.point), start_ns=msgs.to_ns(d.t)
            )
            if d.kind == "impulse":
                u = np.asarray(d.direction, float) / np.linalg.norm(d.direction)
                imp = ball_impulse(d.mass, d.speed, u, IMPULSE_RESTITUTION)
                self.plant.apply_impulse(d.body, imp, np.asarray(d.point, float))
                m.kind = msgs.DisturbanceKind.DISTURBANCE_IMPULSE
                m.mass, m.velocity = d.mass, vec3(d.speed * u)
            else:
                w = ForceWindow(d.body, np.asarray(d.force, float), d.t, d.duration_s)
                w.point = np.asarray(d.point, float)
                self.plant.add_force(w)
                m.kind = msgs.DisturbanceKind.DISTURBANCE_FORCE_WINDOW
                m.force, m.duration_ns = vec3(d.force), msgs.to_ns(d.duration_s)
            self.dist_pub.publish(m, stamp_ns)

    def teardown(self) -> None:
        if self.watcher is not None:
            self.watcher.close()
        close_buses(self.buses)
