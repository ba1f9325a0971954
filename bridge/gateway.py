"""The bridge's core: joint commands -> MIT frames, replies -> joint state with freshness.

No middleware here (the Zenoh shell wraps this class). Per control tick:
`send(JointCommand)` encodes and sends one frame per board without blocking, then
`collect()` drains replies until every board answered or a timeout passed. A joint whose reply
is missing or late is marked stale for that tick (`fresh[j]` False, `age[j]` counts the ticks
since its last fresh reply); its old value is never reported as new.

Freshness uses the SEA frame's counter (frames the board answered, mod 256): the reply and
the SEA frame that follow a command are accepted only if the counter equals the number of
frames this bridge sent to that board, so a late answer to an earlier tick is recognised and
dropped. After a lost frame the board's counter stays behind: a tick that ends with only a
mismatched answer adopts the board's counter (that tick stale, the next one fresh). A plain
MIT board (no sea_id) has no counter: its first reply after a send is taken.

Spring-deflection compensation, eq. (20), is applied here and only here (`motor_setpoint`):
the joint command carries the joint-side q_j^d from KinWBC, the wire carries the motor
position the board's PD tracks (eq. 19), and the board stays a plain MIT board.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from wblc_hil.bridge.buses import close_buses, drain_buses, open_buses, send_frames, wait_readable
from wblc_hil.bridge.busload import check_bus_load
from wblc_hil.bridge.framelog import FrameLog
from wblc_hil.bridge.protocol import FrameError, Mode, Status, codec, mode_frame
from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.can import CanConfig

# Joint-state fault bits the bridge adds to the boards' own (bridge.protocol.Fault, the low
# byte): they are about the CAN link, not in any frame.
NO_ANSWER = 0x100  # the board did not answer this tick (its other bits are its last ones)
MODE_LOST = 0x200  # the board left motor mode without an EXIT from this bridge (latched
# until it confirms motor mode after the next ENTER)
_MOTOR_MODE = int(Status.MOTOR_MODE)
_FLOAT = {float}


def motor_setpoint(q_joint_des: np.ndarray, tau_ff: np.ndarray, k_s: np.ndarray) -> np.ndarray:
    """Eq. (20): q_m^d = q_j^d + tau^cmd / k_s, the motor position that deflects the spring
    by the feedforward torque so that the link reaches q_j^d."""
    return q_joint_des + tau_ff / k_s


@dataclass
class JointCommand:
    """One tick's command, arrays in the robot's joint order (joint side, as KinWBC/DynWBC);
    lists of floats will do (what the bridge service gives, read off the message)."""

    q_des: np.ndarray
    qd_des: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau_ff: np.ndarray


def _floats(a, name: str, n: int) -> list[float]:
    """One field of a command as n floats (ValueError naming it for another shape)."""
    if type(a) is list and len(a) == n and set(map(type, a)) == _FLOAT:
        return a
    a = np.asarray(a, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"JointCommand.{name} must have shape ({n},), got {a.shape}")
    return a.tolist()


@dataclass
class JointState:
    """What the boards reported this tick. Values of stale joints are their last fresh ones."""

    tick: int
    fresh: np.ndarray  # bool: answered this tick
    age: np.ndarray  # ticks since the last fresh reply (0 = fresh; -1 = never)
    q_motor: np.ndarray  # motor position, joint-referred (MIT reply)
    qd_motor: np.ndarray  # motor velocity, joint-referred (MIT reply)
    tau_motor: np.ndarray  # torque the board applied (MIT reply)
    q_joint: np.ndarray  # joint-side absolute encoder (SEA frame; NaN without one)
    tau_spring: np.ndarray  # k_s (q_m - q_j) (SEA frame; NaN without one)
    faults: np.ndarray  # fault bits (bridge.protocol.Fault)
    status: np.ndarray  # status bits (bridge.protocol.Status)


@dataclass
class BridgeCounters:
    ticks: int = 0
    sent: int = 0
    received: int = 0
    accepted: int = 0  # fresh joint answers
    late: int = 0  # answers that belonged to an earlier frame
    stale: int = 0  # joint-ticks without a fresh answer
    tx_dropped: int = 0  # bus refused a frame (queue full, bus error)
    after_window: int = 0  # answers in order but after their tick closed: kept, aged a tick
    resyncs: int = 0  # SEA counter re-aligned to a board (a lost command frame)
    foreign: int = 0  # frames this bridge did not ask for: another master's commands, frames
    # from ids no board has, answers to frames someone else sent (counter ahead of ours)
    mode_lost: int = 0  # a board left motor mode without an EXIT from this bridge
    rejected_command: dict[str, int] = field(default_factory=dict)  # from the command API
    rejected_frame: dict[str, int] = field(default_factory=dict)  # from the bus

    @staticmethod
    def _bump(d: dict[str, int], reason: str) -> None:
        d[reason] = d.get(reason, 0) + 1


class Bridge:
    """Owns the CAN buses of a deployment on the control side.

    `log_path`: every frame sent and received goes to this CAN log, with its direction and
    bus, in the format of its suffix (.log candump, .asc, .blf; bridge.framelog)."""

    def __init__(
        self,
        robot: RobotConfig,
        can_cfg: CanConfig,
        buses: dict[str, can.BusABC] | None = None,
        log_path: str | Path | None = None,
        rate_hz: float | None = None,
    ):
        self.robot, self.can = robot, can_cfg
        self.loads = check_bus_load(can_cfg, robot.wbc.rate_hz if rate_hz is None else rate_hz)
        self.joints = list(robot.joint_names)
        n = len(self.joints)
        self.boards = [can_cfg.board_of(j) for j in self.joints]
        self.ranges = [can_cfg.profiles[b.profile] for b in self.boards]
        self.codecs = [codec(r) for r in self.ranges]
        self.k_s = np.array([robot.actuator_of(j).spring_stiffness for j in self.joints])
        self._k_s = self.k_s.tolist()  # per-joint floats: eq. (20) on plain floats per tick
        self._master = can_cfg.master_id
        self._reply_len = [b.reply_len for b in self.boards]
        # the log first: a bad path fails before any bus is opened
        self._logger = (
            FrameLog(log_path, [b.name for b in can_cfg.buses]) if log_path is not None else None
        )
        self._owns_buses = buses is None
        try:
            self.buses = open_buses(can_cfg) if buses is None else buses
        except Exception:
            if self._logger is not None:
                self._logger.close()
            raise
        self._reply_of = {(b.bus, b.can_id): i for i, b in enumerate(self.boards)}
        self._sea_of = {(b.bus, b.sea_id): i for i, b in enumerate(self.boards) if b.sea_id}
        self._cmd_ids = {(b.bus, b.can_id) for b in self.boards}
        self.counters = BridgeCounters()
        # per-board bookkeeping as plain lists: read and written per frame
        self._n_sent = [0] * n  # frames sent per board (counter check)
        self._awaiting = [False] * n
        self._pending: list = [None] * n  # reply (Codec.decode_reply) waiting for its SEA frame
        self._offset = [0] * n  # board counter - frames sent (lost frames)
        self._seen: list[int | None] = [None] * n  # a mismatched counter seen this tick
        self._closed = False  # the current tick's state was handed out (finish/collect)
        self._armed = [False] * n  # the board confirmed motor mode after our ENTER
        self._lost = [False] * n  # it left motor mode since (MODE_LOST reported)
        self._entering = [False] * n  # we sent ENTER, no confirmation yet
        nan = [math.nan] * n
        self._live = JointState(  # as lists, written per frame; `state` gives it as arrays
            tick=0, fresh=[False] * n, age=[-1] * n, q_motor=nan, qd_motor=nan[:],
            tau_motor=nan[:], q_joint=nan[:], tau_spring=nan[:], faults=[0] * n, status=[0] * n,
        )  # fmt: skip

    @property
    def state(self) -> JointState:
        """The current tick's state so far (a copy, as arrays)."""
        return self._snapshot(self._live.faults)

    def _snapshot(self, faults: list[int], lists: bool = False) -> JointState:
        s = self._live
        if lists:  # copies of the live lists (they are written in place per frame)
            return JointState(
                s.tick, s.fresh[:], s.age[:], s.q_motor[:], s.qd_motor[:], s.tau_motor[:],
                s.q_joint[:], s.tau_spring[:], faults, s.status[:],
            )  # fmt: skip
        # one array per dtype, its rows the fields (three array builds a tick, not ten)
        x = np.array([s.q_motor, s.qd_motor, s.tau_motor, s.q_joint, s.tau_spring], dtype=float)
        k = np.array([s.age, faults, s.status], dtype=np.int64)
        return JointState(
            s.tick, np.array(s.fresh, dtype=bool), k[0], x[0], x[1], x[2], x[3], x[4], k[1], k[2]
        )

    # --- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Enter motor mode on every board (collect() then gathers their answers)."""
        self._new_tick()
        for i in range(len(self.joints)):
            if self._send(i, mode_frame(Mode.ENTER)):
                self._entering[i] = True

    def stop(self) -> None:
        """Leave motor mode on every board."""
        self._new_tick()
        n = len(self.joints)
        self._armed, self._entering = [False] * n, [False] * n  # leaving motor mode is asked now
        for i in range(len(self.joints)):
            self._send(i, mode_frame(Mode.EXIT))

    def close(self) -> None:
        if self._logger is not None:
            self._logger.close()
            self._logger = None
        if self._owns_buses:
            close_buses(self.buses)

    def __enter__(self) -> Bridge:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- one tick ----------------------------------------------------------------------------
    def send(self, cmd: JointCommand, atomic: bool = False) -> np.ndarray:
        """Encode and send one command per joint; return which joints were sent. A joint with
        a NaN or out-of-range field is rejected, counted and not sent (the board holds its
        last command and its watchdog guards a joint that stays silent). `atomic`: one bad
        joint rejects the whole command (nothing is sent; counted once, by its reason)."""
        n = len(self.joints)
        q_des, qd_des = _floats(cmd.q_des, "q_des", n), _floats(cmd.qd_des, "qd_des", n)
        kp, kd = _floats(cmd.kp, "kp", n), _floats(cmd.kd, "kd", n)
        tau_ff = _floats(cmd.tau_ff, "tau_ff", n)
        frames: list[bytes | None] = [None] * n
        for i, (c, k_s) in enumerate(zip(self.codecs, self._k_s, strict=True)):
            t = tau_ff[i]
            try:  # q_m^d of eq. (20) as motor_setpoint computes it (float ops are IEEE alike)
                frames[i] = c.encode_command(q_des[i] + t / k_s, qd_des[i], kp[i], kd[i], t)
            except FrameError as e:
                self.counters._bump(self.counters.rejected_command, e.reason)
                if atomic:
                    return np.zeros(n, dtype=bool)
        # answers that came after the last window closed belong to that tick: take them now,
        # so the new tick reports them as one tick old, never as this tick's answers
        self.poll()
        self._new_tick()
        sent = [False] * n
        if self._logger is not None:  # frame by frame: the log takes each Message sent
            for i, data in enumerate(frames):
                if data is not None:
                    sent[i] = self._send(i, data)
            return np.array(sent)
        buses, boards = self.buses, self.boards
        for i, data in enumerate(frames):
            if data is None:
                continue
            b = boards[i]
            if send_frames(buses[b.bus], ((b.can_id, data),), b.bus):
                self.counters.tx_dropped += 1  # refused
            else:
                sent[i] = True
                self._sent(i)
        return np.array(sent)

    def skip(self, lists: bool = False) -> JointState:
        """A tick without a command: nothing sent, every joint stale (ages one tick)."""
        self._new_tick()
        return self._finish_tick(lists)

    def collect(self, timeout_s: float | None = None) -> JointState:
        """Drain replies until every awaited board answered or `timeout_s` (wall clock,
        default can.reply_timeout_s) passed; never blocks longer."""
        timeout_s = self.can.reply_timeout_s if timeout_s is None else timeout_s
        deadline = time.perf_counter() + timeout_s
        while True:
            self.poll()
            remaining = deadline - time.perf_counter()
            if not any(self._awaiting) or remaining <= 0:
                break
            wait_readable(self.buses.values(), remaining)
        return self._finish_tick()

    @property
    def waiting(self) -> bool:
        """Some board sent a frame this tick has not answered yet."""
        return any(self._awaiting)

    @property
    def any_fresh(self) -> bool:
        """Some board has answered this tick."""
        return any(self._live.fresh)

    def finish_tick(self, lists: bool = False) -> JointState:
        """End the tick now (non-blocking collect): whoever has not answered is stale.
        `lists`: the JointState's fields as lists, not arrays (what a message takes)."""
        return self._finish_tick(lists)

    def tick(self, cmd: JointCommand, timeout_s: float | None = None) -> JointState:
        self.send(cmd)
        return self.collect(timeout_s)

    def poll(self, max_frames: int = 10_000) -> int:
        """Handle every frame waiting on the buses, without blocking."""
        raw = self._handle_data if self._logger is None else None  # the log takes Messages
        return drain_buses(self.buses, self._handle, self._bus_error, max_frames, raw)

    def _bus_error(self) -> None:
        self.counters._bump(self.counters.rejected_frame, "bus")

    # --- frames ------------------------------------------------------------------------------
    def handle(self, bus: str, msg: can.Message) -> None:
        """One received frame: accept it into the state or reject and count it."""
        self._handle(bus, None, msg)

    def _handle(self, bus: str, _: can.BusABC | None, msg: can.Message) -> None:
        """`handle`, as drain_buses calls it (with the bus object, unused here)."""
        if self._logger is not None:  # every frame off the bus, before any check
            self._logger.write(bus, msg, rx=True)
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
            self.counters.received += 1
            self.counters._bump(self.counters.rejected_frame, "flags")
            return
        self._handle_data(bus, None, msg.arbitration_id, msg.data)

    def _handle_data(self, bus: str, _: can.BusABC | None, arb: int, data: bytes) -> None:
        """A classic standard-id data frame (its flags checked, or an in-process peer's)."""
        c = self.counters
        c.received += 1
        try:  # data: bytes-like, decoded here, never kept
            if arb == self._master:
                if len(data) not in (6, 8):
                    raise FrameError("length", f"reply of {len(data)} bytes")
                i = self._reply_of.get((bus, data[0]))
                if i is None:
                    raise FrameError("foreign", f"reply from unknown board id {data[0]}")
                self._on_reply(i, self.codecs[i].decode_reply(data, self._reply_len[i]))
            elif (i := self._sea_of.get((bus, arb))) is not None:
                self._on_sea(i, self.codecs[i].decode_sea(data))
            elif (bus, arb) in self._cmd_ids:
                c.foreign += 1  # a command this bridge did not send: it is the only master
            else:
                raise FrameError("foreign", f"frame id {arb:#x} on bus {bus}")
        except FrameError as e:
            c._bump(c.rejected_frame, e.reason)

    def _on_reply(self, i: int, reply: tuple) -> None:
        """`reply`: Codec.decode_reply's (board_id, p, v, t, temperature_c, error)."""
        if not self._awaiting[i]:
            self.counters.late += 1
            return
        if self.boards[i].sea_id is None:
            self._accept(i, reply, None)
        else:
            self._pending[i] = reply

    def _on_sea(self, i: int, sea: tuple) -> None:
        """`sea`: Codec.decode_sea's (q_joint, tau_spring, status, faults, counter)."""
        reply, self._pending[i] = self._pending[i], None
        if reply is None or not self._awaiting[i]:
            self.counters.late += 1
            return
        expected = (self._n_sent[i] + self._offset[i]) & 0xFF
        counter = sea[4]
        if counter != expected:
            ahead = (counter - expected) & 0xFF
            if 0 < ahead < 128:  # the board answered more frames than this bridge sent
                self.counters.foreign += 1
            else:
                self.counters.late += 1
            self._seen[i] = counter
            return
        self._accept(i, reply, sea)

    def _accept(self, i: int, reply: tuple, sea: tuple | None) -> None:
        s = self._live
        s.q_motor[i], s.qd_motor[i], s.tau_motor[i] = reply[1], reply[2], reply[3]
        if sea is not None:
            q_joint, tau_spring, status, faults, _ = sea
            s.q_joint[i], s.tau_spring[i], s.faults[i], s.status[i] = (
                q_joint,
                tau_spring,
                faults,
                status,
            )
            in_mode = bool(status & _MOTOR_MODE)
            if in_mode and self._entering[i]:
                self._armed[i], self._entering[i], self._lost[i] = True, False, False
            elif not in_mode and self._armed[i]:
                s.faults[i] |= MODE_LOST
                if not self._lost[i]:
                    self.counters.mode_lost += 1
                self._lost[i] = True
        elif reply[5] is not None:
            s.faults[i] = reply[5]
        s.fresh[i] = True
        s.age[i] = 0
        self._awaiting[i] = False
        self.counters.accepted += 1
        if self._closed:
            self.counters.after_window += 1

    def _send(self, i: int, data: bytes) -> bool:
        b = self.boards[i]
        msg = can.Message(arbitration_id=b.can_id, data=data, is_extended_id=False, channel=b.bus)
        try:
            self.buses[b.bus].send(msg, timeout=0)
        except can.CanError:
            self.counters.tx_dropped += 1
            return False
        if self._logger is not None:
            msg.timestamp = time.time()
            self._logger.write(b.bus, msg, rx=False)
        self._sent(i)
        return True

    def _sent(self, i: int) -> None:
        """Board i's frame is on its bus: its answer is awaited."""
        self._n_sent[i] += 1
        self._awaiting[i] = True
        self._pending[i] = None
        self.counters.sent += 1

    def _new_tick(self) -> None:
        s, n = self._live, len(self.joints)
        s.tick += 1
        s.fresh = [False] * n
        s.age = [a + 1 if a >= 0 else a for a in s.age]
        self._awaiting = [False] * n
        self._seen = [None] * n
        self._closed = False
        self.counters.ticks += 1

    def _finish_tick(self, lists: bool = False) -> JointState:
        if self._seen.count(None) != len(self._seen):  # some board answered out of step
            for i, seen in enumerate(self._seen):
                if seen is not None and self._awaiting[i]:  # only such an answer: resync
                    self._offset[i] = (seen - self._n_sent[i]) & 0xFF
                    self.counters.resyncs += 1
        s = self._live
        self.counters.stale += s.fresh.count(False)
        self._closed = True
        return self._snapshot(
            [f if ok else f | NO_ANSWER for f, ok in zip(s.faults, s.fresh, strict=True)], lists
        )
