"""Open the configured CAN buses with python-can; any interface by configuration alone.

`virtual` buses open as `WakingVirtualBus`: python-can's in-process bus that can also call a
hook of each peer when it sends, so a service stepped without threads (single-process mode)
is woken by a frame exactly as a process is woken by its socket. `BusWatcher` wakes a service
when any of its buses has a frame: hooks on virtual buses, select() on the others' fds (a
thread), or a short poll period for an interface without a file descriptor.

`udp_multicast` is python-can's cross-process bus. Its stock socket joins the group on the
default interface; here (`loopback: true`, the default) `LoopbackMulticastBus` speaks the same
msgpack wire format but joins and sends on 127.0.0.1 only, and drops its own frames (the
kernel loops multicast back to the sender; the stock bus cannot tell them apart). Every other
interface (virtual, socketcan, pcan, kvaser, slcan, ...) goes straight to `can.Bus`.
"""

from __future__ import annotations

import collections
import contextlib
import os
import queue
import select
import socket
import threading
import time
from collections.abc import Callable, Iterable, Sequence

import can
from can.interfaces.udp_multicast.utils import pack_message, unpack_message
from can.interfaces.virtual import VirtualBus

from wblc_hil.services.config.can import CanBus, CanConfig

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
            group = socket.inet_aton(channel) + lo
            rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, group)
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
        self._rx_lock = threading.Lock()  # recv vs a watcher's discard_own (another thread)

    def fileno(self) -> int:
        return self._rx.fileno()

    def discard_own(self) -> bool:
        """Drop this bus's own frames at the head of the socket (the kernel loops multicast
        back to the sender); True if a frame from another node is waiting. A watcher calls it
        so a service is not woken by what it sent itself."""
        with self._rx_lock:
            while True:
                try:
                    _, src = self._rx.recvfrom(4096, socket.MSG_PEEK)
                except BlockingIOError:
                    return False
                if src != self._own:
                    return True
                with contextlib.suppress(BlockingIOError):
                    self._rx.recvfrom(4096)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                with self._rx_lock:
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


# (timestamp, arbitration_id, data): a classic standard-id data frame received from a peer's
# send_frames, queued without its can.Message (_FrameQueue.message builds it when asked)
RawFrame = tuple[float, int, bytes]


class _FrameQueue:
    """A virtual bus's receive queue with `queue.Queue`'s put/get interface (what python-can's
    VirtualBus calls on its peers' queues) on a deque: one frame costs an append and a pop, not
    a lock and a condition each (18 frames a tick at 1.5 kHz). Bounded: `put` on a full queue
    raises queue.Full at once (a sender never blocks the control loop: it counts a drop). Only a
    blocking `get` (a Notifier, a test peer) waits, on an event a `put` sets just then.

    Items are Messages or, from a peer's `send_frames`, `RawFrame`s: the Message is built only
    when one is asked for (`get`; drain_buses hands a raw frame's id and bytes to a handler
    that takes them, without a Message)."""

    def __init__(self, maxsize: int = 0, channel=None) -> None:
        self._q: collections.deque[can.Message | RawFrame] = collections.deque()
        self.maxsize = maxsize
        self.channel = channel  # the bus's channel: a raw frame's Message carries it
        self._ready = threading.Event()
        self._waiters = 0

    def put(self, item: can.Message, block: bool = True, timeout: float | None = None) -> None:
        if self.maxsize and len(self._q) >= self.maxsize:
            raise queue.Full
        self._q.append(item)
        if self._waiters:
            self._ready.set()

    def message(self, item: can.Message | RawFrame) -> can.Message:
        """The Message of a queued item: a raw frame's as a receiving peer's `send` gives it."""
        if type(item) is not tuple:
            return item
        stamp, arbitration_id, data = item
        return InProcessFrame(stamp, arbitration_id, self.channel, bytearray(data), True)

    def get(self, block: bool = True, timeout: float | None = None) -> can.Message:
        try:
            return self.message(self._q.popleft())
        except IndexError:
            pass
        if not block or timeout == 0:
            raise queue.Empty
        end = None if timeout is None else time.monotonic() + timeout
        self._waiters += 1
        try:
            while True:
                self._ready.clear()
                try:  # after clear: a put from now on sets the event again
                    return self.message(self._q.popleft())
                except IndexError:
                    pass
                left = None if end is None else end - time.monotonic()
                if (left is not None and left <= 0) or not self._ready.wait(left):
                    raise queue.Empty
        finally:
            self._waiters -= 1

    def qsize(self) -> int:
        return len(self._q)

    def empty(self) -> bool:
        return not self._q


