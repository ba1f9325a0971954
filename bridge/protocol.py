"""The MIT-mode CAN protocol with a series-elastic extension: one codec for bridge and boards.

Frames (classic CAN, 11-bit ids, all fields big-endian, bit layout as the widely used
Ben Katz / CubeMars "MIT mode" firmware; configs/protocol/mit_sea.dbc describes the same):

command  host -> board, id = board can_id, 8 bytes
    p_des 16 | v_des 12 | kp 12 | kd 12 | t_ff 12          (eq. 19 setpoint and gains)
mode     host -> board, id = board can_id, 8 bytes: FF FF FF FF FF FF FF xx
    xx = FC enter motor mode, FD exit motor mode, FE set the current position as zero
reply    board -> host, id = master_id, 6 bytes (8 with temperature and error)
    board_id 8 | p 16 | v 12 | t 12 [| temperature 8 (deg C + 40) | error 8 (= fault bits)]
sea      board -> host, id = board sea_id, 6 bytes (extension of this project)
    q_joint 16 | tau_spring 12 | status 4 | faults 8 | counter 8
    q_joint: joint-side absolute encoder over the p range; tau_spring = k_s (q_m - q_j) over
    the t range; status and fault bits below; counter = frames the board answered, mod 256
    (lets the host tell this tick's reply from a late one).

Maps (as the firmware's float_to_uint / uint_to_float):
    u = trunc((x - lo) (2^bits - 1) / (hi - lo)),  x = u (hi - lo) / (2^bits - 1) + lo
so the encode error x - decode(encode(x)) lies in [0, 1 LSB). A DBC tool rounds instead of
truncating, so it may encode one LSB higher; both decode identically.

Unlike the reference host code, which clamps silently (and maps NaN to the range minimum via
fmaxf), `encode_command` refuses NaN and out-of-range values with `FrameError`: a bad command
is counted and never reaches a motor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from wblc_hil.services.config.can import FieldRanges

COMMAND_LEN = 8
SEA_LEN = 6
MODE_PREFIX = b"\xff" * 7
TEMPERATURE_OFFSET_C = 40  # 8-byte reply: byte 6 = temperature + 40 (0..255 -> -40..215 C)


class Mode(IntEnum):
    """Last byte of a mode frame."""

    ENTER = 0xFC
    EXIT = 0xFD
    ZERO = 0xFE


class Fault(IntFlag):
    """Fault bits of the SEA frame (and the error byte of an 8-byte reply)."""

    WATCHDOG = 0x01  # no valid command for watchdog_s: latched until the next ENTER
    SATURATED = 0x02  # the PD output hit the torque limit on the last step
    BAD_FRAME = 0x04  # a frame for this board was rejected since the last reply
    ENCODER = 0x08  # a non-finite encoder reading: output forced to zero, latched


class Status(IntFlag):
    """Status bits of the SEA frame."""

    MOTOR_MODE = 0x1
    ZEROED = 0x2  # a set-zero offset is in effect


FAULT_MASK = int(Fault.WATCHDOG | Fault.SATURATED | Fault.BAD_FRAME | Fault.ENCODER)
STATUS_MASK = int(Status.MOTOR_MODE | Status.ZEROED)


class FrameError(ValueError):
    """A frame or a command value that must not be applied. `reason` names the counter."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """Firmware map: truncation toward the range minimum. `x` must already be in [lo, hi]."""
    top = (1 << bits) - 1
    u = int((x - lo) * top / (hi - lo))
    return 0 if u < 0 else (top if u > top else u)


def uint_to_float(u: int, lo: float, hi: float, bits: int) -> float:
    return u * (hi - lo) / ((1 << bits) - 1) + lo


def lsb(lo: float, hi: float, bits: int) -> float:
    """One quantisation step of a field."""
    return (hi - lo) / ((1 << bits) - 1)


def _checked(name: str, x: float, r: tuple[float, float]) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise FrameError("nan", f"{name} = {x} is not finite")
    if not r[0] <= x <= r[1]:
        raise FrameError("range", f"{name} = {x:.6g} is outside the frame range {r}")
    return x


@dataclass(frozen=True, slots=True)
class Command:
    """An MIT command: motor-side setpoint and gains of eq. (19)."""

    p: float
    v: float
    kp: float
    kd: float
    t: float


@dataclass(frozen=True, slots=True)
class Reply:
    board_id: int
    p: float
    v: float
    t: float
    temperature_c: int | None = None
    error: int | None = None


@dataclass(frozen=True, slots=True)
class SeaState:
    q_joint: float
    tau_spring: float
    status: int
    faults: int
    counter: int


def encode_command(c: Command, r: FieldRanges) -> bytes:
    """Pack an MIT command (FrameError on NaN, out-of-range, or a mode-frame collision)."""
    (plo, phi), (vlo, vhi), (kplo, kphi), (kdlo, kdhi), (tlo, thi) = r.p, r.v, r.kp, r.kd, r.t
    x = (c.p, c.v, c.kp, c.kd, c.t)
    if not (
        plo <= x[0] <= phi and vlo <= x[1] <= vhi and kplo <= x[2] <= kphi
        and kdlo <= x[3] <= kdhi and tlo <= x[4] <= thi
    ):  # fmt: skip
        for name, xi, ri in zip(_COMMAND_FIELDS, x, (r.p, r.v, r.kp, r.kd, r.t), strict=True):
            _checked(name, xi, ri)  # NaN fails every comparison: this names the field
    p = float_to_uint(x[0], plo, phi, 16)
    v = float_to_uint(x[1], vlo, vhi, 12)
    kp = float_to_uint(x[2], kplo, kphi, 12)
    kd = float_to_uint(x[3], kdlo, kdhi, 12)
    t = float_to_uint(x[4], tlo, thi, 12)
    data = bytes(
        (
            p >> 8,
            p & 0xFF,
            v >> 4,
            ((v & 0xF) << 4) | (kp >> 8),
            kp & 0xFF,
            kd >> 4,
            ((kd & 0xF) << 4) | (t >> 8),
            t & 0xFF,
        )
    )
    if data[7] in _MODE_BYTES and data[:7] == MODE_PREFIX:
        raise FrameError("range", "command with every field at its maximum reads as a mode frame")
    return data


_MODES = {int(m): m for m in Mode}
_MODE_BYTES = frozenset(_MODES)


_COMMAND_FIELDS = ("p_des", "v_des", "kp", "kd", "t_ff")


def mode_frame(mode: Mode) -> bytes:
    return MODE_PREFIX + bytes((int(mode),))


def decode_mode(data: bytes) -> Mode | None:
    """The mode of a mode frame, or None for an ordinary command."""
    if len(data) == COMMAND_LEN and data[:7] == MODE_PREFIX:
        return _MODES.get(data[7])
    return None


def command_raw(data: bytes) -> tuple[int, int, int, int, int]:
    """The five raw field values of a command frame."""
    if len(data) != COMMAND_LEN:
        raise FrameError("length", f"command frame has {len(data)} bytes, expected {COMMAND_LEN}")
    return (
        (data[0] << 8) | data[1],
        (data[2] << 4) | (data[3] >> 4),
        ((data[3] & 0xF) << 8) | data[4],
        (data[5] << 4) | (data[6] >> 4),
        ((data[6] & 0xF) << 8) | data[7],
    )


def decode_command(data: bytes, r: FieldRanges) -> Command:
    """Unpack an MIT command frame (a mode frame is not a command: check decode_mode first)."""
    p, v, kp, kd, t = command_raw(data)
    return Command(
        uint_to_float(p, *r.p, 16),
        uint_to_float(v, *r.v, 12),
        uint_to_float(kp, *r.kp, 12),
        uint_to_float(kd, *r.kd, 12),
        uint_to_float(t, *r.t, 12),
    )


def encode_reply(
    board_id: int,
    p: float,
    v: float,
    t: float,
    r: FieldRanges,
    length: int = 6,
    temperature_c: int = 25,
    error: int = 0,
) -> bytes:
    """Pack a reply. Measurements outside the range saturate at its ends (a board reports
    what it can, as the firmware's clamp does); NaN is a FrameError."""
    for name, x in (("p", p), ("v", v), ("t", t)):
        if not math.isfinite(x):
            raise FrameError("nan", f"reply {name} = {x} is not finite")
    pu = float_to_uint(min(max(p, r.p[0]), r.p[1]), *r.p, 16)
    vu = float_to_uint(min(max(v, r.v[0]), r.v[1]), *r.v, 12)
    tu = float_to_uint(min(max(t, r.t[0]), r.t[1]), *r.t, 12)
    out = bytes(
        (board_id & 0xFF, pu >> 8, pu & 0xFF, vu >> 4, ((vu & 0xF) << 4) | (tu >> 8), tu & 0xFF)
    )
    if length == 8:
        temp = min(max(int(temperature_c) + TEMPERATURE_OFFSET_C, 0), 255)
        out += bytes((temp, error & 0xFF))
    elif length != 6:
        raise ValueError(f"reply length must be 6 or 8, got {length}")
    return out


def reply_board_id(data: bytes) -> int:
    if len(data) not in (6, 8):
        raise FrameError("length", f"reply frame has {len(data)} bytes, expected 6 or 8")
    return data[0]


def decode_reply(data: bytes, r: FieldRanges, length: int = 6) -> Reply:
    if len(data) != length:
        raise FrameError("length", f"reply frame has {len(data)} bytes, expected {length}")
    pu = (data[1] << 8) | data[2]
    vu = (data[3] << 4) | (data[4] >> 4)
    tu = ((data[4] & 0xF) << 8) | data[5]
    temp = err = None
    if length == 8:
        temp, err = data[6] - TEMPERATURE_OFFSET_C, data[7]
        if err & ~FAULT_MASK:
            raise FrameError("reserved", f"reply error byte {err:#04x} sets reserved bits")
    return Reply(
        data[0],
        uint_to_float(pu, *r.p, 16),
        uint_to_float(vu, *r.v, 12),
        uint_to_float(tu, *r.t, 12),
        temp,
        err,
    )


def encode_sea(
    q_joint: float, tau_spring: float, status: int, faults: int, counter: int, r: FieldRanges
) -> bytes:
    """Pack the SEA extension frame; measurements saturate at the range ends, NaN is refused."""
    for name, x in (("q_joint", q_joint), ("tau_spring", tau_spring)):
        if not math.isfinite(x):
            raise FrameError("nan", f"sea {name} = {x} is not finite")
    qu = float_to_uint(min(max(q_joint, r.p[0]), r.p[1]), *r.p, 16)
    tu = float_to_uint(min(max(tau_spring, r.t[0]), r.t[1]), *r.t, 12)
    return bytes(
        (
            qu >> 8,
            qu & 0xFF,
            tu >> 4,
            ((tu & 0xF) << 4) | (status & STATUS_MASK),
            faults & FAULT_MASK,
            counter & 0xFF,
        )
    )


def decode_sea(data: bytes, r: FieldRanges) -> SeaState:
    if len(data) != SEA_LEN:
        raise FrameError("length", f"sea frame has {len(data)} bytes, expected {SEA_LEN}")
    status, faults = data[3] & 0xF, data[4]
    if status & ~STATUS_MASK or faults & ~FAULT_MASK:
        raise FrameError(
            "reserved", f"sea frame sets reserved bits (status {status:#x}, faults {faults:#x})"
        )
    qu = (data[0] << 8) | data[1]
    tu = (data[2] << 4) | (data[3] >> 4)
    return SeaState(
        uint_to_float(qu, *r.p, 16), uint_to_float(tu, *r.t, 12), status, faults, data[5]
    )
