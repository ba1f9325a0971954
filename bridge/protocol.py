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

import functools
import math
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from wblc_hil.services.config.can import FieldRanges, Range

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
    return codec(r).encode_command(c.p, c.v, c.kp, c.kd, c.t)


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
    return Command(*codec(r).decode_command(data))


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
    return codec(r).encode_reply(board_id, p, v, t, length, temperature_c, error)


def reply_board_id(data: bytes) -> int:
    if len(data) not in (6, 8):
        raise FrameError("length", f"reply frame has {len(data)} bytes, expected 6 or 8")
    return data[0]


def decode_reply(data: bytes, r: FieldRanges, length: int = 6) -> Reply:
    return Reply(*codec(r).decode_reply(data, length))


def encode_sea(
    q_joint: float, tau_spring: float, status: int, faults: int, counter: int, r: FieldRanges
) -> bytes:
    """Pack the SEA extension frame; measurements saturate at the range ends, NaN is refused."""
    return codec(r).encode_sea(q_joint, tau_spring, status, faults, counter)


def decode_sea(data: bytes, r: FieldRanges) -> SeaState:
    return SeaState(*codec(r).decode_sea(data))


def codec(r: FieldRanges) -> Codec:
    """The `Codec` of a field-range profile (built once per distinct set of ranges)."""
    return _codec((r.p, r.v, r.kp, r.kd, r.t))


@functools.lru_cache(maxsize=64)
def _codec(key: tuple) -> Codec:
    return Codec(*key)


