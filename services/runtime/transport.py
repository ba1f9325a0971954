"""Typed, validated pub/sub over Zenoh (or an in-process bus with the same interface).

- `open_session(deployment, process)`: a Zenoh peer session with multicast scouting off and
  the deployment's explicit listen/connect locators; one per OS process, shared by the
  services the process runs (Zenoh delivers between them in the publishing call).
- `ZenohBus` / `LocalBus`: one per service: `publisher(topic)`, `subscribe(topic, ...)`,
  `subscribe_raw(...)`, `declare_token(service)`, `watch_liveliness(cb)`, `close()`.
  `LocalBus` delivers the same serialized bytes synchronously to in-process subscribers, so a
  single-process run sees exactly what a multi-process run sees.
- A `Subscription` (services.runtime.inbox) holds the raw samples of one topic. The
  receiving thread (Zenoh's) only checks the size (and the sender, if one is reserved) and
  appends the bytes; decoding and every other check (`Validator`) run
  when the service takes them, in its own loop: a flood or a slow decode never holds the
  GIL in a callback, and what is rejected is counted in the service's `Rejects`.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import logging
import secrets
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, Generic, Protocol, TypeVar

from google.protobuf.message import Message

from wblc_hil.services.config.deployment import Deployment
from wblc_hil.services.runtime.inbox import BoundedQueue, RawPull, Subscription
from wblc_hil.services.runtime.keys import Keys, Topic
from wblc_hil.services.runtime.stages import ENCODE, SEND, STAGES, clock
from wblc_hil.services.runtime.validation import (
    Rejects,
    RobotClock,
    Validator,
    encoding_of,
)

log = logging.getLogger("wblc.transport")

M = TypeVar("M", bound=Message)
RawCallback = Callable[[str, str, bytes], None]  # (key, encoding, payload)


# ---------------------------------------------------------------------------------------------
# Publishers and buses


def new_session() -> int:
    """A publisher's incarnation id: a restarted process (same source name, seq from 1 again)
    is told apart from a replay of the old one. Random (63 bits), so whoever holds a credential
    but never saw the stream cannot guess the controller's."""
    return secrets.randbits(63) or 1


class TypedPublisher(Generic[M]):
    """Stamps (robot time, seq, source, session) and publishes one topic's messages."""

    def __init__(self, topic: Topic, key: str, source: str, put: Callable[[bytes], None]):
        self.topic, self.key, self.source = topic, key, source
        self._put = put
        self._type = topic.msg
        self.seq = 0
        self.session = new_session()

    def publish(self, msg: M, stamp_ns: int) -> None:
        if type(msg) is not self._type:
            raise TypeError(f"{self.key} carries {self.topic.type_name}, got {type(msg).__name__}")
        self.seq += 1
        h = msg.header
        h.stamp_ns, h.seq, h.source, h.session = int(stamp_ns), self.seq, self.source, self.session
        t0 = clock()
        data = msg.SerializeToString()
        t1 = clock()
        self._put(data)
        row = STAGES.now
        row[ENCODE] += t1 - t0
        row[SEND] += clock() - t1


class Bus(Protocol):
    keys: Keys
    rejects: Rejects
    clock: RobotClock

    def publisher(self, topic: Topic) -> TypedPublisher: ...
    def subscribe(
        self,
        topic: Topic,
        *,
        depth: int = ...,
        latest: bool = ...,
        wake: Callable[[], None] | None = ...,
        max_age_s: float | None = ...,
        pull: bool = ...,
    ) -> Subscription: ...
    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> None: ...
    def put_raw(self, topic: Topic, payload: bytes) -> None: ...
    def declare_token(self, service: str) -> None: ...
    def watch_liveliness(self, callback: Callable[[str, bool], None]) -> None: ...
    def close(self) -> None: ...


_DEFAULT: Any = object()


