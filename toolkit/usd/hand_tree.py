"""The hand as the scene exporter sees it: links in kinematic-tree order with their geometry.

Built from the hand's description (``touchgrasp.hand.description``: joints, limits, masses,
collision primitives) and, on request, a Shadow Hand URDF whose visual meshes replace the
primitives link by link. Link poses come from ``HandModel.forward``; this module only adapts
its output to the tree's link order.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from touchgrasp.errors import TouchgraspError


@dataclass
class Shape:
    """A piece of link geometry in the link frame.

    ``box``: ``half_extents``; ``sphere``: ``radius``; ``capsule``/``cylinder``: ``radius`` and
    ``length`` (the segment/cylinder along local z, centred); ``mesh``: ``vertices``/``faces``.
    """

    kind: str
    pose: np.ndarray  # [4,4]
    radius: float = 0.0
    length: float = 0.0
    half_extents: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None


@dataclass
class LinkSpec:
    """One link: its parent (index into the tree, -1 for the root) and the joint from it."""

    name: str
    parent: int
    joint: str | None = None  # the joint moving this link (None: root, or fixed to its parent)
    fixed: bool = True
    origin: np.ndarray = field(default_factory=lambda: np.eye(4))  # joint frame in the parent
    axis: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))  # child frame
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 0.0
    damping: float = 0.0
    mass: float = 0.0
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shapes: list[Shape] = field(default_factory=list)
    part: str | None = None  # the code part (touchgrasp.codes.PARTS) this link belongs to


@dataclass
class HandTree:
    links: list[LinkSpec]  # parents before children
    joint_names: list[str]  # the actuated joints, in the hand model's order
    lower: np.ndarray  # [J]
    upper: np.ndarray  # [J]

    def index(self, link: str) -> int:
        for i, l in enumerate(self.links):
            if l.name == link:
                return i
        raise KeyError(link)

    def limits(self, joint_names) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) in the order of ``joint_names``."""
        pos = {j: k for k, j in enumerate(self.joint_names)}
        try:
            idx = [pos[j] for j in joint_names]
        except KeyError as e:
            raise TouchgraspError(f"joint {e.args[0]!r} is not a joint of the hand model") from None
        return self.lower[idx], self.upper[idx]


def rpy_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw: R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])  # fmt: skip


