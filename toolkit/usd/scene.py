"""One USD stage per grasp set: the annotated object, the hand, and every grasp as a variant.

Stage layout (metersPerUnit 1, upAxis Z, ``timeCodesPerSecond`` = ``fps``)::

    /World                   Xform, defaultPrim; VariantSet ``grasp`` (g000, g001, ...;
                             g000 selected = the first, best grasp of a ranked set);
                             touchgrasp:object|task|code|codeText|method|seed|numGrasps
    /World/Object            the annotation exactly as the store writes it (Mesh, one GeomSubset
                             family per task with colours, codes and semantic labels)
    /World/Hand              Xform; per variant: touchgrasp:graspIndex, touchgrasp:code,
                             touchgrasp:codeText, touchgrasp:metric:<name> (double; a
                             report's ``sim/<key>`` as touchgrasp:metric:sim:<key>)
    /World/Hand/<root>/...   one Xform per link, nested as the kinematic tree (touchgrasp:link,
                             touchgrasp:joint, and for the 16 code parts touchgrasp:part with a
                             LabelsAPI ``part`` label); each has
                             xformOp:translate + xformOp:orient, time-sampled per variant
                             (approach → close, see touchgrasp.usd.keyframes), and its
                             geometry as children named ``geom_<k>`` (Capsule/Sphere/Cube/Mesh)
    /World/Contacts          Points with normals (into the object) and touchgrasp:links,
                             per variant, when contacts are known; touchgrasp:contactSource
                             says whose (``simulation`` or ``analytic``)
    /World/Hand/Joints/<j>   with ``physics=True``: RevoluteJoint (limits, angular drive whose
                             target is the grasp's q, per variant) or FixedJoint per link;
                             RigidBodyAPI/MassAPI on links, CollisionAPI on their geometry,
                             ArticulationRootAPI on /World/Hand, RigidBodyAPI + CollisionAPI +
                             MassAPI on the object, /World/PhysicsScene

Per-grasp values live only inside the variants (no default outside them), because a local
opinion would otherwise shadow every variant's time samples.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from touchgrasp.errors import TouchgraspError
from touchgrasp.grasps import GraspSet
from touchgrasp.io import atomic_path
from touchgrasp.usd.hand_tree import HandTree, Shape
from touchgrasp.usd.keyframes import grasp_keyframes, pose_at

WORLD = "/World"
OBJECT = "/World/Object"
HAND = "/World/Hand"
CONTACTS = "/World/Contacts"
VARIANT_SET = "grasp"
_IDENT = re.compile(r"[^A-Za-z0-9_/]")


@dataclass
class GraspContacts:
    """Contacts of one grasp (object frame): points, normals into the object, link of each."""

    points: np.ndarray  # [K,3]
    normals: np.ndarray  # [K,3]
    links: list[str] | None = None


def variant_name(i: int) -> str:
    return f"g{i:03d}"


def _quat_wxyz(Rm: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method, stable)."""
    m = np.asarray(Rm, dtype=np.float64)
    t = np.trace(m)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def local_transforms(tree: HandTree, link_poses: np.ndarray) -> np.ndarray:
    """[..., L, 4, 4] pose of each link in its parent's frame (the root's in the hand's frame)."""
    poses = np.asarray(link_poses, dtype=np.float64)
    out = poses.copy()
    for j, link in enumerate(tree.links):
        if link.parent >= 0:
            out[..., j, :, :] = np.linalg.inv(poses[..., link.parent, :, :]) @ poses[..., j, :, :]
    return out


def _prim_paths(tree: HandTree) -> list[str]:
    paths: list[str] = []
    for link in tree.links:
        parent = HAND if link.parent < 0 else paths[link.parent]
        paths.append(f"{parent}/{link.name}")
    return paths


