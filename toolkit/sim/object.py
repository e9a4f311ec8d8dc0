"""The object as a dynamic rigid body: CoACD convex decomposition (cached), mass, loading.

- Collision: CoACD (the ``coacd`` package) splits the mesh into convex parts; the parts are
  cached by a hash of the mesh, the CoACD parameters and the seed under
  ``touchgrasp.paths.cache_dir("coacd")`` (never beside the read-only data), so the slow
  decomposition runs once per object. CoACD runs in a child interpreter: on some meshes its
  C++ code fails an assertion and aborts the process (seen on procedural pliers with sliver
  faces), which must end as an error naming the object, not as the end of a batch. Faces with
  (near) zero area are dropped from CoACD's input first, which is what those meshes need.
- Mass: the annotation's ``mass_kg`` (ObjectAnnotation.metadata, or a YCB folder's meta.json)
  when stated, else density (SimConfig.density, default 500 kg/m^3) x the mesh volume (the
  convex parts' volume when the mesh is not watertight). The parts get the uniform density that
  gives this mass, so PhysX computes the inertia of the collision shape it simulates.
- The object frame is the world frame at rest: grasps (palm pose in the object frame) place the
  hand directly.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from touchgrasp.io import atomic_path
from touchgrasp.paths import cache_dir
from touchgrasp.sim.scene import SimConfig, SimulationError

COACD_CACHE_VERSION = 1


def mesh_hash(vertices: np.ndarray, faces: np.ndarray) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    return h.hexdigest()


# A face is a sliver when its smallest altitude (2 x area / longest edge) is below this fraction
# of the mesh's bounding-box diagonal: ~20 nm on a 20 cm object, far below any contact scale.
SLIVER_ALTITUDE = 1e-7


def without_slivers(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``faces`` without the sliver (near zero-area) triangles, which make CoACD abort."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    twice_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest = np.max([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1)], axis=0)
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0))) if len(v) else 0.0
    keep = twice_area > SLIVER_ALTITUDE * diag * np.maximum(longest, np.finfo(float).tiny)
    return f[keep]


# The child's whole program: numpy and coacd only, so it starts in a fraction of a second.
_COACD_CHILD = r"""
import json, sys
import numpy as np, coacd
src, dst, params, seed = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), int(sys.argv[4])
with np.load(src) as z:
    v, f = z["vertices"], z["faces"]
coacd.set_log_level("error")
parts = coacd.run_coacd(coacd.Mesh(v, f), seed=seed, **params)
hulls = [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p, _ in parts if len(p) >= 4]
offsets = np.cumsum([0] + [len(h) for h in hulls]).astype(np.int64)
points = np.concatenate(hulls) if hulls else np.zeros((0, 3))
np.savez(dst, points=points, offsets=offsets)
"""


def _run_coacd(vertices: np.ndarray, faces: np.ndarray, params: dict, seed: int) -> list[np.ndarray]:
    """CoACD's parts of the mesh, computed in a child interpreter (see the module docstring)."""
    with tempfile.TemporaryDirectory(prefix="touchgrasp-coacd-") as tmp:
        src, dst = Path(tmp) / "mesh.npz", Path(tmp) / "parts.npz"
        np.savez(src, vertices=vertices, faces=faces)
        run = subprocess.run([sys.executable, "-c", _COACD_CHILD, str(src), str(dst), json.dumps(params), str(int(seed))],
                             capture_output=True, text=True)
        if run.returncode != 0 or not dst.is_file():
            lines = [ln.strip() for ln in (run.stderr or "").splitlines() if ln.strip()]
            how = f"killed by signal {-run.returncode}" if run.returncode < 0 else f"exit status {run.returncode}"
            last = lines[-1] if lines else "no message"
            # a C++ assertion's line leads with the whole template signature: keep what failed
            last = last[last.index("Assertion"):] if "Assertion" in last else last
            raise SimulationError(f"CoACD failed on this mesh ({how}: {last[:300]})")
        with np.load(dst, allow_pickle=False) as z:
            pts, offsets = z["points"], z["offsets"]
    return [pts[offsets[i]:offsets[i + 1]] for i in range(len(offsets) - 1)]


