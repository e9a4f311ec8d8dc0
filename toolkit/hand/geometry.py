"""Hand collision geometry as plain numpy: primitive transforms, signed distances, surface
samples, palmar contact candidates, self-collision spheres and meshes for viewers.

Everything here is in link frames and computed once when a HandModel is built; the model moves
it with the batched link transforms.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from touchgrasp.hand.description import HandDescription, Primitive


@dataclass(frozen=True)
class LinkPrimitive:
    """A collision primitive of one link: ``transform`` (4x4) places it in the link frame.

    kind/size as :class:`touchgrasp.hand.description.Primitive` (box: full extents; sphere:
    (radius,); capsule: (radius, segment length) along the primitive's z; cylinder: (radius,
    length) along z).
    """

    link: str
    kind: str
    size: tuple[float, ...]
    transform: np.ndarray


def rpy_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw: R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def origin_matrix(xyz, rpy) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rpy_matrix(rpy)
    m[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return m


def link_primitives(desc: HandDescription) -> list[LinkPrimitive]:
    out = []
    for link in desc.links:
        for p in link.collision:
            out.append(LinkPrimitive(link.name, p.kind, tuple(p.size), origin_matrix(p.xyz, p.rpy)))
    return out


# -- signed distance (negative inside), points in the primitive's own frame ------------------
def primitive_sdf(kind: str, size, p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if kind == "sphere":
        return np.linalg.norm(p, axis=-1) - size[0]
    if kind == "capsule":
        r, length = size
        z = np.clip(p[..., 2], -0.5 * length, 0.5 * length)
        q = p.copy()
        q[..., 2] -= z
        return np.linalg.norm(q, axis=-1) - r
    if kind == "cylinder":
        r, length = size
        d = np.stack((np.linalg.norm(p[..., :2], axis=-1) - r, np.abs(p[..., 2]) - 0.5 * length), -1)
        return np.minimum(d.max(-1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    if kind == "box":
        d = np.abs(p) - 0.5 * np.asarray(size)
        return np.minimum(d.max(-1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    raise ValueError(f"unknown primitive kind {kind!r}")


def link_sdf(prims: list[LinkPrimitive], p: np.ndarray) -> np.ndarray:
    """Signed distance of link-frame points to the union of the given primitives."""
    best = np.full(np.asarray(p).shape[:-1], np.inf)
    for prim in prims:
        inv = np.linalg.inv(prim.transform)
        local = p @ inv[:3, :3].T + inv[:3, 3]
        best = np.minimum(best, primitive_sdf(prim.kind, prim.size, local))
    return best


# -- surface sampling --------------------------------------------------------------------------
def primitive_area(kind: str, size) -> float:
    if kind == "sphere":
        return 4 * math.pi * size[0] ** 2
    if kind == "capsule":
        r, length = size
        return 2 * math.pi * r * length + 4 * math.pi * r * r
    if kind == "cylinder":
        r, length = size
        return 2 * math.pi * r * length + 2 * math.pi * r * r
    if kind == "box":
        x, y, z = size
        return 2 * (x * y + y * z + x * z)
    raise ValueError(f"unknown primitive kind {kind!r}")


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def sample_primitive(kind: str, size, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n uniform samples (points, outward normals) on a primitive's surface, its own frame."""
    if kind == "sphere":
        nrm = _unit(rng, n)
        return nrm * size[0], nrm
    if kind in ("capsule", "cylinder"):
        r, length = size
        side = 2 * math.pi * r * length
        ends = 4 * math.pi * r * r if kind == "capsule" else 2 * math.pi * r * r
        on_side = rng.random(n) < side / (side + ends)
        phi = rng.random(n) * 2 * math.pi
        nrm = np.stack((np.cos(phi), np.sin(phi), np.zeros(n)), 1)
        pts = nrm * r
        pts[:, 2] = (rng.random(n) - 0.5) * length
        m = int((~on_side).sum())
        if kind == "capsule":
            u = _unit(rng, m)
            end_nrm = u
            end_pts = u * r
            end_pts[:, 2] += np.sign(u[:, 2]) * 0.5 * length
        else:
            top = rng.random(m) < 0.5
            rad = r * np.sqrt(rng.random(m))
            ang = rng.random(m) * 2 * math.pi
            end_pts = np.stack((rad * np.cos(ang), rad * np.sin(ang), np.where(top, 0.5, -0.5) * length), 1)
            end_nrm = np.zeros((m, 3))
            end_nrm[:, 2] = np.where(top, 1.0, -1.0)
        pts[~on_side], nrm[~on_side] = end_pts, end_nrm
        return pts, nrm
    if kind == "box":
        half = 0.5 * np.asarray(size, dtype=np.float64)
        face_area = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]] * 2)
        face = rng.choice(6, size=n, p=face_area / face_area.sum())
        axis, sign = face % 3, np.where(face < 3, 1.0, -1.0)
        pts = (rng.random((n, 3)) * 2 - 1) * half
        pts[np.arange(n), axis] = sign * half[axis]
        nrm = np.zeros((n, 3))
        nrm[np.arange(n), axis] = sign
        return pts, nrm
    raise ValueError(f"unknown primitive kind {kind!r}")


