"""slcan over a pseudo-terminal: a real python-can driver path with no CAN hardware.

slcan (Lawicel / CANable) is the serial-line protocol of USB-CAN adapters: the host writes
ASCII commands ending in CR (`S8` bitrate, `O` open, `C` close, `t1238...` a frame) and
the adapter answers CR (ok) or BEL (error), `z`/`Z` after a transmitted frame, and passes
every frame it hears on the bus up as the same `t`/`T` lines. python-can's `slcan`
interface speaks the host side through pyserial, on any tty path.

Here the adapter is emulated on the master end of an `os.openpty()` pair:

- `PtyPair`: the pair, in raw mode (no echo, no CR -> NL); `path` (/dev/pts/N) is the
  `channel` python-can opens.
- `SlcanDevice`: the adapter's firmware on the master end, as a python-can bus seen from the
  CAN side: what the host transmits comes out of `recv()` (to the emulated boards, e.g. a
  `firmware_sim.board.BoardRack`), and what the boards `send()` goes up to the host.
- `slcan_deployment(can_cfg)`: one pty pair and adapter per configured bus, and the CAN
  section with `interface: slcan, channel: /dev/pts/N` per bus. Nothing else changes: the
  bridge opens those buses itself (bridge.buses), exactly as it would open a real adapter.

Each bus's options are `sleep_after_open: 0` (python-can waits 2 s after opening for
boards that reset on open; a pty does not) and `timeout: 0` (a non-blocking port: the
bridge never blocks in `recv`, it waits on the fd). A real CANable takes the same options.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import time
import tty
from collections import deque
from dataclasses import dataclass, field

import can

from wblc_hil.services.config.can import CanConfig

CR, BEL = b"\r", b"\a"
# Sn -> bit/s, as python-can and the CANable firmware number them
BITRATES = {
    0: 10_000,
    1: 20_000,
    2: 50_000,
    3: 100_000,
    4: 125_000,
    5: 250_000,
    6: 500_000,
    7: 750_000,
    8: 1_000_000,
    9: 83_300,
}
VERSION = "V1013"  # hardware 10, software 13 (python-can's get_version reads two 2-digit ints)
FLAG_OVERRUN = 0x08  # status flags (`F`): data overrun (a frame to the host was lost)
HOST_OPTIONS = {"sleep_after_open": 0, "timeout": 0}
MAX_LINE = 64  # longest valid command is 27 bytes (`T` + 8 id + 1 dlc + 16 data + CR)
FIFO_BYTES = 4096  # the adapter's buffer toward the host: what the pty cannot take yet
_HEX = frozenset("0123456789abcdefABCDEF")


class PtyPair:
    """A pseudo-terminal pair in raw mode. The adapter uses `master` (non-blocking); the host
    opens `path`. The slave end stays open here, so the master never reads EIO while the
    host closes and reopens the port."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        try:
            tty.setraw(self._slave)
            os.set_blocking(self.master, False)
            self.path = os.ttyname(self._slave)
        except OSError:
            self.close()
            raise

    def close(self) -> None:
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self.master = self._slave = -1


@dataclass
class SlcanCounters:
    commands: int = 0  # command lines handled (frames included)
    from_host: int = 0  # frames the host transmitted onto the bus
    to_host: int = 0  # frames passed up to the host
    dropped_closed: int = 0  # bus frames not passed up: the channel was closed
    overruns: int = 0  # answers and frames lost: the FIFO to the host was full (not reading)
    errors: dict[str, int] = field(default_factory=dict)  # BEL answers, by reason

    def error(self, reason: str) -> None:
        self.errors[reason] = self.errors.get(reason, 0) + 1


