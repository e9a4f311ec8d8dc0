"""Face selectors: the geometric rules a recipe uses to pick the faces of a functional area.

A selector is a plain dict (a TOML table) with a ``type`` and its parameters; ``select(spec,
mesh)`` returns a boolean mask over the faces. Volume selectors (plane, box, oriented_box,
sphere, cylinder) test the face centroid by default; ``by = "all"`` asks for all three vertices
inside, ``by = "any"`` for at least one. Lengths are metres in the (normalised) object frame.

=============  ==========================================================================
type           parameters
=============  ==========================================================================
all            (every face)
plane          ``point``, ``normal``: the side the normal points to (boundary included)
box            ``min``, ``max`` (axis-aligned; ``inf``/``-inf`` allowed)
oriented_box   ``center``, ``size`` (full edge lengths) and ``axes`` (3 rows: the box's
               x, y, z in object coordinates) or ``rotate_deg`` ([rx, ry, rz], extrinsic xyz)
sphere         ``center``, ``radius``
cylinder       ``start``, ``end`` (axis end points), ``radius``
component      faces connected by shared edges to the face nearest ``seed`` (a point), or
               the ``rank``-th largest component by area (0 = largest); ``within`` limits the
               mesh to a sub-selector's faces first
grow           region growing from ``seeds`` (points) over shared edges while the normal
               turns less than ``max_angle_deg`` between neighbours (``reference =
               "neighbor"``, default) or from the seed face (``"seed"``); optional
               ``max_distance`` (centroid to the nearest seed point) and ``within``
nearest        for each of ``points``, the ``count`` faces with the nearest centroids
               (default 1), or every face whose centroid is within ``radius``
labels         a per-face label ``file`` (.npy [F] ints, or .ply with a face property,
               ``property = "label"`` by default) and the ``values`` to select
area           the faces of an earlier area of the same task, ``name``
union          ``of`` = [selectors]: faces in any
intersection   ``of`` = [selectors]: faces in all
difference     ``of`` = [first, others...]: faces of the first in none of the others
not            ``of`` = selector: every face it does not select
=============  ==========================================================================
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from touchgrasp.errors import AnnotationError


class SelectorError(AnnotationError):
    """A selector that is malformed or cannot be evaluated (the recipe adds where it is)."""


@dataclass
class MeshFaces:
    """What selectors look at: the mesh, its per-face geometry and the areas picked so far."""

    vertices: np.ndarray
    faces: np.ndarray
    base_dir: Path = Path(".")
    areas: dict[str, np.ndarray] = field(default_factory=dict)  # name -> bool mask, this task
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def centroids(self) -> np.ndarray:
        if "centroids" not in self._cache:
            self._cache["centroids"] = self.vertices[self.faces].mean(axis=1)
        return self._cache["centroids"]

    @property
    def face_areas(self) -> np.ndarray:
        self._normals_areas()
        return self._cache["areas"]

    @property
    def normals(self) -> np.ndarray:
        self._normals_areas()
        return self._cache["normals"]

    def _normals_areas(self) -> None:
        if "normals" in self._cache:
            return
        tri = self.vertices[self.faces]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(cross, axis=1)
        self._cache["areas"] = 0.5 * norm
        self._cache["normals"] = np.divide(
            cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0
        )

    @property
    def edge_pairs(self) -> np.ndarray:
        """[E,2] pairs of faces sharing an edge (each pair once)."""
        if "pairs" not in self._cache:
            f = self.faces
            edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
            owner = np.tile(np.arange(len(f)), 3)
            order = np.lexsort((edges[:, 1], edges[:, 0]))
            e, o = edges[order], owner[order]
            same = np.all(e[1:] == e[:-1], axis=1)
            # Non-manifold edges (3+ faces) link each consecutive pair; still one component.
            self._cache["pairs"] = np.stack([o[:-1][same], o[1:][same]], axis=1)
        return self._cache["pairs"]

    def neighbours(self) -> list[np.ndarray]:
        if "nbrs" not in self._cache:
            pairs = self.edge_pairs
            both = np.concatenate([pairs, pairs[:, ::-1]])
            order = np.argsort(both[:, 0], kind="stable")
            both = both[order]
            starts = np.searchsorted(both[:, 0], np.arange(self.num_faces + 1))
            self._cache["nbrs"] = [both[starts[i] : starts[i + 1], 1] for i in range(self.num_faces)]
        return self._cache["nbrs"]

    def nearest_face(self, point: np.ndarray, mask: np.ndarray | None = None) -> int:
        d = np.linalg.norm(self.centroids - point, axis=1)
        if mask is not None:
            d = np.where(mask, d, np.inf)
        return int(np.argmin(d))


# -------------------------------------------------------------------------------- parsing
def _vec(spec: dict, key: str, n: int = 3) -> np.ndarray:
    if key not in spec:
        raise SelectorError(f"{spec.get('type')} selector needs {key!r}")
    try:
        v = np.asarray(spec[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise SelectorError(f"{key!r} must be a list of {n} numbers, found {spec[key]!r}") from None
    if v.shape != (n,):
        raise SelectorError(f"{key!r} must be a list of {n} numbers, found {spec[key]!r}")
    return v


def _points(spec: dict, key: str) -> np.ndarray:
    if key not in spec:
        raise SelectorError(f"{spec.get('type')} selector needs {key!r}")
    try:
        p = np.asarray(spec[key], dtype=np.float64)
    except (TypeError, ValueError):
        p = np.zeros(0)
    if p.ndim == 1 and p.shape == (3,):
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
        raise SelectorError(f"{key!r} must be a list of [x, y, z] points, found {spec[key]!r}")
    return p


def _num(spec: dict, key: str, default=None, positive: bool = False) -> float:
    if key not in spec:
        if default is None:
            raise SelectorError(f"{spec.get('type')} selector needs {key!r}")
        return default
    v = spec[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SelectorError(f"{key!r} must be a number, found {v!r}")
    if positive and not v > 0:
        raise SelectorError(f"{key!r} must be positive, found {v!r}")
    return float(v)


def _by(spec: dict, mesh: MeshFaces, inside: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    by = spec.get("by", "centroid")
    if by == "centroid":
        return inside(mesh.centroids)
    if by in ("all", "any"):
        v_in = inside(mesh.vertices)[mesh.faces]
        return v_in.all(axis=1) if by == "all" else v_in.any(axis=1)
    raise SelectorError(f"'by' must be 'centroid', 'all' or 'any', found {by!r}")


def _sub(spec: dict, key: str, mesh: MeshFaces) -> np.ndarray | None:
    return select(spec[key], mesh) if key in spec else None


# ----------------------------------------------------------------------------- selectors
def _all(spec, mesh):
    return np.ones(mesh.num_faces, dtype=bool)


def _plane(spec, mesh):
    p, n = _vec(spec, "point"), _vec(spec, "normal")
    if not np.linalg.norm(n) > 0:
        raise SelectorError("plane 'normal' must not be zero")
    return _by(spec, mesh, lambda x: (x - p) @ n >= 0)


def _box(spec, mesh):
    lo, hi = _vec(spec, "min"), _vec(spec, "max")
    if np.any(lo > hi):
        raise SelectorError(f"box 'min' {lo.tolist()} exceeds 'max' {hi.tolist()}")
    return _by(spec, mesh, lambda x: np.all((x >= lo) & (x <= hi), axis=1))


def rotation_from_spec(spec: dict) -> np.ndarray:
    """3x3 matrix whose rows are the local axes, from ``axes`` or ``rotate_deg``."""
    if "axes" in spec and "rotate_deg" in spec:
        raise SelectorError("give 'axes' or 'rotate_deg', not both")
    if "axes" in spec:
        try:
            a = np.asarray(spec["axes"], dtype=np.float64)
        except (TypeError, ValueError):
            a = np.zeros(0)
        if a.shape != (3, 3):
            raise SelectorError(f"'axes' must be 3 rows of 3 numbers, found {spec['axes']!r}")
        norms = np.linalg.norm(a, axis=1)
        if np.any(norms == 0):
            raise SelectorError("'axes' rows must not be zero")
        a = a / norms[:, None]
        if np.abs(a @ a.T - np.eye(3)).max() > 1e-6:
            raise SelectorError("'axes' rows must be orthogonal")
        return a
    if "rotate_deg" in spec:
        from scipy.spatial.transform import Rotation

        R = Rotation.from_euler("xyz", _vec(spec, "rotate_deg"), degrees=True).as_matrix()
        return R.T  # columns of R are the local axes in object coordinates
    return np.eye(3)


def _oriented_box(spec, mesh):
    c, size = _vec(spec, "center"), _vec(spec, "size")
    if np.any(size < 0):
        raise SelectorError(f"oriented_box 'size' must not be negative, found {size.tolist()}")
    axes = rotation_from_spec(spec)
    return _by(spec, mesh, lambda x: np.all(np.abs((x - c) @ axes.T) <= size / 2, axis=1))


def _sphere(spec, mesh):
    c, r = _vec(spec, "center"), _num(spec, "radius", positive=True)
    return _by(spec, mesh, lambda x: np.linalg.norm(x - c, axis=1) <= r)


def _cylinder(spec, mesh):
    a, b, r = _vec(spec, "start"), _vec(spec, "end"), _num(spec, "radius", positive=True)
    axis = b - a
    length = np.linalg.norm(axis)
    if not length > 0:
        raise SelectorError("cylinder 'start' and 'end' must differ")
    u = axis / length

    def inside(x):
        t = (x - a) @ u
        radial = np.linalg.norm((x - a) - t[:, None] * u, axis=1)
        return (t >= 0) & (t <= length) & (radial <= r)

    return _by(spec, mesh, inside)


def _components(mesh: MeshFaces, mask: np.ndarray) -> np.ndarray:
    """[F] component label (−1 outside ``mask``) over edge-sharing faces inside ``mask``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    F = mesh.num_faces
    pairs = mesh.edge_pairs
    keep = mask[pairs[:, 0]] & mask[pairs[:, 1]]
    p = pairs[keep]
    g = coo_matrix((np.ones(len(p)), (p[:, 0], p[:, 1])), shape=(F, F))
    _, labels = connected_components(g, directed=False)
    return np.where(mask, labels, -1)