class _BusBase:
    """What both buses share: validation set-up and the default age bound."""

    def __init__(self, keys: Keys, source: str, deployment: Deployment):
        self.keys, self.source, self.deployment = keys, source, deployment
        self.rejects = Rejects()
        self.clock = RobotClock(round(deployment.validation.max_future_s * 1e9))
        self.lossless = False  # ZenohBus: publishers declared from now on wait, never drop
        self._closed = False

    def _subscription(
        self, topic: Topic, depth: int | None, latest: bool, wake, max_age_s
    ) -> Subscription:
        v = self.deployment.validation
        if max_age_s is _DEFAULT:
            max_age_s = v.max_age_s if topic.periodic else None
        validator = Validator(
            topic,
            self.rejects,
            self.clock,
            None if max_age_s is None else round(max_age_s * 1e9),
            v.check_sequence,
        )
        depth = depth or self.deployment.runtime.queue_depth
        return Subscription(validator, depth, wake, latest=latest, max_bytes=v.max_message_bytes)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def zenoh_config(deployment: Deployment, process: str, identity: Path | None = None):
    """zenoh.Config for one process: peer, explicit locators, scouting as configured; with
    security on, mTLS with the process's own certificate (`identity`: its directory) and the
    deployment's access-control list (services.runtime.security)."""
    import zenoh

    from wblc_hil.services.runtime.security import SecurityError, acl_config, tls_config

    z = deployment.zenoh
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(z.mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(z.multicast_scouting))
    c.insert_json5("scouting/gossip/enabled", json.dumps(z.gossip_scouting))
    c.insert_json5("listen/endpoints", json.dumps(deployment.listen_of(process)))
    c.insert_json5("connect/endpoints", json.dumps(deployment.connect_of(process)))
    c.insert_json5("connect/timeout_ms", json.dumps(z.connect_timeout_ms))
    c.insert_json5("connect/exit_on_failure", "false")
    # A burst of express messages (the robot's messages of one tick) takes one batch each: room
    # for more than zenoh's default 2 before a starved TX thread makes them drop (after 1 ms).
    c.insert_json5("transport/link/tx/queue/size/real_time", str(TX_QUEUE_BATCHES))
    if deployment.security.on:
        if identity is None:
            raise SecurityError(
                f"process '{process}': deployment '{deployment.name}' has security on (mTLS) "
                "and needs this process's identity (--identity DIR, made by `wblc-hil deploy "
                "keys` or by `wblc-hil up`)"
            )
        c.insert_json5("transport/link/tls", json.dumps(tls_config(Path(identity))))
        acl = acl_config(deployment.prefix, deployment.processes)
        c.insert_json5("access_control", json.dumps(acl))
    else:
        _warn_insecure(deployment, process)
    return c


def _warn_insecure(deployment: Deployment, process: str) -> None:
    log.warning(
        "SECURITY OFF (deployment '%s', process '%s'): no authentication, no access control; "
        "any process that reaches these endpoints can command the joints",
        deployment.name, process,
    )  # fmt: skip


TX_QUEUE_BATCHES = 16  # zenoh's maximum
_OPEN_SESSIONS: set[Any] = set()
_OPEN_LOCK = threading.Lock()


