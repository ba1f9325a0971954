"""Typed, validated pub/sub over Zenoh (or an in-process bus with the same interface).

- `open_session(deployment, service)`: a Zenoh peer session with multicast scouting off and the
  deployment's explicit listen/connect locators.
- `ZenohBus` / `LocalBus`: `publisher(topic)`, `subscribe(topic, sink)`, `subscribe_raw(...)`,
  `declare_token(service)`, `watch_liveliness(cb)`, `close()`. `LocalBus` delivers the same
  serialized bytes synchronously to in-process subscribers, through the same validation, so a
  single-process run sees exactly what a multi-process run sees.
- `Validator`: receive-side checks. A message with a wrong type tag or undecodable payload, a
  missing header, a NaN/inf anywhere, a stale robot time (periodic topics) or a non-increasing
  sequence is rejected and counted in `Rejects`, never handed on.
- Sinks (`LatestSlot`, `BoundedQueue`) are what subscriber callbacks fill: they never block and
  never call Zenoh; a `wake` callback lets the service loop react at once.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, Generic, Protocol, TypeVar

from google.protobuf.message import Message

from wblc_hil.services.config.deployment import Deployment
from wblc_hil.services.runtime.keys import Keys, Topic
from wblc_hil.services.runtime.validation import (
    Rejects,
    RobotClock,
    Validator,
    encoding_of,
)

log = logging.getLogger("wblc.transport")


M = TypeVar("M", bound=Message)

# ---------------------------------------------------------------------------------------------
# Sinks: what subscriber callbacks fill. Never block, never call Zenoh.


class LatestSlot(Generic[M]):
    """Holds the newest accepted message; `take()` returns it once, `peek()` keeps it."""

    def __init__(self, wake: Callable[[], None] | None = None) -> None:
        self._lock = threading.Lock()
        self._msg: M | None = None
        self._new = False
        self._wake = wake
        self.received = 0

    def put(self, msg: M) -> None:
        with self._lock:
            self._msg, self._new = msg, True
            self.received += 1
        if self._wake:
            self._wake()

    def take(self) -> M | None:
        """The newest message if it arrived since the last take, else None."""
        with self._lock:
            if not self._new:
                return None
            self._new = False
            return self._msg

    def peek(self) -> M | None:
        with self._lock:
            return self._msg


class BoundedQueue(Generic[M]):
    """FIFO of at most `depth` messages; when full the OLDEST is dropped and counted. `wake` is
    called after each put, or only for the messages `wake_if` accepts."""

    def __init__(
        self,
        depth: int,
        wake: Callable[[], None] | None = None,
        wake_if: Callable[[M], bool] | None = None,
    ) -> None:
        self._q: collections.deque[M] = collections.deque(maxlen=depth)
        self._lock = threading.Lock()
        self._wake = wake
        self._wake_if = wake_if
        self.dropped = 0
        self.received = 0

    def put(self, msg: M) -> None:
        with self._lock:
            if len(self._q) == self._q.maxlen:
                self.dropped += 1
            self._q.append(msg)
            self.received += 1
        if self._wake and (self._wake_if is None or self._wake_if(msg)):
            self._wake()

    def get(self) -> M | None:
        with self._lock:
            return self._q.popleft() if self._q else None

    def drain(self) -> Iterator[M]:
        while (m := self.get()) is not None:
            yield m

    def __len__(self) -> int:
        return len(self._q)


class Sink(Protocol):
    def put(self, msg: Any) -> None: ...


RawCallback = Callable[[str, str, bytes], None]  # (key, encoding, payload)


# ---------------------------------------------------------------------------------------------
# Publishers and buses


def new_session() -> int:
    """A publisher's incarnation id, the wall-clock ns of its creation: a restarted process
    (same source name, seq from 1 again) is told apart from a replay of the old one."""
    return time.time_ns()


class TypedPublisher(Generic[M]):
    """Stamps (robot time, seq, source, session) and publishes one topic's messages."""

    def __init__(self, topic: Topic, key: str, source: str, put: Callable[[bytes], None]):
        self.topic, self.key, self.source = topic, key, source
        self._put = put
        self.seq = 0
        self.session = new_session()

    def publish(self, msg: M, stamp_ns: int) -> None:
        if not isinstance(msg, self.topic.msg):
            raise TypeError(f"{self.key} carries {self.topic.type_name}, got {type(msg).__name__}")
        self.seq += 1
        h = msg.header
        h.stamp_ns, h.seq, h.source, h.session = int(stamp_ns), self.seq, self.source, self.session
        self._put(msg.SerializeToString())


class Bus(Protocol):
    keys: Keys
    rejects: Rejects
    clock: RobotClock

    def publisher(self, topic: Topic) -> TypedPublisher: ...
    def subscribe(self, topic: Topic, sink: Sink, *, max_age_s: float | None = ...) -> None: ...
    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> None: ...
    def put_raw(self, topic: Topic, payload: bytes) -> None: ...
    def declare_token(self, service: str) -> None: ...
    def watch_liveliness(self, callback: Callable[[str, bool], None]) -> None: ...
    def close(self) -> None: ...


