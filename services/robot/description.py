"""One robot description, two models: MJCF for the MuJoCo plant and for the control model.

`build_mjcf(cfg, "plant")` adds what only the physical robot has: a motor-side rotor per
series-elastic actuator (own hinge, reflected rotor inertia as armature, drivetrain viscous
and Coulomb friction), the spring as a fixed tendon coupling motor (+1) and link (-1) hinges,
motor actuators, the ground, sensors. `build_mjcf(cfg, "control")` is the rigid-link model
the controller believes in: rotor inertia as the link joints' armature (paper eq. 15: "the
diagonal terms of the inertia matrix include the rotor inertia"), passive joints welded, and
the configured model error. pinocchio reads the control MJCF (services.robot.model), so
both sides share one source.

Mirroring: the leg is described for the left side. The right leg is its reflection in the
sagittal plane: positions (x, y, z) -> (x, -y, z); rotation axes, being pseudo-vectors,
(ax, ay, az) -> (-ax, ay, -az). So a positive abduction moves either leg outward. The upper
body's limbs (body.limbs: torso, an arm, the head) are not mirrored; each hangs from the base or
from an earlier limb's link, with the legs' joint, rotor and spring rules.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from wblc_hil.services.config import RobotConfig
from wblc_hil.services.config.robot import Link, Terrain

Variant = Literal["plant", "control"]

ROOT_JOINT = "root"
FLOOR = "floor"


def _fmt(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in np.atleast_1d(v))


def mirror_pos(p, side: str) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    return p * np.array([1.0, -1.0, 1.0]) if side == "right" else p.copy()


def mirror_axis(a, side: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return a * np.array([-1.0, 1.0, -1.0]) if side == "right" else a.copy()


@dataclass(frozen=True)
class Names:
    """Element names shared by the plant, the control model, sensors and boards."""

    @staticmethod
    def link(side: str, link: str) -> str:
        return f"{side}_{link}"

    @staticmethod
    def joint(side: str, joint: str) -> str:
        return f"{side}_{joint}"

    @staticmethod
    def motor_joint(joint_name: str) -> str:
        return f"{joint_name}_motor"

    @staticmethod
    def spring(joint_name: str) -> str:
        return f"{joint_name}_spring"

    @staticmethod
    def foot(side: str) -> str:
        return f"{side}_foot"

    @staticmethod
    def contact(side: str) -> str:
        return f"{side}_contact"

    @staticmethod
    def switch(side: str) -> str:
        return f"{side}_contact_switch"

    @staticmethod
    def sole(side: str) -> str:
        """The surface contact's frame (only with `body.leg.foot.surface`)."""
        return f"{side}_sole"


@dataclass(frozen=True)
class BodyShape:
    """A body's geometry in its own frame, to tell whether a point is on or near it: boxes
    (centre, half sizes; axis-aligned in the body frame, as build_mjcf places them) and segments
    (start, end, radius: the capsules, and each link's bone from its joint to the next joint)."""

    boxes: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...]
    segments: tuple[tuple[tuple[float, float, float], tuple[float, float, float], float], ...]

    def distance(self, point) -> float:
        """Distance (m) from `point` (body frame) to the nearest of its shapes (0 inside one)."""
        p = np.asarray(point, dtype=float)
        best = np.inf
        for c, h in self.boxes:
            out = np.maximum(np.abs(p - np.asarray(c)) - np.asarray(h), 0.0)
            best = min(best, float(np.linalg.norm(out)))
        for a, b, r in self.segments:
            a, b = np.asarray(a), np.asarray(b)
            ab = b - a
            n2 = float(ab @ ab)
            s = 0.0 if n2 == 0.0 else float(np.clip((p - a) @ ab / n2, 0.0, 1.0))
            best = min(best, max(float(np.linalg.norm(p - (a + s * ab))) - r, 0.0))
        return best


