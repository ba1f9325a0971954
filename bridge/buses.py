"""Open the configured CAN buses with python-can; any interface by configuration alone.

`udp_multicast` is python-can's cross-process bus. Its stock socket joins the group on the
default interface; here (`loopback: true`, the default) `LoopbackMulticastBus` speaks the same
msgpack wire format but joins and sends on 127.0.0.1 only, and drops its own frames (the
kernel loops multicast back to the sender; the stock bus cannot tell them apart). Every other
interface (virtual, socketcan, pcan, kvaser, slcan, ...) goes straight to `can.Bus`.
"""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Iterable

import can
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from services.config.can import CanBus, CanConfig

VIRTUAL_RX_QUEUE = 4096  # bounded: a reader that stops never grows memory without end


class LoopbackMulticastBus(can.BusABC):
    """python-can udp_multicast wire format on the loopback interface only (IPv4).

    One socket receives (bound to group:port, joined on 127.0.0.1); a second, bound to an
    ephemeral port, sends, so the receiver can drop frames whose source is its own sender.
    Sends never block: a full socket buffer raises can.CanOperationError.
    """

    def __init__(self, channel: str, port: int, rcvbuf: int = 1 << 20, **kwargs):
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"loopback udp multicast {channel}:{port}"
        self._group = (channel, port)
        lo = socket.inet_aton("127.0.0.1")
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            rx.bind((channel, port))
            rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(channel) + lo)
            rx.setblocking(False)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, lo)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            tx.bind(("127.0.0.1", 0))
            tx.setblocking(False)
        except OSError as e:
            rx.close()
            tx.close()
            raise can.CanInitializationError(f"loopback multicast {channel}:{port}: {e}") from e
        self._rx, self._tx = rx, tx
        self._own = tx.getsockname()

    def fileno(self) -> int:
        return self._rx.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                data, src = self._rx.recvfrom(4096)
            except BlockingIOError:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None, False
                select.select([self._rx], [], [], remaining)
                continue
            if src == self._own:
                continue
            try:
                msg = unpack_message(data, replace={"timestamp": time.time()}, check=True)
            except Exception as e:
                raise can.CanOperationError(f"could not unpack a frame from {src}") from e
            return msg, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        try:
            self._tx.sendto(pack_message(msg), self._group)
        except (BlockingIOError, OSError) as e:
            raise can.CanOperationError(f"send on {self.channel_info} failed: {e}") from e

    def shutdown(self) -> None:
        super().shutdown()
        self._rx.close()
        self._tx.close()


def open_bus(cfg: CanBus) -> can.BusABC:
    """One python-can bus for a config entry."""
    kwargs = dict(cfg.options)
    if cfg.interface == "udp_multicast":
        if cfg.port is None:
            raise ValueError(f"bus '{cfg.name}': udp_multicast needs a port")
        if cfg.loopback:
            return LoopbackMulticastBus(cfg.channel, cfg.port, **kwargs)
        return can.Bus(interface="udp_multicast", channel=cfg.channel, port=cfg.port, fd=False, **kwargs)
    if cfg.interface == "virtual":
        kwargs.setdefault("rx_queue_size", VIRTUAL_RX_QUEUE)
        return can.Bus(interface="virtual", channel=cfg.channel, **kwargs)
    return can.Bus(interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate, **kwargs)


def open_buses(can_cfg: CanConfig) -> dict[str, can.BusABC]:
    """Every configured bus, by name (closes those already opened if one fails)."""
    out: dict[str, can.BusABC] = {}
    try:
        for b in can_cfg.buses:
            out[b.name] = open_bus(b)
    except Exception:
        close_buses(out)
        raise
    return out


def close_buses(buses: dict[str, can.BusABC]) -> None:
    for bus in buses.values():
        try:
            bus.shutdown()
        except Exception:  # noqa: S110 - best-effort cleanup of every bus
            pass


def wait_readable(buses: Iterable[can.BusABC], timeout: float) -> None:
    """Sleep until one of the buses may have a frame, at most `timeout` s. Buses without a
    file descriptor (virtual) cannot be waited on: then this yields the CPU briefly."""
    fds = []
    for b in buses:
        try:
            fd = b.fileno()
        except (NotImplementedError, AttributeError):
            fd = -1
        if fd < 0:
            time.sleep(min(timeout, 5e-5))
            return
        fds.append(fd)
    if fds:
        select.select(fds, [], [], max(timeout, 0.0))