def _component(spec, mesh):
    within = _sub(spec, "within", mesh)
    mask = np.ones(mesh.num_faces, bool) if within is None else within
    if not mask.any():
        raise SelectorError("component: its 'within' selector selects nothing")
    labels = _components(mesh, mask)
    if ("seed" in spec) == ("rank" in spec):
        raise SelectorError("component selector needs exactly one of 'seed' (a point) or 'rank'")
    if "seed" in spec:
        f = mesh.nearest_face(_vec(spec, "seed"), mask)
        return labels == labels[f]
    rank = spec["rank"]
    if isinstance(rank, bool) or not isinstance(rank, int) or rank < 0:
        raise SelectorError(f"component 'rank' must be an integer >= 0, found {rank!r}")
    inside = labels >= 0
    area_of = np.bincount(labels[inside], weights=mesh.face_areas[inside])
    ids = np.unique(labels[inside])
    area = area_of[ids]
    order = ids[np.lexsort((ids, -area))]
    if rank >= len(order):
        raise SelectorError(f"component rank {rank} but the mesh has {len(order)} components")
    return labels == order[rank]


def _grow(spec, mesh):
    seeds = _points(spec, "seeds")
    max_angle = np.deg2rad(_num(spec, "max_angle_deg", positive=True))
    reference = spec.get("reference", "neighbor")
    if reference not in ("neighbor", "seed"):
        raise SelectorError(f"grow 'reference' must be 'neighbor' or 'seed', found {reference!r}")
    max_dist = _num(spec, "max_distance", default=np.inf, positive=True)
    within = _sub(spec, "within", mesh)
    allowed = np.ones(mesh.num_faces, bool) if within is None else within
    if max_dist < np.inf:
        d = np.linalg.norm(mesh.centroids[:, None, :] - seeds[None], axis=2).min(axis=1)
        allowed &= d <= max_dist
    nbrs = mesh.neighbours()
    normals = mesh.normals
    cos_max = np.cos(max_angle)
    out = np.zeros(mesh.num_faces, bool)
    for s in seeds:
        start = mesh.nearest_face(s, allowed if allowed.any() else None)
        if not allowed[start] or out[start]:
            continue
        ref = normals[start]
        out[start] = True
        frontier = [start]
        while frontier:
            i = frontier.pop()
            cand = nbrs[i]
            cand = cand[allowed[cand] & ~out[cand]]
            if not cand.size:
                continue
            r = normals[i] if reference == "neighbor" else ref
            ok = cand[normals[cand] @ r >= cos_max]
            out[ok] = True
            frontier.extend(ok.tolist())
    return out


