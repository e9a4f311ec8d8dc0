"""Solid building blocks for the generators and the part-labelled assembly that joins them.

Every part is a closed manifold3d ``Manifold`` (revolutions, extrusions, sweeps, boxes,
cylinders). ``Assembly`` gives each added solid a fresh manifold3d original ID, unions them all
in one batch boolean, and reads the ID of every output triangle back from the mesh's runs, so
each face keeps the part it came from exactly, with no geometric guessing. Lengths in metres.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import manifold3d as mf
import numpy as np

# Segments around a full circle. Low enough to keep objects at ~1-4k faces, high enough that a
# 30 mm handle deviates from a true circle by < 0.2 mm.
SEGMENTS = 32
# Longest edge after the union: long slivers (a cylinder's side as two triangles) are split so
# faces stay even in size for area sampling, contact queries and collision decomposition.
MAX_EDGE = 0.02


class AssemblyError(RuntimeError):
    """A generator produced an invalid solid (a bug in a generator, not a user error)."""


# ------------------------------------------------------------------------------------ 2D shapes
def _ccw(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    x, y = pts[:, 0], pts[:, 1]
    area2 = float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    return pts if area2 > 0 else pts[::-1].copy()


def polygon(points: Sequence[Sequence[float]]) -> mf.CrossSection:
    """A simple polygon (either winding) as a cross-section."""
    return mf.CrossSection([_ccw(np.asarray(points))])


def ellipse(rx: float, ry: float, segments: int = SEGMENTS) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    return np.stack([rx * np.cos(t), ry * np.sin(t)], axis=1)


def rounded_rect(width: float, depth: float, radius: float, segments: int = SEGMENTS) -> mf.CrossSection:
    """A width x depth rectangle centred on the origin with corners rounded by ``radius``."""
    radius = min(radius, 0.499 * min(width, depth))
    core = mf.CrossSection.square((width - 2 * radius, depth - 2 * radius), center=True)
    return core.offset(radius, mf.JoinType.Round, circular_segments=segments)


# ------------------------------------------------------------------------------------ 3D solids
def box(size: Sequence[float], center: Sequence[float] = (0.0, 0.0, 0.0)) -> mf.Manifold:
    """An axis-aligned box of ``size`` (x, y, z) centred on ``center``."""
    return mf.Manifold.cube(tuple(float(s) for s in size), True).translate(tuple(map(float, center)))


def rounded_box(size: Sequence[float], radius: float, center=(0.0, 0.0, 0.0), segments: int = 16) -> mf.Manifold:
    """A box with every edge rounded: the convex hull of eight corner spheres."""
    sx, sy, sz = (float(s) for s in size)
    r = min(radius, 0.499 * min(sx, sy, sz))
    ball = mf.Manifold.sphere(r, segments)
    corners = [
        ball.translate((x, y, z))
        for x in (-sx / 2 + r, sx / 2 - r)
        for y in (-sy / 2 + r, sy / 2 - r)
        for z in (-sz / 2 + r, sz / 2 - r)
    ]
    return mf.Manifold.batch_hull(corners).translate(tuple(map(float, center)))


def prism(section: mf.CrossSection, height: float, axis: str = "z", base: float = 0.0) -> mf.Manifold:
    """Extrude a cross-section (in the plane normal to ``axis``) from ``base`` to ``base + height``.

    For axis x the section's (u, v) map to (y, z); for axis y to (z, x) — right-handed.
    """
    solid = mf.Manifold.extrude(section, float(height)).translate((0.0, 0.0, float(base)))
    return _z_to(solid, axis)


def cylinder(
    radius: float,
    length: float,
    axis: str = "z",
    start: float = 0.0,
    center: Sequence[float] = (0.0, 0.0, 0.0),
    radius_top: float | None = None,
    segments: int = SEGMENTS,
) -> mf.Manifold:
    """A cylinder (or frustum) along ``axis`` from ``start`` to ``start + length``, moved by ``center``."""
    top = radius if radius_top is None else radius_top
    solid = mf.Manifold.cylinder(float(length), float(radius), float(top), segments)
    solid = solid.translate((0.0, 0.0, float(start)))
    return _z_to(solid, axis).translate(tuple(map(float, center)))


def revolve(profile: Sequence[Sequence[float]], axis: str = "z", segments: int = SEGMENTS) -> mf.Manifold:
    """Revolve a closed (radius, height) profile around ``axis``; radius 0 points lie on the axis."""
    solid = mf.Manifold.revolve(polygon(profile), segments)
    return _z_to(solid, axis)


def _z_to(solid: mf.Manifold, axis: str) -> mf.Manifold:
    if axis == "z":
        return solid
    if axis == "x":  # z -> x, x -> y, y -> z (a cyclic, proper rotation)
        return solid.transform(np.array([[0, 0, 1, 0], [1, 0, 0, 0], [0, 1, 0, 0]], dtype=np.float64))
    if axis == "y":  # z -> y, y -> x, x -> z
        return solid.transform(np.array([[0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 0]], dtype=np.float64))
    raise ValueError(f"axis must be 'x', 'y' or 'z', not {axis!r}")


def _frames(path: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation-minimising frames (tangent, normal, binormal) along a polyline."""
    d = np.gradient(path, axis=0)
    tangent = d / np.linalg.norm(d, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0]) if abs(tangent[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normal = np.empty_like(path)
    n = np.cross(ref, tangent[0])
    normal[0] = n / np.linalg.norm(n)
    for i in range(1, len(path)):
        # parallel transport: drop the component along the new tangent
        n = normal[i - 1] - np.dot(normal[i - 1], tangent[i]) * tangent[i]
        normal[i] = n / np.linalg.norm(n)
    binormal = np.cross(tangent, normal)
    return tangent, normal, binormal


def sweep(
    path: Sequence[Sequence[float]],
    radius: float | Sequence[float],
    radius_b: float | Sequence[float] | None = None,
    segments: int = 20,
) -> mf.Manifold:
    """A closed tube along a polyline with an elliptical section of radii (``radius``, ``radius_b``).

    Radii may vary per path point. ``radius`` runs along the frame normal, which starts
    perpendicular to Z (or X for a path that starts along Z). Both ends are capped flat. The path
    must bend more gently than the tube is thick, or the tube folds into itself.
    """
    path = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    n = len(path)
    ra = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,))
    rb = ra if radius_b is None else np.broadcast_to(np.asarray(radius_b, dtype=np.float64), (n,))
    _, normal, binormal = _frames(path)
    t = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = (
        path[:, None, :]
        + (ra[:, None, None] * np.cos(t)[None, :, None]) * normal[:, None, :]
        + (rb[:, None, None] * np.sin(t)[None, :, None]) * binormal[:, None, :]
    )
    verts = np.concatenate([ring.reshape(-1, 3), path[:1], path[-1:]])
    idx = np.arange(n * segments).reshape(n, segments)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = idx[1:], np.roll(idx[1:], -1, axis=1)
    side = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    s, e = n * segments, n * segments + 1
    r0, r1 = idx[0], idx[-1]
    cap0 = np.stack([np.full(segments, s), np.roll(r0, -1), r0], -1)
    cap1 = np.stack([np.full(segments, e), r1, np.roll(r1, -1)], -1)
    tris = np.concatenate([side, cap0, cap1])
    if _signed_volume(verts, tris) < 0:
        tris = tris[:, ::-1]
    solid = mf.Manifold(mf.Mesh64(np.ascontiguousarray(verts), np.ascontiguousarray(tris, dtype=np.uint64)))
    if solid.status() != mf.Error.NoError or solid.is_empty():
        raise AssemblyError(f"sweep produced an invalid solid ({solid.status()})")
    return solid


