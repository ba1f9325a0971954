"""Emulated joint-board firmware: MIT-mode motor-position PD with feedforward (paper eq. 19).

One `JointBoard` per joint, as on the robot; a `BoardRack` puts them on their CAN buses and
drives a plant (firmware_sim.plant.Plant or anything with the `MotorPlant` methods) at the
plant rate: each plant step every board reads its encoders and sets its motor torque.

Behaviour, following the Ben Katz / CubeMars MIT firmware, and where it is silent, our choice:
- A frame on the board's id is a command or a mode frame (bridge.protocol). Every accepted
  frame is answered at once with the latest measurement (reply, then the SEA frame). Frames of
  the wrong length are rejected and counted, never answered, and set the BAD_FRAME bit of the
  next SEA frame (the MIT firmware does not check the length; we do).
- ENTER: motor mode on, command zeroed (kp = kd = t_ff = 0, as the firmware does), watchdog
  re-armed, latched faults cleared. EXIT: motor mode off, zero torque. Out of motor mode
  commands are answered but ignored. ZERO: the present motor position becomes zero; accepted
  only out of motor mode (so a live joint never jumps).
- Eq. (19) on the motor side: tau = t_ff + kp (p_des - q_m) + kd (v_des - qd_m), with q_m the
  motor position (joint-referred). The board knows nothing of the spring: the spring-deflection
  compensation of eq. (20) is done once, on the control side (bridge.gateway.motor_setpoint),
  because the paper's controller computes q_m^d and a plain MIT board (a real one can be put
  in its place) takes a motor position.
- Output clamped to the actuator's torque limit (and the frame's torque range); a non-finite
  encoder reading gives zero torque and a latched ENCODER fault.
- Watchdog: no valid command for `watchdog_s` (default 25 ms) in motor mode trips it at the
  next board step (so within timeout + one step): the command becomes the safe state (damp:
  tau = -watchdog_kd qd_m; zero: tau = 0), the WATCHDOG fault latches, and commands are
  ignored until the host sends ENTER again (a stalled controller must re-arm on purpose).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import can
import numpy as np

from wblc_hil.bridge.buses import drain_buses, send_frames
from wblc_hil.bridge.protocol import (
    COMMAND_LEN,
    Command,
    Fault,
    Mode,
    Status,
    codec,
    decode_mode,
)
from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.can import Board, CanConfig, FieldRanges, Firmware

_TIME_EPS = 1e-9  # sim times are sums of timesteps: compare them with this slack
# The bits as plain ints: IntFlag arithmetic costs ~5 us per operation, 18 frames a tick.
_BAD_FRAME, _WATCHDOG, _ENCODER = int(Fault.BAD_FRAME), int(Fault.WATCHDOG), int(Fault.ENCODER)
_SATURATED, _MOTOR_MODE, _ZEROED = int(Fault.SATURATED), int(Status.MOTOR_MODE), int(Status.ZEROED)
_ZERO_COMMAND = (0.0, 0.0, 0.0, 0.0, 0.0)


class MotorPlant(Protocol):
    """What the boards need of a plant (arrays in the robot's joint order)."""

    @property
    def time(self) -> float: ...

    def motor_position(self) -> np.ndarray: ...

    def motor_velocity(self) -> np.ndarray: ...

    def joint_position(self) -> np.ndarray: ...

    def encoders(self) -> tuple[Sequence[float], Sequence[float], Sequence[float]]:
        """(motor_position, motor_velocity, joint_position) as floats."""
        ...

    def set_motor_torque(self, tau: np.ndarray | list[float]) -> None: ...

    def step(self, n: int = 1) -> None: ...


@dataclass
class BoardCounters:
    commands: int = 0  # commands applied
    modes: int = 0  # mode frames accepted
    ignored: int = 0  # answered but not applied (out of motor mode, watchdog tripped)
    rejected: dict[str, int] = field(default_factory=dict)  # reason -> count
    trips: int = 0

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


class JointBoard:
    """One joint board's firmware (no I/O: frames in, frames and torque out)."""

    def __init__(
        self,
        board: Board,
        ranges: FieldRanges,
        torque_limit: tuple[float, float],
        spring_stiffness: float,
        firmware: Firmware,
        master_id: int = 0,
    ):
        self.cfg = board
        self.ranges = ranges
        self.codec = codec(ranges)
        self.k_s = spring_stiffness
        self.fw = firmware
        self.master_id = master_id
        # The output never leaves the actuator limit nor what the reply can express.
        self.tau_lo = max(torque_limit[0], ranges.t[0])
        self.tau_hi = min(torque_limit[1], ranges.t[1])
        self.counters = BoardCounters()
        self.motor_mode = False
        self.tripped = False
        self.t_trip = math.nan  # sim time the watchdog last tripped
        self.faults = 0
        self.zero_offset = 0.0
        self.zeroed = False
        self.counter = 0  # frames answered, mod 256 (SEA frame)
        self._cmd = _ZERO_COMMAND  # (p, v, kp, kd, t): plain floats, read at every step
        self.t_last = 0.0  # time of the last valid command (or ENTER)
        self.tau = 0.0  # torque applied at the last step
        self.saturated = False
        self.q_m_raw = math.nan  # last readings, for replies
        self.qd_m = math.nan
        self.q_j = math.nan

    @property
    def command(self) -> Command:
        """The command the PD tracks (the motor-side setpoint and gains of eq. 19)."""
        return Command(*self._cmd)

    @command.setter
    def command(self, c: Command) -> None:
        self._cmd = (c.p, c.v, c.kp, c.kd, c.t)

    # --- frames ------------------------------------------------------------------------------
    def on_frame(self, data: bytes, t: float, answer: bool = True) -> list[tuple[int, bytes]]:
        """Handle one frame on this board's id at time t; return the frames to send back
        (`answer=False`: none now, the caller sends `replies()` later, see BoardRack)."""
        if len(data) != COMMAND_LEN:
            self.counters.reject("length")
            self.faults |= _BAD_FRAME
            return []
        self.take(data, decode_mode(data), t)
        return self.replies() if answer else []

    def take(self, data: bytes, mode: Mode | None, t: float) -> None:
        """`on_frame` of a frame of the right length whose `decode_mode` is `mode` (None: a
        command), without the answer (BoardRack has decoded the mode already)."""
        if mode is not None:
            self._on_mode(mode, t)
        elif self.motor_mode and not self.tripped:
            self._cmd = self.codec.decode_command(data)
            self.t_last = t
            self.counters.commands += 1
        else:
            self.counters.ignored += 1
        self.counter = (self.counter + 1) & 0xFF

    def _on_mode(self, mode: Mode, t: float) -> None:
        self.counters.modes += 1
        if mode is Mode.ENTER:
            self.motor_mode = True
            self.tripped = False
            self.faults &= ~(_WATCHDOG | _ENCODER)
            self._cmd = _ZERO_COMMAND
            self.t_last = t
        elif mode is Mode.EXIT:
            self.motor_mode = False
            self._cmd = _ZERO_COMMAND
        elif mode is Mode.ZERO:
            if self.motor_mode or not math.isfinite(self.q_m_raw):
                self.counters.ignored += 1
            else:
                self.zero_offset = self.q_m_raw
                self.zeroed = True

    def replies(self) -> list[tuple[int, bytes]]:
        """The reply (and SEA frame) describing the latest measurement."""
        isf = math.isfinite
        q_m, qd_m, q_j, cfg = self.q_m_raw, self.qd_m, self.q_j, self.cfg
        ok = isf(q_m) and isf(qd_m)
        p = q_m - self.zero_offset if ok else 0.0
        v = qd_m if ok else 0.0
        faults = self.faults | (_SATURATED if self.saturated else 0)
        reply = self.codec.encode_reply(cfg.can_id, p, v, self.tau, cfg.reply_len, 25, faults)
        out = [(self.master_id, reply)]
        if cfg.sea_id is not None:
            okj = ok and isf(q_j)
            tau_s = self.k_s * (q_m - q_j) if okj else 0.0
            status = (_MOTOR_MODE if self.motor_mode else 0) | (_ZEROED if self.zeroed else 0)
            sea = self.codec.encode_sea(q_j if okj else 0.0, tau_s, status, faults, self.counter)
            out.append((cfg.sea_id, sea))
        self.faults &= ~_BAD_FRAME  # reported once
        return out

    # --- control loop ------------------------------------------------------------------------
    def measure(self, q_m_raw: float, qd_m: float, q_j: float) -> None:
        """Read the encoders (what the next reply reports)."""
        self.q_m_raw, self.qd_m, self.q_j = float(q_m_raw), float(qd_m), float(q_j)

    def update(self, q_m_raw: float, qd_m: float, q_j: float, t: float) -> float:
        """One firmware step at time t: read the encoders, return the motor torque (eq. 19)."""
        self.q_m_raw, self.qd_m, self.q_j = float(q_m_raw), float(qd_m), float(q_j)
        self.saturated = False
        if not self.motor_mode:
            self.tau = 0.0
            return 0.0
        # an SEA board's joint-side encoder too: its spring torque and joint position come
        # from it, and a placeholder must not go out as a reading
        joint_ok = self.cfg.sea_id is None or math.isfinite(self.q_j)
        if not (math.isfinite(self.q_m_raw) and math.isfinite(self.qd_m) and joint_ok):
            self.faults |= _ENCODER
        if self.faults & _ENCODER:
            self.tau = 0.0
            return 0.0
        if not self.tripped and t - self.t_last >= self.fw.watchdog_s - _TIME_EPS:
            self.tripped = True
            self.t_trip = t
            self.faults |= _WATCHDOG
            self.counters.trips += 1
        if self.tripped:
            tau = -self.fw.watchdog_kd * self.qd_m if self.fw.watchdog_mode == "damp" else 0.0
        else:
            p, v, kp, kd, tf = self._cmd
            q_m = self.q_m_raw - self.zero_offset
            tau = tf + kp * (p - q_m) + kd * (v - self.qd_m)  # eq. (19)
        if not math.isfinite(tau):  # unreachable with finite inputs; a last guard
            tau = 0.0
        if tau > self.tau_hi:
            tau, self.saturated = self.tau_hi, True
        elif tau < self.tau_lo:
            tau, self.saturated = self.tau_lo, True
        self.tau = tau
        return tau


def make_boards(robot: RobotConfig, can_cfg: CanConfig) -> list[JointBoard]:
    """One board per actuated joint, in the robot's joint order."""
    out = []
    for j in robot.joint_names:
        a = robot.actuator_of(j)
        out.append(
            JointBoard(
                can_cfg.board_of(j),
                can_cfg.ranges_of(j),
                a.torque_limit,
                a.spring_stiffness,
                can_cfg.firmware,
                can_cfg.master_id,
            )
        )
    return out


@dataclass
class RackCounters:
    frames: int = 0
    not_for_us: int = 0  # frames of other nodes (replies, SEA frames) seen on a shared bus
    rejected: dict[str, int] = field(default_factory=dict)
    tx_dropped: int = 0

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


class BoardRack:
    """All joint boards of a robot on their CAN buses, driving one plant at the plant rate.

    Replies: a real board answers a command at once with its latest measurement. In lockstep
    (`defer=True`) the answer to a command is held until `flush_replies()`, which the plant
    service calls after stepping to the next tick, so the reply carries the encoders at
    t_{k+1} and the host's tick k+1 is the same in one process and across processes. Mode
    frames are always answered at once. `commanded[i]`: board i took a command frame since
    `new_tick()` (the lockstep plant waits for every board's).
    """

    def __init__(
        self,
        robot: RobotConfig,
        can_cfg: CanConfig,
        plant: MotorPlant,
        buses: dict[str, can.BusABC] | None = None,
        defer: bool = False,
    ):
        self.plant = plant
        self.boards = make_boards(robot, can_cfg)
        self.buses = buses or {}
        self.defer = defer
        self.counters = RackCounters()
        self._by_id = {(b.cfg.bus, b.cfg.can_id): i for i, b in enumerate(self.boards)}
        self._others = {can_cfg.master_id} | {
            b.sea_id for b in can_cfg.boards if b.sea_id is not None
        }
        self.commanded = np.zeros(len(self.boards), dtype=bool)
        self._took: set[int] = set()  # the boards of `commanded`, for the per-wake checks
        self._owed: list[int] = []  # boards whose answer waits for flush_replies()
        self.sense()

    def sense(self) -> None:
        """Every board reads the plant's encoders (without a control step)."""
        for b, qm, qdm, qj in self._readings():
            b.measure(qm, qdm, qj)

    def _readings(self):
        """(board, q_m, qd_m, q_j) per board from the plant's encoders, as plain floats."""
        q_m, qd_m, q_j = self.plant.encoders()
        return zip(self.boards, q_m, qd_m, q_j, strict=True)

    def handle(self, bus: str, msg: can.Message) -> list[tuple[int, bytes]]:
        """Dispatch one received frame to its board; return the frames to send back now."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
            self.counters.frames += 1
            self.counters.reject("flags")
            return []
        return self.handle_data(bus, msg.arbitration_id, msg.data)

    def handle_data(self, bus: str, arb: int, data: bytes) -> list[tuple[int, bytes]]:
        """`handle` of a classic standard-id data frame (its flags checked, or an in-process
        peer's), by its id and bytes (decoded at once, never kept)."""
        self.counters.frames += 1
        i = self._by_id.get((bus, arb))
        if i is None:
            if arb in self._others:
                self.counters.not_for_us += 1
            else:
                self.counters.reject("unknown_id")
            return []
        board = self.boards[i]
        if len(data) != COMMAND_LEN:
            return board.on_frame(data, self.plant.time)  # rejected and flagged there
        mode = decode_mode(data)
        board.take(data, mode, self.plant.time)
        if mode is None:
            self.commanded[i] = True
            self._took.add(i)
            if self.defer:
                self._owed.append(i)
                return []
        return board.replies()

    def poll(self, max_frames: int = 100_000) -> int:
        """Drain every bus without blocking, answering each frame (or owing the answer)."""
        return drain_buses(self.buses, self._answer, self._bus_error, max_frames, self._reply)

    def _answer(self, name: str, bus: can.BusABC, msg: can.Message) -> None:
        frames = self.handle(name, msg)
        if frames:
            self.counters.tx_dropped += len(send_frames(bus, frames))

    def _reply(self, name: str, bus: can.BusABC, arb: int, data: bytes) -> None:
        frames = self.handle_data(name, arb, data)
        if frames:
            self.counters.tx_dropped += len(send_frames(bus, frames))

    def _bus_error(self) -> None:
        self.counters.reject("bus")

    def flush_replies(self) -> int:
        """Send the answers owed to the commands taken since the last flush (latest readings)."""
        owed, self._owed = self._owed, []
        for i in owed:
            b = self.boards[i]
            self._send(self.buses[b.cfg.bus], b.replies())  # reply and SEA frame: one burst
        return len(owed)

    def new_tick(self) -> None:
        self.commanded.fill(False)
        self._took.clear()

    def all_commanded(self) -> bool:
        """Every board took a command frame since `new_tick()` (`commanded.all()`)."""
        return len(self._took) == len(self.boards)

    def any_commanded(self) -> bool:
        """Some board took a command frame since `new_tick()` (`commanded.any()`)."""
        return bool(self._took)

    def _send(self, bus: can.BusABC, frames: list[tuple[int, bytes]]) -> None:
        if frames:
            self.counters.tx_dropped += len(send_frames(bus, frames))

    def control(self) -> np.ndarray:
        """Every board's firmware step on the plant's present encoders; sets the motor torque."""
        return np.array(self._control())

    def _control(self) -> list[float]:
        """`control`, the torques as the list the plant takes (no array per step)."""
        t = self.plant.time
        tau = [b.update(qm, qdm, qj, t) for b, qm, qdm, qj in self._readings()]
        self.plant.set_motor_torque(tau)
        return tau

    def step(self, n: int = 1) -> None:
        """n plant steps, the boards running at the plant rate; then they read the encoders."""
        for _ in range(n):
            self._control()
            self.plant.step()
        self.sense()


class LockedLinkBench:
    """A test stand: each SEA motor drives its spring against a link locked at `q_link`.

    Per joint, J qdd_m = tau - b qd_m - k_s (q_m - q_link), with the actuator's reflected rotor
    inertia J, viscous friction b and spring k_s, stepped by semi-implicit Euler at the plant
    timestep. It has the `MotorPlant` methods, so boards can be tested (and the CAN transport
    exercised) without MuJoCo; Coulomb friction is left out.
    """

    def __init__(self, robot: RobotConfig, q_link: np.ndarray | None = None):
        acts = [robot.actuator_of(j) for j in robot.joint_names]
        n = len(acts)
        self.dt = robot.plant.timestep_s
        self.J = np.array([a.rotor_inertia for a in acts])
        self.b = np.array([a.viscous_friction for a in acts])
        self.k = np.array([a.spring_stiffness for a in acts])
        self.limits = np.array([a.torque_limit for a in acts])
        self.q_link = np.zeros(n) if q_link is None else np.asarray(q_link, float).copy()
        self.q_m = self.q_link.copy()
        self.qd_m = np.zeros(n)
        self.tau = np.zeros(n)
        self._steps = 0

    @property
    def time(self) -> float:
        return self._steps * self.dt

    def motor_position(self) -> np.ndarray:
        return self.q_m.copy()

    def motor_velocity(self) -> np.ndarray:
        return self.qd_m.copy()

    def joint_position(self) -> np.ndarray:
        return self.q_link.copy()

    def encoders(self) -> tuple[list[float], list[float], list[float]]:
        return self.q_m.tolist(), self.qd_m.tolist(), self.q_link.tolist()

    def set_motor_torque(self, tau: np.ndarray | list[float]) -> None:
        tau = np.asarray(tau, float)
        if tau.shape != self.q_m.shape or not np.all(np.isfinite(tau)):
            raise ValueError(f"motor torque must be {self.q_m.shape} finite values, got {tau}")
        self.tau = np.clip(tau, self.limits[:, 0], self.limits[:, 1])

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            qdd = (self.tau - self.b * self.qd_m - self.k * (self.q_m - self.q_link)) / self.J
            self.qd_m += self.dt * qdd
            self.q_m += self.dt * self.qd_m
            self._steps += 1
