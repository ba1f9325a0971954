"""Robot description schema: links, joints, series-elastic actuators, feet, plant settings.

Every physical number of a robot lives in its YAML file (configs/robots/); this module only
states the shape of that file and the rules a value must obey. The MuJoCo plant and the
pinocchio control model are both generated from one `RobotConfig` (services.robot).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from wblc_hil.services.config.base import Strict, Vec3, check_positive, check_range

Side = Literal["right", "left"]


class Inertial(Strict):
    """Rigid-body inertia in the link frame."""

    mass: float = Field(gt=0, description="kg")
    com: Vec3 = Field(description="centre of mass in the link frame, m")
    inertia: tuple[float, float, float] = Field(
        description="moments Ixx, Iyy, Izz about the CoM in the link axes (principal unless "
        "`products` are given), kg m^2"
    )
    products: tuple[float, float, float] = Field(
        default=(0.0, 0.0, 0.0),
        description="products of inertia Ixy, Ixz, Iyz (a URDF's full tensor), kg m^2",
    )

    @field_validator("inertia")
    @classmethod
    def _triangle(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        ixx, iyy, izz = v
        if min(v) <= 0:
            raise ValueError(f"principal moments must be > 0, got {v}")
        if ixx + iyy < izz or iyy + izz < ixx or ixx + izz < iyy:
            raise ValueError(f"principal moments {v} violate the triangle inequality")
        return v

    @model_validator(mode="after")
    def _physical(self) -> Inertial:
        # a full tensor is physical iff its eigenvalues are positive and obey the triangle
        # inequality (the diagonal check above is necessary, not sufficient)
        e = np.linalg.eigvalsh(self.tensor())
        if e[0] <= 0 or e[0] + e[1] < e[2] * (1 - 1e-9):
            raise ValueError(f"inertia tensor eigenvalues {e} are not physical")
        return self

    def tensor(self) -> np.ndarray:
        """3 x 3 inertia about the CoM, link axes."""
        (ixx, iyy, izz), (ixy, ixz, iyz) = self.inertia, self.products
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


class Box(Strict):
    """A box geometry: half sizes and centre in the link frame."""

    half_size: Vec3
    pos: Vec3 = (0.0, 0.0, 0.0)

    _positive = field_validator("half_size")(check_positive)


class Capsule(Strict):
    """A capsule from `start` to `end` in the link frame."""

    radius: float = Field(gt=0)
    start: Vec3
    end: Vec3


class Joint(Strict):
    """The joint that attaches a link to its parent. `pos` is in the parent link frame."""

    name: str
    axis: Vec3
    pos: Vec3
    range: tuple[float, float] = Field(description="rad")
    actuator: str | None = Field(
        default=None, description="key into `actuators`; None for a passive joint"
    )
    stiffness: float = Field(default=0.0, ge=0, description="passive spring, N m/rad")
    spring_ref: float = Field(default=0.0, description="rad")
    damping: float = Field(default=0.0, ge=0, description="passive damping, N m s/rad")

    _range = field_validator("range")(check_range)

    @field_validator("axis")
    @classmethod
    def _unit(cls, v: Vec3) -> Vec3:
        n = sum(c * c for c in v) ** 0.5
        if abs(n - 1.0) > 1e-9:
            raise ValueError(f"axis must be a unit vector, got {v} (norm {n:.6g})")
        return v


class Link(Strict):
    """One link of a leg, attached to the previous link (or the hip mount) by `joint`."""

    name: str
    joint: Joint
    inertial: Inertial
    capsules: list[Capsule] = []
    boxes: list[Box] = []
    sites: dict[str, Vec3] = Field(
        default_factory=dict, description="named task frames on the link (hand, head), m"
    )


class Limb(Strict):
    """An unmirrored chain of links (torso, one arm, head) attached to the base or to a link
    of an earlier limb: the upper body of a humanoid, for its torso, hand and head tasks
    (paper section 7, Valkyrie). Its joint names are used as given (no side prefix)."""

    name: str
    parent: str | None = Field(
        default=None, description="the link it hangs from: None for the base, else a limb link"
    )
    mount: Vec3 = Field(description="the first joint's origin in the parent link frame, m")
    links: list[Link] = Field(min_length=1)


class SoleSurface(Strict):
    """A rectangular sole: DynWBC treats the foot as a surface contact (6-D wrench, contact
    wrench cone; services.wbc.contacts.SurfaceContact) instead of a 3-D point contact.

    The contact frame is the foot frame translated to `center`: its axes are the foot
    frame's (z along the sole's normal, x along its length), its origin on the sole."""

    center: Vec3 = Field(description="sole centre in the foot frame (left side; mirrored), m")
    half_length: float = Field(gt=0, description="half the sole's length, along x, m")
    half_width: float = Field(gt=0, description="half the sole's width, along y, m")


class Foot(Strict):
    """Contact geometry of the last link of a leg and the controller's contact point."""

    contact_point: Vec3 = Field(
        description="controller's 3-D point contact in the foot frame (the ankle pin for a "
        "passive ankle, which stays put while the foot rocks), m"
    )
    contact_height: float = Field(
        ge=0, description="height of the contact point above flat ground, foot flat, m"
    )
    contact_switch: Vec3 = Field(description="contact switch site in the foot frame (front), m")
    switch_threshold_n: float = Field(gt=0, description="normal force that closes the switch")
    switch_radius: float = Field(
        default=0.015,
        gt=0,
        description="the switch's touch-sensor sphere, m: MuJoCo counts a contact whose ray "
        "along the normal meets it, so a flat sole (contacts at its corners) needs one that "
        "reaches them",
    )
    boxes: list[Box] = []
    capsules: list[Capsule] = []
    friction: float = Field(gt=0, description="sliding friction coefficient of the sole")
    surface: SoleSurface | None = Field(
        default=None,
        description="the controller's surface contact (an actuated ankle: Atlas, Valkyrie, "
        "Talos); None: the point contact at contact_point (a passive ankle: Mercury, DRACO)",
    )

    @model_validator(mode="after")
    def _has_geometry(self) -> Foot:
        if not self.boxes and not self.capsules:
            raise ValueError("a foot needs at least one box or capsule")
        return self


