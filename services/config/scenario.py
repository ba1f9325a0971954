"""Scenario schema: `configs/scenarios/<name>.yaml`.

A scenario says what happens to the robot during a run; the robot itself stays in its robot
config. Times are robot (sim) seconds from the start of the run.

    name: step-in-place
    duration_s: 60.0            # run length (`--duration` overrides)
    seed: 0                     # every random source of the run (sensor noise, occlusions)
    targets:                    # walking targets over time, sorted by t; the last one holds
      - {t: 0.0, mode: velocity, velocity: [0.0, 0.0]}          # m/s, heading frame
      - {t: 5.0, mode: velocity, velocity: [0.1, 0.0], yaw_rate: 0.1}   # an arc, rad/s
      - {t: 10.0, mode: position, position: [0.5, 0.0]}         # m, world x/y
      - {t: 20.0, mode: stop}
    disturbances:
      - {kind: impulse, t: 5.0, body: body, point: [0,0,0.2], mass: 0.5, speed: 4.0,
         direction: [0,1,0]}
      - {kind: force, t: 8.0, duration_s: 0.1, body: body, point: [0,0,0.2], force: [0,30,0]}
    terrain: {kind: flat, friction: 0.8}      # optional: deep-merged over plant.terrain
    sensors: {mocap: {occlusion_rate: 0.2}}   # optional: deep-merged over the robot's sensors
    robot: {planner: {kappa: [0.25, 0.16]}}   # optional: deep-merged over the robot config
    The heading frame (forward, left) starts along world x and turns at each velocity
    target's yaw_rate (rad/s, default 0; services.planner.tvr.WalkingTarget): with no yaw rate
    anywhere it is the world frame. A turn in place is a zero velocity with a yaw rate.
    robot_name: draco           # optional: the robot the scenario is for (others are refused)
    fall: {min_base_height_m: 0.5, max_tilt_rad: 0.6}   # the summary's `fell` criterion
    expect: {landing_error_p50_m: 0.01, recovery_steps: 4}  # optional bars, the summary's
                                # `checks` (services.analysis.checks)
    support_release_s: 2.0      # optional: when the bring-up support lets go (default: at the
                                # first mid-swing TVR decision, `first_decision_time`)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, model_validator

from wblc_hil.services.config.base import Strict, Vec3
from wblc_hil.services.config.files import (
    ConfigError,
    find_config,
    format_validation_error,
    read_yaml,
    shipped,
)

SCENARIOS_DIR = shipped("scenarios")

# A disturbance's point (body frame) must lie within this distance of its body's geometry
# (services.robot.description.robot_bodies): a ball or a pusher touches the surface; the slack
# covers padding and the approximate shapes. A point farther off is a typo or a point meant for
# another robot's body, whose moment about the body would be wrong.
POINT_TOLERANCE_M = 0.05

Vec2 = tuple[float, float]


MAX_YAW_RATE = 1.0  # rad/s: a walking turn; more is a typo (degrees?) or a spin


class Target(Strict):
    """A walking target from time t on: walk at a velocity (heading frame, optionally turning
    at yaw_rate), walk to a position (world), or stop."""

    t: float = Field(ge=0, allow_inf_nan=False)
    mode: Literal["velocity", "position", "stop"]
    velocity: Vec2 | None = None
    position: Vec2 | None = None
    yaw_rate: float | None = Field(
        default=None,
        allow_inf_nan=False,
        description="rad/s, velocity mode only: the heading turns at this rate (paper's TVR "
        "in the heading frame; DRACO's hip yaw)",
    )

    @model_validator(mode="after")
    def _payload(self) -> Target:
        need = {"velocity": "velocity", "position": "position"}.get(self.mode)
        if need and getattr(self, need) is None:
            raise ValueError(f"mode {self.mode} needs '{need}'")
        other = {"velocity": "position", "position": "velocity"}.get(self.mode)
        if other and getattr(self, other) is not None:
            raise ValueError(f"mode {self.mode} takes no '{other}'")
        if self.mode == "stop" and (self.velocity or self.position):
            raise ValueError("mode stop takes neither velocity nor position")
        for name in ("velocity", "position"):
            v = getattr(self, name)
            if v is not None and not all(math.isfinite(x) for x in v):
                raise ValueError(f"{name} must be finite, got {list(v)}")
        if self.yaw_rate is not None:
            if self.mode != "velocity":
                raise ValueError(
                    f"yaw_rate is for mode velocity only (a turn in place: velocity [0, 0]), "
                    f"not mode {self.mode}"
                )
            if abs(self.yaw_rate) > MAX_YAW_RATE:
                raise ValueError(
                    f"yaw_rate {self.yaw_rate} rad/s is beyond +/-{MAX_YAW_RATE} rad/s "
                    "(radians per second, not degrees)"
                )
        return self


def _unit(v: Vec3, what: str) -> Vec3:
    n = math.sqrt(sum(x * x for x in v))
    if n == 0 or not math.isfinite(n):
        raise ValueError(f"{what} must be a nonzero finite vector")
    return v


class Impulse(Strict):
    """A mass hitting a point of a body (ball impact): momentum mass * speed along direction."""

    kind: Literal["impulse"]
    t: float = Field(ge=0)
    body: str
    point: Vec3 = (0.0, 0.0, 0.0)  # body frame
    mass: float = Field(gt=0)
    speed: float = Field(gt=0)
    direction: Vec3

    @model_validator(mode="after")
    def _dir(self) -> Impulse:
        _unit(self.direction, "direction")
        return self

    def nominal_impulse(self) -> tuple[float, float, float]:
        """What the body should receive, N s, world: mass * speed along the unit direction
        (the mass stays with the body: restitution 0, as firmware_sim.service applies it)."""
        n = math.sqrt(sum(x * x for x in self.direction))
        a, b, c = (self.mass * self.speed * x / n for x in self.direction)
        return (a, b, c)

    @property
    def end(self) -> float:
        """When it is over (at once)."""
        return self.t


class ForceWindow(Strict):
    """A constant world-frame force on a point of a body over [t, t + duration_s) (a push)."""

    kind: Literal["force"]
    t: float = Field(ge=0)
    duration_s: float = Field(gt=0)
    body: str
    point: Vec3 = (0.0, 0.0, 0.0)
    force: Vec3

    @model_validator(mode="after")
    def _f(self) -> ForceWindow:
        _unit(self.force, "force")
        return self

    def nominal_impulse(self) -> tuple[float, float, float]:
        """What the body should receive, N s, world: force * duration."""
        a, b, c = (x * self.duration_s for x in self.force)
        return (a, b, c)

    @property
    def end(self) -> float:
        """When the window closes."""
        return self.t + self.duration_s


Disturbance = Annotated[Impulse | ForceWindow, Field(discriminator="kind")]


def first_decision_time(cfg) -> float:
    """Robot time of the planner's first mid-swing TVR decision (the default support release).

    The walking state machine (services.planner.state_machine) runs LIFT -> HOLD ->
    DOUBLE_STANCE -> LIFTOFF -> SWING from t = 0, each timed phase ending at its planned time,
    and picks the first footstep half-way through the swing. A passive-ankle biped cannot
    stand (its CoM falls about the feet line), so the base is freed there: the footstep was
    planned from the CoM at rest, and the LIP prediction behind it (free single stance from
    here) is what follows. Freed at the end of HOLD instead, the robot drifts backward in the
    double stance and lift-off before its first decision and falls.
    """
    ph = cfg.planner.phases
    return ph.lift_s + ph.initial_hold_s + ph.double_stance_s + ph.transition_s + 0.5 * ph.swing_s


class FallCriterion(Strict):
    min_base_height_m: float = Field(gt=0)
    max_tilt_rad: float = Field(gt=0, le=math.pi)


class TaskTracking(Strict):
    """A configured frame task's (wbc.tasks) position error over the run after the release:
    the frame by forward kinematics of the logged true state, against its target."""

    task: str = Field(description="a wbc.tasks name of kind position or relative_position")
    p50_m: float = Field(gt=0)
    max_m: float = Field(gt=0)


class Expect(Strict):
    """What a run must show besides not falling; scored from its log by
    services.analysis.checks (the `up` summary's `checks`). Every bar is optional."""

    landing_error_p50_m: float | None = Field(default=None, gt=0)
    base_drift_m: float | None = Field(default=None, gt=0)
    min_steps: int | None = Field(default=None, ge=1)
    tracking_error_m: float | None = Field(
        default=None, gt=0, description="per reference segment, p50 |CoM - x_des| over its tail"
    )
    velocity_error_m_s: float | None = Field(
        default=None, gt=0, description="per segment, |mean CoM velocity over its tail - v_des|"
    )
    tail_s: float = Field(default=2.0, gt=0, description="a segment's steady-state tail, s")
    recovery_steps: int | None = Field(
        default=None, ge=1, description="per disturbance: back to the undisturbed gait within"
    )
    progress_m: float | None = Field(default=None, description="CoM x travel after release")
    task_tracking: TaskTracking | None = None
    in_place_drift_m: float | None = Field(
        default=None,
        gt=0,
        description="max horizontal CoM distance from release until the first moving target",
    )
    heading_error_rad: float | None = Field(
        default=None,
        gt=0,
        description="per reference segment, p50 |base yaw - planned heading| over its tail",
    )


class Scenario(Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""
    robot_name: str | None = Field(
        default=None, description="the robot this scenario is written for; None: any"
    )
    duration_s: float = Field(gt=0)
    seed: int = Field(default=0, ge=0)
    targets: list[Target] = Field(default_factory=list)
    disturbances: list[Disturbance] = Field(default_factory=list)
    terrain: dict[str, Any] | None = None
    sensors: dict[str, Any] | None = None
    robot: dict[str, Any] | None = None
    fall: FallCriterion
    expect: Expect | None = None
    support_release_s: float | None = Field(
        default=None,
        ge=0,
        description="the bring-up base support (plant.support) lets go at this robot time; "
        "default: at the planner's first mid-swing TVR decision (first_decision_time)",
    )

    def check_robot(self, robot: str | Path, cfg=None) -> None:
        """ConfigError (one line) if the scenario is written for another robot than `robot` (a
        name or a robot config path, as load_robot takes), or if its disturbances do not fit
        the robot (`check_bodies`). `cfg`: the run's RobotConfig (default: `robot` loaded with
        this scenario's overrides)."""
        from wblc_hil.services.config import load_robot, resolve_robot_path

        name = resolve_robot_path(robot).stem
        if self.robot_name is not None and self.robot_name != name:
            raise ConfigError(
                f"scenario {self.name} is for robot {self.robot_name}, not {name} "
                f"(use --robot {self.robot_name})"
            )
        if self.disturbances:
            self.check_bodies(cfg if cfg is not None else load_robot(robot, self.robot_overrides()))

    def check_bodies(self, cfg) -> None:
        """ConfigError (one line) if a disturbance acts on a body the robot (cfg: its
        RobotConfig) does not have, or at a point (body frame) farther than POINT_TOLERANCE_M
        from that body's geometry. The bodies are the plant's
        (services.robot.description.robot_bodies)."""
        from wblc_hil.services.robot.description import robot_bodies

        bodies = robot_bodies(cfg)
        for i, d in enumerate(self.disturbances):
            key = f"scenario {self.name}: disturbances[{i}]"
            shape = bodies.get(d.body)
            if shape is None:
                raise ConfigError(
                    f"{key}.body: robot {cfg.name} has no body '{d.body}' "
                    f"(its bodies: {', '.join(bodies)})"
                )
            gap = shape.distance(d.point)
            if gap > POINT_TOLERANCE_M:
                raise ConfigError(
                    f"{key}.point {list(d.point)} is {gap:.3f} m from body '{d.body}' of robot "
                    f"{cfg.name} (at most {POINT_TOLERANCE_M} m: a point on or near the body, "
                    "in its frame)"
                )

    def support_release_time(self, cfg) -> float:
        """When the plant releases the base (cfg: the RobotConfig of the run)."""
        if self.support_release_s is not None:
            return self.support_release_s
        return first_decision_time(cfg)

    @model_validator(mode="after")
    def _times(self) -> Scenario:
        ts = [t.t for t in self.targets]
        if ts != sorted(ts):
            raise ValueError(f"targets must be sorted by t (got {ts})")
        for d in self.disturbances:
            if d.t > self.duration_s:
                raise ValueError(f"disturbance at t={d.t} is after the end ({self.duration_s} s)")
            if d.kind == "force" and d.end >= self.duration_s:
                raise ValueError(
                    f"force window at t={d.t} closes at {d.end:g} s, not before the end "
                    f"({self.duration_s} s): its delivered impulse would never be known"
                )
        return self

    def target_at(self, t: float) -> Target | None:
        """The walking target in force at time t (the last one with target.t <= t)."""
        cur = None
        for tg in self.targets:
            if tg.t <= t:
                cur = tg
        return cur

    def robot_overrides(self) -> dict[str, Any]:
        """Deep-merge overrides for `load_robot(..., overrides=...)`: terrain, sensors and seed."""
        out: dict[str, Any] = {"seed": self.seed}
        if self.terrain is not None:
            out["plant"] = {"terrain": self.terrain}
        if self.sensors is not None:
            out["sensors"] = self.sensors
        if self.robot is not None:
            from wblc_hil.services.config import deep_merge

            out = deep_merge(self.robot, out)
        return out


def load_scenario(name_or_path: str | Path, duration_s: float | None = None) -> Scenario:
    """Load a scenario by name (configs/scenarios/) or path; `duration_s` overrides its length."""
    p = find_config("scenarios", name_or_path)
    data = read_yaml(p)
    if duration_s is not None:
        data = {**data, "duration_s": duration_s}
    try:
        return Scenario.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(p, e)) from None
