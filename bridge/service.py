"""The bridge service: Zenoh joint commands -> CAN frames, CAN replies -> Zenoh joint state.

A thin shell over bridge.gateway.Bridge (eq. 20 lives there, in `motor_setpoint`). Lockstep:
  - on `go`: ENTER on every board; their answers (state at t_0) -> JOINT_STATE(tick 0).
  - JOINT_COMMAND(tick k): checked (length, range, tick), sent as one frame per board, then
    the answers are collected (CAN frames are handled in step(), woken by the buses) and
    published as JOINT_STATE(tick k+1, stamp t_{k+1}). A board that has not answered when
    the bounded wait ends (deployment.runtime.lockstep_wait_s; real time: can.reply_timeout_s;
    in one process: when the system is quiescent) is stale: `fresh` false, `age_s` its age,
    its last fresh values (never re-reported as new).
  - TICK(j) from the plant with no command sent for tick j-1 (the controller is silent or
    dead; the plant stepped on after its bounded wait): JOINT_STATE(j) with every joint stale.
  - A JointCommand is rejected and counted in the bus's Rejects (Health) and never reaches a
    board when: a field has the wrong length ("length"), a field is out of its frame range
    ("range", the whole command), its tick is older than the joint state it answers or was
    already served ("stale_tick"). NaN/inf, wrong schema and stale stamps are rejected by
    the transport's Validator before.
  - on stop: EXIT on every board.
Real time: a command is sent as soon as it comes, and every plant tick (TICK) closes a CAN
  cycle: if no command went out for it, the latest one is sent again (for at most the boards'
  watchdog time, so a dead controller still lets the watchdog trip; before the first command, ENTER
  is sent again, which the boards answer and which keeps them limp), and the answers are published
  as the joint state of the plant's newest tick, so the estimator and the wblc get a state
  every tick and pipeline.
Options: can (CAN section override, see bridge.config.service_can_config), can_log (python-can
log file, .asc or .blf, of every frame sent and received), peers (services seen alive before
ENTER in multi-process mode; default none).

JointState fields: q = joint-side absolute encoder (SEA frame; a plain MIT board: the motor
position), qd = motor velocity, joint-referred (the paper's choice, section 6.3), motor_q,
motor_qd, tau = spring torque (SEA frame; plain MIT: the applied torque), fresh, age_s
(seconds since that board's last fresh answer; -1 never answered; values then 0), fault.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from wblc_hil.bridge.buses import BusWatcher, close_buses, open_buses, settle
from wblc_hil.bridge.config import service_can_config
from wblc_hil.bridge.gateway import Bridge, JointCommand, JointState
from wblc_hil.services import msgs
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.service import Service, ServiceContext

log = logging.getLogger("wblc.bridge")
_FIELDS = ("q_des", "qd_des", "kp", "kd", "tau_ff")
SETTLE_S = 5e-4  # multi-process: the rest of a tick's answers are this close behind


def joint_state_msg(s: JointState, tick: int, age_s: np.ndarray) -> msgs.JointState:
    """The message of one tick's state (NaN of never-answered joints sent as 0)."""
    q = np.where(np.isfinite(s.q_joint), s.q_joint, s.q_motor)
    tau = np.where(np.isfinite(s.tau_spring), s.tau_spring, s.tau_motor)

    def clean(a):
        return np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0).tolist()

    m = msgs.JointState(tick=tick)
    m.q.extend(clean(q))
    m.qd.extend(clean(s.qd_motor))
    m.motor_q.extend(clean(s.q_motor))
    m.motor_qd.extend(clean(s.qd_motor))
    m.tau.extend(clean(tau))
    m.fresh.extend(s.fresh.tolist())
    m.age_s.extend(np.asarray(age_s, dtype=float).tolist())
    m.fault.extend(int(f) for f in s.faults)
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
        self.deadline = 0.0
        self.fresh_tick = np.full(len(self.robot.joint_names), -1, dtype=np.int64)

    def setup(self) -> None:
        r, opts = self.robot, self.ctx.options
        tag = str(id(getattr(self.bus, "hub", self.bus)))
        self.can = service_can_config(r, opts.get("can"), self.ctx.single_process, tag)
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
        self.ticks_in = self.queue(K.TICK)
        self.state_pub = self.publisher(K.JOINT_STATE)
        self.peer_watch = PeerWatch(self, self.peers) if self.peers else None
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
            gw.start()
            self._await(0)
        gw.poll()
        if self.pending is not None and gw.waiting and not self.ctx.single_process:
            if gw.state.fresh.any():  # the rest of the answers are in flight
                settle(self.buses.values(), gw.poll, lambda: not gw.waiting, SETTLE_S)
        self.watcher.rearm()
        if self.pending is not None and not gw.waiting:
            worked |= self._publish(gw.finish_tick())
        for t in self.ticks_in.drain():
            self.plant_tick = max(self.plant_tick, int(t.tick))
        for m in self.commands.drain():
            worked |= self._on_command(m)
        if self.lockstep and self.pending is None and self.plant_tick > self.state_tick:
            # the plant stepped on without a command: every tick it stepped is all stale (each
            # one published, however late this process woke)
            for tick in range(self.state_tick + 1, self.plant_tick + 1):
                worked |= self._publish(gw.skip(), tick)
        elif not self.lockstep and self.pending is None and self.plant_tick > self.state_tick:
            worked |= self._cycle()
        elif (
            self.pending is not None
            and not self.ctx.single_process
            and time.monotonic() >= self.deadline
        ):
            worked |= self._publish(gw.finish_tick())
        return worked

    def on_idle(self) -> None:
        """The bounded wait for answers expired (in one process: the system is quiescent)."""
        if self.pending is not None:
            self._publish(self.gw.finish_tick())

    def _on_command(self, m: msgs.JointCommand) -> bool:
        n = len(self.gw.joints)
        tick = int(m.tick)
        bad = [f for f in _FIELDS if len(getattr(m, f)) != n]
        if bad:
            return self._reject("length", f"tick {tick}: {bad} must have {n} values")
        if tick <= self.served or (self.lockstep and tick < self.state_tick):
            return self._reject(
                "stale_tick", f"tick {tick}, joint state at {self.state_tick}, sent {self.served}"
            )
        if self.pending is not None:  # the previous tick's answers are late: it ends stale
            self._publish(self.gw.finish_tick())
        cmd = JointCommand(*(np.asarray(getattr(m, f), dtype=float) for f in _FIELDS))
        before = dict(self.gw.counters.rejected_command)
        sent = self.gw.send(cmd, atomic=True)
        if not sent.any():
            reasons = {
                k for k, v in self.gw.counters.rejected_command.items() if v != before.get(k, 0)
            }
            return self._reject(",".join(sorted(reasons)) or "bus", f"tick {tick}: not sent")
        self.served = tick
        self._last = (cmd, tick)
        self._await(tick + 1 if self.lockstep else self._rt_tick())
        return True

    def _rt_tick(self) -> int:
        """Real time: the tick a state answered now belongs to: the plant's newest (the boards
        answer with their latest readings), or the next one if that is already out."""
        return max(self.plant_tick, self.state_tick + 1)

    def _cycle(self) -> bool:
        """Real time, a plant tick with no command sent for it yet: the CAN cycle goes on (a
        joint state every tick, so the estimator and wblc can pipeline). The latest command is
        sent again while it is at most `resend_ticks` old; after that the boards get nothing and
        their watchdog guards them (a silent controller), and the state is all stale."""
        if self._last is None:  # no command yet: ENTER again (the boards answer mode frames)
            self.gw.start()
            self._await(self._rt_tick())
            return True
        if self.plant_tick - self._last[1] <= self.resend_ticks:
            if self.gw.send(self._last[0], atomic=True).any():
                self._await(self._rt_tick())
                return True
        return self._publish(self.gw.skip(), self._rt_tick())

    def _reject(self, reason: str, detail: str) -> bool:
        self.bus.rejects.add(self.command_key, reason, detail)
        return False

    def _await(self, tick: int) -> None:
        self.pending = tick
        self.deadline = time.monotonic() + self.wait_s

    def _publish(self, s: JointState, tick: int | None = None) -> bool:
        tick = self.pending if tick is None else tick
        self.pending = None
        self.state_tick = tick
        stamp = tick * self.period_ns
        self.bus.clock.observe(stamp)
        self.fresh_tick[s.fresh] = tick
        age = np.where(self.fresh_tick >= 0, (tick - self.fresh_tick) * self.dt, -1.0)
        self.state_pub.publish(joint_state_msg(s, tick, age), stamp)
        return True

    def health(self) -> msgs.Health:
        """Also the CAN side, under key "can": frames refused (by reason), frames the bus
        would not take (tx_dropped), answers out of step (late), answers kept but a tick old
        (after_window), SEA counter re-alignments (resync) and joint-ticks published without
        a fresh answer (stale)."""
        h = super().health()
        if self.gw is not None:
            c = self.gw.counters
            counts = {**c.rejected_frame, "tx_dropped": c.tx_dropped, "late": c.late}
            counts |= {"stale": c.stale, "after_window": c.after_window, "resync": c.resyncs}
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
