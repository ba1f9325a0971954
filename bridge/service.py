"""The bridge service: Zenoh joint commands -> CAN frames, CAN replies -> Zenoh joint state.

A thin shell over bridge.gateway.Bridge (eq. 20 lives there, in `motor_setpoint`). Its clock
is the robot's: the plant's SensorFrame of each tick (on a real robot, the sensor process's).
Lockstep:
  - on `go`: ENTER on every board; their answers (state at t_0) -> JOINT_STATE(tick 0).
  - JOINT_COMMAND(tick k): checked (length, range, tick), sent as one frame per board, then
    the answers are collected (CAN frames are handled in step(), woken by the buses) and
    published as JOINT_STATE(tick k+1, stamp t_{k+1}). A board that has not answered when
    the bounded wait ends (deployment.runtime.lockstep_wait_s; in one process: when the
    system is quiescent) is stale: `fresh` false, `age_s` its age, its last fresh values
    (never re-reported as new).
  - SensorFrame(j) with no command sent for tick j-1 (the controller is silent or dead; the
    plant stepped on after its bounded wait): JOINT_STATE(j) with every joint stale.
Real time (pipelined, one CAN cycle per tick, as a CAN master does):
  - a command is checked as it comes and held; at each plant tick (SensorFrame k) the newest
    held command goes out (so the command the boards apply from t_k was computed from the
    state of tick k-1) and the answers are published as JOINT_STATE(k), which the estimator
    and the wblc then work on. A cycle with no new command is a miss: the latest command is
    sent again (for at most the boards' watchdog time, so a dead controller still lets the
    watchdog trip; before the first command, ENTER is sent again, which the boards answer and
    which keeps them limp).
  - A command older than the one sent is refused as `stale_tick`; two commands within one
    cycle: the older is `superseded` (never sent).
Both: a JointCommand is rejected and counted in the bus's Rejects (Health) and never reaches a
  board when: a field has the wrong length ("length"), a field is out of its frame range
  ("range", the whole command), its tick is older than the joint state it answers or was
  already served ("stale_tick"). NaN/inf, wrong schema and stale stamps are rejected by the
  transport's Validator before. On stop: EXIT on every board.
Loop timing (`LoopMeter`, Health.loop): latency = wall time from publishing JOINT_STATE(k) to
  the moment every board has acknowledged the frame carrying the command computed from it.

Options: can (CAN section override, see bridge.config.service_can_config), can_log (python-can
log file of every frame sent and received, format by suffix), peers (services seen alive
before ENTER in multi-process mode; default none).

JointState fields: q = joint-side absolute encoder (SEA frame; a plain MIT board: the motor
position), qd = motor velocity, joint-referred (the paper's choice, section 6.3), motor_q,
motor_qd, tau = spring torque (SEA frame; plain MIT: the applied torque), fresh, age_s
(seconds since that board's last fresh answer; -1 never answered; values then 0), fault.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time

import numpy as np

from wblc_hil.bridge.buses import BusWatcher, close_buses, open_buses, settle
from wblc_hil.bridge.config import can_tag, service_can_config
from wblc_hil.bridge.gateway import Bridge, JointCommand, JointState
from wblc_hil.services import msgs
from wblc_hil.services.msgs import wblc_pb2
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.keys import Topic
from wblc_hil.services.runtime.service import Service, ServiceContext
from wblc_hil.services.runtime.stages import CAN, timed

log = logging.getLogger("wblc.bridge")
_FIELDS = ("q_des", "qd_des", "kp", "kd", "tau_ff")
SETTLE_S = 5e-4  # multi-process: the rest of a tick's answers are this close behind


@dataclasses.dataclass(frozen=True)
class HeaderOf(Topic):
    """A topic's stream read as its Header only (`Stamped`: field 1 of every message of ours):
    the type tag is still the topic's, so the Validator checks tag, header, sequence and robot
    time as ever; the rest of each sample is neither parsed nor checked (its reader does)."""

    tag: str = ""

    @property
    def type_name(self) -> str:
        return self.tag


# The bridge's clock is the SensorFrame's tick, which its stamp carries (k * period_ns): the
# IMU, MoCap and switches (~10 us a tick to parse and check) are the estimator's business.
SENSOR_TICKS = HeaderOf(K.SENSORS.path, wblc_pb2.Stamped, K.SENSORS.periodic, K.SENSORS.type_name)


def _finite(xs: list[float], fallback: list[float] | None = None) -> list[float]:
    """NaN/inf -> the fallback's value (if finite) or 0.0: a message carries no NaN."""
    isf = math.isfinite
    if isf(sum(xs)):  # every term finite (NaN or inf makes the sum so): the common case
        return xs
    if fallback is None:
        return [x if isf(x) else 0.0 for x in xs]
    return [x if isf(x) else (y if isf(y) else 0.0) for x, y in zip(xs, fallback, strict=True)]