def _signed_volume(verts: np.ndarray, tris: np.ndarray) -> float:
    v0, v1, v2 = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    return float(np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6.0)


# ------------------------------------------------------------------------------------ assembly
@dataclass(frozen=True)
class LabelledMesh:
    """A watertight mesh whose faces carry the index of the part they came from."""

    vertices: np.ndarray  # [V,3] float64
    faces: np.ndarray  # [F,3] int64
    face_part: np.ndarray  # [F] int64 index into part_names
    part_names: tuple[str, ...]

    def part_faces(self, name: str) -> np.ndarray:
        return np.flatnonzero(self.face_part == self.part_names.index(name))


class Assembly:
    """Named solids unioned into one mesh whose faces keep their part name.

    Solids may overlap (they should, slightly, where parts join, so no coincident surfaces are
    left to chance); where they do, the surface that remains outside belongs to whichever solid
    it came from.
    """

    def __init__(self) -> None:
        self._solids: list[tuple[str, mf.Manifold]] = []

    def add(self, part: str, solid: mf.Manifold) -> "Assembly":
        if solid.is_empty() or solid.status() != mf.Error.NoError:
            raise AssemblyError(f"part {part!r} is empty or invalid ({solid.status()})")
        self._solids.append((part, solid.as_original()))
        return self

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(p for p, _ in self._solids))

    def build(self, max_edge: float | None = MAX_EDGE) -> LabelledMesh:
        """Union the parts; with ``max_edge``, split longer edges (labels follow the splits)."""
        names = self.part_names
        id_to_part = {s.original_id(): names.index(p) for p, s in self._solids}
        union = mf.Manifold.batch_boolean([s for _, s in self._solids], mf.OpType.Add)
        if union.status() != mf.Error.NoError or union.is_empty():
            raise AssemblyError(f"union of parts {names} failed ({union.status()})")
        if max_edge:
            union = union.refine_to_length(float(max_edge))
        mesh = union.to_mesh64()
        verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3].copy()
        faces = np.asarray(mesh.tri_verts, dtype=np.int64).reshape(-1, 3).copy()
        run_index = np.asarray(mesh.run_index, dtype=np.int64) // 3
        run_ids = np.asarray(mesh.run_original_id, dtype=np.int64)
        face_part = np.full(len(faces), -1, dtype=np.int64)
        for k, oid in enumerate(run_ids):
            if int(oid) not in id_to_part:
                raise AssemblyError(f"output run with unknown original id {int(oid)}")
            face_part[run_index[k] : run_index[k + 1]] = id_to_part[int(oid)]
        if np.any(face_part < 0):
            raise AssemblyError("some output faces came from no part")
        present = set(np.unique(face_part).tolist())
        lost = [n for i, n in enumerate(names) if i not in present]
        if lost:
            raise AssemblyError(f"parts {lost} vanished inside the others")
        return LabelledMesh(verts, faces, face_part, names)