class _BusBase:
    """What both buses share: validation set-up and the default age bound."""

    def __init__(self, keys: Keys, source: str, deployment: Deployment):
        self.keys, self.source, self.deployment = keys, source, deployment
        self.rejects = Rejects()
        self.clock = RobotClock(round(deployment.validation.max_future_s * 1e9))
        self.lossless = False  # ZenohBus: publishers declared from now on wait, never drop
        self._closed = False

    def _validator(self, topic: Topic, max_age_s: float | object | None) -> Validator:
        if max_age_s is _DEFAULT:
            max_age_s = self.deployment.validation.max_age_s if topic.periodic else None
        return Validator(
            topic,
            self.rejects,
            self.clock,
            None if max_age_s is None else round(max_age_s * 1e9),
            self.deployment.validation.check_sequence,
        )

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_DEFAULT: Any = object()


def zenoh_config(deployment: Deployment, service: str):
    """zenoh.Config for one service: peer, explicit locators, scouting as configured."""
    import zenoh

    z = deployment.zenoh
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(z.mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(z.multicast_scouting))
    c.insert_json5("scouting/gossip/enabled", json.dumps(z.gossip_scouting))
    c.insert_json5("listen/endpoints", json.dumps(deployment.listen_of(service)))
    c.insert_json5("connect/endpoints", json.dumps(deployment.connect_of(service)))
    c.insert_json5("connect/timeout_ms", json.dumps(z.connect_timeout_ms))
    c.insert_json5("connect/exit_on_failure", "false")
    # A burst of express messages (the plant's sensors of one tick) takes one batch each: room
    # for more than zenoh's default 2 before a starved TX thread makes them drop (after 1 ms).
    c.insert_json5("transport/link/tx/queue/size/real_time", str(TX_QUEUE_BATCHES))
    return c


TX_QUEUE_BATCHES = 16  # zenoh's maximum
_OPEN_SESSIONS: set[Any] = set()
_OPEN_LOCK = threading.Lock()


def open_session(deployment: Deployment, service: str):
    """Open a Zenoh session for `service`; it is also closed at interpreter exit."""
    import zenoh

    s = zenoh.open(zenoh_config(deployment, service))
    with _OPEN_LOCK:
        _OPEN_SESSIONS.add(s)
    return s


def close_session(session) -> None:
    with _OPEN_LOCK:
        _OPEN_SESSIONS.discard(session)
    with contextlib.suppress(Exception):
        session.close()


@atexit.register
def _close_all_sessions() -> None:  # a process that never closed its session can hang at exit
    with _OPEN_LOCK:
        sessions = list(_OPEN_SESSIONS)
    for s in sessions:
        close_session(s)


class ZenohBus(_BusBase):
    """The bus over a Zenoh session (one per process). `lossless` (lockstep): a publisher whose
    queue is full waits instead of dropping (zenoh's BLOCK congestion control), so nothing is
    lost however starved the machine; real time keeps DROP (a late sample is not waited for)."""

    def __init__(
        self, deployment: Deployment, keys: Keys, service: str, session=None, lossless=False
    ):
        super().__init__(keys, service, deployment)
        self.lossless = lossless  # run_service sets it from the mode (lockstep: True)
        self._own_session = session is None
        self.session = session if session is not None else open_session(deployment, service)
        self._entities: list[Any] = []

    def publisher(self, topic: Topic) -> TypedPublisher:
        import zenoh

        key = self.keys.key(topic)
        pub = self.session.declare_publisher(
            key,
            encoding=zenoh.Encoding(encoding_of(topic.msg)),
            # periodic control-loop streams skip batching; the latest value matters most
            express=topic.periodic,
            priority=zenoh.Priority.REAL_TIME if topic.periodic else zenoh.Priority.DATA,
            congestion_control=(
                zenoh.CongestionControl.BLOCK if self.lossless else zenoh.CongestionControl.DROP
            ),
        )
        self._entities.append(pub)
        return TypedPublisher(
            topic, key, self.source, lambda b: None if self._closed else pub.put(b)
        )

    def put_raw(self, topic: Topic, payload: bytes) -> None:
        """Publish bytes under a topic's key and type tag, unchecked (tests of bad input)."""
        import zenoh

        self.session.put(
            self.keys.key(topic), payload, encoding=zenoh.Encoding(encoding_of(topic.msg))
        )

    def put_raw_encoded(self, topic: Topic, payload: bytes, encoding: str) -> None:
        import zenoh

        self.session.put(self.keys.key(topic), payload, encoding=zenoh.Encoding(encoding))

    def subscribe(self, topic: Topic, sink: Sink, *, max_age_s: float | None = _DEFAULT) -> None:
        v = self._validator(topic, max_age_s)

        def on_sample(sample) -> None:
            if self._closed:
                return
            msg = v.accept(str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes())
            if msg is not None:
                sink.put(msg)

        self._entities.append(self.session.declare_subscriber(self.keys.key(topic), on_sample))

    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> None:
        def on_sample(sample) -> None:
            if not self._closed:
                callback(str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes())

        self._entities.append(self.session.declare_subscriber(key_expr, on_sample))

    def declare_token(self, service: str) -> None:
        self._entities.append(
            self.session.liveliness().declare_token(self.keys.liveliness(service))
        )

    def watch_liveliness(self, callback: Callable[[str, bool], None]) -> None:
        import zenoh

        def on_sample(sample) -> None:
            if not self._closed:
                name = self.keys.service_of_liveliness(str(sample.key_expr))
                callback(name, sample.kind == zenoh.SampleKind.PUT)

        self._entities.append(
            self.session.liveliness().declare_subscriber(
                self.keys.liveliness_any(), on_sample, history=True
            )
        )

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for e in reversed(self._entities):
            with contextlib.suppress(Exception):
                e.undeclare()
        self._entities.clear()
        if self._own_session:
            close_session(self.session)


