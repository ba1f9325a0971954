"""Every Zenoh key expression of the stack, `<prefix>/<robot>/<topic path>`: the ONE place
that spells them out. Everything else asks `Keys(prefix, robot)` or a `Topic` constant.

A `Topic` binds a path to its message type (the receiver checks the type tag against it) and
says whether it is a periodic stream (subject to the deployment's staleness bound) or an
event (plans, user commands, disturbances: valid until replaced, never "stale").
Liveliness tokens live in Zenoh's separate liveliness space under
`<prefix>/<robot>/alive/<service>`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from google.protobuf.message import Message

from wblc_hil.services import msgs

DEFAULT_PREFIX = "wblc"
_CHUNK = re.compile(r"^[A-Za-z0-9_.-]+$")  # no '/', '*', '$', '?', '#', '@' in a chunk


@dataclass(frozen=True)
class Topic:
    """A message stream: path under `<prefix>/<robot>/`, message type, periodic or event."""

    path: str
    msg: type[Message]
    periodic: bool

    @property
    def type_name(self) -> str:
        return self.msg.DESCRIPTOR.full_name


# The control loop (ARCHITECTURE.md data flow): the messages of every tick.
SENSORS = Topic("sensors/frame", msgs.SensorFrame, periodic=True)
GROUND_TRUTH = Topic("truth/ground", msgs.GroundTruth, periodic=True)
JOINT_STATE = Topic("joint/state", msgs.JointState, periodic=True)
BASE_ESTIMATE = Topic("estimate/base", msgs.BaseEstimate, periodic=True)
JOINT_COMMAND = Topic("joint/command", msgs.JointCommand, periodic=True)
# Real time only: every Nth BaseEstimate, at the planner's rate
# (deployment.runtime.realtime_planner_rate_hz): the planner needs no estimate per tick, and
# each message it receives costs a Zenoh hop of CPU on the controllers' core.
PLANNER_ESTIMATE = Topic("estimate/planner", msgs.BaseEstimate, periodic=True)
# Lockstep only: the planner has consumed the estimate of this tick (and published any new plan).
PLANNER_TICK = Topic("clock/planner", msgs.TickClock, periodic=True)
# Events and metadata.
PLAN = Topic("plan", msgs.Plan, periodic=False)
DISTURBANCE = Topic("disturbance", msgs.Disturbance, periodic=False)
USER_COMMAND = Topic("user/command", msgs.UserCommand, periodic=False)
ROBOT_INFO = Topic("info/robot", msgs.RobotInfo, periodic=False)

TOPICS: tuple[Topic, ...] = (
    SENSORS,
    GROUND_TRUTH,
    JOINT_STATE,
    BASE_ESTIMATE,
    PLANNER_ESTIMATE,
    JOINT_COMMAND,
    PLANNER_TICK,
    PLAN,
    DISTURBANCE,
    USER_COMMAND,
    ROBOT_INFO,
)


def _check_chunk(what: str, value: str) -> str:
    if not _CHUNK.match(value):
        raise ValueError(
            f"{what} {value!r} is not a plain key chunk (letters, digits, '_', '.', '-' only)"
        )
    return value


def health(service: str) -> Topic:
    """Per-service Health stream (`health/<service>`); event-like (sent at a slow wall rate)."""
    return Topic(f"health/{_check_chunk('service name', service)}", msgs.Health, periodic=False)


def log(service: str) -> Topic:
    """Per-service Foxglove Log stream (`log/<service>`)."""
    return Topic(f"log/{_check_chunk('service name', service)}", msgs.Log, periodic=False)


HEALTH_ANY = Topic("health/*", msgs.Health, periodic=False)
LOG_ANY = Topic("log/*", msgs.Log, periodic=False)

# Recorder-derived visualisation channels: written to MCAP only, never published on Zenoh.
VIZ_TF = Topic("viz/tf", msgs.FrameTransforms, periodic=False)
VIZ_SCENE = Topic("viz/scene", msgs.SceneUpdate, periodic=False)


def topic_of_path(path: str) -> Topic | None:
    """The Topic a path under `<prefix>/<robot>/` belongs to (health/log by their first chunk)."""
    for t in TOPICS:
        if t.path == path:
            return t
    head, _, rest = path.partition("/")
    if rest and "/" not in rest:
        if head == "health":
            return health(rest)
        if head == "log":
            return log(rest)
    return None


class Keys:
    """Key expressions of one robot under one prefix."""

    def __init__(self, robot: str, prefix: str = DEFAULT_PREFIX):
        self.robot = _check_chunk("robot name", robot)
        parts = prefix.split("/")
        for p in parts:
            _check_chunk("prefix chunk", p)
        self.prefix = prefix
        self.root = f"{prefix}/{robot}"

    def key(self, topic: Topic) -> str:
        """`<prefix>/<robot>/<topic.path>`."""
        return f"{self.root}/{topic.path}"

    def path_of(self, key: str) -> str:
        """Inverse of `key`: the topic path of a concrete key under this robot's root."""
        if not key.startswith(self.root + "/"):
            raise ValueError(f"key {key!r} is not under {self.root!r}")
        return key[len(self.root) + 1 :]

    def everything(self) -> str:
        """Every data key of this robot (what the recorder subscribes to)."""
        return f"{self.root}/**"

    def liveliness(self, service: str) -> str:
        """Liveliness token of one service instance."""
        return f"{self.root}/alive/{_check_chunk('service name', service)}"

    def liveliness_any(self) -> str:
        return f"{self.root}/alive/*"

    def service_of_liveliness(self, key: str) -> str:
        prefix = f"{self.root}/alive/"
        if not key.startswith(prefix):
            raise ValueError(f"{key!r} is not a liveliness key under {self.root!r}")
        return key[len(prefix) :]

    # Foxglove topics are MCAP channel names; they are the same key strings, so a recording
    # made from Zenoh and one made in-process look alike.
    def mcap_topic(self, topic: Topic) -> str:
        return self.key(topic)