def rounded_polyline(corners: Sequence[Sequence[float]], radius: float, arc_points: int = 6, edge_points: int = 3) -> np.ndarray:
    """A polyline through ``corners`` (3D) with each inner corner replaced by a circular arc.

    A sweep along it keeps a smooth bend of at least ``radius`` (clamped to 45% of the shorter
    adjacent edge), so a tube of smaller radius does not fold into itself.
    """
    c = np.asarray(corners, dtype=np.float64).reshape(-1, 3)
    out = [c[0]]
    for i in range(1, len(c) - 1):
        a, b, nxt = c[i - 1], c[i], c[i + 1]
        u, v = (a - b), (nxt - b)
        lu, lv = np.linalg.norm(u), np.linalg.norm(v)
        u, v = u / lu, v / lv
        half = 0.5 * np.arccos(np.clip(np.dot(u, v), -1.0, 1.0))
        r = min(radius, 0.45 * min(lu, lv) * np.tan(half))
        cut = r / np.tan(half)  # distance from the corner to the arc's ends
        p0, p1 = b + u * cut, b + v * cut
        bis = (u + v) / np.linalg.norm(u + v)
        centre = b + bis * (r / np.sin(half))
        start = out[-1]
        for s in np.linspace(0.0, 1.0, edge_points + 2)[1:-1]:
            out.append(start + (p0 - start) * s)
        e0, e1 = p0 - centre, p1 - centre
        ang = np.arccos(np.clip(np.dot(e0, e1) / (r * r), -1.0, 1.0))
        axis = np.cross(e0, e1)
        axis /= np.linalg.norm(axis)
        for s in np.linspace(0.0, 1.0, arc_points):
            th = s * ang
            # Rodrigues rotation of e0 about the arc's axis
            out.append(centre + e0 * np.cos(th) + np.cross(axis, e0) * np.sin(th) + axis * np.dot(axis, e0) * (1 - np.cos(th)))
    start = out[-1]
    for s in np.linspace(0.0, 1.0, edge_points + 2)[1:]:
        out.append(start + (c[-1] - start) * s)
    return np.asarray(out)