def _nearest(spec, mesh):
    from scipy.spatial import cKDTree

    pts = _points(spec, "points")
    tree = cKDTree(mesh.centroids)
    out = np.zeros(mesh.num_faces, bool)
    if "radius" in spec and "count" in spec:
        raise SelectorError("nearest selector takes 'count' or 'radius', not both")
    if "radius" in spec:
        r = _num(spec, "radius", positive=True)
        for idx in tree.query_ball_point(pts, r):
            out[np.asarray(idx, dtype=np.int64)] = True
        return out
    k = spec.get("count", 1)
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise SelectorError(f"nearest 'count' must be an integer >= 1, found {k!r}")
    k = min(k, mesh.num_faces)
    _, idx = tree.query(pts, k=k)
    out[np.asarray(idx).reshape(-1)] = True
    return out


def read_face_labels(path: Path, num_faces: int, prop: str = "label") -> np.ndarray:
    """[F] int labels from a .npy array or a PLY face property."""
    if not path.is_file():
        raise SelectorError(f"label file {path} does not exist")
    if path.suffix == ".npy":
        try:
            lab = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise SelectorError(f"label file {path}: not a numpy array ({e})") from None
    elif path.suffix == ".ply":
        import trimesh

        try:
            m = trimesh.load(path, process=False, force="mesh")
            lab = m.metadata["_ply_raw"]["face"]["data"][prop]
        except KeyError:
            raise SelectorError(f"label file {path}: no face property {prop!r}") from None
        except Exception as e:  # trimesh raises many types for broken files
            raise SelectorError(f"label file {path}: not a readable PLY ({e})") from None
    else:
        raise SelectorError(f"label file {path}: use .npy or .ply")
    lab = np.asarray(lab).reshape(-1)
    if lab.shape[0] != num_faces:
        raise SelectorError(f"label file {path} has {lab.shape[0]} labels for {num_faces} faces")
    if not np.issubdtype(lab.dtype, np.integer):
        raise SelectorError(f"label file {path}: labels must be integers, found {lab.dtype}")
    return lab