class InProcessFrame(can.Message):
    """The can.Message a virtual bus hands a peer for a classic standard-id data frame, its
    fields set directly: Message.__init__'s keyword handling and checks are most of the cost
    of a frame otherwise (18 a tick each way)."""

    __slots__ = ()

    def __init__(self, timestamp: float, arbitration_id: int, channel, data: bytearray, rx: bool):
        self.timestamp = timestamp
        self.arbitration_id = arbitration_id
        self.is_extended_id = self.is_remote_frame = self.is_error_frame = self.is_fd = False
        self.bitrate_switch = self.error_state_indicator = False
        self.channel = channel
        self.is_rx = rx
        self.data = data
        self.dlc = len(data)


class WakingVirtualBus(VirtualBus):
    """python-can's virtual bus (in-process), with a deque receive queue (`_FrameQueue`), a
    `recv` without python-can's per-call filter and timing overhead when no filter is set,
    and `send` that also calls the hooks of the other buses on the channel: a service stepped
    without threads (in one process) is woken by a frame as a process is by its socket."""

    _hooks: dict[object, dict[int, Callable[[], None]]] = {}
    _hooks_version = 0  # bumped whenever a hook is set or removed
    _hooks_seen: tuple[int, tuple[Callable[[], None], ...]] = (-1, ())
    _lock = threading.Lock()

    def __init__(self, *args, rx_queue_size: int = 0, **kwargs) -> None:
        super().__init__(*args, rx_queue_size=rx_queue_size, **kwargs)
        from can.interfaces.virtual import channels_lock

        fast = _FrameQueue(rx_queue_size, self.channel_id)
        self._peers: tuple[list, list] = ([None], [])  # channel members, the queues sent to
        with channels_lock:
            self.channel[self.channel.index(self.queue)] = fast
            self.queue = fast  # type: ignore[assignment]

    def on_receive(self, hook: Callable[[], None] | None) -> None:
        """Call `hook` (no arguments, must not block) whenever a peer sends a frame."""
        with self._lock:
            peers = self._hooks.setdefault(self.channel_id, {})
            if hook is None:
                peers.pop(id(self), None)
            else:
                peers[id(self)] = hook
            WakingVirtualBus._hooks_version += 1

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._filters is not None:
            return super().recv(timeout)
        self._check_if_open()
        try:
            return self.queue.get(block=timeout != 0, timeout=timeout)
        except queue.Empty:
            return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_if_open()
        try:
            return self.queue.get(block=timeout != 0, timeout=timeout), False
        except queue.Empty:
            return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """VirtualBus.send with a plain field copy instead of deepcopy (5x cheaper), then
        the peers' hooks."""
        self._check_if_open()
        stamp = msg.timestamp if self.preserve_timestamps else time.time()
        full = False
        for q in self.channel:
            if q is self.queue and not self.receive_own_messages:
                continue
            copy = can.Message(
                timestamp=stamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame,
                channel=self.channel_id,
                dlc=msg.dlc,
                data=bytes(msg.data),
                is_fd=msg.is_fd,
                is_rx=q is not self.queue,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator,
                check=False,
            )
            try:
                q.put(copy, block=False)
            except queue.Full:
                full = True
        if full:
            raise can.CanOperationError("Could not send message to one or more recipients")
        hooks = self._hooks.get(self.channel_id)
        if hooks:
            me = id(self)
            for k, h in list(hooks.items()):
                if k != me:
                    h()

    def send_frames(self, frames: Sequence[tuple[int, bytes]]) -> list[int]:
        """`send` of classic standard-id data frames (id, bytes) that the caller does not keep;
        returns the indices of those refused (a peer's queue full: the others got it, as from
        `send`). A peer's `_FrameQueue` gets each as a `RawFrame` (its Message built only if
        asked for), any other queue the Message `send` would give it, built at once from the
        id and bytes (no sender Message to build and then copy); one stamp for the burst and
        the peers' hooks called once after it."""
        if not self._open:  # VirtualBus._check_if_open's test, without an exception to catch
            return list(range(len(frames)))
        stamp = 0.0 if self.preserve_timestamps else time.time()  # a new Message's timestamp
        me, channel = self.queue, self.channel_id
        members, peers = self._peers
        if members != self.channel:  # a bus joined or left the channel (compared by identity)
            members = list(self.channel)
            peers = [q for q in members if q is not me or self.receive_own_messages]
            self._peers = (members, peers)
        refused: list[int] = []
        for i, (arbitration_id, data) in enumerate(frames):
            if type(data) is not bytes:
                data = bytes(data)  # a copy: the frame must not change in a peer's queue
            full = False
            for q in peers:
                if type(q) is _FrameQueue and q is not me:  # put inline, no Message
                    if q.maxsize and len(q._q) >= q.maxsize:
                        full = True
                        continue
                    q._q.append((stamp, arbitration_id, data))
                    if q._waiters:
                        q._ready.set()
                    continue
                frame = InProcessFrame(stamp, arbitration_id, channel, bytearray(data), q is not me)
                try:
                    q.put(frame, block=False)
                except queue.Full:
                    full = True
            if full:
                refused.append(i)
        if len(refused) < len(frames):
            for h in self._peer_hooks():
                h()
        return refused

    def _peer_hooks(self) -> tuple[Callable[[], None], ...]:
        """The other buses' hooks on this channel (kept until a hook is set or removed)."""
        version, hooks = self._hooks_seen
        if version != WakingVirtualBus._hooks_version:
            version = WakingVirtualBus._hooks_version
            peers = self._hooks.get(self.channel_id, {})
            hooks = tuple(h for k, h in list(peers.items()) if k != id(self))
            self._hooks_seen = (version, hooks)
        return hooks

    def shutdown(self) -> None:
        self.on_receive(None)
        super().shutdown()


