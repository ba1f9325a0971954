"""Receive-side checks of every message (both buses use them): the type tag, decoding, the
header, NaN/inf anywhere, stale or far-future robot time, and the sequence. Whatever fails is
counted in `Rejects` (by key and reason) and never handed on.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import DecodeError, Message

from wblc_hil.services.runtime.keys import Topic

log = logging.getLogger("wblc.transport")

M = TypeVar("M", bound=Message)

ENCODING_PREFIX = "application/protobuf;"
REASONS = ("schema", "decode", "nonfinite", "stale", "sequence")


def encoding_of(msg_type: type[Message]) -> str:
    """Zenoh encoding string carrying the protobuf type tag: 'application/protobuf;wblc_hil.Imu'."""
    return ENCODING_PREFIX + msg_type.DESCRIPTOR.full_name


def type_of_encoding(encoding: str) -> str | None:
    return encoding[len(ENCODING_PREFIX) :] if encoding.startswith(ENCODING_PREFIX) else None


# ---------------------------------------------------------------------------------------------
# Validation


def _float_fields(desc) -> tuple[list, list]:
    """(float fields, message fields) of a descriptor; cached on first use."""
    cached = _FIELD_CACHE.get(desc.full_name)
    if cached is None:
        floats, subs = [], []
        for f in desc.fields:
            if f.type in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
                floats.append(f)
            elif f.type == FieldDescriptor.TYPE_MESSAGE:
                subs.append(f)
        cached = (floats, subs)
        _FIELD_CACHE[desc.full_name] = cached
    return cached


_FIELD_CACHE: dict[str, tuple[list, list]] = {}


def _is_repeated(f) -> bool:
    # protobuf >= 5 has is_repeated; older runtimes only label.
    return f.is_repeated if hasattr(f, "is_repeated") else f.label == FieldDescriptor.LABEL_REPEATED


def first_nonfinite(msg: Message, path: str = "") -> str | None:
    """Dotted path of the first NaN/inf float in `msg` (recursively), or None if all finite."""
    if _all_finite(msg):
        return None
    return _first_nonfinite(msg, path)


def _first_nonfinite(msg: Message, path: str) -> str | None:
    floats, subs = _float_fields(msg.DESCRIPTOR)
    for f in floats:
        v = getattr(msg, f.name)
        if _is_repeated(f):
            if not all(map(math.isfinite, v)):
                i = next(i for i, x in enumerate(v) if not math.isfinite(x))
                return f"{path}{f.name}[{i}]"
        elif not math.isfinite(v):
            return f"{path}{f.name}"
    for f in subs:
        if _is_repeated(f):
            for i, sub in enumerate(getattr(msg, f.name)):
                bad = _first_nonfinite(sub, f"{path}{f.name}[{i}].")
                if bad:
                    return bad
        elif msg.HasField(f.name):
            bad = _first_nonfinite(getattr(msg, f.name), f"{path}{f.name}.")
            if bad:
                return bad
    return None


def _all_finite(msg: Message) -> bool:
    """Fast test that every float of `msg` is finite: a repeated field is summed in C (a sum is
    finite if every term is; a NaN or inf makes it not finite). False can also mean a finite sum
    overflowed: `first_nonfinite` then scans exactly, so the result is exact either way."""
    return _checker(msg.DESCRIPTOR)(msg)


_CHECKERS: dict[str, Callable[[Message], bool]] = {}


def _checker(desc) -> Callable[[Message], bool]:
    """A per-type finiteness test, built once from the descriptor as one generated function:
    the scalar floats of the message and of its singular submessages are summed in one
    expression, each repeated float field with sum() over a list copy (`[:]`: one C call,
    where iterating the protobuf container costs 3x), repeated submessages in a loop (unset
    submessages read as their all-zero defaults, which are finite). Each submessage is read
    once into a local (an attribute read of a upb message costs ~0.1 us). One function call
    per message instead of one per field: a GroundTruth has 40 floats in 12 submessages."""
    chk = _CHECKERS.get(desc.full_name)
    if chk is None:
        lines = ["def check(m):"]
        _emit(desc, "m", lines, 1, [0])
        lines.append("    return True")
        env: dict = {"isfinite": math.isfinite}
        exec("\n".join(lines), env)  # the source is built from a protobuf descriptor only
        chk = _CHECKERS[desc.full_name] = env["check"]
    return chk


def _emit(desc, expr: str, lines: list[str], indent: int, counter: list[int]) -> None:
    """The checks of one message `expr` (and of its singular submessages, bound to locals)."""
    pad = "    " * indent
    scalars: list[str] = []
    repeated: list[str] = []  # repeated float fields
    loops: list[tuple] = []  # repeated submessages with floats: (type, expression)

    def walk(d, e: str, depth: int) -> None:
        if depth > 8:
            raise ValueError(f"{desc.full_name}: nesting too deep for the finiteness check")
        floats, subs = _float_fields(d)
        for f in floats:
            (repeated if _is_repeated(f) else scalars).append(f"{e}.{f.name}")
        for f in subs:
            if not _has_floats(f.message_type):
                continue
            if _is_repeated(f):
                loops.append((f.message_type, f"{e}.{f.name}"))
            else:
                counter[0] += 1
                var = f"v{counter[0]}"
                lines.append(f"{pad}{var} = {e}.{f.name}")
                walk(f.message_type, var, depth + 1)

    walk(desc, expr, 0)
    terms = scalars + [f"sum({e}[:])" for e in repeated]
    if terms:  # one test for all: a sum is finite if every term is
        lines += [f"{pad}if not isfinite({' + '.join(terms)}):", f"{pad}    return False"]
    for d, e in loops:
        counter[0] += 1
        var = f"x{counter[0]}"
        lines.append(f"{pad}for {var} in {e}:")
        _emit(d, var, lines, indent + 1, counter)


def _has_floats(desc, depth: int = 0) -> bool:
    floats, subs = _float_fields(desc)
    return bool(floats) or (depth < 8 and any(_has_floats(f.message_type, depth + 1) for f in subs))


class Rejects:
    """Thread-safe counts of rejected messages per (key, reason)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: collections.Counter[tuple[str, str]] = collections.Counter()
        self._details: dict[tuple[str, str], str] = {}
        self.last: str = ""

    def add(self, key: str, reason: str, detail: str = "") -> None:
        with self._lock:
            self._counts[(key, reason)] += 1
            self._details[(key, reason)] = detail
            self.last = f"{key}: {reason}{': ' + detail if detail else ''}"

    def detail(self, key: str, reason: str) -> str:
        """The latest detail given for (key, reason)."""
        with self._lock:
            return self._details.get((key, reason), "")

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())

    def by_reason(self) -> dict[str, int]:
        out: dict[str, int] = {}
        with self._lock:
            for (_, reason), n in self._counts.items():
                out[reason] = out.get(reason, 0) + n
        return out

    def items(self) -> list[tuple[str, str, int]]:
        with self._lock:
            return [(k, r, n) for (k, r), n in sorted(self._counts.items())]