class Leg(Strict):
    """A leg, defined once for the left side and mirrored about the sagittal plane.

    Mirroring flips the sign of y in every position and of the x and z components of roll
    and yaw axes, so a symmetric robot is described by one list of links.
    """

    hip_mount: Vec3 = Field(description="first joint's origin in the base frame (left side)")
    links: list[Link] = Field(min_length=2)
    foot: Foot


class Actuator(Strict):
    """A series-elastic actuator as seen from the joint (all values reflected to the joint)."""

    spring_stiffness: float = Field(gt=0, description="k_s, N m/rad")
    spring_damping: float = Field(
        default=0.0, ge=0, description="spring (elastomer) damping, N m s/rad"
    )
    rotor_inertia: float = Field(gt=0, description="reflected rotor inertia, kg m^2")
    gear_ratio: float = Field(gt=0, description="motor turns per joint turn (for encoders)")
    viscous_friction: float = Field(ge=0, description="drivetrain viscous friction, N m s/rad")
    coulomb_friction: float = Field(ge=0, description="drivetrain Coulomb friction/stiction, N m")
    torque_limit: tuple[float, float] = Field(description="motor torque limits, N m")
    kp: float = Field(ge=0, description="board motor-position gain, N m/rad (eq. 19)")
    kd: float = Field(ge=0, description="board motor-velocity gain, N m s/rad (eq. 19)")

    _torque = field_validator("torque_limit")(check_range)


class BaseLink(Strict):
    name: str
    inertial: Inertial
    boxes: list[Box] = []
    base_point: Vec3 = Field(description="the torso point used as CoM stand-in (paper 6.3), m")
    imu_pos: Vec3
    mocap_leds: list[Vec3] = Field(
        min_length=3, description="LED positions on the body, m: >= 3, not collinear"
    )

    @field_validator("mocap_leds")
    @classmethod
    def _leds_span_a_plane(cls, v: list) -> list:
        # the estimator takes the body orientation from the LED triad (section 6.3)
        c = np.asarray(v, dtype=float)
        s = np.linalg.svd(c - c.mean(axis=0), compute_uv=False)
        if s[1] < 1e-6:
            raise ValueError(
                "the LEDs are collinear (or coincide): their triad gives no orientation"
            )
        return v


