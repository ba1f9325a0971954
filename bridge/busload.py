"""Bus-load accounting: worst-case bits per tick on each CAN bus, refused above a limit.

A classic CAN data frame with an 11-bit id and n data bytes has 47 + 8n bits
(SOF 1, id 11, RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15, CRC delimiter 1, ACK 2, EOF 7,
intermission 3). Bit stuffing covers the 34 + 8n bits from SOF to the end of the CRC and adds
at most floor((34 + 8n - 1) / 4) bits (worst case: a stuff bit after the first 5 and then
every 4, Davis et al. 2007). So 8 bytes take 135 bits, 6 bytes 115 bits: at 1 Mbit/s
135 us and 115 us. With a 29-bit id the frame has 67 + 8n bits, 54 + 8n of them stuffed.

Per control tick each board costs one command (8 bytes), one reply (6 or 8 bytes) and, for
an SEA board, one extension frame (6 bytes). Mode frames are sent only at start and stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from wblc_hil.bridge.protocol import COMMAND_LEN, SEA_LEN
from wblc_hil.services.config.can import CanConfig


class BusLoadError(ValueError):
    """A deployment would overload a bus. The message names the bus, its load and the fix."""


def frame_bits(n_bytes: int, extended_id: bool = False) -> int:
    """Worst-case length of a classic CAN data frame, stuff bits included."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"a classic CAN frame carries 0..8 bytes, got {n_bytes}")
    stuffed = (54 if extended_id else 34) + 8 * n_bytes
    return (67 if extended_id else 47) + 8 * n_bytes + (stuffed - 1) // 4


@dataclass(frozen=True)
class BusLoad:
    bus: str
    bitrate: int
    rate_hz: float
    joints: tuple[str, ...]
    bits_per_joint: tuple[int, ...]  # command + reply + SEA frame of each board, per tick

    @property
    def bits_per_tick(self) -> int:
        return sum(self.bits_per_joint)

    @property
    def load(self) -> float:
        """Utilisation, 0..1 (above 1: the bus cannot carry it at all)."""
        return self.bits_per_tick * self.rate_hz / self.bitrate

    def advice(self, limit: float) -> str:
        """What to change so this bus fits under `limit`."""
        budget = limit * self.bitrate / self.rate_hz  # bits per tick allowed
        worst = max(self.bits_per_joint)
        fit = int(budget // worst)
        max_rate = limit * self.bitrate / self.bits_per_tick
        need_bitrate = self.bits_per_tick * self.rate_hz / limit
        parts = []
        if fit >= 1:
            parts.append(f"put at most {fit} of its {len(self.joints)} boards on this bus")
        else:
            parts.append("even one board does not fit at this rate")
        parts.append(f"or lower the loop rate to <= {math.floor(max_rate)} Hz")
        if need_bitrate <= 1_000_000:
            parts.append(f"or raise the bitrate to >= {math.ceil(need_bitrate)} bit/s")
        return ", ".join(parts)


def board_bits(can: CanConfig, joint: str) -> int:
    b = can.board_of(joint)
    bits = frame_bits(COMMAND_LEN) + frame_bits(b.reply_len)
    if b.sea_id is not None:
        bits += frame_bits(SEA_LEN)
    return bits


def bus_loads(can: CanConfig, rate_hz: float) -> list[BusLoad]:
    """The steady-state load of every bus at control rate `rate_hz`."""
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    out = []
    for bus in can.buses:
        joints = tuple(b.joint for b in can.boards if b.bus == bus.name)
        out.append(
            BusLoad(
                bus.name, bus.bitrate, rate_hz, joints, tuple(board_bits(can, j) for j in joints)
            )
        )
    return out


def check_bus_load(can: CanConfig, rate_hz: float, limit: float | None = None) -> list[BusLoad]:
    """The loads, or BusLoadError naming every bus above `limit` (default can.load_limit)."""
    limit = can.load_limit if limit is None else limit
    loads = bus_loads(can, rate_hz)
    bad = [b for b in loads if b.load > limit]
    if bad:
        lines = [
            f"bus '{b.bus}' would be loaded {100 * b.load:.2f} % (limit {100 * limit:.0f} %): "
            f"{len(b.joints)} boards x {_per_board(b)} "
            f"bit per tick = {b.bits_per_tick} bit at {b.rate_hz:g} Hz on {b.bitrate} bit/s; "
            f"{b.advice(limit)}"
            for b in bad
        ]
        raise BusLoadError("CAN deployment refused:\n" + "\n".join(lines))
    return loads


def _per_board(b: BusLoad) -> str:
    bits = set(b.bits_per_joint)
    return str(next(iter(bits))) if len(bits) == 1 else str(b.bits_per_joint)


def format_loads(loads: list[BusLoad]) -> str:
    return "\n".join(
        f"{b.bus}: {100 * b.load:6.2f} %  ({len(b.joints)} boards, {b.bits_per_tick} bit/tick, "
        f"{b.rate_hz:g} Hz, {b.bitrate} bit/s)"
        for b in loads
    )