def robot_bodies(cfg: RobotConfig) -> dict[str, BodyShape]:
    """The robot's bodies, named as build_mjcf names them: the base, then each side's links
    (cfg.sides order), each with its geometry (BodyShape). The one list of what a disturbance
    may act on, shared by the plant (firmware_sim.plant.Plant resolves bodies through it) and
    the scenario check (services.config.scenario.Scenario.check_robot). The plant's motor
    rotors are not in it: they model the drive train inside a joint, nothing one can hit."""

    def v3(x, side: str = "left") -> tuple[float, float, float]:
        a, b, c = mirror_pos(x, side)
        return (float(a), float(b), float(c))

    base = cfg.body.base
    leg = cfg.body.leg
    out = {
        base.name: BodyShape(
            boxes=tuple((v3(b.pos), v3(b.half_size)) for b in base.boxes),
            segments=tuple(((0.0, 0.0, 0.0), v3(leg.hip_mount, s), 0.0) for s in cfg.sides),
        )
    }
    for side in cfg.sides:
        for k, link in enumerate(leg.links):
            last = k == len(leg.links) - 1
            nxt = leg.foot.contact_point if last else leg.links[k + 1].joint.pos
            caps = list(link.capsules) + (list(leg.foot.capsules) if last else [])
            boxes = list(link.boxes) + (list(leg.foot.boxes) if last else [])
            out[Names.link(side, link.name)] = BodyShape(
                boxes=tuple((v3(b.pos, side), v3(b.half_size)) for b in boxes),
                segments=(
                    ((0.0, 0.0, 0.0), v3(nxt, side), 0.0),  # the bone to the next joint
                    *((v3(c.start, side), v3(c.end, side), float(c.radius)) for c in caps),
                ),
            )
    for limb in cfg.body.limbs:  # the upper body, unmirrored
        for k, link in enumerate(limb.links):
            nxt = limb.links[k + 1].joint.pos if k + 1 < len(limb.links) else (0.0, 0.0, 0.0)
            out[link.name] = BodyShape(
                boxes=tuple((v3(b.pos), v3(b.half_size)) for b in link.boxes),
                segments=(
                    ((0.0, 0.0, 0.0), v3(nxt), 0.0),
                    *((v3(c.start), v3(c.end), float(c.radius)) for c in link.capsules),
                ),
            )
    return out


def _inertial(parent: ET.Element, inertial, side: str, mass_scale: float = 1.0, com_offset=None):
    com = mirror_pos(inertial.com, side)
    if com_offset is not None:
        com = com + np.asarray(com_offset)
    if any(inertial.products):
        # full tensor (a URDF's): the reflection y -> -y flips the sign of Ixy and Iyz
        ixy, ixz, iyz = inertial.products
        if side == "right":
            ixy, iyz = -ixy, -iyz
        full = np.array([*inertial.inertia, ixy, ixz, iyz]) * mass_scale
        ET.SubElement(
            parent, "inertial", pos=_fmt(com), mass=_fmt(inertial.mass * mass_scale),
            fullinertia=_fmt(full),
        )  # fmt: skip
        return
    ET.SubElement(
        parent,
        "inertial",
        pos=_fmt(com),
        mass=_fmt(inertial.mass * mass_scale),
        diaginertia=_fmt(np.asarray(inertial.inertia) * mass_scale),
    )