class Codec:
    """The frame maps of one field-range profile with their constants computed once: the
    frame functions above on plain floats and tuples (no dataclass, no argument unpacking per
    frame; boards and bridge handle 18 frames a tick). Each map is float_to_uint's or
    uint_to_float's expression term for term (the same span and top), so the bits are the
    same; the frames are packed as one big-endian integer of the layout in the module doc."""

    __slots__ = ("_kd", "_kp", "_p", "_t", "_v", "ranges")

    def __init__(self, p: Range, v: Range, kp: Range, kd: Range, t: Range):
        self.ranges = (p, v, kp, kd, t)
        # (lo, hi, span, top) per field: span = hi - lo as float_to_uint computes it
        self._p = (p[0], p[1], p[1] - p[0], 0xFFFF)
        self._v = (v[0], v[1], v[1] - v[0], 0xFFF)
        self._kp = (kp[0], kp[1], kp[1] - kp[0], 0xFFF)
        self._kd = (kd[0], kd[1], kd[1] - kd[0], 0xFFF)
        self._t = (t[0], t[1], t[1] - t[0], 0xFFF)

    def encode_command(self, p: float, v: float, kp: float, kd: float, t: float) -> bytes:
        """`encode_command` of a Command with these fields."""
        plo, phi, pspan, _ = self._p
        vlo, vhi, vspan, _ = self._v
        kplo, kphi, kpspan, _ = self._kp
        kdlo, kdhi, kdspan, _ = self._kd
        tlo, thi, tspan, _ = self._t
        if not (
            plo <= p <= phi and vlo <= v <= vhi and kplo <= kp <= kphi
            and kdlo <= kd <= kdhi and tlo <= t <= thi
        ):  # fmt: skip
            for name, xi, ri in zip(_COMMAND_FIELDS, (p, v, kp, kd, t), self.ranges, strict=True):
                _checked(name, xi, ri)  # NaN fails every comparison: this names the field
            x = (_u(p, self._p) << 48) | (_u(v, self._v) << 36) | (_u(kp, self._kp) << 24)
            x |= (_u(kd, self._kd) << 12) | _u(t, self._t)
        else:  # float_to_uint inline: in range, its clamp cannot act ((x - lo) <= hi - lo)
            x = (
                (int((p - plo) * 0xFFFF / pspan) << 48)
                | (int((v - vlo) * 0xFFF / vspan) << 36)
                | (int((kp - kplo) * 0xFFF / kpspan) << 24)
                | (int((kd - kdlo) * 0xFFF / kdspan) << 12)
                | int((t - tlo) * 0xFFF / tspan)
            )
        if x >= _MODE_FLOOR and (x & 0xFF) in _MODE_BYTES:
            raise FrameError(
                "range", "command with every field at its maximum reads as a mode frame"
            )
        return x.to_bytes(8, "big")

    def decode_command(self, data: bytes) -> tuple[float, float, float, float, float]:
        """The five fields of a command frame (FrameError on a wrong length)."""
        if len(data) != COMMAND_LEN:
            raise FrameError(
                "length", f"command frame has {len(data)} bytes, expected {COMMAND_LEN}"
            )
        x = int.from_bytes(data, "big")
        plo, _, pspan, ptop = self._p
        vlo, _, vspan, vtop = self._v
        kplo, _, kpspan, kptop = self._kp
        kdlo, _, kdspan, kdtop = self._kd
        tlo, _, tspan, ttop = self._t
        return (
            (x >> 48) * pspan / ptop + plo,
            ((x >> 36) & 0xFFF) * vspan / vtop + vlo,
            ((x >> 24) & 0xFFF) * kpspan / kptop + kplo,
            ((x >> 12) & 0xFFF) * kdspan / kdtop + kdlo,
            (x & 0xFFF) * tspan / ttop + tlo,
        )

    def encode_reply(
        self,
        board_id: int,
        p: float,
        v: float,
        t: float,
        length: int = 6,
        temperature_c: int = 25,
        error: int = 0,
    ) -> bytes:
        """`encode_reply` with this profile's ranges."""
        isf = math.isfinite
        if not (isf(p) and isf(v) and isf(t)):
            for name, x in (("p", p), ("v", v), ("t", t)):
                if not isf(x):
                    raise FrameError("nan", f"reply {name} = {x} is not finite")
        # saturate, then float_to_uint inline (a clamped value maps into [0, top]: its own
        # clamp cannot act)
        plo, phi, pspan, _ = self._p
        vlo, vhi, vspan, _ = self._v
        tlo, thi, tspan, _ = self._t
        p = plo if plo > p else (phi if phi < p else p)
        v = vlo if vlo > v else (vhi if vhi < v else v)
        t = tlo if tlo > t else (thi if thi < t else t)
        x = ((board_id & 0xFF) << 40) | (int((p - plo) * 0xFFFF / pspan) << 24)
        x |= (int((v - vlo) * 0xFFF / vspan) << 12) | int((t - tlo) * 0xFFF / tspan)
        if length == 6:
            return x.to_bytes(6, "big")
        if length != 8:
            raise ValueError(f"reply length must be 6 or 8, got {length}")
        temp = min(max(int(temperature_c) + TEMPERATURE_OFFSET_C, 0), 255)
        return ((x << 16) | (temp << 8) | (error & 0xFF)).to_bytes(8, "big")

    def decode_reply(
        self, data: bytes, length: int = 6
    ) -> tuple[int, float, float, float, int | None, int | None]:
        """(board_id, p, v, t, temperature_c, error) of a reply, as `Reply`'s fields."""
        if len(data) != length:
            raise FrameError("length", f"reply frame has {len(data)} bytes, expected {length}")
        temp = err = None
        if length == 8:
            temp, err = data[6] - TEMPERATURE_OFFSET_C, data[7]
            if err & ~FAULT_MASK:
                raise FrameError("reserved", f"reply error byte {err:#04x} sets reserved bits")
        x = int.from_bytes(data[:6], "big") if length == 8 else int.from_bytes(data, "big")
        plo, _, pspan, ptop = self._p
        vlo, _, vspan, vtop = self._v
        tlo, _, tspan, ttop = self._t
        return (
            x >> 40,
            ((x >> 24) & 0xFFFF) * pspan / ptop + plo,
            ((x >> 12) & 0xFFF) * vspan / vtop + vlo,
            (x & 0xFFF) * tspan / ttop + tlo,
            temp,
            err,
        )

    def encode_sea(
        self, q_joint: float, tau_spring: float, status: int, faults: int, counter: int
    ) -> bytes:
        """`encode_sea` with this profile's ranges."""
        isf = math.isfinite
        if not (isf(q_joint) and isf(tau_spring)):
            for name, x in (("q_joint", q_joint), ("tau_spring", tau_spring)):
                if not isf(x):
                    raise FrameError("nan", f"sea {name} = {x} is not finite")
        plo, phi, pspan, _ = self._p
        tlo, thi, tspan, _ = self._t
        # saturate, then float_to_uint inline, as encode_reply
        q = plo if plo > q_joint else (phi if phi < q_joint else q_joint)
        s = tlo if tlo > tau_spring else (thi if thi < tau_spring else tau_spring)
        x = (int((q - plo) * 0xFFFF / pspan) << 32) | (int((s - tlo) * 0xFFF / tspan) << 20)
        x |= ((status & STATUS_MASK) << 16) | ((faults & FAULT_MASK) << 8) | (counter & 0xFF)
        return x.to_bytes(6, "big")

    def decode_sea(self, data: bytes) -> tuple[float, float, int, int, int]:
        """(q_joint, tau_spring, status, faults, counter) of a SEA frame, as `SeaState`'s."""
        if len(data) != SEA_LEN:
            raise FrameError("length", f"sea frame has {len(data)} bytes, expected {SEA_LEN}")
        status, faults = data[3] & 0xF, data[4]
        if status & ~STATUS_MASK or faults & ~FAULT_MASK:
            raise FrameError(
                "reserved", f"sea frame sets reserved bits (status {status:#x}, faults {faults:#x})"
            )
        x = int.from_bytes(data, "big")
        plo, _, pspan, ptop = self._p
        tlo, _, tspan, ttop = self._t
        return (
            (x >> 32) * pspan / ptop + plo,
            ((x >> 20) & 0xFFF) * tspan / ttop + tlo,
            status,
            faults,
            x & 0xFF,
        )


def _u(x: float, f: tuple[float, float, float, int]) -> int:
    """float_to_uint(x, lo, hi, bits) with f = (lo, hi, hi - lo, 2^bits - 1)."""
    top = f[3]
    u = int((x - f[0]) * top / f[2])
    return 0 if u < 0 else (top if u > top else u)


_MODE_COLLISION = "command with every field at its maximum reads as a mode frame"
_MODE_FLOOR = int.from_bytes(MODE_PREFIX + b"\x00", "big")  # a frame at or above: FF x 7 first
