"""Rehearsal before execution: run the candidate grasps in simulation on a shape rebuilt from a
full cloud of the object, and execute the first that holds there.

A planner that sees the whole object (a full cloud: a fused scan, or the network planner's full
observation) can rebuild a closed surface from it and try its grasps on that surface before the
real hand moves. The shape is open3d's screened Poisson surface of the cloud and its normals
(``depth``, on one thread: several give other floats, and other outcomes, on every run),
decimated to ``faces`` triangles and cut into convex parts by the simulation protocol's CoACD,
with the protocol's density on its own volume. Each grasp runs under the protocol
(touchgrasp.sim.protocol) on that shape; nothing of the true mesh is read.

The grasps are tried in the set's order (best first) until ``want`` hold; the set comes back with
those first, in their order, then the others in theirs, and the metric ``rehearsal_holds`` (1 held
on the rebuilt shape, 0 failed there, NaN not tried). On the development sets a hypothesis that
held on the rebuilt shape held on the true mesh for 94 % of them (docs/benchmarks.md,
"Simulating on the cloud's own shape"). A single view hides the object's far side, which the
Poisson surface would close with a guess: rehearsal is for full clouds only.
"""
from __future__ import annotations

import dataclasses
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from touchgrasp.grasps import GraspSet
from touchgrasp.sim.scene import SimConfig, SimulationError

# the shape's recipe, as it was measured (docs/benchmarks.md): a 2,048-point cloud, Poisson at
# depth 7 (6 when 7 fails), 1,500 faces
CLOUD_POINTS = 2048
POISSON_DEPTH = 7
REBUILT_FACES = 1500
# the provenance ``rehearsal`` of a set whose object had no rebuilt shape (nothing tried)
NO_SHAPE = "none: no shape could be rebuilt"

# the child interpreter: open3d's Poisson has crashed the interpreter on one object; a crash here
# must cost that object's rehearsal, not the run
_POISSON_CHILD = r"""
import sys, numpy as np, open3d as o3d
z = np.load(sys.argv[1])
pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(z["points"]))
pc.normals = o3d.utility.Vector3dVector(z["normals"])
mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=int(sys.argv[3]), n_threads=1)
# no density crop: it opens holes, and CoACD's manifold preprocessing of an open mesh takes minutes
mesh = mesh.simplify_quadric_decimation(int(sys.argv[4]))
mesh.remove_degenerate_triangles()
mesh.remove_unreferenced_vertices()
np.savez(sys.argv[2], vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.triangles))
"""


def check_dependencies() -> None:
    """Refuse, before any work, a rehearsal that could only fail on every object: the rebuilt
    shape needs open3d (Poisson) and CoACD (its convex parts), the simulation SAPIEN; without them
    every set would keep its order as if no shape could be built."""
    import importlib.util

    missing = [m for m in ("open3d", "coacd", "sapien") if importlib.util.find_spec(m) is None]
    if missing:
        raise SimulationError(f"rehearsal needs {', '.join(missing)} (pip install 'touchgrasp[sim,vision]')")