def _labels(spec, mesh):
    if "file" not in spec or "values" not in spec:
        raise SelectorError("labels selector needs 'file' and 'values'")
    lab = read_face_labels(mesh.base_dir / spec["file"], mesh.num_faces, spec.get("property", "label"))
    vals = spec["values"]
    vals = [vals] if isinstance(vals, int) else vals
    return np.isin(lab, np.asarray(vals, dtype=np.int64))


def _area(spec, mesh):
    name = spec.get("name")
    if name not in mesh.areas:
        raise SelectorError(
            f"area selector: no earlier area {name!r} in this task; earlier: {list(mesh.areas)}"
        )
    return mesh.areas[name].copy()


def _list_of(spec) -> list:
    of = spec.get("of")
    if not isinstance(of, list) or not of:
        raise SelectorError(f"{spec.get('type')} selector needs 'of' = [selectors...]")
    return of


def _union(spec, mesh):
    return np.logical_or.reduce([select(s, mesh) for s in _list_of(spec)])


def _intersection(spec, mesh):
    return np.logical_and.reduce([select(s, mesh) for s in _list_of(spec)])


def _difference(spec, mesh):
    parts = [select(s, mesh) for s in _list_of(spec)]
    out = parts[0].copy()
    for p in parts[1:]:
        out &= ~p
    return out


def _not(spec, mesh):
    of = spec.get("of")
    if not isinstance(of, dict):
        raise SelectorError("not selector needs 'of' = {a selector}")
    return ~select(of, mesh)


SELECTORS: dict[str, tuple[Callable, set[str]]] = {
    "all": (_all, set()),
    "plane": (_plane, {"point", "normal", "by"}),
    "box": (_box, {"min", "max", "by"}),
    "oriented_box": (_oriented_box, {"center", "size", "axes", "rotate_deg", "by"}),
    "sphere": (_sphere, {"center", "radius", "by"}),
    "cylinder": (_cylinder, {"start", "end", "radius", "by"}),
    "component": (_component, {"seed", "rank", "within"}),
    "grow": (_grow, {"seeds", "max_angle_deg", "reference", "max_distance", "within"}),
    "nearest": (_nearest, {"points", "count", "radius"}),
    "labels": (_labels, {"file", "values", "property"}),
    "area": (_area, {"name"}),
    "union": (_union, {"of"}),
    "intersection": (_intersection, {"of"}),
    "difference": (_difference, {"of"}),
    "not": (_not, {"of"}),
}


def select(spec: dict, mesh: MeshFaces) -> np.ndarray:
    """Evaluate a selector: [F] bool mask. SelectorError for unknown types or parameters."""
    if not isinstance(spec, dict):
        raise SelectorError(f"a selector is a table with a 'type', found {spec!r}")
    kind = spec.get("type")
    if kind not in SELECTORS:
        raise SelectorError(f"unknown selector type {kind!r}; known: {', '.join(SELECTORS)}")
    fn, allowed = SELECTORS[kind]
    extra = set(spec) - allowed - {"type"}
    if extra:
        raise SelectorError(
            f"{kind} selector: unknown parameter(s) {', '.join(sorted(extra))}; "
            f"allowed: {', '.join(sorted(allowed)) or '(none)'}"
        )
    mask = fn(spec, mesh)
    return np.asarray(mask, dtype=bool).reshape(mesh.num_faces)


def describe(spec) -> str:
    """A short one-line form of a selector for messages."""
    if not isinstance(spec, dict):
        return repr(spec)
    kind = spec.get("type", "?")
    if kind in ("union", "intersection", "difference"):
        return f"{kind}({', '.join(describe(s) for s in spec.get('of', []))})"
    if kind == "not":
        return f"not({describe(spec.get('of'))})"
    args = ", ".join(f"{k}={v}" for k, v in spec.items() if k not in ("type", "within"))
    return f"{kind}({args})"