def _list(a) -> list:
    return a if type(a) is list else a.tolist()


def joint_state_msg(
    s: JointState, tick: int, age_s: np.ndarray | list[float], m: msgs.JointState | None = None
) -> msgs.JointState:
    """The message of one tick's state (NaN of never-answered joints sent as 0), written into
    `m` if given (one message reused tick after tick: no allocation). The state's fields may
    be arrays or lists (Bridge.finish_tick(lists=True))."""
    m = msgs.JointState() if m is None else m
    q_m, qd_m = _list(s.q_motor), _list(s.qd_motor)
    m.tick = tick
    m.q[:] = _finite(_list(s.q_joint), q_m)
    m.qd[:] = m.motor_qd[:] = _finite(qd_m)
    m.motor_q[:] = _finite(q_m)
    m.tau[:] = _finite(_list(s.tau_spring), _list(s.tau_motor))
    m.fresh[:] = _list(s.fresh)
    m.age_s[:] = age_s if type(age_s) is list else np.asarray(age_s, dtype=float).tolist()
    m.fault[:] = _list(s.faults)
    return m


class LoopMeter:
    """Latency (JOINT_STATE of tick k out -> every board acknowledged the command computed from
    it) and CAN cycles without a new command, wall clock; `stats()` as a LoopStats message."""

    KEEP = 256  # publish times of this many recent ticks (a command older than that is lost)

    def __init__(self) -> None:
        self._sent: dict[int, float] = {}
        self.latency_s: list[float] = []
        self.cycles = 0
        self.misses = 0

    def state_out(self, k: int) -> None:
        self._sent[k] = time.monotonic()
        self._sent.pop(k - self.KEEP, None)

    def held(self, k: int) -> None:
        t0 = self._sent.get(k)
        if t0 is not None:
            self.latency_s.append(time.monotonic() - t0)

    def stats(self) -> msgs.LoopStats:
        m = msgs.Health().loop  # LoopStats, without naming the class outside services.msgs
        m.ticks, m.misses = self.cycles, self.misses
        m.commands = len(self.latency_s)
        if self.latency_s:
            a = np.asarray(self.latency_s) * 1e6
            m.latency_p50_us, m.latency_p99_us = np.percentile(a, (50, 99))
            m.latency_max_us = a.max()
        return m


class PeerWatch:
    """Multi-process start: have the peers' liveliness tokens reached this process? A token
    comes after its service's subscriptions on the same Zenoh link, so then nothing published
    to them is lost. Gives up (with a warning) startup_timeout_s after the first ask."""

    def __init__(self, svc: Service, names) -> None:
        self.names, self.svc = set(names), svc
        self._alive: set[str] = set()
        self._lock = threading.Lock()
        self._since: float | None = None
        svc.bus.watch_liveliness(self._on)

    def _on(self, name: str, alive: bool) -> None:
        with self._lock:
            (self._alive.add if alive else self._alive.discard)(name)
        self.svc._wake.set()

    def ready(self) -> bool:
        with self._lock:
            if self.names <= self._alive:
                return True
        now = time.monotonic()
        self._since = now if self._since is None else self._since
        if now - self._since < self.svc.ctx.deployment.runtime.startup_timeout_s:
            return False
        log.warning("%s: starting without seeing %s alive", self.svc.ctx.name, self.names)
        self.names = set()
        return True


