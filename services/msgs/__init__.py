"""Message schemas of every message on Zenoh (protobuf, `wblc.proto`, package `wblc_hil`).

Robot time is `header.stamp_ns` (int64 ns; sim time in simulation), `header.seq` counts per
(key, source). Foxglove well-known schemas (FrameTransforms, SceneUpdate, Log) are used for
visualisation and logs. `by_full_name(name)` maps a protobuf full name to its class.
"""

from __future__ import annotations

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.message import Message

from wblc_hil.services.msgs.wblc_pb2 import (
    BaseEstimate,
    CommandMode,
    ContactSchedule,
    ContactSwitches,
    Disturbance,
    DisturbanceKind,
    GroundTruth,
    Header,
    Health,
    Imu,
    JointCommand,
    JointState,
    Mocap,
    MocapLed,
    Phase,
    PiecewisePolynomial,
    Plan,
    Quat,
    RejectCount,
    RobotInfo,
    SensorFrame,
    Side,
    SwingTrajectory,
    TickClock,
    UserCommand,
    UserCommandMode,
    Vec3,
    WblcTiming,
)

NS_PER_S = 1_000_000_000

# Every top-level message type that may travel on Zenoh (the ones with a Header) plus the
# Foxglove ones the recorder writes.
STAMPED: tuple[type[Message], ...] = (
    RobotInfo,
    JointCommand,
    JointState,
    SensorFrame,
    GroundTruth,
    BaseEstimate,
    Plan,
    Disturbance,
    Health,
    TickClock,
    UserCommand,
)
FOXGLOVE: tuple[type[Message], ...] = (FrameTransforms, SceneUpdate, Log)

_BY_NAME: dict[str, type[Message]] = {m.DESCRIPTOR.full_name: m for m in (*STAMPED, *FOXGLOVE)}


def by_full_name(name: str) -> type[Message]:
    """The message class of a protobuf full name ('wblc_hil.Imu'); KeyError if unknown."""
    return _BY_NAME[name]


def seconds(stamp_ns: int) -> float:
    return stamp_ns / NS_PER_S


def period_ns(rate_hz: float) -> int:
    """The loop period in integer ns; tick k is stamped k * period_ns(rate) (lockstep)."""
    return to_ns(1.0 / rate_hz)


def tick_of(stamp_ns: int, period: int) -> int:
    """The tick a stamp belongs to (nearest multiple of the period)."""
    return (stamp_ns + period // 2) // period


def to_ns(t_s: float) -> int:
    """Robot time in s -> int ns, rounded (not truncated) so tick multiples stay exact."""
    return round(t_s * NS_PER_S)


__all__ = [
    "FOXGLOVE",
    "NS_PER_S",
    "STAMPED",
    "BaseEstimate",
    "CommandMode",
    "ContactSchedule",
    "ContactSwitches",
    "Disturbance",
    "DisturbanceKind",
    "FrameTransforms",
    "GroundTruth",
    "Header",
    "Health",
    "Imu",
    "JointCommand",
    "JointState",
    "Log",
    "Mocap",
    "MocapLed",
    "Phase",
    "PiecewisePolynomial",
    "Plan",
    "Quat",
    "RejectCount",
    "RobotInfo",
    "SceneUpdate",
    "Side",
    "SwingTrajectory",
    "TickClock",
    "UserCommand",
    "UserCommandMode",
    "Vec3",
    "WblcTiming",
    "by_full_name",
    "period_ns",
    "seconds",
    "set_vec3",
    "tick_of",
    "to_ns",
    "vec3",
    "xyz",
]


def set_vec3(dst: Vec3, xyz) -> None:
    """Fill a Vec3 field in place from any 3-sequence (numpy or not)."""
    dst.x, dst.y, dst.z = (float(c) for c in xyz)


def vec3(xyz) -> Vec3:
    """A new Vec3 from any 3-sequence."""
    return Vec3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def xyz(v: Vec3) -> tuple[float, float, float]:
    """A Vec3 as a plain tuple (np.array(xyz(v)) for an array)."""
    return (v.x, v.y, v.z)