class UrdfLimb(Strict):
    """A `Limb` read from the URDF: its joints keep their URDF names, their child links are
    named `link_names`; `sites` (our name -> [URDF link, position in it]) become task frames."""

    name: str
    joints: list[str] = Field(min_length=1, description="URDF joints, root to tip")
    link_names: list[str]
    actuators: list[str]
    sites: dict[str, tuple[str, Vec3]] = Field(default_factory=dict)


class UrdfSource(Strict):
    """A body read from a URDF of an installed PyPI package (services.robot.urdf): it fills
    `base.inertial` (the base with every welded joint's links merged), `leg.hip_mount`,
    `leg.links` and `leg.foot.boxes`, which the YAML then must not give."""

    package: str = Field(description="PyPI distribution holding the URDF (an optional extra)")
    path: str = Field(description="URDF path below the package's robots/ directory")
    leg_joints: list[str] = Field(min_length=2, description="left leg's URDF joints, root to tip")
    right_leg_joints: list[str] = Field(
        min_length=2, description="the right leg's URDF joints (kept unwelded, to check the mirror)"
    )
    joint_names: list[str] = Field(description="our joint name per leg joint (unsided)")
    link_names: list[str] = Field(description="our link name per leg joint's child link")
    actuators: list[str] = Field(description="key into `actuators` per leg joint")
    welded: dict[str, float] = Field(
        default_factory=dict,
        description="URDF joint -> position (rad): the posture of the non-leg joints; those in "
        "no limb are welded there (every other at 0)",
    )
    limbs: list[UrdfLimb] = Field(
        default_factory=list, description="upper-body chains kept as joints (torso, arm, head)"
    )


_URDF_FILLED = (("base", "inertial"), ("leg", "hip_mount"), ("leg", "links"))


class RobotBody(Strict):
    """Kinematic tree and actuators of a floating-base biped."""

    urdf: UrdfSource | None = Field(
        default=None, description="read base, leg and sole geometry from a URDF (Talos)"
    )
    base: BaseLink
    leg: Leg
    limbs: list[Limb] = Field(default_factory=list, description="upper body (unmirrored)")
    actuators: dict[str, Actuator]

    @model_validator(mode="before")
    @classmethod
    def _from_urdf(cls, data: Any) -> Any:
        if not isinstance(data, dict) or data.get("urdf") is None:
            return data
        from wblc_hil.services.robot.urdf import leg_from_urdf  # pinocchio: only when needed

        src = UrdfSource.model_validate(data["urdf"])
        given = [".".join(k) for k in _URDF_FILLED if k[1] in data.get(k[0], {})]
        if "limbs" in data:
            given.append("limbs")
        if "boxes" in data.get("leg", {}).get("foot", {}):
            given.append("leg.foot.boxes")
        if given:
            raise ValueError(f"{given}: given by body.urdf, not in the YAML")
        try:
            u = leg_from_urdf(src.model_dump())
        except FileNotFoundError as e:  # the optional extra is missing: a config error
            raise ValueError(str(e)) from None
        limb_acts = [
            (j, a) for lb in src.limbs for j, a in zip(lb.joints, lb.actuators, strict=True)
        ]
        for name, act in [*zip(src.joint_names, src.actuators, strict=True), *limb_acts]:
            lim = data.get("actuators", {}).get(act, {}).get("torque_limit")
            if lim is not None and max(abs(float(x)) for x in lim) > u["effort"][name]:
                raise ValueError(
                    f"actuators.{act}.torque_limit {lim} exceeds the URDF's effort limit "
                    f"{u['effort'][name]} N m of {name}"
                )
        base = {**data.get("base", {}), "inertial": u["base_inertial"]}
        leg = dict(data.get("leg", {}))
        leg.update(hip_mount=u["hip_mount"], links=u["links"])
        leg["foot"] = {**leg.get("foot", {}), "boxes": u["foot_boxes"]}
        return {**data, "base": base, "leg": leg, "limbs": u["limbs"]}

    @model_validator(mode="after")
    def _actuators_exist(self) -> RobotBody:
        names = {link.name for link in self.leg.links}
        if len(names) != len(self.leg.links):
            raise ValueError("leg.links: link names must be unique")
        seen: set[str] = set()
        for limb in self.limbs:
            if limb.parent is not None and limb.parent not in seen:
                raise ValueError(
                    f"limbs.{limb.name}.parent: '{limb.parent}' is no earlier limb link"
                )
            for link in limb.links:
                if link.name in seen or link.name in names or link.name == self.base.name:
                    raise ValueError(f"limbs.{limb.name}: link name '{link.name}' is taken")
                if link.joint.actuator is None:
                    raise ValueError(f"limbs.{limb.name}.{link.name}: limb joints are actuated")
                if link.joint.name.startswith(("right", "left")):
                    # the legs' joints are told apart by that prefix (e.g. the touchdown blend)
                    raise ValueError(
                        f"limbs.{limb.name}: joint '{link.joint.name}' may not begin with a side"
                    )
                seen.add(link.name)
        for link in [*self.leg.links, *self.limb_links]:
            a = link.joint.actuator
            if a is not None and a not in self.actuators:
                raise ValueError(
                    f"leg.links[{link.name}].joint.actuator: '{a}' is not a key of actuators "
                    f"({sorted(self.actuators)})"
                )
        return self

    @property
    def actuated_links(self) -> list[Link]:
        """The legs' actuated links (each once, unsided)."""
        return [link for link in self.leg.links if link.joint.actuator is not None]

    @property
    def limb_links(self) -> list[Link]:
        """The upper body's links, limb by limb, root to tip."""
        return [link for limb in self.limbs for link in limb.links]