def full_cloud(vertices, faces, points: int = CLOUD_POINTS, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(points [P,3], unit normals [P,3]): a uniform sample of the mesh's surface with the normals
    of the faces sampled, as a full observation of the object gives them."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    if len(mesh.faces) == 0 or mesh.area <= 0:
        raise SimulationError("the mesh has no surface to sample a cloud from")
    pts, face = trimesh.sample.sample_surface(mesh, int(points), seed=int(seed))
    return np.asarray(pts, np.float64), np.asarray(mesh.face_normals[face], np.float64)


def rebuilt_shape(points, normals, depth: int = POISSON_DEPTH, faces: int = REBUILT_FACES
                  ) -> tuple[np.ndarray, np.ndarray, int]:
    """(vertices, faces, the depth used) of the Poisson surface of a cloud with normals, at
    ``depth`` or, where that fails, one less; SimulationError when both fail."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    if len(points) < 16 or normals.shape != points.shape:
        raise SimulationError(f"a rebuilt shape needs a cloud of at least 16 points with one normal each, "
                              f"found {len(points)} points and {len(normals)} normals")
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
        raise SimulationError("the cloud to rebuild a shape from has NaN or infinite values")
    why = []
    with tempfile.TemporaryDirectory(prefix="touchgrasp-rebuild-") as tmp:
        src = Path(tmp) / "cloud.npz"
        np.savez(src, points=points, normals=normals)
        for d in (int(depth), int(depth) - 1):
            dst = Path(tmp) / f"shape{d}.npz"
            run = subprocess.run([sys.executable, "-c", _POISSON_CHILD, str(src), str(dst), str(d), str(int(faces))],
                                 capture_output=True, text=True)
            if run.returncode == 0 and dst.is_file():
                with np.load(dst) as z:
                    v, f = z["vertices"], z["faces"]
                if len(v) >= 4 and len(f) >= 4:
                    return v, f, d
                why.append(f"depth {d}: {len(f)} faces")
            else:
                lines = [ln for ln in (run.stderr or "").splitlines() if ln.strip()]
                why.append(f"depth {d}: exit {run.returncode}" + (f" ({lines[-1].strip()[:200]})" if lines else ""))
    raise SimulationError("the Poisson surface of the cloud failed (" + "; ".join(why) + ")")


def rebuilt_object(name: str, points, normals, config: SimConfig | None = None, seed: int = 0):
    """The SimObject ``<name>_rebuilt``: rebuilt_shape of the cloud, CoACD parts (cached by the
    shape's hash, like every object's), the protocol's density on its own volume."""
    from touchgrasp.sim.object import sim_object

    v, f, depth = rebuilt_shape(points, normals)
    return sim_object(f"{name}_rebuilt", v, f, config=config, seed=seed,
                      source=f"Poisson depth {depth} of a {len(np.asarray(points).reshape(-1, 3))}-point cloud, "
                             f"{len(f)} faces")


def shape_or_none(name: str, vertices, faces, config: SimConfig | None = None, seed: int = 0, where: str = ""):
    """rebuilt_object of a full cloud (``seed``) of the mesh, or None where no shape can be
    built: rehearse then keeps the set's order and says so (a note on stderr, ``where`` first)."""
    try:
        return rebuilt_object(name, *full_cloud(vertices, faces, seed=seed), config, seed)
    except SimulationError as e:
        print(f"{where or name}: no rebuilt shape ({e}); the set keeps its order", file=sys.stderr)
        return None


def rehearse(grasps: GraspSet, shape, want: int = 1, config: SimConfig | None = None, workers: int = 1,
             seed: int = 0, firm_rotation_deg: float | None = None) -> GraspSet:
    """``grasps`` reordered by their rehearsal on ``shape`` (a SimObject, e.g. rebuilt_object):
    tried in their order through one pool of ``workers``, until ``want`` have held; the first
    ``want`` that held first, then the rest, each part in the set's order. What is recorded stops
    at the grasp that decided (the ``want``-th to hold, or the last): the set, its metric
    ``rehearsal_holds`` and its provenance do not depend on ``workers``. ``shape=None`` (no shape
    could be built) keeps the order and marks nothing tried. The set's method gains ``+rehearse``
    where a shape was tried; the metric ``rehearsal_holds`` says what each grasp did there (1
    held, 0 did not, NaN not tried; a simulation error counts as not held, and the provenance
    ``rehearsal_errors`` counts them). ``seed`` is recorded: the shape's CoACD seed is its own.

    ``firm_rotation_deg``: a grasp counts towards ``want`` only where it held *firmly*, turning
    the object by no more than that under the protocol's forces (the record's ``rotation_deg``,
    the largest over its directions; a direction that held stops early, at its rest exit, so the
    rotation is what it had turned by then, within about a degree of a full run); the grasps
    that held less firmly before the deciding one come after the firm ones, then the rest. The metric ``rehearsal_firm`` (1 firm, 0 not, NaN
    not tried; without the bound the same as ``rehearsal_holds``) and ``rehearsal_rotation_deg``
    record it."""
    from touchgrasp.sim import batch

    if want < 1:
        raise SimulationError(f"rehearsal wants at least one grasp to hold, found {want}")
    firm = check_firm(firm_rotation_deg)
    n = len(grasps)
    holds, firmly, turned = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    errors = 0
    if shape is not None and n:
        records = batch.run_in_order(grasps, shape, lambda r: _decided(r, n, want, firm) is not None, config,
                                     workers=max(int(workers), 1))
        last = _decided(records, n, want, firm)
        if last is None:  # the pool returns a record for every grasp it was given: a bug if not
            raise SimulationError(f"the rehearsal of {grasps.object} / {grasps.task} stopped before it was decided")
        for i in range(last + 1):  # the grasps beyond the deciding one may have run too: not read
            holds[i] = 1.0 if records[i]["success"] else 0.0  # an error is a grasp that did not hold
            firmly[i] = 1.0 if _holds(records[i], firm) else 0.0
            turned[i] = _rotation(records[i])
            errors += bool(records[i].get("error"))
    if errors:
        print(f"{grasps.object} / {grasps.task}: {errors} of {int(np.isfinite(holds).sum())} rehearsal simulations "
              f"failed with an error (counted as not held)", file=sys.stderr)
    held = np.flatnonzero(firmly == 1.0)[: int(want)]
    loose = np.flatnonzero((holds == 1.0) & (firmly != 1.0))  # held, less firmly than asked
    order = np.concatenate([held, loose, np.setdiff1d(np.arange(n), np.concatenate([held, loose]))]).astype(np.int64)
    out = grasps.subset(order)
    metrics = dict(out.metrics, rehearsal_holds=holds[order], rehearsal_firm=firmly[order],
                   rehearsal_rotation_deg=turned[order])
    provenance = dict(out.provenance, rehearsal=NO_SHAPE if shape is None else
                      f"{shape.name}: {shape.source}, {len(shape.hulls)} convex parts",
                      rehearsal_want=str(int(want)), rehearsal_seed=str(int(seed)), rehearsal_errors=str(errors),
                      rehearsal_tried=str(int(np.isfinite(holds).sum())),
                      rehearsal_firm_rotation_deg=firm_text(firm))
    # the method names what was done: without a shape nothing was tried, the order is the set's
    method = grasps.method if shape is None else (f"{grasps.method}+rehearse" if grasps.method else "rehearse")
    return dataclasses.replace(out, method=method, metrics=metrics, provenance=provenance)


def _decided(records: dict, n: int, want: int, firm: float | None = None) -> int | None:
    """The index of the grasp that decides a rehearsal once ``records`` ({index: record}) hold
    every grasp up to it: the ``want``-th to hold (firmly, with a ``firm`` bound) in the set's
    order, or the last grasp; None while one before it is still missing."""
    held = 0
    for i in range(n):
        if i not in records:
            return None
        held += _holds(records[i], firm)
        if held >= want:
            return i
    return n - 1


def _rotation(record: dict) -> float:
    """The record's largest rotation of the object under the forces (degrees), NaN where the
    simulation gave none (an error)."""
    r = record.get("rotation_deg")
    try:
        r = float(r)
    except (TypeError, ValueError):
        return float("nan")
    return r if np.isfinite(r) else float("nan")


def _holds(record: dict, firm: float | None) -> bool:
    """Whether a rehearsal record held, and with a ``firm`` bound turned the object by no more."""
    if not record["success"]:
        return False
    return firm is None or _rotation(record) <= firm  # NaN compares False: not firm


def check_firm(firm_rotation_deg) -> float | None:
    """The firm-hold bound as a float (None: off); a clear error for a negative or non-finite one."""
    if firm_rotation_deg is None:
        return None
    if isinstance(firm_rotation_deg, bool):
        raise SimulationError(f"the firm-hold bound must be a number of degrees, found {firm_rotation_deg!r}")
    try:
        firm = float(firm_rotation_deg)
    except (TypeError, ValueError):
        raise SimulationError(f"the firm-hold bound must be a number of degrees, found {firm_rotation_deg!r}") from None
    if not np.isfinite(firm) or firm < 0:
        raise SimulationError(f"the firm-hold bound must be a finite angle >= 0 degrees, found {firm_rotation_deg}")
    return firm + 0.0  # -0.0 is 0.0


def firm_text(firm: float | None) -> str:
    """The bound as the provenance ``rehearsal_firm_rotation_deg`` records it (exact: ``--resume``
    compares it), ``none`` without one."""
    return "none" if firm is None else repr(float(firm))


def rehearse_file(path, objects_dir=None, want: int = 1, config: SimConfig | None = None, workers: int = 1,
                  seed: int = 0, default_objects_dir=None, shapes: dict | None = None,
                  firm_rotation_deg: float | None = None) -> GraspSet:
    """The grasp set at ``path`` rehearsed on the shape rebuilt from a full cloud (``CLOUD_POINTS``
    surface samples, ``seed``) of its object (found as ``touchgrasp evaluate`` finds it). The
    cloud stands for a full scan: only the cloud and its normals reach the shape. ``shapes``: a
    cache {object file: SimObject or None} shared by the sets of one object. The provenance
    ``rehearsed_from_sha256`` names the file rehearsed. ``firm_rotation_deg``: as rehearse's."""
    from touchgrasp.io import file_sha256
    from touchgrasp.shapes import PROVENANCE_KEY as SHAPE_KEY, ShapeMismatchError
    from touchgrasp.sim.object import find_object, object_mesh

    check_dependencies()
    check_firm(firm_rotation_deg)
    path = Path(path)
    gs = GraspSet.load(path)
    _check_observation(gs, path)
    sha = file_sha256(path)
    try:
        # the file of the shape the set was planned on, not only of its name
        obj = find_object(gs.object, gs.annotation, objects_dir, base=path.parent, default_dir=default_objects_dir,
                          shape=gs.provenance.get(SHAPE_KEY))
        shapes = {} if shapes is None else shapes
        key = (str(Path(obj).resolve()), int(seed))
        if key not in shapes:  # the object's surface is read once for all its sets
            shapes[key] = shape_or_none(*object_mesh(obj), config, seed, where=str(path))
    except (SimulationError, ShapeMismatchError) as e:
        raise type(e)(f"{path}: {e}") from None
    try:
        out = rehearse(gs, shapes[key], want, config, workers, seed, firm_rotation_deg)
    except SimulationError as e:
        raise SimulationError(f"{path}: {e}") from None
    return dataclasses.replace(out, provenance=dict(out.provenance, rehearsed_from_sha256=sha))


def rehearse_folder(grasps_dir, out_dir, objects_dir=None, want: int = 1, config: SimConfig | None = None,
                    workers: int = 1, seed: int = 0, resume: bool = False, overwrite: bool = False,
                    default_objects_dir=None, on_set=None, firm_rotation_deg: float | None = None) -> list[Path]:
    """rehearse_file for every ``*.npz`` of ``grasps_dir`` (sorted) into ``out_dir`` (same names),
    each written when it is done (atomically). ``resume`` keeps the sets already there that were
    rehearsed from the same file (``rehearsed_from_sha256``); another file there is refused
    without ``overwrite``, before any work. ``on_set(name, GraspSet)`` as each set is written.
    ``firm_rotation_deg``: as rehearse's (a resumed set must have been rehearsed with the same)."""
    from touchgrasp.io import file_sha256
    from touchgrasp.sim.folder import grasp_files

    grasps_dir, out_dir = Path(grasps_dir), Path(out_dir)
    files = grasp_files(grasps_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SimulationError(f"{out_dir}: exists and is not a folder")
    if out_dir.resolve() == grasps_dir.resolve():
        raise SimulationError(f"{out_dir}: the rehearsed sets would replace the sets they are made from; "
                              f"choose another folder")
    from touchgrasp.shapes import PROVENANCE_KEY as SHAPE_KEY, ShapeMismatchError
    from touchgrasp.sim.object import find_object

    check_dependencies()
    firm = check_firm(firm_rotation_deg)
    todo = []
    meshes: dict = {}
    for f in files:
        gs = GraspSet.load(f)  # every set readable, of a full cloud, its object found and its shape, before any work
        _check_observation(gs, f)
        try:
            find_object(gs.object, gs.annotation, objects_dir, base=f.parent, default_dir=default_objects_dir,
                        shape=gs.provenance.get(SHAPE_KEY), meshes=meshes)
        except (SimulationError, ShapeMismatchError) as e:
            raise type(e)(f"{f}: {e}") from None
        target = out_dir / f.name
        if target.exists() and not overwrite:
            state = _rehearsal_state(GraspSet.load(target), file_sha256(f), want, seed, firm) if resume else None
            if state == "done":
                continue
            if state != "retry":
                raise SimulationError(f"{target}: exists" + (" and is not a rehearsal of " + str(f) + f" with -n {want}, "
                                      f"--seed {seed}, --firm {firm_text(firm)}" if resume else "") + "; pass overwrite=True (CLI: --force)"
                                      + ("" if resume else " or resume=True (CLI: --resume)"))
        todo.append(f)
    out_dir.mkdir(parents=True, exist_ok=True)
    shapes: dict = {}
    written = []
    for f in todo:
        gs = rehearse_file(f, objects_dir, want, config, workers, seed, default_objects_dir, shapes, firm)
        written.append(gs.save(out_dir / f.name, overwrite=True))
        if on_set is not None:
            on_set(f.stem, gs)
    return written


def _check_observation(gs: GraspSet, path) -> None:
    """Refuse a set planned from a single view: its rehearsal on a full cloud would use what that
    planner never saw (as predict refuses ``--rehearse`` with ``--observation partial``)."""
    if gs.provenance.get("observation", "full") != "full":
        raise SimulationError(f"{path}: planned from {gs.provenance['observation']} views; rehearsal rebuilds the "
                              f"object from a full cloud, which that planner did not have")


def _rehearsal_state(gs: GraspSet, sha: str, want: int, seed: int, firm: float | None = None) -> str | None:
    """``done`` where ``gs`` is a rehearsal of the file of ``sha`` with these settings, ``retry``
    where it is one whose object had no shape or whose every simulation failed with an error
    (tried again), else None (another set). The objects folder is not compared: a resumed run
    must name the same objects."""
    p = gs.provenance
    # a set from before the firm bound existed was rehearsed without one
    if (p.get("rehearsed_from_sha256") != sha or p.get("rehearsal_want") != str(int(want))
            or p.get("rehearsal_seed") != str(int(seed))
            or p.get("rehearsal_firm_rotation_deg", "none") != firm_text(firm)):
        return None
    all_failed = p.get("rehearsal_tried", "0") != "0" and p.get("rehearsal_errors") == p.get("rehearsal_tried")
    return "retry" if p.get("rehearsal", NO_SHAPE) == NO_SHAPE or all_failed else "done"
