"""URDF files of the hand: written from the description table, read from any Shadow-Hand-like
URDF, and the paths of the two shipped files (package data under ``touchgrasp/hand/data``).

Shipped files (regenerate with ``touchgrasp hand write-urdf --shipped --force``):

- ``shadow_hand_right.urdf``: the 22 finger joints movable, root link ``palm``; the wrist and
  forearm hang from it on fixed joints, so placing the root at (R, T) places the palm, as
  touchgrasp's 22-joint convention expects. Default of :func:`shadow_urdf_path`.
- ``shadow_hand_right_wrist.urdf``: 24 movable joints including WRJ2, WRJ1, root ``forearm``.

Each has an ``.srdf`` beside it (same name) listing link pairs that must not collide: neighbours
across geometry-less links (palm and each proximal across its knuckle, thproximal and thmiddle
across thhub, lfmetacarpal and lfproximal). SAPIEN's URDF loader reads it automatically.

URDF has no capsule: a capsule is written as a cylinder plus two end spheres. The shipped files
have no ``<visual>`` elements: SAPIEN builds a render body for every visual, which fails on a
machine without a rendering device (physics-only scenes). Viewers show the collision geometry
(SAPIEN: ``loader.collision_is_visual = True``; yourdfpy: ``build_collision_scene_graph=True``;
touchgrasp: ``HandModel.collision_geometry()``), or write a file with ``visuals=True``.
"""
from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from touchgrasp.errors import TouchgraspError
from touchgrasp.hand import geometry as geo
from touchgrasp.hand.description import (
    BASE_LINK,
    JOINT_NAMES,
    SHADOW_HAND,
    HandDescription,
    JointSpec,
    LinkSpec,
)
from touchgrasp.io import atomic_path, check_writable

DATA_DIR = Path(__file__).resolve().parent / "data"
SHIPPED_FILES = {False: "shadow_hand_right.urdf", True: "shadow_hand_right_wrist.urdf"}


class URDFError(TouchgraspError, ValueError):
    """A URDF file that cannot be read as a Shadow Hand."""


def shadow_urdf_path(wrist: bool = False) -> Path:
    """Path of the shipped right Shadow Hand URDF.

    ``wrist=False`` (default): rooted at the palm with WRJ2/WRJ1 fixed at 0, so the file has
    exactly the 22 movable joints of touchgrasp's default joint vector and its root pose is the
    palm pose (R, T). ``wrist=True``: rooted at the forearm, all 24 joints movable.
    """
    return DATA_DIR / SHIPPED_FILES[bool(wrist)]


# -- writing ------------------------------------------------------------------------------------
def _fmt(v) -> str:
    return " ".join(f"{float(x):.10g}" if abs(float(x)) > 1e-15 else "0" for x in v)