class BridgeService(Service):
    name = "bridge"

    def __init__(self, ctx: ServiceContext):
        super().__init__(ctx)
        self.robot = ctx.robot
        self.period_s = None
        self.dt = 1.0 / self.robot.wbc.rate_hz
        self.period_ns = round(msgs.NS_PER_S / self.robot.wbc.rate_hz)
        self.lockstep = ctx.mode == "lockstep"
        self.peers = [] if ctx.single_process else list(ctx.options.get("peers") or [])
        self.gw: Bridge | None = None
        self.watcher: BusWatcher | None = None
        self.started = False
        self.state_tick = -1  # tick of the last JOINT_STATE published
        self.pending: int | None = None  # tick of the JOINT_STATE being collected
        self.served = -1  # tick of the last command sent
        self.plant_tick = -1
        self._last: tuple[JointCommand, int] | None = None  # latest command sent, its tick
        self._next: tuple[JointCommand, int] | None = None  # real time: held for the next cycle
        self._inflight = -1  # tick of the command the awaited answers acknowledge (-1: none)
        self.superseded = 0
        self.controller: tuple[tuple[str, int], int] | None = None  # (source, session), epoch
        self._alive: set[str] = set()  # liveliness tokens seen (controllers among them)
        self._ever_alive: set[str] = set()
        self._bound_tick = -1  # joint-state tick of the bound controller's last command
        self.bindings = 0
        self.deadline = 0.0
        self.fresh_tick = [-1] * len(self.robot.joint_names)  # tick of each's last answer
        self.meter = LoopMeter()
        self._state_msg = msgs.JointState()

    def setup(self) -> None:
        r, opts = self.robot, self.ctx.options
        self.can = service_can_config(
            r, opts.get("can"), self.in_process_with("plant"), can_tag(self),
            self.ctx.deployment.can_udp_base_port,
        )  # fmt: skip
        buses = open_buses(self.can)
        try:
            self.gw = Bridge(r, self.can, buses=buses, log_path=opts.get("can_log"))
        except Exception:
            close_buses(buses)
            raise
        self.buses = buses
        self.wait_s = (
            self.ctx.deployment.runtime.lockstep_wait_s
            if self.lockstep
            else self.can.reply_timeout_s
        )
        self.idle_timeout_s = self.wait_s
        self.watcher = BusWatcher(buses.values(), self._wake.set)
        # real time: re-send the latest command no longer than the boards' own watchdog would
        # hold it, so a dead controller trips them at most one watchdog period later
        self.resend_ticks = int(self.can.firmware.watchdog_s * self.robot.wbc.rate_hz)
        self.commands = self.queue(K.JOINT_COMMAND)
        self.ticks_in = self.queue(SENSOR_TICKS)
        self.state_pub = self.publisher(K.JOINT_STATE)
        self.peer_watch = PeerWatch(self, self.peers) if self.peers else None
        self.bus.watch_liveliness(self._on_live)
        self.command_key = self.ctx.keys.key(K.JOINT_COMMAND)

    # --- loop ----------------------------------------------------------------------------
    def step(self) -> bool:
        gw = self.gw
        worked = False
        if not self.go:
            return False
        if not self.started:
            if self.peer_watch is not None and not self.peer_watch.ready():
                return False
            self.started = True
            timed(CAN, gw.start)
            self._await(0)
        timed(CAN, gw.poll)
        if self.pending is not None and gw.waiting and not self.in_process_with("plant"):
            if gw.any_fresh:  # the rest of the answers are in flight
                timed(CAN, settle, self.buses.values(), gw.poll, lambda: not gw.waiting, SETTLE_S)
        self.watcher.rearm()
        if self.pending is not None and not gw.waiting:
            worked |= self._publish(gw.finish_tick(lists=True))
        for t in self.ticks_in.drain():  # stamp = tick * period_ns (the plant's ticks)
            self.plant_tick = max(self.plant_tick, t.header.stamp_ns // self.period_ns)
        for m in self.commands.drain():
            worked |= self._on_command(m) if self.lockstep else self._hold_command(m)
        if self.lockstep and self.pending is None and self.plant_tick > self.state_tick:
            # the plant stepped on without a command: every tick it stepped is all stale (each
            # one published, however late this process woke)
            for tick in range(self.state_tick + 1, self.plant_tick + 1):
                if tick > 0:
                    self.meter.misses += 1
                worked |= self._publish(gw.skip(lists=True), tick)
        elif not self.lockstep and self.pending is None and self.plant_tick > self.state_tick:
            worked |= self._cycle()
        elif (
            self.pending is not None
            and not self._answers_follow_the_plant()
            and time.monotonic() >= self.deadline
        ):
            worked |= self._publish(gw.finish_tick(lists=True))
        return worked

    def _answers_follow_the_plant(self) -> bool:
        """Lockstep with the boards in this process (virtual buses): their answers come when
        the plant steps, never lost on the way, so no wall-clock wait may end the tick first
        (the plant may itself wait, e.g. for a recorder that is being restarted)."""
        return self.lockstep and self.in_process_with("plant") and not self.ctx.single_process

    def on_idle(self) -> None:
        """The bounded wait for answers expired (in one process: the system is quiescent)."""
        if self.pending is not None and not self._answers_follow_the_plant():
            self._publish(self.gw.finish_tick(lists=True))

    def _checked(self, m: msgs.JointCommand) -> JointCommand | None:
        """The command as arrays if its lengths, tick and controller are acceptable, else None
        (counted)."""
        n = len(self.gw.joints)
        tick = int(m.tick)
        fields = (m.q_des, m.qd_des, m.kp, m.kd, m.tau_ff)  # each read once (a container each)
        if list(map(len, fields)) != [n] * len(fields):
            bad = [f for f, a in zip(_FIELDS, fields, strict=True) if len(a) != n]
            self._reject("length", f"tick {tick}: {bad} must have {n} values")
            return None
        if tick > self.state_tick:  # a command answers a joint state: none is out for it yet
            self._reject("future_tick", f"tick {tick}, joint state at {self.state_tick}")
            return None
        if not self._from_controller(m):
            return None
        newest = max(self.served, self._next[1] if self._next else -1)
        if tick <= newest or (self.lockstep and tick < self.state_tick):
            self._reject(
                "stale_tick", f"tick {tick}, joint state at {self.state_tick}, sent {self.served}"
            )
            return None
        q, qd, kp, kd, tau = fields  # as lists of floats (a slice: half list()'s cost)
        return JointCommand(q[:], qd[:], kp[:], kd[:], tau[:])

    def _on_live(self, name: str, up: bool) -> None:
        if up:
            self._alive.add(name)
            self._ever_alive.add(name)
        else:
            self._alive.discard(name)

    def _from_controller(self, m: msgs.JointCommand) -> bool:
        """Commands come from one controller session (source and session of the Header): the
        first one binds the bridge; another is `foreign`, unless it claims a higher epoch
        after the bound one has been silent runtime.failover_ticks, or once its liveliness
        token is gone (it died: a standby taking over). An older epoch never commands again."""
        h = m.header
        who, epoch = (h.source, h.session), int(m.epoch)
        b = self.controller
        if b is None:
            self._bind(who, epoch, "first command")
            return True
        if who == b[0] and epoch >= b[1]:
            self.controller = (who, epoch)
            self._bound_tick = self.state_tick
            return True
        silent = self.state_tick - self._bound_tick
        gone = b[0][0] in self._ever_alive and b[0][0] not in self._alive
        if epoch > b[1] and (gone or silent >= self.ctx.deployment.runtime.failover_ticks):
            why = "its liveliness token is gone" if gone else f"{silent} silent ticks"
            self._bind(who, epoch, f"takes over from {b[0][0]} (epoch {b[1]}): {why}")
            return True
        self._reject(
            "foreign",
            f"{h.source} (session {h.session}, epoch {epoch}, tick {m.tick}): bound to "
            f"{b[0][0]} (session {b[0][1]}, epoch {b[1]}), silent {silent} ticks",
        )
        return False

    def _bind(self, who: tuple[str, int], epoch: int, why: str) -> None:
        self.controller = (who, epoch)
        self.commands.reserve(who[1])  # nobody else's burst can evict its commands
        self._bound_tick = self.state_tick
        self.event("WARNING" if self.bindings else "INFO",
                   f"commands from {who[0]} (session {who[1]}, epoch {epoch}) at joint state "
                   f"tick {self.state_tick}: {why}", what=f"bind {who}")  # fmt: skip
        self.bindings += 1

    def _on_command(self, m: msgs.JointCommand) -> bool:
        """Lockstep: send at once; the answers come after the plant's step (tick k+1)."""
        cmd = self._checked(m)
        if cmd is None:
            return False
        if self.pending is not None:  # the previous tick's answers are late: it ends stale
            self._publish(self.gw.finish_tick(lists=True))
        return self._send(cmd, int(m.tick), int(m.tick) + 1)

    def _hold_command(self, m: msgs.JointCommand) -> bool:
        """Real time: keep the newest good command for the next CAN cycle."""
        cmd = self._checked(m)
        if cmd is None:
            return False
        if self._next is not None:
            self.superseded += 1
        self._next = (cmd, int(m.tick))
        return False

    def _send(self, cmd: JointCommand, tick: int, state_tick: int) -> bool:
        before = dict(self.gw.counters.rejected_command)
        sent = timed(CAN, self.gw.send, cmd, True)
        if not any(sent.tolist()):
            reasons = {
                k for k, v in self.gw.counters.rejected_command.items() if v != before.get(k, 0)
            }
            return self._reject(",".join(sorted(reasons)) or "bus", f"tick {tick}: not sent")
        self.served = tick
        self._last = (cmd, tick)
        self._inflight = tick
        self._await(state_tick)
        return True

    def _rt_tick(self) -> int:
        """Real time: the tick a state answered now belongs to: the plant's newest (the boards
        answer with their latest readings), or the next one if that is already out."""
        return max(self.plant_tick, self.state_tick + 1)

    def _cycle(self) -> bool:
        """Real time, one CAN cycle per plant tick: the newest held command goes out, and the
        answers become this tick's joint state (so the estimator and the wblc pipeline). With no
        new command (a miss) the latest is sent again while it is at most `resend_ticks` old;
        after that the boards get nothing and their watchdog guards them (a silent controller),
        and the state is all stale."""
        tick = self._rt_tick()
        if self._next is not None:
            (cmd, k), self._next = self._next, None
            if self._send(cmd, k, tick):
                return True
        if self._last is None:  # no command yet: ENTER again (the boards answer mode frames)
            timed(CAN, self.gw.start)
            self._inflight = -1
            self._await(tick)
            return True
        self.meter.misses += 1
        if self.plant_tick - self._last[1] <= self.resend_ticks:
            if timed(CAN, self.gw.send, self._last[0], True).any():
                self._inflight = -1
                self._await(tick)
                return True
        return self._publish(self.gw.skip(lists=True), tick)

    def _reject(self, reason: str, detail: str) -> bool:
        self.bus.rejects.add(self.command_key, reason, detail)
        return False

    def _await(self, tick: int) -> None:
        self.pending = tick
        self.deadline = time.monotonic() + self.wait_s

    def _publish(self, s: JointState, tick: int | None = None) -> bool:
        fresh = _list(s.fresh)
        if self._inflight >= 0 and all(fresh):  # every board acknowledged that command
            self.meter.held(self._inflight)
        self._inflight = -1
        tick = self.pending if tick is None else tick
        self.pending = None
        self.state_tick = tick
        stamp = tick * self.period_ns
        self.bus.clock.observe(stamp)
        ft, dt = self.fresh_tick, self.dt
        for i, f in enumerate(fresh):
            if f:
                ft[i] = tick
        age = [(tick - t) * dt if t >= 0 else -1.0 for t in ft]  # float(tick - t) * dt
        m = joint_state_msg(s, tick, age, self._state_msg)
        if self.controller is not None:
            m.controller, m.epoch = self.controller[0][0], self.controller[1]
            m.controller_silent_ticks = max(tick - self._bound_tick - 1, 0)
        self.state_pub.publish(m, stamp)
        self.meter.cycles += 1
        self.meter.state_out(tick)
        return True

    def health(self) -> msgs.Health:
        """Also the CAN side, under key "can": frames refused (by reason), frames the bus
        would not take (tx_dropped), answers out of step (late), answers kept but a tick old
        (after_window), SEA counter re-alignments (resync) and joint-ticks published without
        a fresh answer (stale)."""
        h = super().health()
        h.loop.CopyFrom(self.meter.stats())
        if self.superseded:
            h.rejects.add(key=self.command_key, reason="superseded", count=self.superseded)
        if self.gw is not None:
            c = self.gw.counters
            counts = {**c.rejected_frame, "tx_dropped": c.tx_dropped, "late": c.late}
            counts |= {"stale": c.stale, "after_window": c.after_window, "resync": c.resyncs}
            counts["foreign"] = c.rejected_frame.get("foreign", 0) + c.foreign
            counts["mode_lost"] = c.mode_lost
            for reason, n in sorted(counts.items()):
                if n:
                    h.rejects.add(key="can", reason=reason, count=n)
        return h

    def teardown(self) -> None:
        if self.gw is not None:
            if self.started:
                self.gw.stop()
            self.gw.close()
        if self.watcher is not None:
            self.watcher.close()
        close_buses(getattr(self, "buses", {}))