def _define_shape(stage, path: str, shape: Shape):
    from pxr import Gf, UsdGeom, Vt

    if shape.kind == "sphere":
        g = UsdGeom.Sphere.Define(stage, path)
        g.CreateRadiusAttr(float(shape.radius))
        r = float(shape.radius)
        g.CreateExtentAttr([(-r, -r, -r), (r, r, r)])
    elif shape.kind == "capsule":
        g = UsdGeom.Capsule.Define(stage, path)
        g.CreateRadiusAttr(float(shape.radius))
        g.CreateHeightAttr(float(shape.length))
        g.CreateAxisAttr(UsdGeom.Tokens.z)
        r, h = float(shape.radius), float(shape.length) / 2 + float(shape.radius)
        g.CreateExtentAttr([(-r, -r, -h), (r, r, h)])
    elif shape.kind == "cylinder":
        g = UsdGeom.Cylinder.Define(stage, path)
        g.CreateRadiusAttr(float(shape.radius))
        g.CreateHeightAttr(float(shape.length))
        g.CreateAxisAttr(UsdGeom.Tokens.z)
        r, h = float(shape.radius), float(shape.length) / 2
        g.CreateExtentAttr([(-r, -r, -h), (r, r, h)])
    elif shape.kind == "box":
        # A Cube of size 1 scaled to the box: usdview and simulators both read it that way.
        g = UsdGeom.Cube.Define(stage, path)
        g.CreateSizeAttr(1.0)
        g.CreateExtentAttr([(-0.5, -0.5, -0.5), (0.5, 0.5, 0.5)])
    elif shape.kind == "mesh":
        g = UsdGeom.Mesh.Define(stage, path)
        V = np.ascontiguousarray(shape.vertices, dtype=np.float32)
        F = np.ascontiguousarray(shape.faces, dtype=np.int32)
        g.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(V))
        g.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(F), 3, np.int32)))
        g.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(F.reshape(-1)))
        g.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        g.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([V.min(0), V.max(0)])))
    else:
        raise TouchgraspError(f"unknown hand shape kind {shape.kind!r} at {path}")
    M = np.asarray(shape.pose, dtype=np.float64)
    g.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*M[:3, 3]))
    w, x, y, z = _quat_wxyz(M[:3, :3])
    g.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(w, x, y, z))
    if shape.kind == "box":
        g.AddScaleOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*(2.0 * np.asarray(shape.half_extents))))
    g.CreateDisplayColorAttr([(0.85, 0.80, 0.75)])
    return g


