"""The plant service: the simulated robot (MuJoCo plant, sensors, joint boards on CAN).

A thin shell over firmware_sim.plant.Plant, firmware_sim.sensors.SensorSuite and
firmware_sim.board.BoardRack. Tick k is robot time t_k = k dt, dt = 1 / wbc.rate_hz, stamps
are integer ns k * period_ns. Per tick it publishes one SensorFrame (IMU, the latest MoCap
frame with its number and capture stamp, contact switches; `done` on the scenario's last tick)
and the GroundTruth, both stamped t_k (in real time the GroundTruth only every
deployment.runtime.realtime_truth_rate_hz, and on the last tick).

Lockstep (the default; deterministic):
  after `go`, at tick k with the plant at t_k: apply the scenario's disturbances due at t_k
  (DISTURBANCE events), publish SensorFrame(k) and GroundTruth(k). Then wait until every board
  took a command frame for this tick (CAN frames are handled in step(), never in a callback),
  bounded by deployment.runtime.lockstep_wait_s of wall time (in one process: until the system
  is quiescent); a miss is counted in `misses` and the plant steps on with whatever the boards
  hold, their watchdog acting in sim time. Stepping runs every board's PD at each plant
  substep; then the answers owed to this tick's commands go out on CAN (encoders at t_{k+1}),
  then tick k+1 is published. At the scenario's end: SensorFrame(done) and finish().
Real time: the plant is paced by the wall clock (period_s): at each deadline it steps from t_k
  to t_{k+1} with the commands the boards hold and publishes tick k+1; between deadlines the
  boards answer every frame at once (on_input), as firmware does. The bridge's CAN cycle
  follows each SensorFrame (pipelined: the command sent then was computed from tick k). A
  whole period lost is an overrun (the runner's); the bridge counts the cycles that brought no
  new command (Health.loop).

Options (ServiceContext.options): scenario, duration, can (CAN section override: CanConfig,
dict or YAML), peers (services whose liveliness the plant sees before tick 0 in
multi-process mode; default ["bridge"] when the bridge runs in another process), support_s
(hold the base with the bring-up support for the first S sim seconds; default: the scenario's
support release time, 0 without one).
"""

from __future__ import annotations

import logging
import time

import mujoco
import numpy as np

from wblc_hil.bridge.buses import BusWatcher, close_buses, open_buses, settle
from wblc_hil.bridge.config import can_tag, service_can_config
from wblc_hil.bridge.service import PeerWatch
from wblc_hil.firmware_sim.board import BoardRack
from wblc_hil.firmware_sim.plant import ForceWindow, Plant, ball_impulse, quat_xyzw_to_matrix
from wblc_hil.firmware_sim.sensors import SensorFrame, SensorSuite
from wblc_hil.services import msgs
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.service import Service, ServiceContext
from wblc_hil.services.runtime.stages import CAN, timed

log = logging.getLogger("wblc.plant")

# Scenario impulses are a mass hitting the body and staying with it (restitution 0): the body
# receives mass * speed along `direction` (firmware_sim.plant.ball_impulse).
IMPULSE_RESTITUTION = 0.0
SETTLE_S = 5e-4  # multi-process: the rest of a tick's command burst is this close behind


def ground_truth_msg(g, m: msgs.GroundTruth | None = None) -> msgs.GroundTruth:
    """firmware_sim.plant.GroundTruth -> message (angular velocity to the world frame), written
    into `m` if given (one message reused tick after tick, as fill_sensor_frame)."""
    m = msgs.GroundTruth() if m is None else m
    w = quat_xyzw_to_matrix(g.base_quat) @ g.base_ang_vel
    for v, xyz in (
        (m.base_position, g.base_pos),
        (m.base_linear_velocity, g.base_lin_vel),
        (m.base_angular_velocity, w),
        (m.com_position, g.com),
        (m.com_velocity, g.com_vel),
    ):
        v.x, v.y, v.z = xyz.tolist()
    o = m.base_orientation
    o.x, o.y, o.z, o.w = g.base_quat.tolist()
    _fill_vec3s(m.foot_positions, g.contact_points.tolist())
    _fill_vec3s(m.contact_forces, g.contact_forces.tolist())
    if g.sole_cop is not None:
        _fill_vec3s(m.sole_cop, g.sole_cop.tolist())
    m.q[:] = g.q_joint.tolist()
    m.qd[:] = g.qd_joint.tolist()
    return m


