"""Loading a recorded run: the MCAP decoded by its embedded schemas into the series a review
needs (tolerant of a truncated file)."""

from __future__ import annotations

from array import array
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from wblc_hil.services import msgs
from wblc_hil.services.analysis.landings import LandingTracker
from wblc_hil.services.planner.messages import PlanDecodeError, reference_from_msg
from wblc_hil.services.planner.tvr import WalkingTarget
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.mcap_io import McapScan, ScanStatus, segments_of

PROGRESS_MIN_BYTES = 4_000_000  # about 2 s of robot time of the full stack


PROGRESS_STEP = 0.1  # a progress line every 10 % of the file


WANTED = {
    "wblc_hil.RobotInfo",
    "wblc_hil.GroundTruth",
    "wblc_hil.BaseEstimate",
    "wblc_hil.JointCommand",
    "wblc_hil.JointState",
    "wblc_hil.Plan",
    "wblc_hil.Health",
    "wblc_hil.Disturbance",
    "foxglove.Log",
}
LOG_LEVELS = {1: "DEBUG", 2: "INFO", 3: "WARNING", 4: "ERROR", 5: "FATAL"}  # foxglove.Log

# wblc_hil.DisturbanceKind -> the scenario's `kind` (services.config.scenario)
DISTURBANCE_KINDS = {1: "impulse", 2: "force"}


class Table:
    """Append-only float64 columns keyed by name; a column's width is fixed by its first row.

    array('d') instead of lists of tuples: a long log holds millions of samples. A row whose
    widths disagree with the first one (a malformed message) is dropped and counted.
    """

    def __init__(self) -> None:
        self.t = array("d")
        self.cols: dict[str, array] = {}
        self.widths: dict[str, int] = {}
        self.dropped = 0

    def add(self, t: float, **cols) -> None:
        vals = {k: [float(x) for x in v] for k, v in cols.items()}
        if not self.widths:
            self.widths = {k: len(v) for k, v in vals.items()}
            self.cols = {k: array("d") for k in vals}
        if {k: len(v) for k, v in vals.items()} != self.widths:
            self.dropped += 1
            return
        self.t.append(t)
        for k, v in vals.items():
            self.cols[k].extend(v)

    def __len__(self) -> int:
        return len(self.t)

    def times(self) -> NDArray:
        return np.frombuffer(self.t, dtype=float) if len(self.t) else np.zeros(0)

    def col(self, name: str) -> NDArray:
        """(n, width) array of one column (n x 0 if the table is empty)."""
        w = self.widths.get(name, 0)
        if not len(self.t) or name not in self.cols:
            return np.zeros((0, w))
        return np.frombuffer(self.cols[name], dtype=float).reshape(-1, w)


@dataclass(frozen=True)
class LoggedEvent:
    """A service's event (its log/<name> channel, a Foxglove Log): a watchdog trip, a
    failover, a refusal, a mode change; stamped with robot time."""

    t: float
    level: str
    service: str
    text: str


@dataclass
class PlanEvent:
    t: float  # header stamp, s
    plan_id: int
    phase: int
    start_time: float
    swing_side: int
    reference: WalkingTarget | None


@dataclass
class LoggedDisturbance:
    """A disturbance as the plant applied it: its Disturbance messages (one id; a force window
    has two, when it opens and once it has closed)."""

    id: int
    kind: str  # "impulse" | "force" (as in the scenario) | "unknown"
    body: str
    start: float  # scheduled robot time, s (start_ns)
    applied: float  # robot time of the tick it was applied at (the first message's stamp)
    duration: float  # force window length, s (0 for an impulse)
    delivered: tuple[float, float, float] | None = None  # N s, world, measured by the plant
    closed: bool = False  # over, and `delivered` (if measured) is its total
    measured: bool = True  # False: a log whose Disturbance schema predates the measurement


@dataclass
class RunData:
    """The series a review needs (robot time, s)."""

    robot: str | None = None
    joint_names: list[str] = field(default_factory=list)
    truth: Table = field(default_factory=Table)
    estimate: Table = field(default_factory=Table)
    command: Table = field(default_factory=Table)
    joint: Table = field(default_factory=Table)
    timing: Table = field(default_factory=Table)
    cop: Table = field(default_factory=Table)  # surface feet: per side its sole-frame CoP, fz
    plans: list[PlanEvent] = field(default_factory=list)
    modes: Counter = field(default_factory=Counter)
    loop: dict | None = None  # the bridge's Health.loop, the latest
    segments: list[tuple[str, float, float]] = field(default_factory=list)  # file, truth t0, t1
    disturbances: list[LoggedDisturbance] = field(default_factory=list)  # by first message
    events: list[LoggedEvent] = field(default_factory=list)  # in log order
    by_truth: LandingTracker = field(default_factory=LandingTracker)
    by_estimate: LandingTracker = field(default_factory=LandingTracker)
    status: ScanStatus | None = None

    @property
    def has_truth(self) -> bool:
        return len(self.truth) > 0

    @property
    def steps(self) -> LandingTracker:
        """Touchdowns from truth (contact force) if the log has it, else from the estimator."""
        return self.by_truth if self.has_truth else self.by_estimate


def _reference_of(m) -> WalkingTarget | None:
    """The x_des(t) a Plan carries; None in logs from before the field, or if not finite (the
    wblc would have refused that plan)."""
    try:
        return reference_from_msg(m)
    except PlanDecodeError:
        return None


