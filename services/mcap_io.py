"""Read an MCAP log and decode every message by the schema embedded in the file.

Decoding uses only the file (mcap-protobuf-support builds classes from each channel's
FileDescriptorSet), never this package's compiled messages, so it proves the log is
self-describing. A truncated file (crashed recorder: no summary, a torn last chunk) is read
as far as it goes, with a `TruncatedMcapWarning`.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap_protobuf.decoder import DecoderFactory


class TruncatedMcapWarning(UserWarning):
    """The MCAP ended early; the messages before the tear were returned."""


@dataclass(frozen=True)
class Record:
    topic: str
    schema: str  # protobuf full name from the embedded schema
    log_time_ns: int
    message: Any  # decoded with the embedded schema (a dynamic protobuf class)


def read_messages(path: str | Path, topics: list[str] | None = None) -> Iterator[Record]:
    """Every message of `path` in file order, decoded by its embedded schema.

    Uses a linear (streaming) scan, so a file without a summary still reads; if the file is
    torn, warns with TruncatedMcapWarning and stops at the last complete record.
    """
    path = Path(path)
    wanted = set(topics) if topics is not None else None
    with open(path, "rb") as f:
        # A streaming reader does not need the summary/footer; a seeking one would fail on a
        # crashed file before yielding anything.
        from mcap.stream_reader import StreamReader

        reader = _StreamDecoder(StreamReader(f, skip_magic=False))
        try:
            for rec in reader:
                if wanted is None or rec.topic in wanted:
                    yield rec
        except (McapError, EOFError, ValueError, OSError) as e:
            warnings.warn(
                f"{path}: truncated or corrupt MCAP after {reader.count} messages "
                f"({type(e).__name__}: {e})",
                TruncatedMcapWarning,
                stacklevel=2,
            )


class _StreamDecoder:
    """Turns StreamReader records into decoded `Record`s (schemas and channels as they come)."""

    def __init__(self, stream) -> None:
        self.stream = stream
        self.count = 0
        self._factory = DecoderFactory()
        self._schemas: dict[int, Any] = {}
        self._channels: dict[int, Any] = {}
        self._decoders: dict[int, Any] = {}

    def __iter__(self) -> Iterator[Record]:
        from mcap.records import Channel, Message, Schema

        for r in self.stream.records:
            if isinstance(r, Schema):
                self._schemas[r.id] = r
            elif isinstance(r, Channel):
                self._channels[r.id] = r
            elif isinstance(r, Message):
                ch = self._channels[r.channel_id]
                schema = self._schemas[ch.schema_id]
                dec = self._decoders.get(ch.schema_id)
                if dec is None:
                    dec = self._factory.decoder_for(ch.message_encoding, schema)
                    if dec is None:
                        raise ValueError(f"no decoder for encoding {ch.message_encoding!r}")
                    self._decoders[ch.schema_id] = dec
                self.count += 1
                yield Record(ch.topic, schema.name, r.log_time, dec(r.data))


def summary(path: str | Path) -> dict[str, int]:
    """Message count per topic (linear scan; works on truncated files too)."""
    counts: dict[str, int] = {}
    for rec in read_messages(path):
        counts[rec.topic] = counts.get(rec.topic, 0) + 1
    return counts


def planned_footsteps(path: str | Path) -> list[tuple[int, int, float, float]]:
    """Every TVR footstep decision of a run, in order: (plan id, swing side, x, y), from the
    recorded plans (the first plan that carries each decision)."""
    out: list[tuple[int, int, float, float]] = []
    seen: set[tuple[int, float, float]] = set()
    for rec in read_messages(path):
        if rec.schema != "wblc_hil.Plan" or not rec.message.has_footstep:
            continue
        m = rec.message
        key = (m.swing_side, m.footstep_target.x, m.footstep_target.y)
        if key not in seen:
            seen.add(key)
            out.append((m.plan_id, m.swing_side, m.footstep_target.x, m.footstep_target.y))
    return out