def fill_ground_truth(m: msgs.GroundTruth, p: Plant) -> msgs.GroundTruth:
    """ground_truth_msg(p.ground_truth(), m), read from the plant's state at once (no
    GroundTruth of arrays per tick): the same reads and the same arithmetic, so the same bits
    (tests/firmware_sim checks the two agree)."""
    d, r, v, b = p.data, p._root_q, p._root_v, p.base_body
    mujoco.mj_subtreeVel(p.model, d)
    qpos, qvel = d.qpos, d.qvel
    root = qpos[r : r + 7].tolist()  # position, then the quaternion w first
    quat = [root[4], root[5], root[6], root[3]]
    w = quat_xyzw_to_matrix(np.array(quat)).dot(qvel[v + 3 : v + 6].copy())  # @'s gemv
    pos = m.base_position
    pos.x, pos.y, pos.z = root[:3]
    for vec, xyz in (
        (m.base_linear_velocity, qvel[v : v + 3]),
        (m.base_angular_velocity, w),
        (m.com_position, d.subtree_com[b]),
        (m.com_velocity, d.subtree_linvel[b]),
    ):
        vec.x, vec.y, vec.z = xyz.tolist()
    o = m.base_orientation
    o.x, o.y, o.z, o.w = quat
    _fill_vec3s(m.foot_positions, d.site_xpos[p._contact_sites].tolist())
    _fill_vec3s(m.contact_forces, p.foot_contact_forces().tolist())
    if p.sole_sites is not None:
        _fill_vec3s(m.sole_cop, p.sole_centres_of_pressure().tolist())
    m.q[:] = qpos.take(p._qj).tolist()
    m.qd[:] = qvel.take(p._vj).tolist()
    return m


def _fill_vec3s(field, rows: list[list[float]]) -> None:
    """A repeated Vec3 field set to `rows`, its elements reused when the count is the same."""
    if len(field) != len(rows):
        del field[:]
        for _ in rows:
            field.add()
    for vec, xyz in zip(field, rows, strict=True):
        vec.x, vec.y, vec.z = xyz


def fill_sensor_frame(
    m: msgs.SensorFrame, f: SensorFrame, tick: int, frame: int, capture_ns: int, done: bool
) -> msgs.SensorFrame:
    """Write one sample into `m` (reused tick after tick: no allocation): IMU, MoCap (the
    latest frame, number `frame` taken at `capture_ns`; re-sent every tick) and the contact
    switches. An occluded LED is flagged with a zero position (a message carries no NaN)."""
    m.tick, m.done = tick, done
    g, a = m.imu.gyro, m.imu.accel
    g.x, g.y, g.z = f.imu.gyro.tolist()
    a.x, a.y, a.z = f.imu.accel.tolist()
    mo = m.mocap
    leds = mo.leds
    # MoCap runs slower than the ticks: a message that holds this frame already keeps its LEDs
    if f.mocap.new or mo.frame != frame or len(leds) != len(f.mocap.occluded):
        mo.frame = frame
        pos, occ = f.mocap.positions.tolist(), f.mocap.occluded.tolist()
        if len(leds) != len(pos):
            del leds[:]
            for _ in pos:
                leds.add()
        for led, p, o in zip(leds, pos, occ, strict=True):
            lp = led.position
            if o:
                lp.x = lp.y = lp.z = 0.0
            else:
                lp.x, lp.y, lp.z = p
            led.occluded = bool(o)
    mo.capture_stamp_ns = capture_ns
    m.contacts.closed[:] = np.asarray(f.contacts, dtype=bool).tolist()
    return m


