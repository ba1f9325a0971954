"""Recorder service: every message under `<prefix>/<robot>/**` into one MCAP file.

Each Zenoh key becomes an MCAP channel whose schema is the protobuf FileDescriptorSet of the
message's type tag, so the file decodes in Foxglove and with `services.runtime.mcap_io` alone.
The bytes written are the bytes received, not decoded: MCAP log time is ROBOT time
(header.stamp_ns, so Foxglove's timeline is sim time), read from the message's Header alone
(`header_stamp`: every stamped message carries it as field 1, which protobuf writes first).
Chunks are small and zstd-compressed, and the file is flushed after every batch: a crash loses
at most the open chunk.

At `recorder.viz_rate_hz` of robot time it also derives, from the GroundTruth it then decodes,
Foxglove FrameTransforms (world -> base, CoM, feet) and a SceneUpdate (base box, CoM and foot
spheres), and from every Plan the TVR footstep target and the current swing trajectory, for
the 3D panel. A message whose type tag is unknown or whose header does not parse is counted and
dropped.
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path

from foxglove_schemas_protobuf import CubePrimitive_pb2, LinePrimitive_pb2, SpherePrimitive_pb2
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from google.protobuf.message import DecodeError, Message
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from wblc_hil.services import msgs
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.service import Service, ServiceContext
from wblc_hil.services.runtime.stages import RECORD, STAGES, clock
from wblc_hil.services.runtime.validation import type_of_encoding

log = logging.getLogger("wblc.recorder")

WORLD = "world"
DRAIN_S = 0.02  # multi-process: the inbox is written out this often (wall clock)
_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


def _stamp(ts, ns: int) -> None:
    ts.seconds, ts.nanos = divmod(int(ns), 1_000_000_000)


def _set_v(dst, v) -> None:
    dst.x, dst.y, dst.z = v.x, v.y, v.z


def frame_transforms(gt: msgs.GroundTruth, sides: tuple[str, ...]) -> msgs.FrameTransforms:
    """World -> base (full pose), world -> com and world -> <side>_foot (translations)."""
    out = msgs.FrameTransforms()

    def add(child: str, pos, quat=None) -> None:
        tf: FrameTransform = out.transforms.add()
        _stamp(tf.timestamp, gt.header.stamp_ns)
        tf.parent_frame_id, tf.child_frame_id = WORLD, child
        _set_v(tf.translation, pos)
        if quat is None:
            tf.rotation.w = 1.0
        else:
            tf.rotation.x, tf.rotation.y = quat.x, quat.y
            tf.rotation.z, tf.rotation.w = quat.z, quat.w

    add("base", gt.base_position, gt.base_orientation)
    add("com", gt.com_position)
    for side, p in zip(sides, gt.foot_positions, strict=False):
        add(f"{side}_foot", p)
    return out


def _color(r: float, g: float, b: float, a: float = 1.0) -> Color:
    return Color(r=r, g=g, b=b, a=a)


def _entity(eid: str, frame: str, stamp_ns: int) -> SceneEntity:
    e = SceneEntity(id=eid, frame_id=frame, frame_locked=True)
    _stamp(e.timestamp, stamp_ns)
    return e


def truth_scene(gt: msgs.GroundTruth, base_boxes, sides: tuple[str, ...]) -> msgs.SceneUpdate:
    """Base boxes (in the base frame), the CoM and the feet as spheres."""
    up = msgs.SceneUpdate()
    body = _entity("robot/base", "base", gt.header.stamp_ns)
    for half_size, pos in base_boxes:
        c: CubePrimitive_pb2.CubePrimitive = body.cubes.add()
        c.pose.position.x, c.pose.position.y, c.pose.position.z = pos
        c.pose.orientation.w = 1.0
        c.size.x, c.size.y, c.size.z = (2 * h for h in half_size)
        c.color.CopyFrom(_color(0.6, 0.6, 0.7, 0.8))
    up.entities.append(body)
    com = _entity("robot/com", WORLD, gt.header.stamp_ns)
    s: SpherePrimitive_pb2.SpherePrimitive = com.spheres.add()
    _set_v(s.pose.position, gt.com_position)
    s.pose.orientation.w = 1.0
    s.size.x = s.size.y = s.size.z = 0.05
    s.color.CopyFrom(_color(1.0, 0.8, 0.0))
    up.entities.append(com)
    for side, p in zip(sides, gt.foot_positions, strict=False):
        f = _entity(f"robot/{side}_foot", WORLD, gt.header.stamp_ns)
        sp = f.spheres.add()
        _set_v(sp.pose.position, p)
        sp.pose.orientation.w = 1.0
        sp.size.x = sp.size.y = sp.size.z = 0.03
        sp.color.CopyFrom(_color(0.2, 0.4, 1.0) if side == sides[0] else _color(1.0, 0.3, 0.3))
        up.entities.append(f)
    return up


def eval_piecewise(pp: msgs.PiecewisePolynomial, t: float) -> float:
    """Value of a PiecewisePolynomial at phase-relative time t (clamped to its breaks)."""
    b = list(pp.breaks)
    if len(b) < 2:
        raise ValueError("piecewise polynomial needs at least two breaks")
    n = pp.order + 1
    if len(pp.coeffs) != (len(b) - 1) * n:
        raise ValueError(
            f"{len(pp.coeffs)} coefficients for {len(b) - 1} segments of order {pp.order}"
        )
    t = min(max(t, b[0]), b[-1])
    k = next((i for i in range(len(b) - 1) if t <= b[i + 1]), len(b) - 2)
    c = pp.coeffs[k * n : (k + 1) * n]
    dt = t - b[k]
    return sum(ci * dt**i for i, ci in enumerate(c))


def plan_scene(plan: msgs.Plan, samples: int = 20) -> msgs.SceneUpdate:
    """The plan's footstep target (kept for the whole log, one entity per plan) and swing path."""
    up = msgs.SceneUpdate()
    if plan.HasField("footstep_target"):
        e = _entity(f"plan/footstep/{plan.plan_id}", WORLD, plan.header.stamp_ns)
        c = e.cubes.add()
        _set_v(c.pose.position, plan.footstep_target)
        c.pose.orientation.w = 1.0
        c.size.x, c.size.y, c.size.z = 0.08, 0.04, 0.005
        c.color.CopyFrom(_color(0.1, 0.9, 0.3, 0.8))
        up.entities.append(e)
    axes = list(plan.swing.axes)
    if len(axes) == 3 and all(len(a.breaks) >= 2 for a in axes):
        e = _entity("plan/swing", WORLD, plan.header.stamp_ns)
        line = e.lines.add()
        line.type = LinePrimitive_pb2.LinePrimitive.LINE_STRIP
        line.thickness = 0.005
        line.pose.CopyFrom(Pose())
        line.pose.orientation.w = 1.0
        line.color.CopyFrom(_color(0.1, 0.9, 0.3))
        t0, t1 = axes[0].breaks[0], axes[0].breaks[-1]
        for i in range(samples + 1):
            t = t0 + (t1 - t0) * i / samples
            p = line.points.add()
            p.x, p.y, p.z = (eval_piecewise(a, t) for a in axes)
        up.entities.append(e)
    return up