def _axis_angle_quat(axis: np.ndarray, angle: float) -> np.ndarray:
    """MuJoCo (w, x, y, z) quaternion of a rotation by `angle` about unit `axis`."""
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def build_mjcf(
    cfg: RobotConfig,
    variant: Variant,
    *,
    model_error: bool = True,
    terrain: Terrain | None = None,
) -> str:
    """MJCF XML text of the robot. `model_error` applies only to the control variant."""
    body_cfg = cfg.body
    err = cfg.plant.model_error if (variant == "control" and model_error) else None
    mass_scale = err.mass_scale if err else 1.0

    root = ET.Element("mujoco", model=f"{cfg.name}-{variant}")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(
        root,
        "option",
        timestep=_fmt(cfg.plant.timestep_s),
        integrator=cfg.plant.integrator,
        # Elliptic: MuJoCo's soft pyramidal friction let the stance line foot creep in yaw
        # well inside its friction limit (Mercury turned 1.9 rad in 30 s stepping in place;
        # elliptic: 0.13 rad).
        cone="elliptic",
    )
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "geom", solref=_fmt(cfg.plant.solref), condim="3")
    world = ET.SubElement(root, "worldbody")
    if variant == "plant":
        _add_terrain(world, terrain or cfg.plant.terrain)

    base = body_cfg.base
    b = ET.SubElement(world, "body", name=base.name, pos="0 0 1")
    ET.SubElement(b, "freejoint", name=ROOT_JOINT)
    _inertial(b, base.inertial, "left", mass_scale, err.base_com_offset if err else None)
    for i, box in enumerate(base.boxes):
        ET.SubElement(
            b, "geom", name=f"{base.name}_box{i}", type="box",
            size=_fmt(box.half_size), pos=_fmt(box.pos), mass="0",
        )  # fmt: skip
    ET.SubElement(b, "site", name="imu", pos=_fmt(base.imu_pos), size="0.01")
    ET.SubElement(b, "site", name="base_point", pos=_fmt(base.base_point), size="0.01")
    for i, led in enumerate(base.mocap_leds):
        ET.SubElement(b, "site", name=f"led{i}", pos=_fmt(led), size="0.008")

    springs: list[tuple[str, float, float]] = []
    motors: list[tuple[str, tuple[float, float]]] = []
    for side in cfg.sides:
        parent = b
        mount = mirror_pos(body_cfg.leg.hip_mount, side)
        n_links = len(body_cfg.leg.links)
        for k, link in enumerate(body_cfg.leg.links):
            pos = (
                mount + mirror_pos(link.joint.pos, side)
                if k == 0
                else mirror_pos(link.joint.pos, side)
            )
            last = k == n_links - 1
            parent = _add_link(
                parent, link, Names.link(side, link.name), Names.joint(side, link.joint.name),
                pos, side, cfg, variant, err, springs, motors,
                (lambda c, s=side: _foot(c, cfg, s, variant)) if last else None,
            )  # fmt: skip
    # the upper body (body.limbs): unmirrored, each limb from the base or an earlier limb link
    links_by_name = {body_cfg.base.name: b}
    for limb in body_cfg.limbs:
        parent = links_by_name[limb.parent or body_cfg.base.name]
        for k, link in enumerate(limb.links):
            pos = np.asarray(link.joint.pos) + (np.asarray(limb.mount) if k == 0 else 0.0)
            parent = _add_link(
                parent, link, link.name, link.joint.name, pos, "left", cfg, variant, err,
                springs, motors, None,
            )  # fmt: skip
            links_by_name[link.name] = parent

    if variant == "plant":
        tendon = ET.SubElement(root, "tendon")
        for jname, k_s, b_s in springs:
            fixed = ET.SubElement(
                tendon, "fixed", name=Names.spring(jname), stiffness=_fmt(k_s),
                damping=_fmt(b_s), springlength="0",
            )  # fmt: skip
            ET.SubElement(fixed, "joint", joint=Names.motor_joint(jname), coef="1")
            ET.SubElement(fixed, "joint", joint=jname, coef="-1")
        actuator = ET.SubElement(root, "actuator")
        for jname, lim in motors:
            # The board's motor-position PD + feedforward (eq. 19) evaluated at every plant
            # step: force = ctrl - kp q_m - kd qd_m with ctrl = kp q_m_des + kd qd_m_des + tau_ff;
            # the board sets kp, kd in biasprm. forcerange is the board's torque limit.
            ET.SubElement(
                actuator, "general", name=jname, joint=Names.motor_joint(jname), gear="1",
                gainprm="1", biastype="affine", biasprm="0 0 0", ctrllimited="false",
                forcerange=_fmt(lim), forcelimited="true",
            )  # fmt: skip
        sensor = ET.SubElement(root, "sensor")
        ET.SubElement(sensor, "gyro", name="imu_gyro", site="imu")
        ET.SubElement(sensor, "accelerometer", name="imu_accel", site="imu")
        for side in cfg.sides:
            ET.SubElement(sensor, "touch", name=Names.switch(side), site=Names.switch(side))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def _add_link(
    parent: ET.Element,
    link: Link,
    body_name: str,
    jname: str,
    pos: np.ndarray,
    side: str,
    cfg: RobotConfig,
    variant: Variant,
    err,
    springs: list[tuple[str, float, float]],
    motors: list[tuple[str, tuple[float, float]]],
    extra: Callable[[ET.Element], None] | None,
) -> ET.Element:
    """One link body under `parent` (joint, inertia, geoms, sites, then `extra`, the foot), and
    in the plant its actuator's rotor (a sibling body) with its spring and motor; returns it."""
    axis = mirror_axis(link.joint.axis, side)
    act = cfg.body.actuators.get(link.joint.actuator) if link.joint.actuator else None
    attrs = {"name": body_name, "pos": _fmt(pos)}
    offset = err.joint_offsets.get(jname, 0.0) if err else 0.0
    if offset:
        # Calibration error: the controller believes the child frame is rotated
        # about the joint axis by `offset` relative to the truth.
        attrs["quat"] = _fmt(_axis_angle_quat(axis, offset))
    child = ET.SubElement(parent, "body", attrs)
    jattrs = {
        "name": jname,
        "type": "hinge",
        "axis": _fmt(axis),
        "range": _fmt(link.joint.range),
        "limited": "true",
    }
    if link.joint.stiffness:
        jattrs["stiffness"] = _fmt(link.joint.stiffness)
        jattrs["springref"] = _fmt(link.joint.spring_ref)
    if link.joint.damping:
        jattrs["damping"] = _fmt(link.joint.damping)
    if act is not None and variant == "control":
        jattrs["armature"] = _fmt(act.rotor_inertia)
    if variant == "plant" or act is not None:
        # The control model welds passive joints (Mercury's ankles): the controller
        # has 6 + n_actuated DoF, as the authors' 12-DoF Mercury model.
        ET.SubElement(child, "joint", jattrs)
    _inertial(child, link.inertial, side, err.mass_scale if err else 1.0)
    _link_geoms(child, link, side)
    for name, p in link.sites.items():
        ET.SubElement(child, "site", name=name, pos=_fmt(mirror_pos(p, side)), size="0.01")
    if extra is not None:
        extra(child)
    if act is not None and variant == "plant":
        rotor = ET.SubElement(parent, "body", name=f"{jname}_rotor", pos=_fmt(pos))
        ET.SubElement(
            rotor, "joint", name=Names.motor_joint(jname), type="hinge",
            axis=_fmt(axis), armature=_fmt(act.rotor_inertia),
            damping=_fmt(act.viscous_friction), frictionloss=_fmt(act.coulomb_friction),
        )  # fmt: skip
        m = cfg.plant.motor_body_mass
        ET.SubElement(rotor, "inertial", pos="0 0 0", mass=_fmt(m), diaginertia=_fmt([m] * 3))
        springs.append((jname, act.spring_stiffness, act.spring_damping))
        motors.append((jname, act.torque_limit))
    return child