def convex_decomposition(
    vertices: np.ndarray, faces: np.ndarray, params: dict | None = None, seed: int = 0,
    cache: bool = True,
) -> list[np.ndarray]:
    """CoACD convex parts of a mesh, each [K,3] float64 hull vertices; cached by mesh hash.

    CoACD sees the mesh without its sliver faces (:func:`without_slivers`); the cache key hashes
    that input, so a mesh without slivers keeps the key it always had."""
    params = dict(params or SimConfig().coacd_params)
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = without_slivers(vertices, faces)
    key_src = json.dumps(
        {"mesh": mesh_hash(vertices, faces), "params": params, "seed": int(seed), "v": COACD_CACHE_VERSION},
        sort_keys=True,
    )
    key = hashlib.sha256(key_src.encode()).hexdigest()[:32]
    path = cache_dir("coacd") / f"{key}.npz"
    if cache and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                pts, offsets = z["points"], z["offsets"]
            return [pts[offsets[i]:offsets[i + 1]] for i in range(len(offsets) - 1)]
        except Exception:  # a damaged cache entry is recomputed, never trusted
            pass
    try:
        import coacd  # noqa: F401  (checked here for the message; it runs in the child)
    except ImportError as e:  # pragma: no cover - coacd is in the [sim] extra
        raise SimulationError(f"convex decomposition needs coacd (pip install 'touchgrasp[sim]'): {e}") from None
    hulls = _run_coacd(vertices, faces, params, seed)
    if not hulls:
        raise SimulationError("CoACD returned no convex part for this mesh")
    if cache:
        offsets = np.cumsum([0] + [len(h) for h in hulls]).astype(np.int64)
        with atomic_path(path, overwrite=True) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, points=np.concatenate(hulls), offsets=offsets)
    return hulls


def _hull_volume(points: np.ndarray) -> float:
    from scipy.spatial import ConvexHull

    try:
        return float(ConvexHull(points).volume)
    except Exception:  # flat or degenerate part: no volume
        return 0.0


def _mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float | None:
    """Volume of a closed, consistently oriented mesh; None when it is not watertight."""
    import trimesh

    m = trimesh.Trimesh(vertices, faces, process=False)
    if not m.is_watertight:
        return None
    return abs(float(m.volume))


