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
on the rebuilt shape, 0 failed there or, with check shapes, on one of them; NaN not tried). On
the development sets a hypothesis that held on the rebuilt shape held on the true mesh for 94 %
of them (docs/benchmarks.md, "Simulating on the cloud's own shape"). A single view hides the
object's far side, which the Poisson surface would close with a guess: rehearsal is for full
clouds only.

Even a full cloud's surface is one guess at the object between its points. With check shapes
(``rehearse(check_shapes=)``, ``clouds`` > 1 in rehearse_file and rehearse_folder), a grasp
counts as held only where it also holds on the shapes rebuilt from other clouds of the object
(docs/benchmarks.md, "The rehearsal on shapes of other clouds").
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
# its ``rehearsal_check_shapes`` with check shapes asked: none is built without the main shape
NOT_BUILT = "none: not built without the rehearsal's own shape"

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


def shape_or_none(name: str, vertices, faces, config: SimConfig | None = None, seed: int = 0, where: str = "",
                  then: str = "the set keeps its order"):
    """rebuilt_object of a full cloud (``seed``) of the mesh, or None where no shape can be
    built: rehearse then keeps the set's order and says so (a note on stderr, ``where`` first,
    ``then`` last: what follows)."""
    try:
        shape = rebuilt_object(name, *full_cloud(vertices, faces, seed=seed), config, seed)
        shape.source = f"{shape.source} (cloud seed {int(seed)})"  # the shapes of several clouds told apart
        return shape
    except SimulationError as e:
        print(f"{where or name}: no rebuilt shape ({e}); {then}", file=sys.stderr)
        return None


def rehearsal_shapes(mesh, config: SimConfig | None = None, seed: int = 0, clouds: int = 1, where: str = "",
                     cache: dict | None = None, key=None) -> tuple:
    """(the rehearsal's shape, its ``clouds`` - 1 check shapes) of ``mesh`` ((name, vertices,
    faces), or a callable giving them, called once and only where a shape is not in ``cache``):
    shape_or_none of the clouds of seeds ``seed``, ``seed`` + 1, …. A check shape that cannot be
    built is None (rehearse leaves it out); none is built where the rehearsal's own shape could
    not be (nothing is tried then). ``cache``: {(``key``, cloud seed): shape or None}, shared by
    the sets of one object."""
    clouds = check_clouds(clouds)
    cache = {} if cache is None else cache
    surface = None  # (name, vertices, faces), read at the first shape not in the cache

    def shape(c: int):
        nonlocal surface
        k = (key, int(seed) + c)
        if k not in cache:
            if surface is None:
                surface = mesh() if callable(mesh) else mesh
            cache[k] = shape_or_none(*surface, config, k[1], where,
                                     "this check is left out" if c else "the set keeps its order")
        return cache[k]

    main = shape(0)
    return main, [shape(c) if main is not None else None for c in range(1, clouds)]