def _link_geoms(body: ET.Element, link: Link, side: str) -> None:
    for i, c in enumerate(link.capsules):
        ET.SubElement(
            body, "geom", name=f"{body.get('name')}_cap{i}", type="capsule",
            fromto=_fmt(np.concatenate([mirror_pos(c.start, side), mirror_pos(c.end, side)])),
            size=_fmt(c.radius), mass="0",
        )  # fmt: skip
    for i, box in enumerate(link.boxes):
        ET.SubElement(
            body, "geom", name=f"{body.get('name')}_box{i}", type="box",
            size=_fmt(box.half_size), pos=_fmt(mirror_pos(box.pos, side)), mass="0",
        )  # fmt: skip


def _foot(body: ET.Element, cfg: RobotConfig, side: str, variant: Variant) -> None:
    foot = cfg.body.leg.foot
    friction = _fmt([foot.friction, 0.005, 1e-4])
    for i, box in enumerate(foot.boxes):
        ET.SubElement(
            body, "geom", name=f"{side}_sole_box{i}", type="box", size=_fmt(box.half_size),
            pos=_fmt(mirror_pos(box.pos, side)), mass="0", friction=friction,
        )  # fmt: skip
    for i, c in enumerate(foot.capsules):
        ET.SubElement(
            body, "geom", name=f"{side}_sole_cap{i}", type="capsule",
            fromto=_fmt(np.concatenate([mirror_pos(c.start, side), mirror_pos(c.end, side)])),
            size=_fmt(c.radius), mass="0", friction=friction,
        )  # fmt: skip
    ET.SubElement(
        body,
        "site",
        name=Names.contact(side),
        pos=_fmt(mirror_pos(foot.contact_point, side)),
        size="0.005",
    )
    ET.SubElement(
        body, "site", name=Names.switch(side), pos=_fmt(mirror_pos(foot.contact_switch, side)),
        size=_fmt(foot.switch_radius), type="sphere",
    )  # fmt: skip
    if foot.surface is not None:
        # the surface contact's frame: the foot frame's axes (no rotation), on the sole
        ET.SubElement(
            body, "site", name=Names.sole(side), pos=_fmt(mirror_pos(foot.surface.center, side)),
            size="0.005",
        )  # fmt: skip


def _add_terrain(world: ET.Element, terrain: Terrain) -> None:
    """Flat floor, plus (kind 'blocks') a seeded field of foam-mat blocks of random height.

    Terrain geoms take priority over the feet in friction, so a slippery terrain is slippery.
    """
    ET.SubElement(
        world, "geom", name=FLOOR, type="plane", size="0 0 1",
        friction=_fmt([terrain.friction, 0.005, 1e-4]), priority="1",
    )  # fmt: skip
    if terrain.kind != "blocks" or terrain.height_variation == 0:
        return
    rng = np.random.default_rng(terrain.seed)
    n = int(np.ceil(2 * terrain.extent / terrain.block_size))
    half = terrain.block_size / 2
    for i in range(n):
        for j in range(n):
            x = -terrain.extent + (i + 0.5) * terrain.block_size
            y = -terrain.extent + (j + 0.5) * terrain.block_size
            if max(abs(x), abs(y)) < terrain.start_clearance:
                continue
            h = rng.uniform(0.0, terrain.height_variation)
            if h <= 1e-4:
                continue
            ET.SubElement(
                world, "geom", name=f"block_{i}_{j}", type="box",
                size=_fmt([half, half, h / 2]), pos=_fmt([x, y, h / 2]),
                friction=_fmt([terrain.friction, 0.005, 1e-4]), priority="1", rgba="0.3 0.5 0.3 1",
            )  # fmt: skip