class PlantService(Service):
    name = "plant"

    def __init__(self, ctx: ServiceContext):
        super().__init__(ctx)
        opts = ctx.options
        self.scenario = ctx.scenario  # the robot config carries its overrides (terrain, ...)
        robot = self.robot = ctx.robot
        duration = opts.get("duration")
        if duration is None and self.scenario is not None:
            duration = self.scenario.duration_s
        self.period_ns = round(msgs.NS_PER_S / robot.wbc.rate_hz)
        self.n_ticks = None if duration is None else round(duration * robot.wbc.rate_hz)
        self.lockstep = ctx.mode == "lockstep"
        self.wait_s = ctx.deployment.runtime.lockstep_wait_s
        self.truth_every = 1  # ticks between GroundTruth messages
        if self.lockstep:
            self.idle_timeout_s = self.wait_s
        else:
            self.period_s = 1.0 / robot.wbc.rate_hz
            rate = ctx.deployment.runtime.realtime_truth_rate_hz
            self.truth_every = max(1, round(robot.wbc.rate_hz / rate))
        default_peers = [] if "bridge" in ctx.colocated else ["bridge"]
        self.peers = [] if ctx.single_process else list(opts.get("peers") or default_peers)
        if opts.get("support_s") is not None:
            self.support_s = float(opts["support_s"])
        else:
            self.support_s = self.scenario.support_release_time(robot) if self.scenario else 0.0
        self.k = -1  # last tick published (-1: not started)
        self._mocap_frame, self._mocap_ns = 0, 0  # latest MoCap frame: number, capture stamp
        self.deadline = 0.0
        self.miss_streak = 0
        self.buses: dict = {}
        self.watcher: BusWatcher | None = None
        self.jitter_s: list[float] = []  # real time: |step start - deadline|
        self._frame = msgs.SensorFrame(period_ns=self.period_ns)
        self._truth = msgs.GroundTruth()
        self._board_state: list[tuple[int, bool, bool]] = []
        self._recorder_seen = False
        self._recorder_lost: float | None = None  # wall time the recorder's token went

    def setup(self) -> None:
        r = self.robot
        self.plant = Plant(r)
        self.sensors = SensorSuite(self.plant, r.sensors, r.seed, 1.0 / r.wbc.rate_hz)
        can = service_can_config(
            r, self.ctx.options.get("can"), self.in_process_with("bridge"), can_tag(self),
            self.ctx.deployment.can_udp_base_port,
        )  # fmt: skip
        self.buses = open_buses(can)
        self.rack = BoardRack(r, can, self.plant, self.buses, defer=self.lockstep)
        self.substeps = r.substeps  # plant steps per tick (a computed property of the config)
        self.watcher = BusWatcher(self.buses.values(), self._wake.set)
        self.sensor_pub = self.publisher(K.SENSORS)
        self.truth_pub = self.publisher(K.GROUND_TRUTH)
        self.dist_pub = self.publisher(K.DISTURBANCE)
        self.peer_watch = PeerWatch(self, self.peers) if self.peers else None
        self._board_state = [(0, b.motor_mode, False) for b in self.rack.boards]
        if not self.ctx.single_process:
            self.bus.watch_liveliness(self._on_live)
        if self.scenario is not None:  # a body the robot lacks is refused here, not at its tick
            self.scenario.check_bodies(r)
        self._pending = sorted(
            self.scenario.disturbances if self.scenario else [], key=lambda d: d.t
        )
        self._n_dist = 0
        self.plant.set_support(self.support_s > 0)

    # --- loop ----------------------------------------------------------------------------
    def step(self) -> bool:
        timed(CAN, self.rack.poll)  # the boards are powered before `go`: mode frames answered
        self.watcher.rearm()
        if not self.go:
            return False
        if self.k < 0:
            if self.peer_watch is not None and not self.peer_watch.ready():
                return False
            self._publish()
            return True
        rack = self.rack
        if not self.lockstep:
            self.jitter_s.append(self.lateness_s)
            self._advance()
            return True
        if rack.any_commanded() and not rack.all_commanded() and not self.in_process_with("bridge"):
            timed(CAN, settle, self.buses.values(), rack.poll, rack.all_commanded, SETTLE_S)
        if self._waiting_for_recorder():
            self.deadline = time.monotonic() + self.wait_s  # the bounded wait starts after it
            return False
        if rack.all_commanded():
            self._commanded()
            self._advance()
            return True
        if not self.ctx.single_process and time.monotonic() >= self.deadline:
            self._missed()
            self._advance()
            return True
        return False

    def _missed(self) -> None:
        """A lockstep tick without a command. After runtime.dead_peer_misses in a row the
        controller is gone, not slow: wait only runtime.dead_peer_wait_s per tick from then on,
        so the boards' watchdog acts in sim time within seconds of wall time (the full bounded
        wait would take hours over a long run); one commanded tick restores the full wait."""
        self.misses += 1
        self.miss_streak += 1
        rt = self.ctx.deployment.runtime
        if self.miss_streak == rt.dead_peer_misses:
            log.warning(
                "plant: %d ticks in a row without a command at t=%.4f s: controller presumed "
                "dead, waiting %.0f ms per tick", self.miss_streak, self.plant.time,
                1e3 * rt.dead_peer_wait_s,
            )  # fmt: skip
            self.idle_timeout_s = rt.dead_peer_wait_s

    def _commanded(self) -> None:
        if self.miss_streak >= self.ctx.deployment.runtime.dead_peer_misses:
            log.info("plant: commands again at t=%.4f s", self.plant.time)
            self.idle_timeout_s = self.wait_s
        self.miss_streak = 0

    def on_input(self) -> None:
        """Real time, between steps: the boards answer at once, as firmware does."""
        timed(CAN, self.rack.poll)
        self.watcher.rearm()

    def on_idle(self) -> None:
        """The bounded wait expired (in one process: the system is quiescent): a miss."""
        if self.go and self.k >= 0 and self.lockstep and not self.done:
            if self._waiting_for_recorder():
                return
            self._missed()
            self._advance()
        elif self.go and self.k < 0:
            log.warning("plant: still waiting for peers %s", self.peers)

    def _on_live(self, name: str, up: bool) -> None:
        if name == "recorder":
            if up:
                self._recorder_seen = True
                if self._recorder_lost is not None:
                    self.event("WARNING", f"the recorder is back at t={self.plant.time:.4f} s "
                               f"after {time.monotonic() - self._recorder_lost:.2f} s")  # fmt: skip
                self._recorder_lost = None
            elif self._recorder_seen and self._recorder_lost is None:
                self._recorder_lost = time.monotonic()
            self._wake.set()

    def _waiting_for_recorder(self) -> bool:
        """Lockstep: a recorder that died is being started again (by `up`): robot time waits
        for it, so the log loses only the chunk that was open (runtime.startup_timeout_s at
        most; real time never waits)."""
        lost = self._recorder_lost
        if not self.lockstep or lost is None or self.ctx.single_process:
            return False
        if time.monotonic() - lost < self.ctx.deployment.runtime.startup_timeout_s:
            return True
        self.event("ERROR", "the recorder did not come back: stepping on without it")
        self._recorder_seen, self._recorder_lost = False, None
        return False

    def _advance(self) -> None:
        """Step the plant (boards at every substep) from t_k to t_{k+1}; answer; publish."""
        self.rack.step(self.substeps)
        self._board_events()
        timed(CAN, self.rack.flush_replies)
        self.rack.new_tick()
        if self.support_s and self.plant.time >= self.support_s - 1e-9:
            self.plant.set_support(False)
            self.support_s = 0.0
        self._publish()

    def _board_events(self) -> None:
        """What the boards' firmware would tell a console: a watchdog trip (with its sim time),
        leaving or entering motor mode, the onset of torque saturation. Events on log/plant."""
        boards = self.rack.boards
        states = [(b.counters.trips, b.motor_mode, b.saturated) for b in boards]
        if states == self._board_state:  # (every tick but a few)
            return
        changed = zip(boards, states, self._board_state, self.robot.joint_names, strict=True)
        self._board_state = states
        for b, state, before, joint in changed:
            if state == before:
                continue
            if state[0] > before[0]:
                self.event("ERROR", f"{joint}: watchdog tripped at t={b.t_trip:.4f} s (no valid "
                           f"command for {b.fw.watchdog_s * 1e3:.0f} ms): "
                           f"{b.fw.watchdog_mode}", what=f"trip {joint}")  # fmt: skip
            if state[1] != before[1]:
                what, level = ("entered", "INFO") if state[1] else ("left", "WARNING")
                self.event(level, f"{joint}: {what} motor mode at t={self.plant.time:.4f} s",
                           what=f"mode {joint}")  # fmt: skip
            if state[2] and not before[2]:
                self.event("WARNING", f"{joint}: torque saturated at t={self.plant.time:.4f} s "
                           f"({b.tau:+.1f} N m)", what=f"saturation {joint}")  # fmt: skip

    def _publish(self) -> None:
        self.k += 1
        stamp = self.k * self.period_ns
        self.bus.clock.observe(stamp)
        self._disturb(stamp)
        f = self.sensors.sample(encoders=False)  # the boards report the encoders, over CAN
        if f.mocap.new:
            self._mocap_frame, self._mocap_ns = self._mocap_frame + 1, stamp
        done = self.n_ticks is not None and self.k >= self.n_ticks
        frame = fill_sensor_frame(self._frame, f, self.k, self._mocap_frame, self._mocap_ns, done)
        if done or self.k % self.truth_every == 0:
            self.truth_pub.publish(fill_ground_truth(self._truth, self.plant), stamp)
        self.sensor_pub.publish(frame, stamp)
        self.deadline = time.monotonic() + (self.idle_timeout_s or self.wait_s)
        if done:
            trips = [b.counters.trips for b in self.rack.boards]
            log.info("plant: %d ticks, %d misses, watchdog trips %s", self.k, self.misses, trips)
            self.finish()

    def _disturb(self, stamp_ns: int) -> None:
        """Scenario disturbances due at this tick: applied, then announced with the linear
        impulse the plant measured it delivered (firmware_sim.plant.delivered_impulse). An
        impulse is over at once (`closed`); a force window is announced when it opens and
        again, same id, `closed` with its total, at the first tick after it has closed."""
        # force windows still open: (window, its announcement), re-sent closed when it closes
        windows = self.__dict__.setdefault("_open_windows", [])
        still = []
        for w, m in windows:
            if w.closed(self.plant.time):
                if np.isfinite(w.delivered).all():  # else not measurable: left unset
                    msgs.set_vec3(m.delivered_impulse, w.delivered)
                m.closed = True
                self.dist_pub.publish(m, stamp_ns)
            else:
                still.append((w, m))
        windows[:] = still
        while self._pending and msgs.to_ns(self._pending[0].t) <= stamp_ns:
            d = self._pending.pop(0)
            self._n_dist += 1
            m = msgs.Disturbance(
                id=self._n_dist, body=d.body, point=msgs.vec3(d.point), start_ns=msgs.to_ns(d.t)
            )
            if d.kind == "impulse":
                u = np.asarray(d.direction, float) / np.linalg.norm(d.direction)
                imp = ball_impulse(d.mass, d.speed, u, IMPULSE_RESTITUTION)
                got = self.plant.apply_impulse(d.body, imp, np.asarray(d.point, float))
                m.kind = msgs.DisturbanceKind.DISTURBANCE_IMPULSE
                m.mass = d.mass
                msgs.set_vec3(m.velocity, d.speed * u)
                msgs.set_vec3(m.delivered_impulse, got)
                m.closed = True
            else:
                w = ForceWindow(d.body, np.asarray(d.force, float), d.t, d.duration_s)
                w.point = np.asarray(d.point, float)
                self.plant.add_force(w)
                m.kind = msgs.DisturbanceKind.DISTURBANCE_FORCE_WINDOW
                msgs.set_vec3(m.force, d.force)
                m.duration_ns = msgs.to_ns(d.duration_s)
                windows.append((w, m))
            self.dist_pub.publish(m, stamp_ns)

    def health(self) -> msgs.Health:
        """The plant's own loop: ticks stepped, lockstep misses, real-time overruns and step
        jitter (the command side of the loop is the bridge's Health.loop)."""
        h = super().health()
        lp = h.loop
        lp.ticks, lp.misses, lp.overruns = max(self.k, 0), self.misses, self.overruns
        if self.period_s:
            lp.period_us = self.period_s * 1e6
            if self.jitter_s:
                lp.jitter_p99_us = float(np.percentile(np.abs(self.jitter_s), 99) * 1e6)
        return h

    def teardown(self) -> None:
        if self.watcher is not None:
            self.watcher.close()
        close_buses(self.buses)