def _key_matches(pattern: str, key: str) -> bool:
    """Zenoh key-expression match of a concrete key against `*` / `**` patterns."""
    p, k = pattern.split("/"), key.split("/")

    def m(i: int, j: int) -> bool:
        if i == len(p):
            return j == len(k)
        if p[i] == "**":
            return any(m(i + 1, jj) for jj in range(j, len(k) + 1))
        return j < len(k) and (p[i] == "*" or p[i] == k[j]) and m(i + 1, j + 1)

    return m(0, 0)


class LocalHub:
    """The in-process 'network' that LocalBus endpoints share (single-process mode)."""

    def __init__(self) -> None:
        self._subs: list[tuple[str, RawCallback]] = []
        self._routes: dict[str, list[RawCallback]] = {}  # key -> matching callbacks (cache)
        self._alive: dict[str, int] = {}
        self._watchers: list[Callable[[str, bool], None]] = []
        self._lock = threading.RLock()
        self.puts = 0  # messages delivered so far (a runner's "did anything move?")

    def put(self, key: str, encoding: str, payload: bytes) -> None:
        with self._lock:
            self.puts += 1
            route = self._routes.get(key)
            if route is None:  # matching is costly: once per key until subscriptions change
                route = [cb for pattern, cb in self._subs if _key_matches(pattern, key)]
                self._routes[key] = route
        for cb in route:
            cb(key, encoding, payload)

    def subscribe(self, pattern: str, cb: RawCallback) -> Callable[[], None]:
        entry = (pattern, cb)
        with self._lock:
            self._subs.append(entry)
            self._routes.clear()
        return lambda: self._remove(entry)

    def _remove(self, entry) -> None:
        with self._lock, contextlib.suppress(ValueError):
            self._subs.remove(entry)
            self._routes.clear()

    def token(self, name: str, alive: bool) -> None:
        with self._lock:
            n = self._alive.get(name, 0) + (1 if alive else -1)
            self._alive[name] = n
            changed = (n == 1 and alive) or (n == 0 and not alive)
            watchers = list(self._watchers)
        if changed:
            for w in watchers:
                w(name, alive)

    def watch(self, cb: Callable[[str, bool], None]) -> None:
        with self._lock:
            self._watchers.append(cb)
            alive = [n for n, c in self._alive.items() if c > 0]
        for n in alive:  # history, as zenoh's liveliness subscriber gives
            cb(n, True)


class LocalBus(_BusBase):
    """In-process bus: the same interface and checks as ZenohBus, synchronous delivery."""

    def __init__(self, hub: LocalHub, deployment: Deployment, keys: Keys, service: str):
        super().__init__(keys, service, deployment)
        self.hub = hub
        self._undo: list[Callable[[], None]] = []

    def publisher(self, topic: Topic) -> TypedPublisher:
        key, enc = self.keys.key(topic), encoding_of(topic.msg)
        return TypedPublisher(
            topic, key, self.source, lambda b: None if self._closed else self.hub.put(key, enc, b)
        )

    def put_raw(self, topic: Topic, payload: bytes) -> None:
        self.hub.put(self.keys.key(topic), encoding_of(topic.msg), payload)

    def put_raw_encoded(self, topic: Topic, payload: bytes, encoding: str) -> None:
        self.hub.put(self.keys.key(topic), encoding, payload)

    def subscribe(self, topic: Topic, sink: Sink, *, max_age_s: float | None = _DEFAULT) -> None:
        v = self._validator(topic, max_age_s)

        def on_raw(key: str, encoding: str, payload: bytes) -> None:
            if not self._closed and (msg := v.accept(key, encoding, payload)) is not None:
                sink.put(msg)

        self._undo.append(self.hub.subscribe(self.keys.key(topic), on_raw))

    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> None:
        self._undo.append(self.hub.subscribe(key_expr, callback))

    def declare_token(self, service: str) -> None:
        self.hub.token(service, True)
        self._undo.append(lambda: self.hub.token(service, False))

    def watch_liveliness(self, callback: Callable[[str, bool], None]) -> None:
        self.hub.watch(callback)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for undo in reversed(self._undo):
            undo()
        self._undo.clear()
