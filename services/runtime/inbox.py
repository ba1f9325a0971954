"""What a subscriber's receiving thread fills and its service takes: never blocks, never calls
Zenoh.

- `Subscription`: one validated topic's raw samples, decoded when the service takes them.
- `BoundedQueue`: a plain bounded FIFO for data that is not a validated topic.
- `RawPull`: raw samples left in Zenoh's own ring (or an in-process queue) until drained.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Iterator
from typing import Any, Generic, TypeVar

from google.protobuf.message import DecodeError, Message

from wblc_hil.services.msgs import wblc_pb2 as msgs
from wblc_hil.services.runtime.stages import DECODE, STAGES, clock
from wblc_hil.services.runtime.validation import Validator

M = TypeVar("M", bound=Message)


def sender_of(payload: bytes) -> int | None:
    """The Header's session of any of our messages (field 1 of each), None if unreadable."""
    try:
        return msgs.Stamped.FromString(payload).header.session
    except DecodeError:
        return None


class Subscription(Generic[M]):
    """The raw samples of one topic, checked and decoded when the service takes them.

    FIFO of at most `depth` samples (`drain()`); when full the OLDEST is dropped and counted
    (`dropped`, reported in Health as "overflow"). `latest=True`: only the newest sample is
    kept (`take()`, `peek()`); the ones it replaced are `superseded`, by design not an error.
    A payload over `max_bytes` is refused ("size") before anything else is done with it.
    `wake` is called after each accepted sample (it must not block).

    `reserve(session)`: that sender's samples (by their Header) get a FIFO of their own, so a
    burst from anyone else can evict only its own samples, never the reserved sender's;
    `drain()` still yields in arrival order.

    `pull(try_recv)`: the samples wait in the transport's own ring (Zenoh's, in its threads:
    no Python call and no wake per sample) and are moved in when the service takes them. For
    a stream that always arrives before the one that wakes the service. A ring that
    overflows drops its oldest uncounted, but a ring of `depth` overflows only after `depth`
    periods without a read, beyond the staleness bound of every periodic stream.
    """

    def __init__(
        self,
        validator: Validator,
        depth: int,
        wake: Callable[[], None] | None = None,
        *,
        latest: bool = False,
        max_bytes: int | None = None,
    ) -> None:
        self.validator = validator
        n = 1 if latest else depth
        # (arrival number, key, encoding, payload)
        self._raw: collections.deque[tuple[int, str, str, bytes]] = collections.deque(maxlen=n)
        self._held: collections.deque[tuple[int, str, str, bytes]] = collections.deque(maxlen=n)
        self._reserved: int | None = None
        self._wake = wake
        self.latest = latest
        self.max_bytes = max_bytes
        self.received = 0
        self.dropped = 0
        self.superseded = 0
        self._last: M | None = None
        self._unread = False  # peek() saw a message that no take() returned yet
        self._try_recv: Callable[[], tuple[str, str, bytes] | None] | None = None

    def pull(self, try_recv: Callable[[], tuple[str, str, bytes] | None]) -> None:
        """Take samples from `try_recv` (None when empty) when the service reads, not on
        arrival: `wake` is then never called."""
        self._try_recv, self._wake = try_recv, None

    def _refill(self) -> None:
        recv = self._try_recv
        if recv is not None:
            while (got := recv()) is not None:
                self.offer(*got)

    def reserve(self, session: int | None) -> None:
        """Give `session`'s samples their own FIFO from now on (None: share one again)."""
        if self.latest:
            raise ValueError("reserve() is for FIFO subscriptions: latest=True keeps one sample")
        self._reserved = session

    def offer(self, key: str, encoding: str, payload: bytes) -> None:
        """A sample arrived (the receiving thread)."""
        if self.max_bytes is not None and len(payload) > self.max_bytes:
            self.validator.rejects.add(key, "size", f"{len(payload)} > {self.max_bytes} bytes")
            return
        raw = self._raw
        if self._reserved is not None and sender_of(payload) == self._reserved:
            raw = self._held
        if len(raw) == raw.maxlen:
            if self.latest:
                self.superseded += 1
            else:
                self.dropped += 1
        self.received += 1
        raw.append((self.received, key, encoding, payload))
        if self._wake is not None:
            self._wake()

    def _pop(self) -> tuple[int, str, str, bytes] | None:
        """The oldest waiting sample of both FIFOs (the service's thread)."""
        raw, held = self._raw, self._held
        try:
            if held and (not raw or held[0][0] < raw[0][0]):
                return held.popleft()
            return raw.popleft()
        except IndexError:  # emptied meanwhile
            return None

    def drain(self) -> Iterator[M]:
        """Every waiting sample that passes the checks, oldest first."""
        accept = self.validator.accept
        self._refill()
        raw, held = self._raw, self._held
        while True:
            if held:  # a reserved sender's samples: merge by arrival
                got = self._pop()
                if got is None:
                    return
            else:
                try:
                    got = raw.popleft()
                except IndexError:  # (emptied: nothing more)
                    return
            _, key, encoding, payload = got
            t0 = clock()
            m = accept(key, encoding, payload)
            STAGES.now[DECODE] += clock() - t0
            if m is not None:
                self._last = m
                yield m

    def take(self) -> M | None:
        """The newest sample if one arrived since the last take and passes the checks."""
        got = self._last if self._unread else None
        for m in self.drain():
            got = m
        self._unread = False
        return got

    def peek(self) -> M | None:
        """The newest accepted message, taken or not (a later `take` still returns it once)."""
        for _ in self.drain():
            self._unread = True
        return self._last

    def __len__(self) -> int:
        self._refill()
        return len(self._raw) + len(self._held)


class BoundedQueue(Generic[M]):
    """A plain FIFO of at most `depth` items (oldest dropped and counted when full), for data
    that is not a validated topic (the recorder's raw samples, a test's own queue)."""

    def __init__(self, depth: int, wake: Callable[[], None] | None = None) -> None:
        self._q: collections.deque[M] = collections.deque(maxlen=depth)
        self._wake = wake
        self.dropped = 0
        self.received = 0

    def put(self, item: M) -> None:
        q = self._q
        if len(q) == q.maxlen:
            self.dropped += 1
        q.append(item)
        self.received += 1
        if self._wake is not None:
            self._wake()

    def get(self) -> M | None:
        try:
            return self._q.popleft()
        except IndexError:
            return None

    def drain(self) -> Iterator[M]:
        while (m := self.get()) is not None:
            yield m

    def __len__(self) -> int:
        return len(self._q)


class RawPull:
    """Raw samples waiting for their consumer: Zenoh's ring (`try_recv`) or an in-process
    queue. `drain()` yields (key, encoding, payload)."""

    def __init__(self, try_recv: Callable[[], Any] | None, queue: BoundedQueue | None = None):
        self._try_recv, self._queue = try_recv, queue

    @property
    def dropped(self) -> int:
        """Dropped for lack of room, where known (the in-process queue; Zenoh's ring does not
        say: its consumer counts gaps in the senders' sequence numbers)."""
        return self._queue.dropped if self._queue is not None else 0

    def drain(self) -> Iterator[tuple[str, str, bytes]]:
        if self._queue is not None:
            yield from self._queue.drain()
            return
        recv = self._try_recv
        while (s := recv()) is not None:
            yield str(s.key_expr), str(s.encoding), s.payload.to_bytes()