@dataclass
class SimObject:
    """An object ready to simulate: its mesh (object frame, metres), convex parts and mass."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    hulls: list[np.ndarray]
    mass: float  # kg
    mass_source: str  # "annotation" or "density"
    source: str = ""
    annotation: object = None  # touchgrasp.dataset.annotation.ObjectAnnotation when known
    key: str = field(default="")

    def __post_init__(self) -> None:
        if not self.key:
            self.key = mesh_hash(self.vertices, self.faces)

    @property
    def hull_volume(self) -> float:
        # Every grasp rebuilds the body (SimScene.reset): the hulls' volume is computed once.
        cached = self.__dict__.get("_hull_volume")
        if cached is None:
            cached = float(sum(_hull_volume(h) for h in self.hulls))
            self.__dict__["_hull_volume"] = cached
        return cached

    def build(self, scene, material, config: SimConfig):
        """Add the object as a dynamic body at the world origin; returns its PhysX component."""
        import sapien
        import sapien.physx as physx

        volume = self.hull_volume
        if volume <= 0:
            raise SimulationError(f"object {self.name!r}: its convex parts have no volume")
        density = self.mass / volume
        body = physx.PhysxRigidDynamicComponent()
        for h in self.hulls:
            shape = physx.PhysxCollisionShapeConvexMesh(
                np.asarray(h, dtype=np.float32), np.ones(3, dtype=np.float32), material
            )
            shape.set_density(float(density))
            shape.set_contact_offset(float(config.contact_offset))
            shape.set_rest_offset(0.0)
            body.attach(shape)
        body.disable_gravity = True
        body.set_solver_position_iterations(int(config.solver_position_iterations))
        body.set_solver_velocity_iterations(int(config.solver_velocity_iterations))
        body.set_sleep_threshold(0.0)
        if config.max_depenetration_velocity is not None:
            body.set_max_depenetration_velocity(float(config.max_depenetration_velocity))
        entity = sapien.Entity()
        entity.set_name(f"object:{self.name}")
        entity.add_component(body)
        entity.set_pose(sapien.Pose())
        scene.add_entity(entity)
        # PhysX's cooked hulls differ slightly from scipy's: rescale so the mass is exact
        # (same density everywhere, so the inertia scales with it).
        if body.mass > 0 and abs(body.mass - self.mass) > 1e-9 * self.mass:
            scale = self.mass / body.mass
            inertia = np.asarray(body.inertia, dtype=np.float64) * scale
            body.set_mass(float(self.mass))
            body.set_inertia(inertia.astype(np.float32))
        return body


def sim_object(
    name: str, vertices, faces, mass: float | None = None, config: SimConfig | None = None,
    seed: int = 0, hulls: list[np.ndarray] | None = None, source: str = "", annotation=None,
) -> SimObject:
    """A SimObject from a mesh: CoACD parts (unless ``hulls`` is given) and the mass rule."""
    config = config or SimConfig()
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(vertices) < 4 or len(faces) < 4 or not np.all(np.isfinite(vertices)):
        raise SimulationError(f"object {name!r}: not a usable mesh ({len(vertices)} vertices, {len(faces)} faces)")
    if hulls is None:
        try:
            hulls = convex_decomposition(vertices, faces, config.coacd_params, seed)
        except SimulationError as e:
            raise SimulationError(f"object {name!r}: {e}") from None
    if mass is not None:
        if not (np.isfinite(mass) and mass > 0):
            raise SimulationError(f"object {name!r}: mass must be a positive number of kg, found {mass}")
        mass_source = "annotation"
    else:
        volume = _mesh_volume(vertices, faces)
        if volume is None or volume <= 0:
            volume = float(sum(_hull_volume(h) for h in hulls))
        mass = float(config.density) * volume
        mass_source = "density"
    return SimObject(name, vertices, faces, hulls, float(mass), mass_source, source, annotation)


_MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".off")
_USD_SUFFIXES = (".usda", ".usdc", ".usd")


def load_sim_object(path: str | os.PathLike, config: SimConfig | None = None, seed: int = 0) -> SimObject:
    """A SimObject from an annotation USD, a mesh file, or a YCB-style folder (mesh.obj + meta.json)."""
    path = Path(path)
    if path.is_dir():
        mesh = path / "mesh.obj"
        if not mesh.is_file():
            raise SimulationError(f"{path}: a folder object needs mesh.obj (YCB layout)")
        mass = None
        meta = path / "meta.json"
        if meta.is_file():
            try:
                mass = json.loads(meta.read_text()).get("mass_kg")
            except (OSError, ValueError) as e:
                raise SimulationError(f"{meta}: unreadable meta.json ({e})") from None
        v, f = _read_mesh(mesh)
        return sim_object(path.name, v, f, mass, config, seed, source=str(path))
    if path.suffix.lower() in _USD_SUFFIXES:
        from touchgrasp.dataset import store

        ann = store.load(path)
        mass = ann.metadata.get("mass_kg") if ann.metadata else None
        return sim_object(
            ann.name, ann.vertices, ann.faces, None if mass in (None, "") else float(mass),
            config, seed, source=str(path), annotation=ann,
        )
    if path.suffix.lower() in _MESH_SUFFIXES:
        v, f = _read_mesh(path)
        return sim_object(path.stem, v, f, None, config, seed, source=str(path))
    raise _unknown_object(path)


def object_mesh(path: str | os.PathLike) -> tuple[str, np.ndarray, np.ndarray]:
    """(name, vertices, faces) of an object file as load_sim_object reads it, without its convex
    parts (for what needs the surface alone: a cloud sampled from it)."""
    path = Path(path)
    if path.is_dir():
        return path.name, *_read_mesh(path / "mesh.obj")
    if path.suffix.lower() in _USD_SUFFIXES:
        from touchgrasp.dataset import store

        ann = store.load(path)
        return ann.name, np.asarray(ann.vertices, np.float64), np.asarray(ann.faces, np.int64)
    if path.suffix.lower() in _MESH_SUFFIXES:
        return path.stem, *_read_mesh(path)
    raise _unknown_object(path)


def _unknown_object(path: Path) -> SimulationError:
    return SimulationError(f"{path}: unknown object file (expected an annotation {'/'.join(_USD_SUFFIXES)}, a mesh "
                           f"{'/'.join(_MESH_SUFFIXES)} or a folder with mesh.obj)")


def _read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    if not path.is_file():
        raise SimulationError(f"{path}: no such mesh file")
    try:
        m = trimesh.load(path, force="mesh", process=False)
    except Exception as e:
        raise SimulationError(f"{path}: unreadable mesh ({e})") from None
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def find_object(name: str, annotation: str = "", objects_dir: str | os.PathLike | None = None,
                base: str | os.PathLike | None = None, default_dir: str | os.PathLike | None = None,
                shape: str | None = None, meshes: dict | None = None) -> Path:
    """Where the object of a grasp set lives: its annotation path, else ``objects_dir/name.*``.

    ``annotation`` is tried as given, then relative to ``base`` (the grasp file's folder) and
    ``objects_dir``. In ``objects_dir`` the names tried are ``name.usda|.usdc|.usd``, a folder
    ``name/`` (YCB layout) and ``name.obj|.stl|.ply|...``. ``default_dir`` (the bundled objects,
    for the CLI) is searched the same way when ``objects_dir`` is not given.

    ``shape``: the set's provenance ``object_shape`` (touchgrasp.shapes). Then the first file
    whose mesh is that shape is returned, so that a stale or same-named file earlier in the list
    (an annotation path relative to another folder, a bundled object of the name) gives way to
    ``objects_dir``; when files exist but none is that shape, ShapeMismatchError names each and
    why. ``meshes``: a cache {path: (vertices, faces)} for many sets.
    """
    candidates: list[Path] = []
    if annotation:
        a = Path(annotation)
        candidates.append(a)
        if not a.is_absolute():
            candidates += [Path(b) / a for b in (base, objects_dir) if b]
        if objects_dir:
            candidates.append(Path(objects_dir) / a.name)
    for folder in [objects_dir] if objects_dir else [default_dir] if default_dir else []:
        d = Path(folder)
        candidates += [d / f"{name}{suffix}" for suffix in _USD_SUFFIXES]
        candidates.append(d / name)
        candidates += [d / f"{name}{suffix}" for suffix in _MESH_SUFFIXES]
    tried = list(dict.fromkeys(candidates))  # each path once (a relative annotation can repeat one)
    rejected = []
    for c in tried:
        if not c.exists():
            continue
        why = _not_the_shape(c, shape, meshes) if shape else None
        if why is None:
            return c
        rejected.append(f"{c.resolve()} ({why})")
    if rejected:
        from touchgrasp.shapes import ShapeMismatchError

        raise ShapeMismatchError(
            f"object {name!r}: no file of that name is the shape its grasps were planned on: {'; '.join(rejected)}; "
            f"pass --objects with the folder of the object they were planned on")
    hint = "" if objects_dir else " (pass --objects DIR)"
    raise SimulationError(
        f"object {name!r}: not found{hint}; tried {', '.join(str(t) for t in tried) or 'nothing'}"
    )


def _not_the_shape(path: Path, shape: str, meshes: dict | None) -> str | None:
    """Why the object file ``path`` is not the shape of the signature ``shape``, or None."""
    from touchgrasp.shapes import shape_mismatch

    key = str(path.resolve())
    mesh = meshes.get(key) if meshes is not None else None
    if mesh is None:
        try:
            mesh = object_mesh(path)[1:]
        except SimulationError as e:  # an unreadable file is not the object either
            return str(e)
        if meshes is not None:
            meshes[key] = mesh
    return shape_mismatch(shape, *mesh)