class RobotClock:
    """The receiver's robot clock: the newest robot time (ns) of any accepted periodic message,
    or a time the service sets itself (e.g. the plant's sim time). Monotone.

    `admit` guards it against one bad stamp: a message more than `max_future_ns` ahead may
    move the clock only once a second source has jumped to the same time (a real jump, e.g.
    after a stall, shows in every stream; a stray wall-clock stamp or a leftover process from
    another run is one source)."""

    def __init__(self, max_future_ns: int | None = None) -> None:
        self._lock = threading.Lock()
        self._now: int | None = None
        self.max_future_ns = max_future_ns
        self._jump: tuple[int, str] | None = None  # the last unconfirmed jump: stamp, source

    def admit(self, stamp_ns: int, source: str) -> bool:
        """Whether a periodic message stamped `stamp_ns` by `source` may be taken."""
        with self._lock:
            far = self.max_future_ns
            if self._now is None or far is None or stamp_ns - self._now <= far:
                return True
            jump = self._jump
            if jump is not None and jump[1] != source and abs(stamp_ns - jump[0]) <= far:
                self._jump = None
                return True
            self._jump = (stamp_ns, source)
            return False

    def observe(self, stamp_ns: int) -> None:
        with self._lock:
            if self._now is None or stamp_ns > self._now:
                self._now = stamp_ns

    def now_ns(self) -> int | None:
        return self._now


MAX_SESSIONS = 4  # sessions remembered per (key, source)