def build_stage(
    grasps: GraspSet,
    annotation,
    tree: HandTree,
    link_poses_at,
    *,
    contacts: Sequence[GraspContacts | None] | None = None,
    contact_source: str = "simulation",
    physics: bool = False,
    fps: float = 24.0,
    object_mass_kg: float | None = None,
    density_kg_m3: float = 500.0,
    progress: bool = False,
):
    """Build the scene in an anonymous layer and return the ``Usd.Stage``.

    ``link_poses_at(q [N,J], R [N,3,3], T [N,3]) -> [N,L,4,4]`` poses the hand's links (in
    ``tree.links`` order) in the object frame; the exporter calls it once per keyframe.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSemantics, Vt

    from touchgrasp.dataset import store

    n = len(grasps)
    if n == 0:
        raise TouchgraspError(f"grasp set of {grasps.object!r} is empty: nothing to export")
    if contacts is not None and len(contacts) != n:
        raise TouchgraspError(f"{len(contacts)} contact sets for {n} grasps of {grasps.object!r}")
    lower, upper = tree.limits(grasps.joint_names)

    layer = Sdf.Layer.CreateAnonymous("touchgrasp_scene.usda")
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    world = UsdGeom.Xform.Define(stage, WORLD)
    stage.SetDefaultPrim(world.GetPrim())
    wp = world.GetPrim()
    for key, typ, value in (
        ("object", Sdf.ValueTypeNames.String, grasps.object),
        ("task", Sdf.ValueTypeNames.String, grasps.task),
        ("code", Sdf.ValueTypeNames.Int, int(grasps.code)),
        ("codeText", Sdf.ValueTypeNames.String, str(grasps.code)),
        ("method", Sdf.ValueTypeNames.String, grasps.method),
        ("seed", Sdf.ValueTypeNames.Int64, int(grasps.seed)),
        ("numGrasps", Sdf.ValueTypeNames.Int, n),
    ):
        wp.CreateAttribute(f"touchgrasp:{key}", typ, custom=True).Set(value)

    # The object: the store's own layer copied under /World, so the scene carries exactly the
    # annotation file's prims (subsets, colours, labels) and one writer owns that format.
    obj_layer = store._build_layer(annotation, ".usda")
    if not Sdf.CopySpec(obj_layer, store.ROOT_PATH, layer, OBJECT):
        raise TouchgraspError(f"could not copy the annotation of {annotation.name!r} into the scene")

    # The hand hierarchy and geometry, outside the variants (shared by every grasp).
    UsdGeom.Xform.Define(stage, HAND)
    paths = _prim_paths(tree)
    ops = []
    for path, link in zip(paths, tree.links):
        x = UsdGeom.Xform.Define(stage, path)
        x.GetPrim().CreateAttribute("touchgrasp:link", Sdf.ValueTypeNames.String, custom=True).Set(link.name)
        if link.joint:
            x.GetPrim().CreateAttribute("touchgrasp:joint", Sdf.ValueTypeNames.String, custom=True).Set(link.joint)
        if link.part:
            # The hand part of the code (index_distal, palm, ...), as USD-aware tools read labels.
            x.GetPrim().CreateAttribute("touchgrasp:part", Sdf.ValueTypeNames.String, custom=True).Set(link.part)
            UsdSemantics.LabelsAPI.Apply(x.GetPrim(), "part").CreateLabelsAttr().Set(Vt.TokenArray([link.part]))
        t_op = x.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
        o_op = x.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
        ops.append((t_op.GetAttr().GetName(), o_op.GetAttr().GetName()))
        for k, shape in enumerate(link.shapes):
            _define_shape(stage, f"{path}/geom_{k}", shape)
    if contacts is not None:
        cp = UsdGeom.Points.Define(stage, CONTACTS).GetPrim()
        # "simulation" (a report's contacts at rest) or "analytic" (touchgrasp.quality.contacts)
        cp.CreateAttribute("touchgrasp:contactSource", Sdf.ValueTypeNames.String, custom=True).Set(contact_source)

    keys = grasp_keyframes(grasps, annotation.vertices.mean(axis=0), lower=lower, upper=upper)
    frames = [k.time_s * fps for k in keys]
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(frames[-1])
    # [K,N,L,4,4] local transforms at every keyframe, computed once for all grasps.
    local = np.stack([local_transforms(tree, link_poses_at(k.q, k.R, k.T)) for k in keys])
    # The root link (the forearm) is placed through the base link (the palm); where that
    # placement depends on the joints its motion is not linear in them, so it gets a sample at
    # every frame. The other links get samples at the keys only: their turns about one axis
    # interpolate exactly.
    root_frames = sorted(set(np.arange(0, int(np.floor(frames[-1])) + 1).tolist()) | set(frames))
    roots = [j for j, l in enumerate(tree.links) if l.parent < 0]
    root_local = np.stack([
        link_poses_at(*pose_at(keys, f / fps))[:, roots] for f in root_frames
    ])  # [Fr,N,roots,4,4]

    physics_joints = None
    if physics:
        from touchgrasp.usd.physics import add_physics

        physics_joints = add_physics(stage, tree, paths, annotation,
                                     object_mass_kg=object_mass_kg, density_kg_m3=density_kg_m3)

    vset = wp.GetVariantSets().AddVariantSet(VARIANT_SET)
    iterator = range(n)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="export-usd", unit="grasp")
    for i in iterator:
        name = variant_name(i)
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            hp = stage.GetPrimAtPath(HAND)
            hp.CreateAttribute("touchgrasp:graspIndex", Sdf.ValueTypeNames.Int, custom=True).Set(i)
            hp.CreateAttribute("touchgrasp:code", Sdf.ValueTypeNames.Int, custom=True).Set(int(grasps.code))
            hp.CreateAttribute("touchgrasp:codeText", Sdf.ValueTypeNames.String, custom=True).Set(str(grasps.code))
            for mname, values in sorted(grasps.metrics.items()):
                attr = "touchgrasp:metric:" + _IDENT.sub("_", mname).replace("/", ":")
                hp.CreateAttribute(attr, Sdf.ValueTypeNames.Double, custom=True).Set(
                    float(values[i]))
            for j, path in enumerate(paths):
                prim = stage.GetPrimAtPath(path)
                t_attr = prim.GetAttribute(ops[j][0])
                o_attr = prim.GetAttribute(ops[j][1])
                prev = None
                if j in roots:
                    samples = [(f, root_local[k, i, roots.index(j)]) for k, f in enumerate(root_frames)]
                else:
                    samples = [(f, local[k, i, j]) for k, f in enumerate(frames)]
                for frame, M in samples:
                    qw = _quat_wxyz(M[:3, :3])
                    # Keep successive keys on one hemisphere so interpolation takes the short way.
                    if prev is not None and np.dot(prev, qw) < 0:
                        qw = -qw
                    prev = qw
                    t_attr.Set(Gf.Vec3d(*M[:3, 3]), Usd.TimeCode(frame))
                    o_attr.Set(Gf.Quatd(*qw), Usd.TimeCode(frame))
            if physics_joints is not None:
                from touchgrasp.usd.physics import set_drive_targets

                set_drive_targets(stage, physics_joints, grasps.joint_names, grasps.q[i])
            c = contacts[i] if contacts is not None else None
            if contacts is not None:
                pts = UsdGeom.Points(stage.GetPrimAtPath(CONTACTS))
                P = np.zeros((0, 3), np.float32) if c is None else np.asarray(c.points, np.float32).reshape(-1, 3)
                N = np.zeros((0, 3), np.float32) if c is None else np.asarray(c.normals, np.float32).reshape(-1, 3)
                pts.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(P))
                pts.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(N))
                pts.CreateWidthsAttr(Vt.FloatArray.FromNumpy(np.full(len(P), 0.004, np.float32)))
                if len(P):
                    pts.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([P.min(0), P.max(0)])))
                links = [] if c is None or c.links is None else [str(s) for s in c.links]
                pts.GetPrim().CreateAttribute("touchgrasp:links", Sdf.ValueTypeNames.StringArray,
                                              custom=True).Set(links)
    vset.SetVariantSelection(variant_name(0))
    return stage


def export_scene(
    path: str | os.PathLike,
    grasps: GraspSet,
    annotation,
    *,
    hand=None,
    hand_meshes: str | os.PathLike | None = None,
    contacts: Sequence[GraspContacts | None] | None = None,
    physics: bool = False,
    fps: float = 24.0,
    overwrite: bool = False,
    progress: bool = False,
    **kwargs,
) -> Path:
    """Write the scene of ``grasps`` on ``annotation`` to ``path`` (.usda or .usdc), atomically.

    ``hand`` is a ``touchgrasp.hand.HandModel`` (default: the shipped Shadow Hand);
    ``hand_meshes`` a Shadow Hand URDF whose meshes replace the shipped primitives.
    """
    from touchgrasp.usd.hand_tree import default_hand, hand_tree, link_poses_function

    path = Path(path)
    if path.suffix not in (".usda", ".usdc", ".usd"):
        raise TouchgraspError(f"{path}: a USD scene is written as .usda or .usdc")
    if hand is None:
        hand = default_hand(grasps.joint_names)
    tree = hand_tree(hand, meshes=hand_meshes)
    poses = link_poses_function(hand, tree, grasps.joint_names)
    stage = build_stage(grasps, annotation, tree, poses, contacts=contacts,
                        physics=physics, fps=fps, progress=progress, **kwargs)
    with atomic_path(path, overwrite=overwrite) as tmp:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise TouchgraspError(f"{path}: USD could not write the file")
    return path
