"""The shape signature a grasp set records of the object it was planned on.

A grasp set names its object and, where known, its annotation file; the stages that execute it
(``touchgrasp evaluate``, ``rehearse``, ``export-usd``, ``review``) find the object by that file,
else by name in ``--objects`` or among the bundled objects. A name is not a shape: a set planned
on a user's own ``bottle_003`` would otherwise be simulated on the bundled ``bottle_003`` and
give a figure of another object. The planners therefore record the provenance ``object_shape``
(:func:`shape_signature`: surface area, bounding-box extents and the surface's centroid, in the
object frame the grasps are in), and the executing stages take only an object file whose mesh
matches it (:func:`shape_mismatch`; :func:`check_shape` for a mesh in hand).

The signature is geometric, not a hash of the arrays: the same surface read from USD, OBJ or a
cloud bundle (in float32 or lower precision, vertices merged or reordered) matches it, while two
procedural objects of other dimensions, or a mesh moved by a millimetre, do not. The executing
stages look the object up with the signature (touchgrasp.sim.object.find_object's ``shape``): the
first file of the set's name that is its shape is used.
"""
from __future__ import annotations

import numpy as np

from touchgrasp.errors import TouchgraspError

PROVENANCE_KEY = "object_shape"
# how far a mesh may be from the signature and still be the object planned on: float32 storage
# moves vertices by ~1e-8 m, float16 by up to ~1e-4 m at 0.3 m; different objects of one
# generator differ by millimetres
AREA_RTOL = 0.01
LENGTH_ATOL_M = 0.001


class ShapeMismatchError(TouchgraspError, ValueError):
    """The object found for a grasp set is not the shape the set was planned on."""


def _measures(vertices, faces) -> tuple[float, np.ndarray, np.ndarray]:
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    if len(v) == 0 or len(f) == 0:
        raise ShapeMismatchError("a shape signature needs a mesh with faces")
    tri = v[f]
    areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    area = float(areas.sum())
    # the surface's centroid (area-weighted), not the vertices' mean: that moves with the meshing
    centroid = (areas[:, None] * tri.mean(axis=1)).sum(axis=0) / max(area, 1e-300)
    used = v[np.unique(f)]
    return area, used.max(axis=0) - used.min(axis=0), centroid


def shape_signature(vertices, faces) -> str:
    """The text of the provenance ``object_shape``:
    ``area_m2=A extents_m=X,Y,Z centroid_m=X,Y,Z`` (the mesh's frame, 7 significant digits)."""
    area, ext, cen = _measures(vertices, faces)
    return (f"area_m2={area:.7g} extents_m={','.join(f'{x:.7g}' for x in ext)} "
            f"centroid_m={','.join(f'{x:.7g}' for x in cen)}")


def _parse(text: str) -> tuple[float, np.ndarray, np.ndarray]:
    try:
        fields = dict(part.split("=", 1) for part in text.split())
        area = float(fields["area_m2"])
        ext = np.array([float(x) for x in fields["extents_m"].split(",")])
        cen = np.array([float(x) for x in fields["centroid_m"].split(",")])
        if ext.shape != (3,) or cen.shape != (3,):
            raise ValueError
    except (KeyError, ValueError):
        raise ShapeMismatchError(f"the set's provenance {PROVENANCE_KEY} {text!r} is not a shape signature "
                                 f"(area_m2=A extents_m=X,Y,Z centroid_m=X,Y,Z)") from None
    return area, ext, cen


def shape_mismatch(signature: str, vertices, faces) -> str | None:
    """Why the mesh is not the shape of ``signature`` (a sentence), or None where it is."""
    area0, ext0, cen0 = _parse(signature)
    if len(np.asarray(faces).reshape(-1, 3)) == 0:
        return "a mesh without faces"
    area, ext, cen = _measures(vertices, faces)
    why = []
    if abs(area - area0) > AREA_RTOL * max(area0, 1e-12):
        why.append(f"surface area {area * 1e4:.2f} cm² against {area0 * 1e4:.2f}")
    if np.any(np.abs(ext - ext0) > LENGTH_ATOL_M):
        why.append(f"extents {_mm(ext)} mm against {_mm(ext0)}")
    if np.any(np.abs(cen - cen0) > LENGTH_ATOL_M):
        why.append(f"centroid {_mm(cen)} mm against {_mm(cen0)}")
    return "; ".join(why) or None


def _mm(x: np.ndarray) -> str:
    return "(" + ", ".join(f"{1000 * v:.1f}" for v in x) + ")"


def check_shape(grasps, vertices, faces, where: str) -> None:
    """Refuse the mesh (vertices, faces) of the file ``where`` as the object of ``grasps`` (a
    GraspSet) when the set records another shape (provenance ``object_shape``). Sets without the
    record (written before it, or by hand) are not checked."""
    signature = grasps.provenance.get(PROVENANCE_KEY)
    if not signature:
        return
    why = shape_mismatch(signature, vertices, faces)
    if why:
        raise ShapeMismatchError(
            f"{where}: not the object the grasps of {grasps.object!r} / {grasps.task!r} were planned on ({why}); "
            f"pass --objects with the folder of the object they were planned on")