def pose_matrix(xyz, rpy) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = rpy_matrix(rpy)
    M[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return M


def _primitive_shape(prim) -> Shape:
    pose = pose_matrix(prim.xyz, prim.rpy)
    if prim.kind == "box":
        return Shape("box", pose, half_extents=tuple(0.5 * float(s) for s in prim.size))
    if prim.kind == "sphere":
        return Shape("sphere", pose, radius=float(prim.size[0]))
    if prim.kind in ("capsule", "cylinder"):
        return Shape(prim.kind, pose, radius=float(prim.size[0]), length=float(prim.size[1]))
    raise TouchgraspError(f"unknown collision primitive {prim.kind!r} in the hand description")


def _link_primitive_shape(prim) -> Shape:
    """A ``touchgrasp.hand.geometry.LinkPrimitive`` (kind, size, 4x4 transform) as a Shape."""
    pose = np.asarray(prim.transform, dtype=np.float64)
    size = [float(v) for v in prim.size]
    if prim.kind == "box":
        return Shape("box", pose, half_extents=tuple(0.5 * v for v in size))
    if prim.kind == "sphere":
        return Shape("sphere", pose, radius=size[0])
    if prim.kind in ("capsule", "cylinder"):
        return Shape(prim.kind, pose, radius=size[0], length=size[1])
    raise TouchgraspError(f"unknown collision primitive {prim.kind!r} on link {prim.link!r}")


def tree_from_description(desc, joint_names=None) -> HandTree:
    """The tree of a ``touchgrasp.hand.description.HandDescription`` (primitive geometry)."""
    child_joint = {j.child: j for j in desc.joints}
    by_name = {l.name: l for l in desc.links}
    roots = [l.name for l in desc.links if l.name not in child_joint]
    if len(roots) != 1:
        raise TouchgraspError(f"hand {desc.name!r} must have one root link, found {roots}")
    order: list[str] = []
    stack = roots[:]
    children: dict[str, list[str]] = {}
    for j in desc.joints:
        children.setdefault(j.parent, []).append(j.child)
    while stack:
        name = stack.pop(0)
        order.append(name)
        stack[0:0] = children.get(name, [])
    index = {n: i for i, n in enumerate(order)}
    link_part = {lk: part for part, lks in getattr(desc, "part_links", {}).items() for lk in lks}
    links = []
    for name in order:
        spec = by_name[name]
        j = child_joint.get(name)
        link = LinkSpec(
            name=name,
            parent=-1 if j is None else index[j.parent],
            joint=None if j is None else j.name,
            fixed=True if j is None else j.fixed,
            origin=np.eye(4) if j is None else pose_matrix(j.xyz, j.rpy),
            axis=np.array([1.0, 0.0, 0.0]) if j is None or j.fixed else np.asarray(j.axis, dtype=np.float64),
            lower=0.0 if j is None else float(j.lower),
            upper=0.0 if j is None else float(j.upper),
            effort=0.0 if j is None else float(j.effort),
            damping=0.0 if j is None else float(j.damping),
            mass=float(spec.mass),
            com=tuple(spec.com),
            inertia=tuple(spec.inertia),
            shapes=[_primitive_shape(p) for p in spec.collision],
            part=link_part.get(name),
        )
        links.append(link)
    actuated = [j.name for j in desc.joints if not j.fixed]
    names = list(joint_names) if joint_names is not None else actuated
    lower = np.array([desc.joint(n).lower for n in names])
    upper = np.array([desc.joint(n).upper for n in names])
    return HandTree(links, names, lower, upper)


def replace_with_urdf_meshes(tree: HandTree, urdf: str | os.PathLike) -> HandTree:
    """Swap each link's primitives for the visual meshes the URDF gives that link (read with
    touchgrasp.hand.urdf.read_urdf, so ``rh_``-style prefixes are understood).

    Links the URDF does not name keep their primitives; a URDF naming none of the links is an
    error (it is not a Shadow Hand of the same naming).
    """
    import trimesh

    from touchgrasp.hand.urdf import read_urdf

    urdf = Path(urdf)
    if urdf.is_dir():
        found = sorted(urdf.glob("*right*.urdf")) or sorted(urdf.glob("*.urdf"))
        if not found:
            raise TouchgraspError(f"{urdf}: no .urdf file in this folder")
        urdf = found[0]
    _, visuals = read_urdf(urdf)
    meshes: dict[str, list[Shape]] = {}
    for vis in visuals:
        file = Path(vis["filename"])
        if not file.is_file():
            raise TouchgraspError(f"{urdf}: mesh {file} of link {vis['link']!r} is missing")
        m = trimesh.load(file, force="mesh", process=False)
        meshes.setdefault(vis["link"], []).append(Shape(
            "mesh", np.asarray(vis["origin"], dtype=np.float64),
            vertices=np.asarray(m.vertices) * np.asarray(vis["scale"]),
            faces=np.asarray(m.faces, dtype=np.int64)))
    hits = [link for link in tree.links if link.name in meshes]
    if not hits:
        raise TouchgraspError(f"{urdf}: names none of the hand's links ({tree.links[0].name}, ...)")
    for link in hits:
        link.shapes = meshes[link.name]
    return tree


def hand_tree(hand=None, meshes: str | os.PathLike | None = None) -> HandTree:
    """The tree of a HandModel: kinematics from its description, geometry from its
    ``collision_geometry()`` (the shipped primitives, also for a model read from a URDF);
    ``meshes``: a URDF (or its folder) whose visual meshes replace them."""
    from touchgrasp.hand.description import SHADOW_HAND

    desc = getattr(hand, "description", None) or SHADOW_HAND
    tree = tree_from_description(desc)
    if hand is not None and hasattr(hand, "collision_geometry"):
        by_link: dict[str, list[Shape]] = {}
        for prim in hand.collision_geometry():
            by_link.setdefault(prim.link, []).append(_link_primitive_shape(prim))
        for link in tree.links:
            link.shapes = by_link.get(link.name, [])
    if meshes is not None:
        tree = replace_with_urdf_meshes(tree, meshes)
    return tree


def link_poses_function(hand, tree: HandTree, joint_names):
    """``f(q [N,J], R, T) -> [N,L,4,4]``: link poses in ``tree.links`` order from
    ``hand.forward``, for joint vectors in the order ``joint_names`` (a grasp set's)."""
    import torch

    names = list(hand.link_names)
    missing = [l.name for l in tree.links if l.name not in names]
    if missing:
        raise TouchgraspError(f"hand model has no links {missing}")
    order = [names.index(l.name) for l in tree.links]
    model_joints = list(hand.joint_names)
    absent = [j for j in model_joints if j not in joint_names]
    if absent:
        raise TouchgraspError(
            f"the grasp set has no values for joints {absent} of the hand model; "
            f"it has {len(joint_names)} joints: {', '.join(joint_names)}"
        )
    cols = [list(joint_names).index(j) for j in model_joints]
    kw = {"dtype": getattr(hand, "dtype", torch.float64), "device": getattr(hand, "device", "cpu")}

    def poses(q, R, T):
        q = np.asarray(q, dtype=np.float64)[:, cols]
        with torch.no_grad():
            out = hand.forward(torch.as_tensor(q, **kw), torch.as_tensor(np.asarray(R), **kw),
                               torch.as_tensor(np.asarray(T), **kw))
        return out.link_poses.detach().cpu().numpy().astype(np.float64)[:, order]

    return poses


def default_hand(joint_names):
    """The shipped Shadow Hand model for a grasp set's joints (with the wrist when it has WRJ*)."""
    import torch

    from touchgrasp.hand import HandModel

    wrist = any(j.startswith("WRJ") for j in joint_names)
    return HandModel.shadow(dtype=torch.float64, wrist=wrist)
