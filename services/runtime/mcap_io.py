"""Read an MCAP log and decode every message by the schema embedded in the file.

Decoding uses only the file (mcap-protobuf-support builds classes from each channel's
FileDescriptorSet), never this package's compiled messages, so it proves the log is
self-describing.

The scan is linear and tolerant (`McapScan`): it needs neither the summary nor the footer, so
a crashed recorder's file (no summary, a torn last record) is read as far as it goes, and
`read_messages` warns with `TruncatedMcapWarning`. Every message whose bytes are complete in
the file is returned: the records before the tear, and the complete records at the start of
a torn chunk when they can be decoded (always for an uncompressed chunk; a zstd or lz4 chunk
only up to its last complete compressed block, usually nothing as a 32 KiB chunk is a single
block). A file that does not start with the MCAP magic raises `NotMcapError`.
"""

from __future__ import annotations

import os
import struct
import warnings
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Schema
from mcap_protobuf.decoder import DecoderFactory

MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")  # record opcode, content length
_MSG = struct.Struct("<HIQQ")  # message: channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<QQQI")  # chunk: start, end time, uncompressed size, uncompressed crc
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_DATA_END = 15
FOOTER_LEN = 20  # summary start, summary offset start (u64 each), summary crc (u32)


class TruncatedMcapWarning(UserWarning):
    """The MCAP ended early; the messages before the tear were returned."""


class NotMcapError(ValueError):
    """The file is not an MCAP log (no MCAP magic at its start)."""


@dataclass(frozen=True)
class Record:
    topic: str
    schema: str  # protobuf full name from the embedded schema
    log_time_ns: int
    message: Any  # decoded with the embedded schema (a dynamic protobuf class)


@dataclass
class ScanStatus:
    """How far a scan got. `truncated`: the file ended (or broke) before its footer, so the
    messages after `bytes_read` (if any were ever written) are missing."""

    path: str
    size_bytes: int
    bytes_read: int = 0  # end of the last complete top-level record
    messages: int = 0  # complete messages in the file so far (before the topic filters)
    truncated: bool = False
    salvaged: int = 0  # messages recovered from the complete head of a torn chunk
    error: str | None = None  # what stopped the scan early

    @property
    def fraction(self) -> float:
        return self.bytes_read / self.size_bytes if self.size_bytes else 1.0

    def describe(self) -> str:
        """One line for a warning: where the file broke and what was kept."""
        kept = f"{self.messages} messages read up to byte {self.bytes_read} of {self.size_bytes}"
        if self.salvaged:
            kept += f" ({self.salvaged} recovered from the torn chunk)"
        return f"{self.path}: truncated or corrupt MCAP: {self.error}; {kept}"


def segment_path(path: str | Path, index: int) -> Path:
    """Segment `index` of a recording: `run.mcap`, then `run.1.mcap`, `run.2.mcap`, ... (a
    recorder that was restarted after it died writes the next one)."""
    p = Path(path)
    return p if index == 0 else p.with_name(f"{p.stem}.{index}{p.suffix}")


def segments_of(path: str | Path) -> list[Path]:
    """The segments of a recording that exist, in order (just `path` if it was never split)."""
    out, i = [], 0
    while (p := segment_path(path, i)).exists() or i == 0:
        if p.exists():
            out.append(p)
        i += 1
        if i > 10_000:
            break
    return out