class SlcanDevice(can.BusABC):
    """The adapter end of one pty: slcan firmware in front of one CAN bus.

    `bitrate` is the bus's: the host must set the same (`Sn`) before `O`/`L` opens the
    channel, else the open is refused with BEL (a real adapter at the wrong rate would see
    only error frames). Commands: `Sn`, `O`, `L` (listen only: host frames refused), `C`,
    `t`/`T`/`r`/`R` frames (acked `z` / `Z`), `V`, `N`, `F` (status flags: overrun), `Zn`
    (timestamps: 4 hex digits of ms appended to frames for the host), empty line (ok).
    Anything else, or a frame while closed, is answered with BEL and counted.
    """

    def __init__(self, pty: PtyPair, bitrate: int, channel: str, serial_number: str = "WBLC"):
        self.pty = pty
        self.fd = pty.master
        self.bus_bitrate = bitrate
        self.host_bitrate: int | None = None
        self.serial_number = serial_number
        self.is_open = False
        self.listen_only = False
        self.timestamps = False
        self.name = channel
        self.counters = SlcanCounters()
        self._buf = bytearray()
        self._out = bytearray()  # FIFO toward the host: whole lines only
        self._frames: deque[can.Message] = deque()
        self._flags = 0
        self._t0 = time.monotonic()
        super().__init__(channel=channel)
        self.channel_info = f"slcan adapter on {pty.path} ({channel})"

    # --- python-can bus (CAN side) -----------------------------------------------------------
    def fileno(self) -> int:
        return self.fd

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._frames:
            self.poll_host()
            if not self._frames and timeout != 0:
                select.select([self.fd], [], [], timeout)
                self.poll_host()
        return (self._frames.popleft() if self._frames else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """A frame on the bus (a board transmitted it): up to the host if the channel is
        open. The bus itself never refuses a frame, so nothing is raised here."""
        if not self.is_open:
            self.counters.dropped_closed += 1
            return
        line = _frame_line(msg)
        if self.timestamps:
            line += f"{int((time.monotonic() - self._t0) * 1e3) % 60_000:04X}"
        if self._write(line.encode() + CR):
            self.counters.to_host += 1

    def shutdown(self) -> None:
        super().shutdown()
        self.pty.close()

    # --- slcan (host side) -------------------------------------------------------------------
    def poll_host(self) -> None:
        """Handle every complete line the host wrote (commands answered, frames queued for
        `recv`), and pass on what waits in the FIFO to the host. Never blocks."""
        self._flush()
        while True:
            try:
                chunk = os.read(self.fd, 4096)
            except BlockingIOError:
                break
            except OSError as e:
                if e.errno == errno.EIO:  # no slave open (cannot happen: ours stays open)
                    break
                raise can.CanOperationError(f"{self.channel_info}: read failed: {e}") from e
            if not chunk:
                break
            self._buf += chunk
        while (end := self._buf.find(CR)) >= 0:
            line = bytes(self._buf[:end])
            del self._buf[: end + 1]
            self._command(line)
        if len(self._buf) > MAX_LINE:  # garbage without a CR: drop it, as firmware does
            self._buf.clear()
            self._answer(BEL, "overlong")

    def _command(self, raw: bytes) -> None:
        self.counters.commands += 1
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            return self._answer(BEL, "syntax")
        op, arg = line[:1], line[1:]
        if op == "":
            return self._answer(CR)
        if op in "tTrR":
            return self._transmit(op, arg)
        if op == "S":
            if self.is_open:
                return self._answer(BEL, "open")
            if not (len(arg) == 1 and arg.isdigit() and int(arg) in BITRATES):
                return self._answer(BEL, "syntax")
            self.host_bitrate = BITRATES[int(arg)]
            return self._answer(CR)
        if op in "OL" and not arg:
            if self.is_open:  # again (python-can opens twice): ok in the same mode
                return self._answer(*((CR,) if self.listen_only == (op == "L") else (BEL, "open")))
            if self.host_bitrate is None:
                return self._answer(BEL, "no_bitrate")
            if self.host_bitrate != self.bus_bitrate:
                return self._answer(BEL, "bitrate")
            self.is_open, self.listen_only = True, op == "L"
            return self._answer(CR)
        if op == "C" and not arg:
            self.is_open = False
            return self._answer(CR)
        if op == "V" and not arg:
            return self._answer(VERSION.encode() + CR)
        if op == "N" and not arg:
            return self._answer(f"N{self.serial_number[:4]:<4}".encode() + CR)
        if op == "F" and not arg:
            flags, self._flags = self._flags, 0
            return self._answer(f"F{flags:02X}".encode() + CR)
        if op == "Z" and arg in ("0", "1"):
            self.timestamps = arg == "1"
            return self._answer(CR)
        return self._answer(BEL, "unknown")

    def _transmit(self, op: str, arg: str) -> None:
        ext = op in "TR"
        n_id = 8 if ext else 3
        if not _HEX.issuperset(arg):
            return self._answer(BEL, "syntax")
        try:
            arb = int(arg[:n_id], 16)
            dlc = int(arg[n_id])
            data = bytes.fromhex(arg[n_id + 1 :]) if op in "tT" else b""
        except (ValueError, IndexError):
            return self._answer(BEL, "syntax")
        if (
            len(arg[:n_id]) != n_id
            or arb > (0x1FFFFFFF if ext else 0x7FF)
            or not 0 <= dlc <= 8
            or (op in "tT" and len(data) != dlc)
            or (op in "rR" and len(arg) != n_id + 1)
        ):
            return self._answer(BEL, "syntax")
        if not self.is_open:
            return self._answer(BEL, "closed")
        if self.listen_only:
            return self._answer(BEL, "listen_only")
        self._frames.append(
            can.Message(
                timestamp=time.time(),
                arbitration_id=arb,
                is_extended_id=ext,
                is_remote_frame=op in "rR",
                dlc=dlc,
                data=data,
                channel=self.name,
                is_rx=True,
            )
        )
        self.counters.from_host += 1
        self._answer(b"Z\r" if ext else b"z\r")

    def _answer(self, data: bytes, error: str | None = None) -> None:
        if error is not None:
            self.counters.error(error)
        self._write(data)

    def _write(self, data: bytes) -> bool:
        """Queue one whole line for the host and pass on what the pty takes, never blocking:
        a host that stops reading fills the FIFO, and then lines are lost whole (an overrun,
        also in the status flags), never cut."""
        if len(self._out) + len(data) > FIFO_BYTES:
            self._flush()
            if len(self._out) + len(data) > FIFO_BYTES:
                self.counters.overruns += 1
                self._flags |= FLAG_OVERRUN
                return False
        self._out += data
        self._flush()
        return True

    def _flush(self) -> None:
        while self._out:
            try:
                n = os.write(self.fd, self._out)
            except BlockingIOError:
                return
            except OSError as e:
                raise can.CanOperationError(f"{self.channel_info}: write failed: {e}") from e
            del self._out[:n]


def _frame_line(msg: can.Message) -> str:
    """The slcan line (without CR) of a classic frame."""
    if msg.is_fd or msg.is_error_frame:
        raise can.CanOperationError("slcan (classic) carries no FD or error frames")
    if msg.is_remote_frame:
        if msg.is_extended_id:
            return f"R{msg.arbitration_id:08X}{msg.dlc}"
        return f"r{msg.arbitration_id:03X}{msg.dlc}"
    head = f"T{msg.arbitration_id:08X}" if msg.is_extended_id else f"t{msg.arbitration_id:03X}"
    return f"{head}{len(msg.data)}{bytes(msg.data).hex().upper()}"


@dataclass
class SlcanDeployment:
    """Per bus of a CAN section: a pty pair, its adapter (the boards' side), and the section
    as the host opens it (`can`: interface slcan, channel the pty path)."""

    can: CanConfig
    devices: dict[str, SlcanDevice]

    def close(self) -> None:
        for d in self.devices.values():
            with contextlib.suppress(Exception):
                d.shutdown()

    def __enter__(self) -> SlcanDeployment:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def slcan_deployment(can_cfg: CanConfig) -> SlcanDeployment:
    """An emulated slcan adapter per bus of `can_cfg`, and that section with each bus on its
    adapter's pty (`interface: slcan`, `channel: /dev/pts/N`, HOST_OPTIONS); ids, boards
    and ranges unchanged."""
    devices: dict[str, SlcanDevice] = {}
    buses = []
    try:
        for b in can_cfg.buses:
            pty = PtyPair()
            devices[b.name] = SlcanDevice(pty, b.bitrate, b.name)
            buses.append(
                b.model_copy(
                    update={
                        "interface": "slcan",
                        "channel": pty.path,
                        "port": None,
                        "options": dict(HOST_OPTIONS),
                    }
                )
            )
    except Exception:
        SlcanDeployment(can_cfg, devices).close()
        raise
    return SlcanDeployment(can_cfg.model_copy(update={"buses": buses}), devices)