class BusWatcher:
    """Wakes a service when one of its buses may hold a frame.

    The service drains its buses (non-blocking) in its step and then calls `rearm()`; a frame
    that arrives meanwhile still wakes it. Virtual buses call `wake` from the sender's send
    (no thread); buses with a file descriptor are watched by one select() thread (a loopback
    multicast bus's own frames, looped back by the kernel, are dropped there and wake nobody);
    a bus without one makes that thread wake the service every `poll_s`.
    """

    def __init__(self, buses: Iterable[can.BusABC], wake: Callable[[], None], poll_s=2e-4):
        self._wake = wake
        self._fds: list[int] = []
        self._own: dict[int, Callable[[], bool]] = {}  # fd -> discard_own of that bus
        self._poll = None
        for b in buses:
            if isinstance(b, WakingVirtualBus):
                b.on_receive(wake)
                continue
            try:
                fd = b.fileno()
            except (NotImplementedError, AttributeError):
                fd = -1
            if fd >= 0:
                self._fds.append(fd)
                if isinstance(b, LoopbackMulticastBus):
                    self._own[fd] = b.discard_own
            else:
                self._poll = poll_s
        self._thread = None
        if self._fds or self._poll:
            self._stop_r, self._stop_w = os.pipe()
            self._armed = threading.Event()
            self._armed.set()
            self._thread = threading.Thread(target=self._run, name="can-watch", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while True:
            self._armed.wait(0.05)  # re-check now and then even if the service never rearms
            r, _, _ = select.select([*self._fds, self._stop_r], [], [], self._poll)
            if self._stop_r in r:
                return
            if r and not self._poll and not any(self._own.get(fd, _true)() for fd in r):
                continue  # only our own frames: nothing to do for the service
            if r or self._poll:
                self._armed.clear()
                self._wake()

    def rearm(self) -> None:
        """The service has drained its buses: watch again."""
        if self._thread is not None:
            self._armed.set()

    def close(self) -> None:
        if self._thread is not None:
            os.write(self._stop_w, b"x")
            self._armed.set()
            self._thread.join(1.0)
            for fd in (self._stop_r, self._stop_w):
                with contextlib.suppress(OSError):
                    os.close(fd)
            self._thread = None


def _true() -> bool:
    return True


class BusOpenError(RuntimeError):
    """A configured CAN bus could not be opened; the message names the bus and the cause."""


def open_bus(cfg: CanBus) -> can.BusABC:
    """One python-can bus for a config entry. Raises `BusOpenError` (bus, interface, channel
    and python-can's reason) if the interface cannot be opened: a missing socketcan device
    otherwise surfaces as a bare "[Errno 97] Address family not supported"."""
    try:
        return _open_bus(cfg)
    except (OSError, can.CanError, ImportError) as e:
        hint = ""
        if cfg.interface == "socketcan":
            hint = (
                f"; is the device there and up (ip link set {cfg.channel} up type can "
                f"bitrate {cfg.bitrate})?"
            )
        raise BusOpenError(
            f"CAN bus '{cfg.name}' ({cfg.interface}, channel '{cfg.channel}'): cannot open: "
            f"{type(e).__name__}: {e}{hint}"
        ) from e


def _open_bus(cfg: CanBus) -> can.BusABC:
    kwargs = dict(cfg.options)
    if cfg.interface == "udp_multicast":
        if cfg.port is None:
            raise ValueError(f"bus '{cfg.name}': udp_multicast needs a port")
        if cfg.loopback:
            return LoopbackMulticastBus(cfg.channel, cfg.port, **kwargs)
        return can.Bus(
            interface="udp_multicast", channel=cfg.channel, port=cfg.port, fd=False, **kwargs
        )
    if cfg.interface == "virtual":
        kwargs.setdefault("rx_queue_size", VIRTUAL_RX_QUEUE)
        return WakingVirtualBus(channel=cfg.channel, **kwargs)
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
        except Exception:
            pass


def send_frames(
    bus: can.BusABC, frames: Sequence[tuple[int, bytes]], channel: str | None = None
) -> list[int]:
    """Send classic standard-id data frames (id, bytes) in order without blocking; return the
    indices of those the bus refused (can.CanError): an in-process bus hands them straight to
    its peers (`WakingVirtualBus.send_frames`), any other gets a python-can Message each."""
    if type(bus) is WakingVirtualBus:
        return bus.send_frames(frames)
    refused = []
    for i, (arbitration_id, data) in enumerate(frames):
        msg = can.Message(
            arbitration_id=arbitration_id, data=data, is_extended_id=False, channel=channel
        )
        try:
            bus.send(msg, timeout=0)
        except can.CanError:
            refused.append(i)
    return refused


def drain_buses(
    buses: dict[str, can.BusABC],
    handle: Callable[[str, can.BusABC, can.Message], object],
    on_error: Callable[[], object],
    max_frames: int,
    handle_data: Callable[[str, can.BusABC, int, bytes], object] | None = None,
) -> int:
    """Receive every frame waiting on `buses` without blocking, `handle(name, bus, msg)` each;
    at most `max_frames` in all. `handle_data(name, bus, arbitration_id, data)`, if given,
    takes the frames an in-process peer sent with `send_frames` (classic standard-id data
    frames by construction, so no flag to check) without their Message. A receive error is
    counted (`on_error`) and ends that bus's turn until the next call: a bus that keeps failing
    (interface down) must not spin the loop, and the frames behind the error are still queued
    for the next call."""
    n = 0
    for name, bus in buses.items():
        if type(bus) is WakingVirtualBus:  # an in-process bus: its frames are in a deque
            q = bus.queue._q
            if not q:  # (most buses are empty at most calls: one bus per joint)
                continue
            if bus._filters is None:  # no recv per frame
                bus._check_if_open()
                fq = bus.queue
                while q and n < max_frames:
                    n += 1
                    item = q.popleft()
                    if type(item) is not tuple:
                        handle(name, bus, item)
                    elif handle_data is not None:
                        handle_data(name, bus, item[1], item[2])
                    else:
                        handle(name, bus, fq.message(item))
                continue
        while n < max_frames:
            try:
                msg = bus.recv(timeout=0)
            except can.CanError:
                on_error()
                break
            if msg is None:
                break
            n += 1
            handle(name, bus, msg)
    return n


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


def settle(buses: Iterable[can.BusABC], poll: Callable[[], object], complete, timeout_s: float):
    """Poll until `complete()` or `timeout_s` (wall clock) passed: once the first frames of
    a burst are in, the rest is in flight, and waiting on the fds here is cheaper than a
    wake-up per frame. Multi-process only (a virtual bus has no fd to wait on)."""
    end = time.perf_counter() + timeout_s
    while not complete():
        remaining = end - time.perf_counter()
        if remaining <= 0:
            return
        wait_readable(buses, remaining)
        poll()