def sample_link_surface(
    prims: list[LinkPrimitive], n: int, rng: np.random.Generator, oversample: int = 8, even: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """n evenly spread points (and normals) on the surface of the union of a link's primitives.

    Dense uniform samples, minus those buried inside another primitive of the link, thinned by
    farthest-point sampling so that spacing is even (what a penetration test needs); with
    ``even=False`` a plain random subset.
    """
    areas = np.array([primitive_area(p.kind, p.size) for p in prims])
    dense = max(n * oversample, 256)
    counts = np.maximum(1, np.round(dense * areas / areas.sum())).astype(int)
    pts, nrms = [], []
    for i, (prim, c) in enumerate(zip(prims, counts)):
        p, nm = sample_primitive(prim.kind, prim.size, int(c), rng)
        p = p @ prim.transform[:3, :3].T + prim.transform[:3, 3]
        nm = nm @ prim.transform[:3, :3].T
        others = [q for j, q in enumerate(prims) if j != i]
        if others:
            keep = link_sdf(others, p) > -1e-6
            p, nm = p[keep], nm[keep]
        pts.append(p)
        nrms.append(nm)
    p, nm = np.concatenate(pts), np.concatenate(nrms)
    idx = farthest_point_indices(p, n) if even else rng.choice(len(p), size=min(n, len(p)), replace=False)
    return p[idx], nm[idx]


def farthest_point_indices(p: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    n = min(n, len(p))
    idx = np.empty(n, dtype=np.int64)
    idx[0] = start
    d = ((p - p[start]) ** 2).sum(1)
    for k in range(1, n):
        idx[k] = int(np.argmax(d))
        np.minimum(d, ((p - p[idx[k]]) ** 2).sum(1), out=d)
    return idx


# -- self-collision spheres --------------------------------------------------------------------
# Centre spacing in radii: at 1.5 r the union of spheres dips at most 0.34 r below the
# primitive's surface between two centres, enough for self-collision, with few spheres.
_SPACING = 1.5


def primitive_spheres(prim: LinkPrimitive) -> tuple[np.ndarray, np.ndarray]:
    """Spheres (centres in the link frame, radii) inscribed in one primitive along its length."""
    kind, size = prim.kind, prim.size
    if kind == "sphere":
        local, radii = np.zeros((1, 3)), np.array([size[0]])
    elif kind in ("capsule", "cylinder"):
        r, length = size
        span = length if kind == "capsule" else max(length - 2 * r, 0.0)
        k = max(2, int(math.ceil(span / (_SPACING * r))) + 1) if span > 0 else 1
        z = np.linspace(-0.5 * span, 0.5 * span, k)
        local = np.stack((np.zeros(k), np.zeros(k), z), 1)
        radii = np.full(k, r)
    elif kind == "box":
        size = np.asarray(size, dtype=np.float64)
        r = 0.5 * size.min()
        axes = []
        for s in size:
            span = s - 2 * r
            k = max(1, int(math.ceil(span / (_SPACING * r))) + 1) if span > 1e-9 else 1
            axes.append(np.linspace(-0.5 * span, 0.5 * span, k))
        local = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        radii = np.full(len(local), r)
    else:
        raise ValueError(f"unknown primitive kind {kind!r}")
    centres = local @ prim.transform[:3, :3].T + prim.transform[:3, 3]
    return centres, radii


# -- meshes for viewers and exporters ------------------------------------------------------------
def primitive_trimesh(prim: LinkPrimitive, sections: int = 24):
    """The primitive as a trimesh.Trimesh in its link's frame."""
    import trimesh

    kind, size = prim.kind, prim.size
    if kind == "box":
        mesh = trimesh.creation.box(extents=size)
    elif kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif kind == "capsule":
        mesh = trimesh.creation.capsule(height=size[1], radius=size[0], count=[sections, sections])
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=size[0], height=size[1], sections=sections)
    else:
        raise ValueError(f"unknown primitive kind {kind!r}")
    mesh.apply_transform(prim.transform)
    return mesh


def check_primitive(p: Primitive, where: str) -> None:
    expected = {"box": 3, "sphere": 1, "capsule": 2, "cylinder": 2}
    if p.kind not in expected or len(p.size) != expected[p.kind] or min(p.size) <= 0:
        raise ValueError(f"{where}: bad primitive {p}")


# -- link pairs that must not collide with each other ------------------------------------------
def zero_pose_link_frames(desc: HandDescription) -> dict[str, np.ndarray]:
    """4x4 frame of every link at q = 0, in the frame of the description's root link."""
    by_child = {j.child: j for j in desc.joints}
    frames: dict[str, np.ndarray] = {}

    def frame(name: str) -> np.ndarray:
        if name not in frames:
            j = by_child.get(name)
            frames[name] = np.eye(4) if j is None else frame(j.parent) @ origin_matrix(j.xyz, j.rpy)
        return frames[name]

    for link in desc.links:
        frame(link.name)
    return frames


def excluded_link_pairs(desc: HandDescription, clearance: float = 1e-3, seed: int = 0) -> set[tuple[str, str]]:
    """Link pairs (with geometry) left out of self-collision checks: neighbours (parent and
    child, skipping links without geometry such as the knuckles and thbase in between), and
    pairs whose geometry is closer than ``clearance`` at q = 0 (they are built touching)."""
    by_child = {j.child: j.parent for j in desc.joints}
    prims: dict[str, list[LinkPrimitive]] = {}
    for p in link_primitives(desc):
        prims.setdefault(p.link, []).append(p)

    def geom_parent(name):
        name = by_child.get(name)
        while name is not None and name not in prims:
            name = by_child.get(name)
        return name

    out = set()
    for name in prims:
        par = geom_parent(name)
        if par is not None:
            out.add(tuple(sorted((name, par))))
    frames = zero_pose_link_frames(desc)
    rng = np.random.default_rng(seed)
    samples = {}
    for name, ps in prims.items():
        p, _ = sample_link_surface(ps, 2000, rng, oversample=1, even=False)
        samples[name] = p @ frames[name][:3, :3].T + frames[name][:3, 3]
    names = sorted(prims)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            inv = np.linalg.inv(frames[b])
            local = samples[a] @ inv[:3, :3].T + inv[:3, 3]
            if link_sdf(prims[b], local).min() < clearance:
                out.add((a, b))
    return out