def open_session(deployment: Deployment, process: str, identity: Path | None = None):
    """Open the Zenoh session of one process; it is also closed at interpreter exit."""
    import zenoh

    s = zenoh.open(zenoh_config(deployment, process, identity))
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
    """One service's bus over a Zenoh session (its own, or its process's, shared).

    `lossless` (lockstep): a publisher whose queue is full waits instead of dropping (zenoh's
    BLOCK congestion control), so nothing is lost however starved the machine; real time keeps
    DROP (a late sample is not waited for)."""

    def __init__(
        self,
        deployment: Deployment,
        keys: Keys,
        service: str,
        session=None,
        lossless=False,
        process: str | None = None,
        identity: Path | None = None,
    ):
        super().__init__(keys, service, deployment)
        self.lossless = lossless  # the runner sets it from the mode (lockstep: True)
        self._own_session = session is None
        if session is None:
            session = open_session(deployment, process or service, identity)
        self.session = session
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
        put = pub.put

        def send(payload: bytes) -> None:
            if not self._closed:
                put(payload)

        return TypedPublisher(topic, key, self.source, send)

    def put_raw(self, topic: Topic, payload: bytes) -> None:
        """Publish bytes under a topic's key and type tag, unchecked (tests of bad input)."""
        self.put_raw_encoded(topic, payload, encoding_of(topic.msg))

    def put_raw_encoded(self, topic: Topic, payload: bytes, encoding: str) -> None:
        import zenoh

        self.session.put(self.keys.key(topic), payload, encoding=zenoh.Encoding(encoding))

    def subscribe(
        self,
        topic: Topic,
        *,
        depth: int | None = None,
        latest: bool = False,
        wake: Callable[[], None] | None = None,
        max_age_s: float | None = _DEFAULT,
        pull: bool = False,
    ) -> Subscription:
        """`pull`: the samples wait in a Zenoh ring of the subscription's depth, taken when the
        service reads (Subscription.pull): no callback, no wake per sample."""
        sub = self._subscription(topic, depth, latest, wake, max_age_s)
        key = self.keys.key(topic)
        offer = sub.offer
        exact = "*" not in key
        if pull:
            import zenoh

            ring = 1 if latest else (depth or self.deployment.runtime.queue_depth)
            z = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(ring))
            self._entities.append(z)
            recv = z.try_recv

            def try_recv() -> tuple[str, str, bytes] | None:
                s = recv()
                if s is None or self._closed:
                    return None
                return key if exact else str(s.key_expr), str(s.encoding), s.payload.to_bytes()

            sub.pull(try_recv)
            return sub

        def on_sample(sample) -> None:
            if not self._closed:
                k = key if exact else str(sample.key_expr)
                offer(k, str(sample.encoding), sample.payload.to_bytes())

        self._entities.append(self.session.declare_subscriber(key, on_sample))
        return sub

    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> None:
        def on_sample(sample) -> None:
            if not self._closed:
                callback(str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes())

        self._entities.append(self.session.declare_subscriber(key_expr, on_sample))

    def subscribe_pull(self, key_expr: str, depth: int) -> RawPull:
        """Raw samples kept by Zenoh itself (a ring of `depth` in its own threads: no Python
        call per sample, the oldest dropped when full), taken with `drain()` when the service
        wants them. For a consumer off the control path (the recorder): a callback per sample
        costs a GIL hand-off each, ~15 us, seven times a tick."""
        import zenoh

        sub = self.session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(depth))
        self._entities.append(sub)
        return RawPull(sub.try_recv)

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
        route = self._routes.get(key)
        if route is None:  # matching is costly: once per key until subscriptions change
            with self._lock:
                route = [cb for pattern, cb in self._subs if _key_matches(pattern, key)]
                self._routes[key] = route
        self.puts += 1
        for cb in route:
            cb(key, encoding, payload)

    def subscribe(self, pattern: str, cb: RawCallback) -> Callable[[], None]:
        entry = (pattern, cb)
        with self._lock:
            self._subs.append(entry)
            self._routes = {}
        return lambda: self._remove(entry)

    def _remove(self, entry) -> None:
        with self._lock, contextlib.suppress(ValueError):
            self._subs.remove(entry)
            self._routes = {}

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
        put = self.hub.put

        def send(payload: bytes) -> None:
            if not self._closed:
                put(key, enc, payload)

        return TypedPublisher(topic, key, self.source, send)

    def put_raw(self, topic: Topic, payload: bytes) -> None:
        self.hub.put(self.keys.key(topic), encoding_of(topic.msg), payload)

    def put_raw_encoded(self, topic: Topic, payload: bytes, encoding: str) -> None:
        self.hub.put(self.keys.key(topic), encoding, payload)

    def subscribe(
        self,
        topic: Topic,
        *,
        depth: int | None = None,
        latest: bool = False,
        wake: Callable[[], None] | None = None,
        max_age_s: float | None = _DEFAULT,
        pull: bool = False,
    ) -> Subscription:
        """`pull`: delivered in place as ever (an in-process hand-off costs no hop), never
        waking the service."""
        sub = self._subscription(topic, depth, latest, None if pull else wake, max_age_s)
        offer = sub.offer

        def on_raw(key: str, encoding: str, payload: bytes) -> None:
            if not self._closed:
                offer(key, encoding, payload)

        self._undo.append(self.hub.subscribe(self.keys.key(topic), on_raw))
        return sub

    def subscribe_raw(self, key_expr: str, callback: RawCallback) -> None:
        self._undo.append(self.hub.subscribe(key_expr, callback))

    def subscribe_pull(
        self, key_expr: str, depth: int, wake: Callable[[], None] | None = None
    ) -> RawPull:
        """As ZenohBus.subscribe_pull; in one process the samples wait in a bounded deque, and
        `wake` lets the in-process runner step the consumer."""
        q: BoundedQueue[tuple[str, str, bytes]] = BoundedQueue(depth, wake)
        self._undo.append(self.hub.subscribe(key_expr, lambda k, e, p: q.put((k, e, p))))
        return RawPull(None, q)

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