@dataclass
class Validator:
    """Receive-side checks of one subscription. Called by the one thread that consumes the
    subscription (the service's loop), so it keeps its state without a lock."""

    topic: Topic
    rejects: Rejects
    clock: RobotClock | None = None
    max_age_ns: int | None = None  # None: no staleness check (event topics)
    check_sequence: bool = True

    def __post_init__(self) -> None:
        # (key, source) -> session -> (seq, stamp) of its last accepted message
        self._last: dict[tuple[str, str], dict[int, tuple[int, int]]] = {}
        self.restarts = 0  # sources seen again under a new session
        self._tag = self.topic.type_name
        self._encoding = ENCODING_PREFIX + self._tag  # the one encoding that carries the tag
        self._msg = self.topic.msg
        self._desc = self._msg.DESCRIPTOR
        self._stamped = "header" in self._desc.fields_by_name
        self._finite = _checker(self._desc)
        self._periodic_clock = self.clock if self.topic.periodic else None

    def _in_sequence(self, key: str, source: str, session: int, seq: int, stamp: int) -> bool:
        """Per (key, source), each session's seq must grow and its stamps never go back. A new
        session of a source (a restarted process counts seq from 1 again) is taken once robot
        time moved past everything that source sent: new, not a replay. The older sessions
        stay checked on their own, so a second session under the same name (a leaked
        credential) cannot make the first one's messages look out of order."""
        sessions = self._last.get((key, source))
        if sessions is None:
            sessions = self._last[(key, source)] = {}
        last = sessions.get(session)
        if last is None:
            newest = max((st for _, st in sessions.values()), default=None)
            if newest is not None:
                if stamp <= newest:
                    self.rejects.add(
                        key, "sequence", f"new session {session} of {source} at stamp {stamp} "
                        f"<= {newest}: a replay"
                    )  # fmt: skip
                    return False
                self.restarts += 1
                log.warning("%s from %s: a new session (%d) at stamp %d; seq restarts",
                            key, source, session, stamp)  # fmt: skip
                if len(sessions) >= MAX_SESSIONS:  # keep the most recently heard ones
                    del sessions[min(sessions, key=lambda k: sessions[k][1])]
        elif seq <= last[0] or stamp < last[1]:
            self.rejects.add(key, "sequence", f"seq {seq} stamp {stamp} after {last[0]} {last[1]}")
            return False
        sessions[session] = (seq, stamp)
        return True

    def accept(self, key: str, encoding: str, payload: bytes) -> Message | None:
        """The decoded message if it passes every check, else None (and the reject is counted)."""
        if encoding != self._encoding:
            tag = type_of_encoding(encoding)
            self.rejects.add(key, "schema", f"type tag {tag!r}, expected {self._tag}")
            return None
        msg = self._msg()
        try:
            msg.ParseFromString(payload)
        except (DecodeError, ValueError) as e:
            self.rejects.add(key, "decode", str(e))
            return None
        if not self._stamped:
            bad = first_nonfinite(msg)
            if bad:
                self.rejects.add(key, "nonfinite", bad)
                return None
            return msg  # foxglove types: schema + finiteness only
        h = msg.header
        seq = h.seq  # (each header field read once: a upb read costs ~0.1 us)
        if seq == 0 or not msg.HasField("header"):
            self.rejects.add(key, "schema", "missing header or seq 0")
            return None
        if not self._finite(msg):  # (_all_finite, its checker looked up once)
            bad = _first_nonfinite(msg, "")
            if bad:
                self.rejects.add(key, "nonfinite", bad)
                return None
        stamp, source = h.stamp_ns, h.source
        clock = self._periodic_clock
        if clock is not None and not clock.admit(stamp, source):
            self.rejects.add(key, "future", f"stamp {stamp} ns, clock {clock.now_ns()} ns")
            return None
        if self.max_age_ns is not None and self.clock is not None:
            now = self.clock.now_ns()
            if now is not None and now - stamp > self.max_age_ns:
                self.rejects.add(key, "stale", f"stamp {stamp} ns, clock {now} ns")
                return None
        if self.check_sequence and not self._in_sequence(key, source, h.session, seq, stamp):
            return None
        if clock is not None:
            clock.observe(stamp)
        return msg
