"""UsdPhysics schemas for a scene: the hand as an articulation, the object as a rigid body.

What ``export-usd --physics`` adds (angles in degrees, as UsdPhysics wants them):

- ``/World/PhysicsScene``: gravity -Z, 9.81 m/s².
- ``/World/Hand``: ArticulationRootAPI. Every link Xform: RigidBodyAPI + MassAPI (mass,
  centre of mass, diagonal inertia from the hand description); the root link is kinematic, so
  the hand stays where the grasp puts it, as if held by an arm. Every link geometry prim:
  CollisionAPI (meshes as convex hulls).
- ``/World/Hand/Joints/<joint>``: RevoluteJoint for each moving joint, axis X of a joint frame
  turned onto the joint's axis (localRot0/1), limits, and an angular DriveAPI whose
  targetPosition is the grasp's joint angle (set per ``grasp`` variant); FixedJoint for fixed
  links (fingertips).
- ``/World/Object``: RigidBodyAPI + MassAPI (stated mass, else density × volume) and
  ``/World/Object/Mesh``: CollisionAPI + MeshCollisionAPI (convex decomposition).
"""
from __future__ import annotations

import math

import numpy as np

from touchgrasp.usd.hand_tree import HandTree

JOINTS_SCOPE = "/World/Hand/Joints"
PHYSICS_SCENE = "/World/PhysicsScene"
DRIVE_STIFFNESS = 50.0  # per degree, in the units UsdPhysics uses for angular drives
DRIVE_DAMPING = 2.0


def axis_frame(axis: np.ndarray) -> np.ndarray:
    """A rotation A with A @ x = axis: the joint frame whose X is the joint axis."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    helper = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y = np.cross(helper, a)
    y /= np.linalg.norm(y)
    z = np.cross(a, y)
    return np.stack([a, y, z], axis=1)


def _quatf(Rm):
    from pxr import Gf

    from touchgrasp.usd.scene import _quat_wxyz

    w, x, y, z = _quat_wxyz(Rm)
    return Gf.Quatf(float(w), float(x), float(y), float(z))


def object_mass(annotation, density_kg_m3: float) -> float:
    """density × volume of the object (its convex hull's where the mesh is not watertight)."""
    mesh = annotation.to_trimesh()
    volume = mesh.volume if mesh.is_watertight and mesh.volume > 0 else mesh.convex_hull.volume
    return float(density_kg_m3 * abs(volume))


def add_physics(stage, tree: HandTree, paths: list[str], annotation, *,
                object_mass_kg: float | None = None, density_kg_m3: float = 500.0) -> dict[str, str]:
    """Apply the schemas; return joint name → joint prim path of the moving joints."""
    from pxr import Gf, Sdf, UsdGeom, UsdPhysics

    scene = UsdPhysics.Scene.Define(stage, PHYSICS_SCENE)
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
    scene.CreateGravityMagnitudeAttr(9.81)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)

    hand = stage.GetPrimAtPath("/World/Hand")
    UsdPhysics.ArticulationRootAPI.Apply(hand)
    UsdGeom.Scope.Define(stage, JOINTS_SCOPE)
    joints: dict[str, str] = {}
    for link, path in zip(tree.links, paths):
        prim = stage.GetPrimAtPath(path)
        body = UsdPhysics.RigidBodyAPI.Apply(prim)
        if link.parent < 0:
            body.CreateKinematicEnabledAttr(True)
        mass = UsdPhysics.MassAPI.Apply(prim)
        mass.CreateMassAttr(float(max(link.mass, 1e-4)))
        mass.CreateCenterOfMassAttr(Gf.Vec3f(*map(float, link.com)))
        mass.CreateDiagonalInertiaAttr(Gf.Vec3f(*(max(float(v), 1e-9) for v in link.inertia)))
        # The description's inertias are about the link axes; UsdPhysics wants both or neither.
        mass.CreatePrincipalAxesAttr(Gf.Quatf(1.0, 0.0, 0.0, 0.0))
        for child in prim.GetChildren():
            if child.GetName().startswith("geom_"):
                UsdPhysics.CollisionAPI.Apply(child)
                if child.IsA(UsdGeom.Mesh):
                    UsdPhysics.MeshCollisionAPI.Apply(child).CreateApproximationAttr(
                        UsdPhysics.Tokens.convexHull)
        if link.parent < 0:
            continue
        jpath = f"{JOINTS_SCOPE}/{link.joint or link.name}"
        body0, body1 = Sdf.Path(paths[link.parent]), Sdf.Path(path)
        if link.fixed:
            j = UsdPhysics.FixedJoint.Define(stage, jpath)
            A = np.eye(3)
        else:
            j = UsdPhysics.RevoluteJoint.Define(stage, jpath)
            A = axis_frame(link.axis)
            j.CreateAxisAttr(UsdPhysics.Tokens.x)
            j.CreateLowerLimitAttr(math.degrees(link.lower))
            j.CreateUpperLimitAttr(math.degrees(link.upper))
            drive = UsdPhysics.DriveAPI.Apply(j.GetPrim(), UsdPhysics.Tokens.angular)
            drive.CreateTypeAttr(UsdPhysics.Tokens.force)
            drive.CreateStiffnessAttr(DRIVE_STIFFNESS)
            drive.CreateDampingAttr(DRIVE_DAMPING + float(link.damping))
            if link.effort > 0:
                drive.CreateMaxForceAttr(float(link.effort))
            joints[link.joint] = jpath
        j.CreateBody0Rel().SetTargets([body0])
        j.CreateBody1Rel().SetTargets([body1])
        j.CreateLocalPos0Attr(Gf.Vec3f(*map(float, link.origin[:3, 3])))
        j.CreateLocalRot0Attr(_quatf(link.origin[:3, :3] @ A))
        j.CreateLocalPos1Attr(Gf.Vec3f(0.0, 0.0, 0.0))
        j.CreateLocalRot1Attr(_quatf(A))

    obj = stage.GetPrimAtPath("/World/Object")
    UsdPhysics.RigidBodyAPI.Apply(obj)
    stated = (annotation.metadata or {}).get("mass_kg")
    if object_mass_kg is not None:
        m = object_mass_kg
    elif stated not in (None, ""):
        m = float(stated)
    else:
        m = object_mass(annotation, density_kg_m3)
    UsdPhysics.MassAPI.Apply(obj).CreateMassAttr(float(m))
    mesh = stage.GetPrimAtPath("/World/Object/Mesh")
    UsdPhysics.CollisionAPI.Apply(mesh)
    UsdPhysics.MeshCollisionAPI.Apply(mesh).CreateApproximationAttr(UsdPhysics.Tokens.convexDecomposition)
    return joints


def set_drive_targets(stage, joints: dict[str, str], joint_names, q: np.ndarray) -> None:
    """Author each drive's targetPosition (degrees) for one grasp, in the current edit target."""
    from pxr import UsdPhysics

    for name, value in zip(joint_names, np.asarray(q, dtype=np.float64)):
        if name in joints:
            drive = UsdPhysics.DriveAPI(stage.GetPrimAtPath(joints[name]), UsdPhysics.Tokens.angular)
            drive.CreateTargetPositionAttr(float(math.degrees(value)))