class McapScan:
    """Iterate the decoded messages of one file in file order; `status` says how far it got.

    progress(status) is called each time another `progress_step` of the file's bytes has been
    read (and once at the end), so a caller can report progress on large logs. `topics`,
    `schemas`: return only those (the others are not decoded, which is most of the time).
    """

    def __init__(
        self,
        path: str | Path,
        topics: list[str] | None = None,
        progress: Callable[[ScanStatus], None] | None = None,
        progress_step: float = 0.1,
        schemas: set[str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.wanted = set(topics) if topics is not None else None
        self.schema_names = set(schemas) if schemas is not None else None
        self.progress = progress
        self.progress_step = progress_step
        self.status = ScanStatus(str(self.path), 0)
        self._factory = DecoderFactory()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._decoders: dict[int, Callable[[bytes], Any]] = {}

    def __iter__(self) -> Iterator[Record]:
        st = self.status
        with open(self.path, "rb") as f:
            st.size_bytes = os.fstat(f.fileno()).st_size
            magic = f.read(len(MAGIC))
            if magic != MAGIC:
                if not magic or not MAGIC.startswith(magic):
                    raise NotMcapError(
                        f"{self.path}: not an MCAP file "
                        + ("(empty)" if not magic else f"(starts with {magic[:8]!r})")
                    )
                st.truncated, st.error = True, "file ends inside the MCAP magic"
                return
            st.bytes_read = len(MAGIC)
            next_mark = self.progress_step
            try:
                yield from self._records(f, st, next_mark)
            finally:
                if self.progress is not None:
                    self.progress(st)

    def _records(self, f, st: ScanStatus, next_mark: float) -> Iterator[Record]:
        size = st.size_bytes
        while True:
            off = st.bytes_read
            head = f.read(_HEAD.size)
            if len(head) < _HEAD.size:
                st.truncated = True
                st.error = f"file ends at byte {size} before the footer" + (
                    f" (a torn record header at byte {off})" if head else ""
                )
                return
            opcode, length = _HEAD.unpack(head)
            if length > size - off - _HEAD.size:
                st.truncated = True
                st.error = f"record (opcode {opcode}) at byte {off} torn at byte {size}"
                if opcode == OP_CHUNK:
                    yield from self._salvage(f.read(), st)
                return
            body = f.read(length)
            try:
                if opcode == OP_CHUNK:
                    yield from self._inner(_chunk_records(body), st)
                elif opcode in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                    yield from self._one(opcode, body, st)
                elif opcode == OP_DATA_END:
                    st.bytes_read = off + _HEAD.size + length
                    # messages never follow the data section; the file is whole if it ends
                    # with a footer and the closing magic
                    if not _has_footer(f, size):
                        st.truncated = True
                        st.error = "summary section torn (every message was read)"
                    else:
                        st.bytes_read = size
                    return
                elif opcode == OP_FOOTER:
                    st.bytes_read = size
                    return
            except Exception as e:  # corrupt bytes in a complete record: stop, keep the rest
                st.truncated = True
                st.error = (
                    f"corrupt record (opcode {opcode}) at byte {off}: {type(e).__name__}: {e}"
                )
                return
            st.bytes_read = off + _HEAD.size + length
            if self.progress is not None and st.bytes_read >= next_mark * size:
                self.progress(st)
                while next_mark * size <= st.bytes_read:
                    next_mark += self.progress_step

    def _inner(self, records: Iterator[tuple[int, bytes]], st: ScanStatus) -> Iterator[Record]:
        for opcode, body in records:
            yield from self._one(opcode, body, st)

    def _salvage(self, partial: bytes, st: ScanStatus) -> Iterator[Record]:
        """The complete records at the head of a torn chunk (see the module docstring)."""
        n0 = st.messages
        try:
            for opcode, body in _torn_chunk_records(partial):
                yield from self._one(opcode, body, st)
        except Exception:  # the tear may cut anywhere: keep what decoded
            pass
        st.salvaged = st.messages - n0

    def _one(self, opcode: int, body: bytes, st: ScanStatus) -> Iterator[Record]:
        if opcode == OP_SCHEMA:
            s = Schema.read(ReadDataStream(BytesIO(body)))
            self._schemas[s.id] = s
        elif opcode == OP_CHANNEL:
            c = Channel.read(ReadDataStream(BytesIO(body)))
            self._channels[c.id] = c
        elif opcode == OP_MESSAGE:
            channel_id, _seq, log_time, _pub = _MSG.unpack_from(body)
            ch = self._channels[channel_id]
            st.messages += 1
            if self.wanted is not None and ch.topic not in self.wanted:
                return
            schema = self._schemas[ch.schema_id]
            if self.schema_names is not None and schema.name not in self.schema_names:
                return
            dec = self._decoders.get(ch.schema_id)
            if dec is None:
                dec = self._factory.decoder_for(ch.message_encoding, schema)
                if dec is None:
                    raise ValueError(f"no decoder for encoding {ch.message_encoding!r}")
                self._decoders[ch.schema_id] = dec
            yield Record(ch.topic, schema.name, log_time, dec(body[_MSG.size :]))


def _split_records(data: bytes) -> Iterator[tuple[int, bytes]]:
    """(opcode, content) of each complete record in `data`; stops at an incomplete one."""
    off, n = 0, len(data)
    while off + _HEAD.size <= n:
        opcode, length = _HEAD.unpack_from(data, off)
        end = off + _HEAD.size + length
        if end > n:
            return
        yield opcode, data[off + _HEAD.size : end]
        off = end


def _chunk_header(body: bytes) -> tuple[int, int, str, int, int]:
    """(uncompressed size, crc, compression, records length, records offset) of a chunk."""
    _t0, _t1, usize, crc = _CHUNK.unpack_from(body)
    off = _CHUNK.size
    (clen,) = struct.unpack_from("<I", body, off)
    off += 4
    compression = body[off : off + clen].decode()
    off += clen
    (rlen,) = struct.unpack_from("<Q", body, off)
    return usize, crc, compression, rlen, off + 8


def _chunk_records(body: bytes) -> Iterator[tuple[int, bytes]]:
    """The records of a complete chunk (decompressed, CRC checked)."""
    usize, crc, compression, rlen, off = _chunk_header(body)
    data = body[off : off + rlen]
    if compression == "zstd":
        import zstandard

        data = zstandard.decompress(data, usize)
    elif compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(data)
    elif compression:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if crc and zlib.crc32(data) != crc:
        raise ValueError("chunk CRC mismatch")
    return _split_records(data)


def _torn_chunk_records(partial: bytes) -> Iterator[tuple[int, bytes]]:
    """The complete records decodable from the head of a torn chunk's content."""
    try:
        _usize, _crc, compression, _rlen, off = _chunk_header(partial)
    except (struct.error, UnicodeDecodeError):
        return iter(())
    data = partial[off:]
    if compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompressobj().decompress(data)
    elif compression == "lz4":
        import lz4.frame

        data = lz4.frame.LZ4FrameDecompressor().decompress(data)
    elif compression:
        return iter(())
    return _split_records(data)


def _has_footer(f, size: int) -> bool:
    """The file ends with a footer record and the closing magic."""
    tail = _HEAD.size + FOOTER_LEN + len(MAGIC)
    if size < tail:
        return False
    f.seek(size - tail)
    b = f.read(tail)
    return b[-len(MAGIC) :] == MAGIC and _HEAD.unpack_from(b) == (OP_FOOTER, FOOTER_LEN)


def read_messages(path: str | Path, topics: list[str] | None = None) -> Iterator[Record]:
    """Every message of `path` in file order, decoded by its embedded schema.

    Linear scan, so a file without a summary still reads; if the file is torn, warns with
    TruncatedMcapWarning and stops after the last complete message. NotMcapError if the file
    is not an MCAP log.
    """
    scan = McapScan(path, topics)
    yield from scan
    if scan.status.truncated:
        warnings.warn(scan.status.describe(), TruncatedMcapWarning, stacklevel=2)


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