class McapSink:
    """Writes raw protobuf payloads to MCAP, one channel per key, schema per type name."""

    def __init__(self, path: Path, chunk_size: int, compression: str):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._w = Writer(self._f, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._w.start(profile="", library="wblc-hil recorder")
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self.messages = 0
        self._finished = False

    def _channel(self, topic: str, msg_type: type[Message]) -> int:
        name = msg_type.DESCRIPTOR.full_name
        cid = self._channels.get((topic, name))
        if cid is None:
            sid = self._schemas.get(name)
            if sid is None:
                fds = build_file_descriptor_set(msg_type).SerializeToString()
                sid = self._w.register_schema(name=name, encoding="protobuf", data=fds)
                self._schemas[name] = sid
            cid = self._w.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)
            self._channels[(topic, name)] = cid
        return cid

    def write(self, topic: str, msg_type: type[Message], payload: bytes, log_time_ns: int) -> None:
        t = max(int(log_time_ns), 0)
        self._w.add_message(
            self._channel(topic, msg_type), log_time=t, data=payload, publish_time=t
        )
        self.messages += 1

    def flush(self) -> None:
        self._f.flush()

    def finish(self) -> None:
        if self._finished:
            return
        self._finished = True
        try:
            self._w.finish()
        finally:
            self._f.close()


def _log_time(msg: Message) -> int:
    if "header" in msg.DESCRIPTOR.fields_by_name:
        return msg.header.stamp_ns
    if "timestamp" in msg.DESCRIPTOR.fields_by_name:  # foxglove Log
        return msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos
    return 0


_HEADER_TAG = 0x0A  # field 1, length-delimited: a stamped message's Header, written first


def header_stamp(payload: bytes) -> int | None:
    """The robot time of a stamped message from its leading Header alone (None if the bytes
    do not start with a Header that parses and carries a sequence number)."""
    h = header_of(payload)
    return None if h is None else h.stamp_ns


def header_of(payload: bytes) -> msgs.Header | None:
    """A stamped message's leading Header alone (None if the bytes do not start with a Header
    that parses and carries a sequence number)."""
    if len(payload) < 2 or payload[0] != _HEADER_TAG:
        return None
    n, shift, i = 0, 0, 1
    while i < len(payload) and i < 6:  # varint length of the Header (small)
        b = payload[i]
        n |= (b & 0x7F) << shift
        i += 1
        if not b & 0x80:
            break
        shift += 7
    else:
        return None
    h = msgs.Header()
    try:
        h.ParseFromString(payload[i : i + n])
    except (DecodeError, ValueError):
        return None
    return h if h.seq else None


