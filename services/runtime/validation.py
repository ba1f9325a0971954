"""Receive-side checks of every message (both buses use them): the type tag, decoding, the
header, NaN/inf anywhere, stale or far-future robot time, and the sequence. Whatever fails is
counted in `Rejects` (by key and reason) and never handed on.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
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
                bad = first_nonfinite(sub, f"{path}{f.name}[{i}].")
                if bad:
                    return bad
        elif msg.HasField(f.name):
            bad = first_nonfinite(getattr(msg, f.name), f"{path}{f.name}.")
            if bad:
                return bad
    return None


class Rejects:
    """Thread-safe counts of rejected messages per (key, reason)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: collections.Counter[tuple[str, str]] = collections.Counter()
        self.last: str = ""

    def add(self, key: str, reason: str, detail: str = "") -> None:
        with self._lock:
            self._counts[(key, reason)] += 1
            self.last = f"{key}: {reason}{': ' + detail if detail else ''}"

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


@dataclass
class Validator:
    """Receive-side checks for one subscription (issue 5 item 7)."""

    topic: Topic
    rejects: Rejects
    clock: RobotClock | None = None
    max_age_ns: int | None = None  # None: no staleness check (event topics)
    check_sequence: bool = True

    def __post_init__(self) -> None:
        # (key, source) -> (seq, stamp, session) of the last accepted message
        self._last: dict[tuple[str, str], tuple[int, int, int]] = {}
        self._lock = threading.Lock()
        self.restarts = 0  # sources seen again under a new session

    def accept(self, key: str, encoding: str, payload: bytes) -> Message | None:
        """The decoded message if it passes every check, else None (and the reject is counted)."""
        tag = type_of_encoding(encoding)
        if tag != self.topic.type_name:
            self.rejects.add(key, "schema", f"type tag {tag!r}, expected {self.topic.type_name}")
            return None
        msg = self.topic.msg()
        try:
            msg.ParseFromString(payload)
        except (DecodeError, ValueError) as e:
            self.rejects.add(key, "decode", str(e))
            return None
        if "header" in msg.DESCRIPTOR.fields_by_name and (
            not msg.HasField("header") or msg.header.seq == 0
        ):
            self.rejects.add(key, "schema", "missing header or seq 0")
            return None
        bad = first_nonfinite(msg)
        if bad:
            self.rejects.add(key, "nonfinite", bad)
            return None
        if "header" not in msg.DESCRIPTOR.fields_by_name:
            return msg  # foxglove types: schema + finiteness only
        h = msg.header
        if self.topic.periodic and self.clock is not None:
            if not self.clock.admit(h.stamp_ns, h.source):
                now = self.clock.now_ns()
                self.rejects.add(key, "future", f"stamp {h.stamp_ns} ns, clock {now} ns")
                return None
        if self.max_age_ns is not None and self.clock is not None:
            now = self.clock.now_ns()
            if now is not None and now - h.stamp_ns > self.max_age_ns:
                self.rejects.add(key, "stale", f"stamp {h.stamp_ns} ns, clock {now} ns")
                return None
        if self.check_sequence:
            with self._lock:
                last = self._last.get((key, h.source))
                if last is not None and h.session != last[2] and h.stamp_ns > last[1]:
                    # the source was restarted (a new session counts seq from 1 again) and
                    # robot time moved on: its messages are new, not replays
                    self.restarts += 1
                    log.warning(
                        "%s from %s: a new session (%d -> %d) at stamp %d; seq restarts",
                        key, h.source, last[2], h.session, h.stamp_ns,
                    )  # fmt: skip
                elif last is not None and (h.seq <= last[0] or h.stamp_ns < last[1]):
                    self.rejects.add(
                        key, "sequence", f"seq {h.seq} stamp {h.stamp_ns} after {last[0]} {last[1]}"
                    )
                    return None
                self._last[(key, h.source)] = (h.seq, h.stamp_ns, h.session)
        if self.topic.periodic and self.clock is not None:
            self.clock.observe(h.stamp_ns)
        return msg