class ModelError(Strict):
    """Deliberate mismatch of the control model against the plant (authors' two URDFs)."""

    base_com_offset: Vec3 = (0.0, 0.0, 0.0)
    mass_scale: float = Field(default=1.0, gt=0.5, lt=1.5)
    joint_offsets: dict[str, float] = Field(
        default_factory=dict, description="kinematic calibration error per joint name, rad"
    )


class Terrain(Strict):
    """Ground: flat, or blocks of random height (foam mats, paper Fig. 12)."""

    kind: Literal["flat", "blocks"] = "flat"
    friction: float = Field(default=1.0, gt=0)
    height_variation: float = Field(default=0.0, ge=0, le=0.2, description="max block height, m")
    block_size: float = Field(default=0.5, gt=0, description="block edge, m")
    extent: float = Field(default=4.0, gt=0, description="half width of the block field, m")
    start_clearance: float = Field(
        default=0.6, ge=0, description="flat square half width around the origin, m"
    )
    seed: int = 0


class BaseSupport(Strict):
    """A PD on the base pose that holds the robot during bring-up (authors' simulator: until
    4.5 s), released by the scenario."""

    kp_linear: float = Field(default=4000.0, ge=0, description="N/m")
    kd_linear: float = Field(default=400.0, ge=0, description="N s/m")
    kp_angular: float = Field(default=800.0, ge=0, description="N m/rad")
    kd_angular: float = Field(default=80.0, ge=0, description="N m s/rad")


class Plant(Strict):
    """MuJoCo plant settings."""

    timestep_s: float = Field(gt=0, le=0.002)
    integrator: Literal["Euler", "implicitfast", "implicit", "RK4"] = "implicitfast"
    solref: tuple[float, float] = (0.005, 1.0)
    motor_body_mass: float = Field(
        default=1e-9, gt=0, le=1e-3, description="mass of the massless-in-practice rotor bodies"
    )
    initial_clearance: float = Field(
        default=0.001, ge=0, le=2.0, description="lowest foot geometry above the ground at start, m"
    )
    initial_joints: dict[str, float] = Field(default_factory=dict, description="rad")
    model_error: ModelError = ModelError()
    terrain: Terrain = Terrain()
    support: BaseSupport = BaseSupport()