def _disturbance(d: RunData, t: float, m) -> None:
    """Fold one Disturbance message into d.disturbances (a new id, or the closing message)."""
    ld = next((x for x in d.disturbances if x.id == m.id), None)
    if ld is None:
        ld = LoggedDisturbance(
            id=m.id,
            kind=DISTURBANCE_KINDS.get(int(m.kind), "unknown"),
            body=m.body,
            start=m.start_ns / 1e9,
            applied=t,
            duration=m.duration_ns / 1e9,
            measured="closed" in m.DESCRIPTOR.fields_by_name,
        )
        d.disturbances.append(ld)
    if ld.measured and m.closed:
        ld.closed = True
        if m.HasField("delivered_impulse"):
            ld.delivered = msgs.xyz(m.delivered_impulse)


def load(path: str | Path, threshold_n: float = 0.0, progress=None, n_sides: int = 2) -> RunData:
    """Read the log, every segment of it as one run (`run.mcap`, `run.1.mcap`, ...: a restarted
    recorder's), tolerant of a truncated file (`d.status.truncated`: a recorder killed)."""
    d = RunData(by_truth=LandingTracker(n_sides), by_estimate=LandingTracker(n_sides))
    statuses = []
    for seg in segments_of(path) or [Path(path)]:
        first = len(d.truth)
        statuses.append(_load_segment(d, seg, threshold_n, progress))
        t = d.truth.t  # the array itself: a numpy view of it would pin its buffer
        if len(t) > first:
            d.segments.append((str(seg), float(t[first]), float(t[-1])))
    d.status = _combined(statuses)
    return d


def _combined(statuses: list[ScanStatus]) -> ScanStatus:
    """One status for the segments of a run: sizes and counts summed, truncated if any was."""
    if len(statuses) == 1:
        return statuses[0]
    out = ScanStatus(statuses[0].path, sum(s.size_bytes for s in statuses))
    out.bytes_read = sum(s.bytes_read for s in statuses)
    out.messages = sum(s.messages for s in statuses)
    out.salvaged = sum(s.salvaged for s in statuses)
    out.truncated = any(s.truncated for s in statuses)
    out.error = next((f"{s.path}: {s.error}" for s in statuses if s.error), None)
    return out


# real time: the planner's every-Nth copy of the estimates (keys.PLANNER_ESTIMATE)
PLANNER_COPY = "/" + K.PLANNER_ESTIMATE.path


def _load_segment(d: RunData, path: Path, threshold_n: float, progress) -> ScanStatus:
    scan = McapScan(path, progress=progress, progress_step=PROGRESS_STEP, schemas=WANTED)
    for rec in scan:
        s, m = rec.schema, rec.message
        if s == "foxglove.Log":  # no Header: its own robot-time stamp
            ts = m.timestamp
            lv = LOG_LEVELS.get(m.level, str(m.level))
            d.events.append(LoggedEvent(ts.seconds + ts.nanos / 1e9, lv, m.name, m.message))
            continue
        t = m.header.stamp_ns / 1e9  # as services.msgs.seconds: the planner's times exactly
        if s == "wblc_hil.GroundTruth":
            feet = [msgs.xyz(p) for p in m.foot_positions]
            fz = [f.z for f in m.contact_forces]
            q = m.base_orientation
            d.truth.add(
                t,
                base=msgs.xyz(m.base_position),
                quat=(q.x, q.y, q.z, q.w),
                vel=msgs.xyz(m.base_linear_velocity),
                omega=msgs.xyz(m.base_angular_velocity),
                com=msgs.xyz(m.com_position),
                com_vel=msgs.xyz(m.com_velocity),
                feet=[c for p in feet for c in p],
                fz=fz,
                q=m.q,  # link-side joints: task frames by forward kinematics (checks)
            )
            d.by_truth.contacts(t, [f > threshold_n for f in fz], [p[:2] for p in feet])
            if len(m.sole_cop):
                d.cop.add(t, cop=[c for p in m.sole_cop for c in (p.x, p.y)], fz=fz)
        elif s == "wblc_hil.BaseEstimate" and not rec.topic.endswith(PLANNER_COPY):
            feet = [msgs.xyz(p) for p in m.foot_positions]
            d.estimate.add(
                t,
                pos=msgs.xyz(m.position),
                vel=msgs.xyz(m.velocity),
                feet=[c for p in feet for c in p],
            )
            d.by_estimate.contacts(t, list(m.contacts), [p[:2] for p in feet])
        elif s == "wblc_hil.JointCommand":
            d.command.add(t, q_des=m.q_des, tau_ff=m.tau_ff)
            d.modes[int(m.mode)] += 1
            if m.HasField("timing"):
                tm = m.timing
                d.timing.add(
                    t, us=(tm.total_us, tm.kin_wbc_us, tm.dyn_wbc_us, tm.qp_us, tm.loop_latency_us)
                )
        elif s == "wblc_hil.JointState":
            d.joint.add(t, q=m.q, motor_q=m.motor_q, tau=m.tau)
        elif s == "wblc_hil.Plan":
            d.plans.append(
                PlanEvent(t, m.plan_id, m.phase, m.start_time_s, m.swing_side, _reference_of(m))
            )
            d.by_truth.plan(t, m)
            d.by_estimate.plan(t, m)
        elif s == "wblc_hil.Disturbance":
            _disturbance(d, t, m)
        elif s == "wblc_hil.RobotInfo":
            d.robot = m.robot or d.robot
            d.joint_names = list(m.joint_names) or d.joint_names
        elif s == "wblc_hil.Health" and m.service == "bridge" and m.HasField("loop"):
            lp = m.loop  # the CAN side's view of the loop (services.launch.summary.loop_of)
            d.loop = {
                "cycles": lp.ticks,
                "misses": lp.misses,
                "commands": lp.commands,
                "latency_us": {
                    "p50": lp.latency_p50_us,
                    "p99": lp.latency_p99_us,
                    "max": lp.latency_max_us,
                },
            }
    return scan.status
