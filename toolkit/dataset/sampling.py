"""Surface point sampling with per-point functional area and semantic code.

Points are drawn uniformly over the surface (faces chosen with probability proportional to their
area, then a uniform barycentric point), so dense and coarse parts of a mesh weigh by size, not by
face count. Normals are the (unit) normals of the sampled faces. Every draw takes a seed and is
reproducible; everything is vectorised numpy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from touchgrasp.dataset.annotation import ObjectAnnotation
from touchgrasp.errors import AnnotationError


@dataclass(frozen=True)
class PointSample:
    """Points on one object's surface for one task.

    points [n,3] float32 metres; normals [n,3] float32 unit outward face normals; face [n]
    int64 source face; area [n] int64 index into ``area_names``; code [n] int64 the 20-bit
    code of the point's area (touchgrasp.codes bit order); area_names / area_codes describe the
    task's areas in order.
    """

    object: str
    task: str
    points: np.ndarray
    normals: np.ndarray
    face: np.ndarray
    area: np.ndarray
    code: np.ndarray
    area_names: tuple[str, ...]
    area_codes: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def of_area(self, area: int | str) -> np.ndarray:
        """[m,3] the points of one area (by index or name)."""
        k = self.area_names.index(area) if isinstance(area, str) else int(area)
        return self.points[self.area == k]


def face_areas_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-face areas [F] and unit normals [F,3] (zero normal for degenerate faces)."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
    return 0.5 * norm, normals


def _draw(vertices, faces, weights_cdf, normals, n, rng):
    """n area-weighted points from the faces whose cumulative weight is ``weights_cdf``."""
    total = weights_cdf[-1]
    face = np.searchsorted(weights_cdf, rng.random(n) * total, side="right")
    np.minimum(face, len(weights_cdf) - 1, out=face)
    u = rng.random((n, 2))
    # Folding the unit square onto the triangle keeps the density uniform.
    flip = u.sum(axis=1) > 1.0
    u[flip] = 1.0 - u[flip]
    tri = vertices[faces[face]]
    pts = tri[:, 0] + u[:, :1] * (tri[:, 1] - tri[:, 0]) + u[:, 1:] * (tri[:, 2] - tri[:, 0])
    return pts, normals[face], face


class _Surface:
    """Per-object sampling tables, computed once (areas, normals, cumulative weights)."""

    def __init__(self, ann: ObjectAnnotation):
        self.ann = ann
        if ann.num_faces and (ann.faces.min() < 0 or ann.faces.max() >= len(ann.vertices)):
            raise AnnotationError(f"object {ann.name!r}: face index out of range")
        if not np.all(np.isfinite(ann.vertices)):
            raise AnnotationError(f"object {ann.name!r}: non-finite vertex coordinate")
        self.areas, self.normals = face_areas_normals(ann.vertices, ann.faces)
        self.cdf = np.cumsum(self.areas)
        if ann.num_faces == 0 or not self.cdf[-1] > 0:
            raise AnnotationError(f"object {ann.name!r}: mesh has no surface area to sample")

    def sample(self, task: str | None, n: int, rng: np.random.Generator) -> PointSample:
        ann = self.ann
        t = ann.task(task)
        face_area = t.face_area(ann.num_faces)
        if face_area.min() < 0:
            # A face without an area would silently take the last area's code.
            raise AnnotationError(
                f"object {ann.name!r}, task {t.name!r}: {int((face_area < 0).sum())} faces in no "
                "area (the areas must partition the faces)"
            )
        codes = np.array([int(a.code) for a in t.areas], dtype=np.int64)
        pts, nrm, face = _draw(ann.vertices, ann.faces, self.cdf, self.normals, n, rng)
        area = face_area[face]
        return PointSample(
            object=ann.name,
            task=t.name,
            points=pts.astype(np.float32),
            normals=nrm.astype(np.float32),
            face=face.astype(np.int64),
            area=area,
            code=codes[area],
            area_names=tuple(a.name for a in t.areas),
            area_codes=codes,
        )


def _check_n(n: int) -> int:
    if int(n) < 1:
        raise AnnotationError(f"number of points must be at least 1, found {n}")
    return int(n)


def sample_points(
    ann: ObjectAnnotation, task: str | None = None, n: int = 2048, seed: int = 0
) -> PointSample:
    """n points uniformly over the surface of ``ann`` with their area and code for ``task``
    (default: the first task). Same (annotation, task, n, seed) → same points."""
    return _Surface(ann).sample(task, _check_n(n), np.random.default_rng(seed))


def sample_area_points(
    ann: ObjectAnnotation, task: str | None = None, n: int = 256, seed: int = 0
) -> dict[str, np.ndarray]:
    """Per-area point sets: area name → [n,3] float32 points uniform over that area alone.

    Every area gets ``n`` points however small it is (what distance-to-area metrics need).
    """
    n = _check_n(n)
    t = ann.task(task)
    areas, _ = face_areas_normals(ann.vertices, ann.faces)
    rng = np.random.default_rng(seed)
    out: dict[str, np.ndarray] = {}
    for a in t.areas:
        faces = ann.faces[a.faces]
        w = np.cumsum(areas[a.faces])
        if not w.size or not w[-1] > 0:
            raise AnnotationError(
                f"object {ann.name!r}, task {t.name!r}: area {a.name!r} has no surface area"
            )
        pts, _, _ = _draw(ann.vertices, faces, w, np.zeros((len(faces), 3)), n, rng)
        out[a.name] = pts.astype(np.float32)
    return out


def _object_seed(seed: int, name: str) -> list[int]:
    import hashlib

    # Seeded by name, not position: adding objects to a folder leaves the others' points alone.
    return [int(seed), int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little")]


def sample_dataset(
    anns: list[ObjectAnnotation],
    n: int = 2048,
    seed: int = 0,
    task: str | None = None,
    all_tasks: bool = False,
    per_area: int = 0,
    progress=None,
) -> dict[str, np.ndarray]:
    """Arrays for a samples file, one row per (object, task).

    Keys: ``object``, ``category``, ``task`` [R] str; ``points``, ``normals`` [R,n,3] float32;
    ``face`` [R,n] int32; ``area`` [R,n] int16; ``code`` [R,n] int32; ``area_names`` [R,K] str
    and ``area_codes`` [R,K] int32 (K = most areas of any row; padded with "" and -1); with
    ``per_area`` > 0 also ``area_points`` [R,K,per_area,3] float32 (NaN where padded).
    """
    n = _check_n(n)
    rows: list[tuple[ObjectAnnotation, str, PointSample]] = []
    it = anns if progress is None else progress(anns)
    for ann in it:
        surf = _Surface(ann)
        tasks = ann.task_names if all_tasks else [ann.task(task).name]
        for t in tasks:
            rng = np.random.default_rng(_object_seed(seed, f"{ann.name}\0{t}"))
            rows.append((ann, t, surf.sample(t, n, rng)))
    R = len(rows)
    K = max((len(s.area_names) for _, _, s in rows), default=0)
    out: dict[str, np.ndarray] = {
        "object": np.array([a.name for a, _, _ in rows], dtype=str),
        "category": np.array([a.category for a, _, _ in rows], dtype=str),
        "task": np.array([t for _, t, _ in rows], dtype=str),
        "points": np.stack([s.points for _, _, s in rows]) if R else np.zeros((0, n, 3), np.float32),
        "normals": np.stack([s.normals for _, _, s in rows]) if R else np.zeros((0, n, 3), np.float32),
        "face": np.stack([s.face for _, _, s in rows]).astype(np.int32) if R else np.zeros((0, n), np.int32),
        "area": np.stack([s.area for _, _, s in rows]).astype(np.int16) if R else np.zeros((0, n), np.int16),
        "code": np.stack([s.code for _, _, s in rows]).astype(np.int32) if R else np.zeros((0, n), np.int32),
    }
    names = np.full((R, K), "", dtype=object)
    codes = np.full((R, K), -1, dtype=np.int32)
    for r, (_, _, s) in enumerate(rows):
        names[r, : len(s.area_names)] = s.area_names
        codes[r, : len(s.area_codes)] = s.area_codes
    out["area_names"] = names.astype(str)
    out["area_codes"] = codes
    if per_area > 0:
        ap = np.full((R, K, int(per_area), 3), np.nan, dtype=np.float32)
        for r, (ann, t, s) in enumerate(rows):
            sets = sample_area_points(ann, t, per_area, seed=_object_seed(seed, f"{ann.name}\0{t}\0areas"))
            for k, name in enumerate(s.area_names):
                ap[r, k] = sets[name]
        out["area_points"] = ap
    return out


def save_samples(arrays: dict[str, np.ndarray], path, overwrite: bool = False):
    """Write ``sample_dataset`` arrays as an uncompressed .npz, atomically."""
    from pathlib import Path

    from touchgrasp.io import atomic_path

    path = Path(path)
    if path.suffix != ".npz":
        raise AnnotationError(f"{path}: a samples file ends in .npz")
    with atomic_path(path, overwrite=overwrite) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
    return path
