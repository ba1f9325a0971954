"""A robot body from a public URDF (configs/robots/talos.yaml: example-robot-data's Talos).

The URDF is turned into the same description the hand-written robots use (services.config.robot:
a base link, one leg given for the left side, feet), so the MuJoCo plant and the pinocchio
control model are both generated from it by services.robot.description under the same rules:

- welding: every URDF joint that is not a leg joint (torso, arms, head, grippers) is locked
  at the position the YAML gives (0 otherwise) and its links merged into the base link: one
  rigid composite inertia, computed by pinocchio's `buildReducedModel` on the URDF itself;
- mirroring: the left leg is read; the right leg is its reflection (description.mirror_pos,
  mirror_axis). `right_leg_mirror_error` measures how far the URDF's own right leg is from that
  reflection (the tests require it to be zero to rounding), so nothing is lost by mirroring.

Full inertia tensors (URDF's products of inertia) are kept; link collision meshes are not
(the plant's only contacts are the feet, whose URDF collision is a box).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

ERD = "example-robot-data"


def resolve_urdf(package: str, path: str) -> Path:
    """The installed file `path` (relative to the package's `robots/` directory) of a PyPI
    distribution; FileNotFoundError says how to install it."""
    try:
        dist = metadata.distribution(package)
    except metadata.PackageNotFoundError:
        raise FileNotFoundError(
            f"{package} is not installed: pip install -e '.[humanoid]' (robot description {path})"
        ) from None
    want = f"robots/{path}"
    for f in dist.files or ():
        if str(f).endswith(want):
            return Path(dist.locate_file(f)).resolve()
    raise FileNotFoundError(f"{package} has no file {want}")


def urdf_available(package: str = ERD) -> bool:
    """Whether the URDF package is installed (tests skip without it)."""
    try:
        metadata.distribution(package)
    except metadata.PackageNotFoundError:
        return False
    return True


def _xml_joints(root: ET.Element) -> dict[str, ET.Element]:
    return {j.get("name"): j for j in root.findall("joint")}


def _vec(el: ET.Element | None, attr: str, default: str = "0 0 0") -> np.ndarray:
    return np.array(
        [float(x) for x in (el.get(attr, default) if el is not None else default).split()]
    )


def reduced_model(urdf: Path, keep: list[str], welded: dict[str, float]):
    """pinocchio free-flyer model of the URDF with every revolute joint but `keep` locked at
    its `welded` position (0 if not given)."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
    q = pin.neutral(model)
    unknown = [n for n in [*keep, *welded] if not model.existJointName(n)]
    if unknown:
        raise ValueError(f"{urdf.name} has no joints {unknown}")
    for name, val in welded.items():
        q[model.joints[model.getJointId(name)].idx_q] = val
    lock = [i for i in range(2, model.njoints) if model.names[i] not in keep]
    return pin.buildReducedModel(model, lock, q)


def _inertial(inertia) -> dict[str, Any]:
    """services.config.robot.Inertial fields of a pinocchio Inertia (link frame)."""
    I = np.asarray(inertia.inertia)  # noqa: E741 - about the CoM, link axes
    return {
        "mass": float(inertia.mass),
        "com": [float(x) for x in inertia.lever],
        "inertia": [float(I[0, 0]), float(I[1, 1]), float(I[2, 2])],
        "products": [float(I[0, 1]), float(I[0, 2]), float(I[1, 2])],
    }


def _foot_boxes(root: ET.Element, link: str) -> list[dict[str, Any]]:
    """The link's axis-aligned box collisions (URDF sizes are full lengths)."""
    out = []
    for el in root.findall("link"):
        if el.get("name") != link:
            continue
        for c in el.findall("collision"):
            box = c.find("geometry/box")
            if box is None:
                continue
            o = c.find("origin")
            if np.any(_vec(o, "rpy")):
                raise ValueError(f"{link}: rotated collision boxes are not supported")
            out.append(
                {"half_size": (_vec(box, "size") / 2).tolist(), "pos": _vec(o, "xyz").tolist()}
            )
    return out


def _link(red, xj: dict[str, ET.Element], uj: str, name: str, link: str, act: str) -> dict:
    """One services.config.robot.Link (as a dict) of URDF joint `uj` in the reduced model."""
    jid = red.getJointId(uj)
    M = red.jointPlacements[jid]
    if not np.allclose(M.rotation, np.eye(3), atol=1e-12):
        raise ValueError(f"urdf: {uj} has a rotated origin (not supported)")
    x = xj[uj]
    lim = x.find("limit")
    return {
        "name": link,
        "joint": {
            "name": name,
            "axis": _vec(x.find("axis"), "xyz", "1 0 0").tolist(),
            "pos": M.translation.tolist(),
            "range": [float(lim.get("lower")), float(lim.get("upper"))],
            "actuator": act,
        },
        "inertial": _inertial(red.inertias[jid]),
    }


def _limbs(red, xj: dict[str, ET.Element], limbs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """services.config.robot.Limb dicts of `urdf.limbs`: each hangs from the base or from the
    link of an earlier limb's joint; sites are placed on the link whose joint moves them."""
    link_of: dict[int, str] = {}  # reduced-model joint id -> our link name
    out = []
    for lb in limbs:
        ids = [red.getJointId(j) for j in lb["joints"]]
        parent = red.parents[ids[0]]
        if parent != 1 and parent not in link_of:
            raise ValueError(f"urdf: limb {lb['name']} hangs from no base or earlier limb link")
        links = []
        for k, (uj, link, act) in enumerate(
            zip(lb["joints"], lb["link_names"], lb["actuators"], strict=True)
        ):
            if k > 0 and red.parents[ids[k]] != ids[k - 1]:
                raise ValueError(f"urdf: {uj} is not the next joint of limb {lb['name']}")
            links.append(_link(red, xj, uj, uj, link, act))
            link_of[ids[k]] = link
        mount = links[0]["joint"]["pos"]
        links[0]["joint"]["pos"] = [0.0, 0.0, 0.0]
        for site, (urdf_link, pos) in lb.get("sites", {}).items():
            f = red.frames[red.getFrameId(urdf_link)]
            if f.parentJoint not in ids:
                raise ValueError(f"urdf: site {site} ({urdf_link}) is not on limb {lb['name']}")
            k = ids.index(f.parentJoint)
            links[k].setdefault("sites", {})[site] = f.placement.act(np.asarray(pos)).tolist()
        out.append(
            {
                "name": lb["name"],
                "parent": None if parent == 1 else link_of[parent],
                "mount": mount,
                "links": links,
            }
        )
    return out


def leg_from_urdf(spec: dict[str, Any]) -> dict[str, Any]:
    """Fill a robot YAML's `body` from `body.urdf` (services.config.robot.UrdfSource's fields):
    base inertial, leg hip mount and links (joints, ranges, inertias), foot boxes, limbs. YAML
    values for these keys are refused (one source); everything else is kept as given."""
    urdf = resolve_urdf(spec["package"], spec["path"])
    root = ET.parse(urdf).getroot()
    xj = _xml_joints(root)
    leg = spec["leg_joints"]
    names, links, acts = spec["joint_names"], spec["link_names"], spec["actuators"]
    if not (len(leg) == len(names) == len(links) == len(acts)):
        raise ValueError("urdf: leg_joints, joint_names, link_names, actuators differ in length")
    limbs = spec.get("limbs", [])
    limb_joints = [j for lb in limbs for j in lb["joints"]]
    red = reduced_model(
        urdf, [*leg, *spec["right_leg_joints"], *limb_joints], spec.get("welded", {})
    )
    out_links = []
    for k, (uj, name, link, act) in enumerate(zip(leg, names, links, acts, strict=True)):
        parent = red.parents[red.getJointId(uj)]
        if (k == 0) != (parent == 1) or (k > 0 and red.names[parent] != leg[k - 1]):
            raise ValueError(f"urdf: {uj} is not the next joint of the leg chain")
        out_links.append(_link(red, xj, uj, name, link, act))
    hip_mount = out_links[0]["joint"]["pos"]
    out_links[0]["joint"]["pos"] = [0.0, 0.0, 0.0]
    foot_link = xj[leg[-1]].find("child").get("link")
    effort = {
        n: float(xj[uj].find("limit").get("effort")) for uj, n in zip(leg, names, strict=True)
    }
    effort |= {j: float(xj[j].find("limit").get("effort")) for j in limb_joints}
    return {
        "base_inertial": _inertial(red.inertias[1]),
        "hip_mount": hip_mount,
        "links": out_links,
        "foot_boxes": _foot_boxes(root, foot_link),
        "limbs": _limbs(red, xj, limbs),
        "effort": effort,
    }