def rehearse(grasps: GraspSet, shape, want: int = 1, config: SimConfig | None = None, workers: int = 1,
             seed: int = 0, firm_rotation_deg: float | None = None, check_shapes=()) -> GraspSet:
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
    that held less firmly before the deciding one come after the firm ones, then the rest. The
    metric ``rehearsal_firm`` (1 firm, 0 not, NaN not tried; without the bound the same as
    ``rehearsal_holds``) and ``rehearsal_rotation_deg`` (on ``shape``) record it.

    ``check_shapes``: more shapes of the same object (e.g. rebuilt from other clouds of it); a
    grasp that holds on ``shape`` counts as held (in ``rehearsal_holds`` and
    ``rehearsal_firm``) only where it also holds on each of them (a hold: the firm bound is
    asked on ``shape`` alone). One rebuilt surface is one guess at the far side and the fine
    detail of the object; a grasp that holds on several guesses depends less on any one of them
    (docs/benchmarks.md, "The rehearsal on shapes of other clouds"). A check shape that is None
    (it could not be built) is left out and the provenance says so. Every grasp that held on
    ``shape`` up to the deciding one is checked, each check shape in turn while it holds (one
    pool for each check shape in each round, and one more on ``shape`` where a check failed
    and the run goes on); ``rehearsal_holds`` 0 then also means a hold that failed a check. The
    metric ``rehearsal_checks`` records it (1 held on every check shape, 0 failed one, NaN not
    checked), the provenance ``rehearsal_clouds`` counts the shapes asked (1 + the check
    shapes), ``rehearsal_check_tried`` and ``rehearsal_check_errors`` the simulations on them."""
    if want < 1:
        raise SimulationError(f"rehearsal wants at least one grasp to hold, found {want}")
    firm = check_firm(firm_rotation_deg)
    check_shapes = list(check_shapes or ())
    checks = [c for c in check_shapes if c is not None]
    n = len(grasps)
    holds, firmly, turned, checked = (np.full(n, np.nan) for _ in range(4))
    errors = check_errors = check_tried = 0
    if shape is not None and n:
        records, passed, last, check_tried, check_errors = _run_checked(grasps, shape, checks, want, firm, config,
                                                                        max(int(workers), 1))
        for i in range(last + 1):  # the grasps beyond the deciding one may have run too: not read
            ok = passed.get(i, True)  # a grasp that did not hold on the shape is not checked
            holds[i] = 1.0 if records[i]["success"] and ok else 0.0  # an error is a grasp that did not hold
            firmly[i] = 1.0 if _holds(records[i], firm) and ok else 0.0
            turned[i] = _rotation(records[i])
            checked[i] = float(passed[i]) if i in passed else np.nan
            errors += bool(records[i].get("error"))
    if errors or check_errors:
        print(f"{grasps.object} / {grasps.task}: {errors} of {int(np.isfinite(holds).sum())} rehearsal simulations "
              f"failed with an error" + (f", and {check_errors} on the check shapes" if check_errors else "")
              + " (counted as not held)", file=sys.stderr)
    held = np.flatnonzero(firmly == 1.0)[: int(want)]
    loose = np.flatnonzero((holds == 1.0) & (firmly != 1.0))  # held, less firmly than asked
    order = np.concatenate([held, loose, np.setdiff1d(np.arange(n), np.concatenate([held, loose]))]).astype(np.int64)
    out = grasps.subset(order)
    metrics = dict(out.metrics, rehearsal_holds=holds[order], rehearsal_firm=firmly[order],
                   rehearsal_rotation_deg=turned[order], rehearsal_checks=checked[order])
    provenance = dict(out.provenance, rehearsal=NO_SHAPE if shape is None else _describe(shape),
                      rehearsal_want=str(int(want)), rehearsal_seed=str(int(seed)), rehearsal_errors=str(errors),
                      rehearsal_tried=str(int(np.isfinite(holds).sum())),
                      rehearsal_firm_rotation_deg=firm_text(firm),
                      rehearsal_clouds=str(1 + len(check_shapes)),
                      rehearsal_check_shapes="none" if not check_shapes else NOT_BUILT if shape is None else
                      "; ".join(NO_SHAPE if c is None else _describe(c) for c in check_shapes),
                      rehearsal_check_tried=str(check_tried), rehearsal_check_errors=str(check_errors))
    # the method names what was done: without a shape nothing was tried, the order is the set's
    method = grasps.method if shape is None else (f"{grasps.method}+rehearse" if grasps.method else "rehearse")
    return dataclasses.replace(out, method=method, metrics=metrics, provenance=provenance)


def failed_checks(gs: GraspSet) -> int:
    """How many of a rehearsed set's grasps held on the rehearsal's shape but failed a check shape."""
    return int(np.sum(gs.metrics.get("rehearsal_checks", np.zeros(0)) == 0.0))


def _describe(shape) -> str:
    return f"{shape.name}: {shape.source}, {len(shape.hulls)} convex parts"


def _run_checked(grasps: GraspSet, shape, checks: list, want: int, firm: float | None, config, workers: int
                 ) -> tuple[dict, dict, int, int, int]:
    """(records on ``shape`` {index: record} up to the decision at least, {index: held on every
    check shape} for each grasp that held on ``shape`` up to it, the deciding index, simulations
    and simulation errors on the check shapes). The grasps run on ``shape`` in the set's order,
    counting an unchecked hold as held, until the decision; the holds up to it are then checked
    (all of them on the first check shape, those that held there on the next, ...); where one
    fails, the decision moves on and the grasps not yet run continue. Without check shapes, one
    run."""
    from touchgrasp.sim import batch

    n = len(grasps)
    records: dict[int, dict] = {}
    passed: dict[int, bool] = {}
    check_tried = check_errors = 0
    while True:
        missing = [i for i in range(n) if i not in records]
        if missing and _decided(records, n, want, firm, passed) is None:
            # run the grasps not yet run, in order, until the decision (the ones run stay)
            def enough(part: dict, missing=missing) -> bool:
                merged = {**records, **{missing[j]: r for j, r in part.items()}}
                return _decided(merged, n, want, firm, passed) is not None

            todo = grasps if len(missing) == n else grasps.subset(missing)
            part = batch.run_in_order(todo, shape, enough, config, workers=workers)
            records.update({missing[j]: dict(r, index=missing[j]) for j, r in part.items()})
        last = _decided(records, n, want, firm, passed)
        if last is None:  # the pool returns a record for every grasp it was given: a bug if not
            raise SimulationError(f"the rehearsal of {grasps.object} / {grasps.task} stopped before it was decided")
        todo = [i for i in range(last + 1) if records[i]["success"] and i not in passed] if checks else []
        if not todo:
            return records, passed, last, check_tried, check_errors
        for i in todo:
            passed[i] = True
        for check in checks:  # each check shape in turn, on the grasps that held on the ones before
            todo = [i for i in todo if passed[i]]
            if not todo:
                break
            got = batch.run_in_order(grasps.subset(todo), check, lambda r, k=len(todo): len(r) == k, config,
                                     workers=workers)
            for j, i in enumerate(todo):
                passed[i] = bool(got[j]["success"])
                check_errors += bool(got[j].get("error"))
            check_tried += len(todo)


def _decided(records: dict, n: int, want: int, firm: float | None = None, passed: dict | None = None) -> int | None:
    """The index of the grasp that decides a rehearsal once ``records`` ({index: record}) hold
    every grasp up to it: the ``want``-th to hold (firmly, with a ``firm`` bound; and, where
    ``passed`` {index: bool} says it failed a check shape, not at all) in the set's order, or the
    last grasp; None while one before it is still missing. A hold not yet checked counts."""
    held = 0
    for i in range(n):
        if i not in records:
            return None
        held += _holds(records[i], firm) and (passed is None or passed.get(i, True))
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


def check_clouds(clouds) -> int:
    """The number of clouds a rehearsal rebuilds shapes from (1: the rehearsal's shape alone), a
    clear error unless it is a whole number >= 1."""
    from touchgrasp.errors import TouchgraspError, check_count

    try:
        return check_count(clouds, "the number of rehearsal clouds (--clouds, --rehearse-clouds)")
    except TouchgraspError as e:  # the rehearsal's errors are SimulationErrors, as its callers catch them
        raise SimulationError(str(e)) from None


def firm_text(firm: float | None) -> str:
    """The bound as the provenance ``rehearsal_firm_rotation_deg`` records it (exact: ``--resume``
    compares it), ``none`` without one."""
    return "none" if firm is None else repr(float(firm))


def rehearse_file(path, objects_dir=None, want: int = 1, config: SimConfig | None = None, workers: int = 1,
                  seed: int = 0, default_objects_dir=None, shapes: dict | None = None,
                  firm_rotation_deg: float | None = None, clouds: int = 1) -> GraspSet:
    """The grasp set at ``path`` rehearsed on the shape rebuilt from a full cloud (``CLOUD_POINTS``
    surface samples, ``seed``) of its object (found as ``touchgrasp evaluate`` finds it). The
    cloud stands for a full scan: only the cloud and its normals reach the shape. ``shapes``: a
    cache {(object file, cloud seed): SimObject or None} shared by the sets of one object. The
    provenance ``rehearsed_from_sha256`` names the file rehearsed. ``firm_rotation_deg``: as
    rehearse's. ``clouds``: with more than 1, the shapes of the clouds of seeds ``seed`` + 1 …
    ``seed`` + ``clouds`` - 1 are rehearse's check shapes."""
    from touchgrasp.io import file_sha256
    from touchgrasp.shapes import PROVENANCE_KEY as SHAPE_KEY, ShapeMismatchError
    from touchgrasp.sim.object import find_object, object_mesh

    check_dependencies()
    check_firm(firm_rotation_deg)
    clouds = check_clouds(clouds)
    path = Path(path)
    gs = GraspSet.load(path)
    _check_observation(gs, path)
    sha = file_sha256(path)
    try:
        # the file of the shape the set was planned on, not only of its name
        obj = find_object(gs.object, gs.annotation, objects_dir, base=path.parent, default_dir=default_objects_dir,
                          shape=gs.provenance.get(SHAPE_KEY))
        # the object's surface is read once for all its sets, and only where a shape is missing
        shape, checks = rehearsal_shapes(lambda: object_mesh(obj), config, seed, clouds, str(path), shapes,
                                         str(Path(obj).resolve()))
    except (SimulationError, ShapeMismatchError) as e:
        raise type(e)(f"{path}: {e}") from None
    try:
        out = rehearse(gs, shape, want, config, workers, seed, firm_rotation_deg, checks)
    except SimulationError as e:
        raise SimulationError(f"{path}: {e}") from None
    return dataclasses.replace(out, provenance=dict(out.provenance, rehearsed_from_sha256=sha))


def rehearse_folder(grasps_dir, out_dir, objects_dir=None, want: int = 1, config: SimConfig | None = None,
                    workers: int = 1, seed: int = 0, resume: bool = False, overwrite: bool = False,
                    default_objects_dir=None, on_set=None, firm_rotation_deg: float | None = None,
                    clouds: int = 1) -> list[Path]:
    """rehearse_file for every ``*.npz`` of ``grasps_dir`` (sorted) into ``out_dir`` (same names),
    each written when it is done (atomically). ``resume`` keeps the sets already there that were
    rehearsed from the same file (``rehearsed_from_sha256``); another file there is refused
    without ``overwrite``, before any work. ``on_set(name, GraspSet)`` as each set is written.
    ``firm_rotation_deg``, ``clouds``: as rehearse_file's (a resumed set must have been rehearsed
    with the same)."""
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
    clouds = check_clouds(clouds)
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
            state = _rehearsal_state(GraspSet.load(target), file_sha256(f), want, seed, firm, clouds) if resume else None
            if state == "done":
                continue
            if state != "retry":
                raise SimulationError(f"{target}: exists" + (" and is not a rehearsal of " + str(f) + f" with -n {want}, "
                                      f"--seed {seed}, --firm {firm_text(firm)}, --clouds {clouds}" if resume else "") + "; pass overwrite=True (CLI: --force)"
                                      + ("" if resume else " or resume=True (CLI: --resume)"))
        todo.append(f)
    out_dir.mkdir(parents=True, exist_ok=True)
    shapes: dict = {}
    written = []
    for f in todo:
        gs = rehearse_file(f, objects_dir, want, config, workers, seed, default_objects_dir, shapes, firm, clouds)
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


def _rehearsal_state(gs: GraspSet, sha: str, want: int, seed: int, firm: float | None = None,
                     clouds: int = 1) -> str | None:
    """``done`` where ``gs`` is a rehearsal of the file of ``sha`` with these settings, ``retry``
    where it is one whose object had no shape or whose every simulation (on the rehearsal's
    shape, or on its check shapes) failed with an error (tried again), else None (another set).
    The objects folder is not compared: a resumed run must name the same objects."""
    p = gs.provenance
    # a set from before the firm bound (the check shapes) existed was rehearsed without one (on one cloud)
    if (p.get("rehearsed_from_sha256") != sha or p.get("rehearsal_want") != str(int(want))
            or p.get("rehearsal_seed") != str(int(seed))
            or p.get("rehearsal_firm_rotation_deg", "none") != firm_text(firm)
            or p.get("rehearsal_clouds", "1") != str(int(clouds))):
        return None
    all_failed = p.get("rehearsal_tried", "0") != "0" and p.get("rehearsal_errors") == p.get("rehearsal_tried")
    # every simulation on the check shapes failed with an error: no hold could stand, try again
    tried = p.get("rehearsal_check_tried", "0")
    all_failed |= tried != "0" and p.get("rehearsal_check_errors") == tried
    return "retry" if p.get("rehearsal", NO_SHAPE) == NO_SHAPE or all_failed else "done"