def matrix_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw of a rotation matrix (inverse of geometry.rpy_matrix)."""
    sp = -R[2, 0]
    if abs(sp) < 1 - 1e-9:
        return (math.atan2(R[2, 1], R[2, 2]), math.asin(sp), math.atan2(R[1, 0], R[0, 0]))
    # gimbal lock: put everything into yaw
    return (0.0, math.copysign(math.pi / 2, sp), math.atan2(-R[0, 1], R[1, 1]))


def _geometry_elements(parent: ET.Element, tag: str, link: LinkSpec) -> None:
    for k, p in enumerate(link.collision):
        geo.check_primitive(p, f"link {link.name}")
        pieces = []
        if p.kind == "capsule":
            r, length = p.size
            R = geo.rpy_matrix(p.rpy)
            c = np.asarray(p.xyz)
            pieces.append(("cylinder", {"radius": r, "length": length}, c, p.rpy))
            for sign in (-1, 1):
                pieces.append(("sphere", {"radius": r}, c + sign * 0.5 * length * R[:, 2], (0, 0, 0)))
        elif p.kind == "cylinder":
            pieces.append(("cylinder", {"radius": p.size[0], "length": p.size[1]}, p.xyz, p.rpy))
        elif p.kind == "sphere":
            pieces.append(("sphere", {"radius": p.size[0]}, p.xyz, p.rpy))
        else:
            pieces.append(("box", {"size": _fmt(p.size)}, p.xyz, p.rpy))
        for j, (kind, attrs, xyz, rpy) in enumerate(pieces):
            el = ET.SubElement(parent, tag)
            ET.SubElement(el, "origin", xyz=_fmt(xyz), rpy=_fmt(rpy))
            g = ET.SubElement(ET.SubElement(el, "geometry"), kind)
            for a, v in attrs.items():
                g.set(a, v if isinstance(v, str) else f"{v:.10g}")


def _reroot(desc: HandDescription) -> list[JointSpec]:
    """Joints of the description with the root moved to the palm: the joints on the path from
    the old root to the palm become fixed joints (at angle 0) pointing the other way."""
    by_child = {j.child: j for j in desc.joints}
    path = []
    n = BASE_LINK
    while n in by_child:
        path.append(by_child[n])
        n = by_child[n].parent
    on_path = {j.name for j in path}
    joints = [j for j in desc.joints if j.name not in on_path]
    for j in path:
        inv = np.linalg.inv(geo.origin_matrix(j.xyz, j.rpy))
        joints.append(
            JointSpec(f"{j.child}_to_{j.parent}", j.child, j.parent, tuple(inv[:3, 3]), matrix_rpy(inv[:3, :3]))
        )
    return joints


def urdf_text(desc: HandDescription = SHADOW_HAND, wrist: bool = False, visuals: bool = False) -> str:
    """The URDF (as text) of a description: with the wrist (root = the description's root) or
    without (root = palm, wrist joints fixed); ``visuals``: repeat the primitives as visuals."""
    robot = ET.Element("robot", name=desc.name)
    robot.append(ET.Comment(
        " Generated by touchgrasp from touchgrasp/hand/description.py; do not edit by hand. "
        "Kinematics: the real right Shadow Hand (Shadow Robot Company); geometry: touchgrasp's own primitives. "
    ))  # fmt: skip
    joints = list(desc.joints) if wrist else _reroot(desc)
    links = {link.name: link for link in desc.links}
    # links in breadth-first order from the root, each followed by nothing: URDF order is free,
    # but a readable file lists parents first
    children: dict[str, list[JointSpec]] = {}
    for j in joints:
        children.setdefault(j.parent, []).append(j)
    root = next(n for n in links if n not in {j.child for j in joints})
    order, queue = [], [root]
    while queue:
        n = queue.pop(0)
        order.append(n)
        queue += [j.child for j in children.get(n, [])]
    for n in order:
        link = links[n]
        el = ET.SubElement(robot, "link", name=n)
        inertial = ET.SubElement(el, "inertial")
        ET.SubElement(inertial, "origin", xyz=_fmt(link.com), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=f"{link.mass:.10g}")
        ixx, iyy, izz = link.inertia
        ET.SubElement(inertial, "inertia", ixx=f"{ixx:.10g}", ixy="0", ixz="0", iyy=f"{iyy:.10g}", iyz="0",
                      izz=f"{izz:.10g}")  # fmt: skip
        if visuals:
            _geometry_elements(el, "visual", link)
        _geometry_elements(el, "collision", link)
    for n in order:
        for j in children.get(n, []):
            el = ET.SubElement(robot, "joint", name=j.name, type="fixed" if j.fixed else "revolute")
            ET.SubElement(el, "parent", link=j.parent)
            ET.SubElement(el, "child", link=j.child)
            ET.SubElement(el, "origin", xyz=_fmt(j.xyz), rpy=_fmt(j.rpy))
            if not j.fixed:
                ET.SubElement(el, "axis", xyz=_fmt(j.axis))
                ET.SubElement(el, "limit", lower=f"{j.lower:.12g}", upper=f"{j.upper:.12g}",
                              effort=f"{j.effort:.6g}", velocity=f"{j.velocity:.6g}")  # fmt: skip
                ET.SubElement(el, "dynamics", damping=f"{j.damping:.6g}")
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def srdf_text(desc: HandDescription = SHADOW_HAND) -> str:
    """SRDF listing the link pairs that must not collide (geometry.excluded_link_pairs).

    SAPIEN reads ``<name>.srdf`` beside ``<name>.urdf`` and honours pairs whose reason is
    "Default"; without it, capsules that meet across a knuckle (palm-proximal, thproximal-
    thmiddle) push each other apart and the simulation explodes.
    """
    robot = ET.Element("robot", name=desc.name)
    robot.append(ET.Comment(" Generated by touchgrasp with the URDF beside it; do not edit by hand. "))
    for a, b in sorted(geo.excluded_link_pairs(desc)):
        ET.SubElement(robot, "disable_collisions", link1=a, link2=b, reason="Default")
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def write_urdf(path: str | os.PathLike, desc: HandDescription = SHADOW_HAND, wrist: bool = False,
               overwrite: bool = False, visuals: bool = False, srdf: bool = True) -> Path:  # fmt: skip
    """Write the description's URDF to ``path`` and, with ``srdf``, its collision-filter SRDF
    beside it (same name, ``.srdf``). Atomic; refuses to overwrite unless asked."""
    path = Path(path)
    targets = [(path, urdf_text(desc, wrist, visuals))]
    if srdf:
        targets.append((path.with_suffix(".srdf"), srdf_text(desc)))
    for target, _ in targets:
        check_writable(target, overwrite)
    for target, text in targets:
        with atomic_path(target, overwrite) as tmp:
            tmp.write_text(text, encoding="utf-8")
    return path


def write_shipped_urdfs(overwrite: bool = False) -> list[Path]:
    """Regenerate the package's shipped files (URDF + SRDF) from the description table."""
    return [write_urdf(DATA_DIR / name, SHADOW_HAND, wrist, overwrite) for wrist, name in SHIPPED_FILES.items()]


# -- reading ------------------------------------------------------------------------------------
def _floats(text: str | None, n: int, default: float, where: str) -> tuple[float, ...]:
    if text is None:
        return (default,) * n
    try:
        vals = tuple(float(v) for v in text.split())
    except ValueError:
        raise URDFError(f"{where}: not numbers: {text!r}") from None
    if len(vals) != n:
        raise URDFError(f"{where}: expected {n} numbers, found {text!r}")
    return vals


def read_urdf(path: str | os.PathLike) -> tuple[HandDescription, list[dict]]:
    """Read the kinematics of a Shadow-Hand-like URDF.

    Returns a HandDescription (links with inertia but no collision geometry; joint names with
    any common prefix such as ``rh_`` removed, as are link names) and the mesh visuals as dicts
    ``{link, filename (absolute), scale (3,), origin (4x4)}``.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise URDFError(f"{path}: no such URDF file") from None
    except ET.ParseError as e:
        raise URDFError(f"{path}: not valid XML ({e})") from None
    if root.tag != "robot":
        raise URDFError(f"{path}: the root element is <{root.tag}>, a URDF has <robot>")
    joint_els = root.findall("joint")
    prefix = ""
    for j in joint_els:
        name = j.get("name", "")
        if name.endswith("FFJ4"):
            prefix = name[: -len("FFJ4")]
            break
    strip = lambda n: n[len(prefix):] if prefix and n.startswith(prefix) else n  # noqa: E731
    links, visuals = [], []
    for el in root.findall("link"):
        name = strip(el.get("name", ""))
        mass, com, inertia = 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        inert = el.find("inertial")
        if inert is not None:
            m = inert.find("mass")
            mass = float(m.get("value", 0)) if m is not None else 0.0
            o = inert.find("origin")
            com = _floats(o.get("xyz") if o is not None else None, 3, 0.0, f"{path}: link {name} inertial")
            i = inert.find("inertia")
            if i is not None:
                inertia = tuple(float(i.get(k, 0)) for k in ("ixx", "iyy", "izz"))
        links.append(LinkSpec(name, mass, com, inertia))
        for vis in el.findall("visual"):
            g = vis.find("geometry")
            mesh = g.find("mesh") if g is not None else None
            if mesh is None:
                continue
            o = vis.find("origin")
            xyz = _floats(o.get("xyz") if o is not None else None, 3, 0.0, f"{path}: link {name} visual")
            rpy = _floats(o.get("rpy") if o is not None else None, 3, 0.0, f"{path}: link {name} visual")
            fn = mesh.get("filename", "")
            if fn.startswith("package://"):
                fn = fn[len("package://"):].split("/", 1)[-1]
            visuals.append({
                "link": name,
                "filename": str((path.parent / fn).resolve()),
                "scale": np.array(_floats(mesh.get("scale"), 3, 1.0, f"{path}: link {name} mesh scale")),
                "origin": geo.origin_matrix(xyz, rpy),
            })  # fmt: skip
    joints = []
    for el in joint_els:
        name = strip(el.get("name", ""))
        kind = el.get("type", "")
        where = f"{path}: joint {name}"
        p, c = el.find("parent"), el.find("child")
        if p is None or c is None:
            raise URDFError(f"{where}: needs <parent> and <child>")
        o = el.find("origin")
        xyz = _floats(o.get("xyz") if o is not None else None, 3, 0.0, where)
        rpy = _floats(o.get("rpy") if o is not None else None, 3, 0.0, where)
        if kind == "fixed":
            joints.append(JointSpec(name, strip(p.get("link")), strip(c.get("link")), xyz, rpy))
            continue
        if kind not in ("revolute", "continuous"):
            raise URDFError(f"{where}: joint type {kind!r} is not supported (revolute, continuous, fixed)")
        a = el.find("axis")
        axis = _floats(a.get("xyz") if a is not None else None, 3, 0.0, where) if a is not None else (1.0, 0.0, 0.0)
        lim = el.find("limit")
        lo = float(lim.get("lower", -math.pi)) if lim is not None else -math.pi
        hi = float(lim.get("upper", math.pi)) if lim is not None else math.pi
        if kind == "continuous":
            lo, hi = -math.pi, math.pi
        if name not in JOINT_NAMES:
            raise URDFError(f"{where}: a movable joint that is not a Shadow Hand joint ({', '.join(JOINT_NAMES)})")
        joints.append(JointSpec(name, strip(p.get("link")), strip(c.get("link")), xyz, rpy, axis, lo, hi))
    return HandDescription(root.get("name", path.stem), tuple(links), tuple(joints)), visuals