class RecorderService(Service):
    """The MCAP recorder (math-free): options['log'] is the output path."""

    name = "recorder"

    def __init__(self, ctx: ServiceContext):
        super().__init__(ctx)
        rc = ctx.deployment.recorder
        self.path = Path(ctx.options.get("log") or "run.mcap")
        # Multi-process: drained every DRAIN_S (on_idle), not woken by each of the messages of
        # a tick (a wake-up costs more than recording the message). One process: woken, as the
        # in-process runner has no timer.
        self._seqs: dict[tuple[str, str, int], int] = {}
        self.lost = 0  # messages sent that never arrived here (sequence gaps)
        if not ctx.single_process:
            self.idle_timeout_s = DRAIN_S
        self._sink: McapSink | None = None
        self._viz_period_ns = round(1e9 / rc.viz_rate_hz)
        self._next_viz_ns = 0
        self._sides: tuple[str, ...] = ("right", "left")
        self._base_boxes: list = []

    def setup(self) -> None:
        rc = self.ctx.deployment.recorder
        with contextlib.suppress(Exception):  # robot shape is cosmetic: record even without it
            cfg = self.ctx.robot
            self._sides = tuple(cfg.sides)
            self._base_boxes = [(b.half_size, b.pos) for b in cfg.body.base.boxes]
        self._sink = McapSink(self.path, rc.chunk_size, rc.compression)
        # raw: the exact bytes, waiting in Zenoh's own ring until drained (no Python callback
        # per sample); what the ring drops shows as gaps in the senders' sequence numbers
        wake = self._wake.set if self.ctx.single_process else None
        kw = {"wake": wake} if self.ctx.single_process else {}
        self._inbox = self.bus.subscribe_pull(self.ctx.keys.everything(), rc.queue_depth, **kw)
        self.count_overflow(self.ctx.keys.everything(), self._inbox)  # not in the log: say so

    def step(self) -> bool:
        n = 0
        t0 = clock()
        for key, encoding, payload in self._inbox.drain():
            self._record(key, encoding, payload)
            n += 1
        STAGES.now[RECORD] += clock() - t0
        if n and self._sink:
            self._sink.flush()
        return n > 0

    def on_idle(self) -> None:
        if self.step():
            self.ticks += 1

    def _record(self, key: str, encoding: str, payload: bytes) -> None:
        tag = type_of_encoding(encoding)
        try:
            msg_type = msgs.by_full_name(tag or "")
        except KeyError:
            self.bus.rejects.add(key, "schema", f"unknown type tag {tag!r}")
            return
        stamped = msg_type in msgs.STAMPED
        msg = None
        h = header_of(payload) if stamped else None
        t = h.stamp_ns if h is not None else None
        if h is not None:
            self._count_gap(key, h)
        if t is None:  # an unstamped (foxglove) type, or a header that does not parse
            msg = msg_type()
            try:
                msg.ParseFromString(payload)
            except (DecodeError, ValueError) as e:
                self.bus.rejects.add(key, "decode", str(e))
                return
            if stamped:
                self.bus.rejects.add(key, "schema", "missing header or seq 0")
                return
            t = _log_time(msg)
        assert self._sink is not None
        self._sink.write(key, msg_type, payload, t)
        if msg_type is msgs.SensorFrame:
            self.bus.clock.observe(t)  # the robot's clock, as every other service keeps it
        if msg_type is msgs.GroundTruth and t >= self._next_viz_ns:
            try:
                msg = msgs.GroundTruth.FromString(payload)
            except DecodeError as e:
                self.bus.rejects.add(key, "decode", f"recorded, not drawn: {e}")
                return
            self._next_viz_ns = t + self._viz_period_ns
            tf = frame_transforms(msg, self._sides)
            self._sink.write(
                self.ctx.keys.key(K.VIZ_TF), msgs.FrameTransforms, tf.SerializeToString(), t
            )
            sc = truth_scene(msg, self._base_boxes, self._sides)
            self._sink.write(
                self.ctx.keys.key(K.VIZ_SCENE), msgs.SceneUpdate, sc.SerializeToString(), t
            )
        elif msg_type is msgs.Plan:
            try:
                msg = msgs.Plan.FromString(payload)
                sc = plan_scene(msg)
            except (DecodeError, ValueError) as e:  # malformed: still recorded, not drawn
                self.bus.rejects.add(key, "schema", f"plan not drawable: {e}")
                return
            self._sink.write(
                self.ctx.keys.key(K.VIZ_SCENE), msgs.SceneUpdate, sc.SerializeToString(), t
            )

    def _count_gap(self, key: str, h: msgs.Header) -> None:
        """Messages a sender published that never reached this recorder: a jump in its
        sequence number (per key, source and session), counted as 'lost'."""
        src = (key, h.source, h.session)
        last = self._seqs.get(src)
        if last is not None and h.seq > last + 1:
            self.lost += h.seq - last - 1
            self.bus.rejects.add(key, "lost", f"{h.seq - last - 1} before seq {h.seq}")
        if last is None or h.seq > last:
            self._seqs[src] = h.seq

    def teardown(self) -> None:
        if self._sink is None:
            return
        self.step()  # what is still queued
        self._sink.finish()
        log.info("recorder: %d messages -> %s", self._sink.messages, self.path)

    @property
    def messages_written(self) -> int:
        return self._sink.messages if self._sink else 0
