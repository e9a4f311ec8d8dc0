"""A folder of grasp sets in SAPIEN: one report per set, a summary of them all, resumable.

What a split's evaluation needs: ``python -m touchgrasp.models.evaluate --grasps-out DIR``
writes one grasp set per item (``<object>__<task>.npz``, best first), and the simulated success
of the network's pick is that of each set's first grasp. :func:`evaluate_folder` runs every set
(or its first ``first`` grasps) through :func:`touchgrasp.sim.batch.evaluate_grasps`, writes
``OUT/<set>.json`` and ``.csv`` as ``touchgrasp evaluate`` does for one file, and
``OUT/summary.json``: per set its grasps and successes and whether its top-1 (row 0) succeeded,
and the totals. Reports are written as each set finishes, so an interrupted run loses at most the
set in progress; ``resume`` keeps the reports already there (made with the same protocol, seed
and selection) and runs the rest. Bad input (an unreadable set, an object not found) is refused
before any work; a set that fails while it runs (a CoACD crash) is recorded with its error, its
grasps counting as failures, and the others go on.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable

from touchgrasp.grasps import GraspSet
from touchgrasp.io import check_writable, file_sha256, write_text_atomic
from touchgrasp.sim.batch import evaluate_grasp_sets, write_report
from touchgrasp.shapes import PROVENANCE_KEY as SHAPE_KEY, ShapeMismatchError
from touchgrasp.sim.object import find_object, load_sim_object
from touchgrasp.sim.scene import SimConfig, SimulationError

FOLDER_SCHEMA = "touchgrasp.sim.folder/1"
SUMMARY_NAME = "summary.json"


def _selection(n: int, first: int | None) -> list[int]:
    return list(range(n if first is None else min(int(first), n)))


def _reusable(report_path: Path, config: SimConfig, seed: int, expected: list[int], grasps_sha256: str) -> dict:
    """The report at ``report_path`` if it was made as this run would make it (same protocol, seed,
    selection and grasp file), else an error."""
    try:
        report = json.loads(report_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise SimulationError(f"{report_path}: unreadable report ({e}); remove it or pass --force") from None
    same = (report.get("protocol") == json.loads(json.dumps(config.to_dict())) and report.get("seed") == int(seed)
            and [g.get("index") for g in report.get("grasps", [])] == expected)
    if not same:
        raise SimulationError(f"{report_path}: made with another protocol, seed or --first; pass --force to replace it")
    if report.get("grasps_sha256") != grasps_sha256:
        raise SimulationError(f"{report_path}: made from another version of its grasp set; pass --force to replace it")
    return report


def _count(entry: dict, report: dict) -> None:
    ok = [bool(g["success"]) for g in report["grasps"]]
    entry.update(num_grasps=len(ok), num_success=sum(ok), top1_success=bool(ok and ok[0]),
                 num_errors=sum(1 for g in report["grasps"] if g.get("error")), error=None)


def load_objects(paths: list, config: SimConfig, seed: int, threads: int) -> dict:
    """Each distinct object of ``paths`` loaded once: {path: SimObject, or the SimulationError
    that loading it raised}. A new object's CoACD decomposition takes 1-20 s of one core (it runs
    in a child process), the bulk of a first evaluation of new objects, so up to ``threads``
    objects are loaded at once; the CoACD cache makes the result independent of the order."""
    unique = list(dict.fromkeys(paths))

    def one(path):
        try:
            return load_sim_object(path, config, seed=seed)
        except SimulationError as e:
            return e

    if threads <= 1 or len(unique) <= 1:
        return {p: one(p) for p in unique}
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(threads, len(unique))) as pool:
        return dict(zip(unique, pool.map(one, unique)))


def grasp_files(grasps_dir: Path) -> list[Path]:
    """The ``*.npz`` grasp sets of a folder, sorted by name; an error for no folder or no set."""
    if not grasps_dir.is_dir():
        raise SimulationError(f"{grasps_dir}: not a folder of grasp sets")
    files = sorted(grasps_dir.glob("*.npz"))
    if not files:
        raise SimulationError(f"{grasps_dir}: no grasp set (*.npz) in this folder")
    return files


def evaluate_folder(
    grasps_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    objects_dir: str | os.PathLike | None = None,
    config: SimConfig | None = None,
    workers: int | None = None,
    seed: int = 0,
    hand_urdf: str | os.PathLike | None = None,
    first: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
    on_set: Callable[[str, dict], None] | None = None,
    default_objects_dir: str | os.PathLike | None = None,
) -> dict:
    """Evaluate every ``*.npz`` grasp set of ``grasps_dir`` (sorted by name) into ``out_dir``;
    returns the summary (also written to ``out_dir/summary.json``). ``first``: only each set's
    first grasps. ``on_set(name, entry)`` is called as each set finishes (progress).
    ``default_objects_dir``: searched by name without ``objects_dir`` (find_object).

    Bad input is refused before any work: an unreadable set, an object that cannot be found, an
    existing report without ``resume`` or ``overwrite``. A set that fails while it runs (CoACD
    or the simulation) is recorded with its error and the others go on."""
    grasps_dir, out_dir = Path(grasps_dir), Path(out_dir)
    files = grasp_files(grasps_dir)
    if first is not None and int(first) < 1:
        raise SimulationError(f"--first must be at least 1, found {first}")
    if out_dir.exists() and not out_dir.is_dir():
        raise SimulationError(f"{out_dir}: exists and is not a folder (a folder of grasp sets writes a folder of reports)")
    config = config or SimConfig()
    jobs = []
    meshes: dict = {}  # each object file's surface read once for the shape checks
    for f in files:
        gs = GraspSet.load(f)
        try:
            path = find_object(gs.object, gs.annotation, objects_dir, base=f.parent, default_dir=default_objects_dir,
                               shape=gs.provenance.get(SHAPE_KEY), meshes=meshes)
        except (SimulationError, ShapeMismatchError) as e:  # which of the folder's sets, not only which object
            raise type(e)(f"{f}: {e}") from None
        jobs.append((f, gs, path, _selection(len(gs), first)))
    summary_path = out_dir / SUMMARY_NAME
    for f, *_ in jobs:
        for path in (out_dir / f"{f.stem}.json", out_dir / f"{f.stem}.csv"):
            if not (resume and path.exists()):
                check_writable(path, overwrite)
    if not resume:
        check_writable(summary_path, overwrite)
    out_dir.mkdir(parents=True, exist_ok=True)
    entries: list[dict] = []
    pending = []  # (entry, the set's selection, its object's path): the sets to simulate
    for f, gs, object_path, chosen in jobs:
        report_path = out_dir / f"{f.stem}.json"
        entry: dict = {"name": f.stem, "object": gs.object, "task": gs.task}
        entries.append(entry)
        if resume and report_path.exists():
            _count(entry, _reusable(report_path, config, seed, chosen, file_sha256(f)))
            continue
        pending.append((len(entries) - 1, gs if len(chosen) == len(gs) else gs.subset(chosen), object_path))
    total = sum(len(gs) for _, gs, _ in pending)
    n_workers = max(1, min(os.cpu_count() or 1, total)) if workers is None else int(workers)
    # the objects' CoACD as parallel as the simulation (workers=0, in this process: one at a time)
    objects = load_objects([p for _, _, p in pending], config, seed, n_workers)
    to_run: list[tuple[int, GraspSet, object]] = []  # (entry, the set's selection, its SimObject)
    for k, gs, object_path in pending:
        obj = objects[object_path]
        if isinstance(obj, SimulationError):  # CoACD failed on this object: the set is recorded, the rest run
            entries[k].update(num_grasps=len(gs), num_success=0, top1_success=False, num_errors=len(gs), error=str(obj))
            continue
        to_run.append((k, gs, obj))

    def done(j: int, report: dict) -> None:
        k = to_run[j][0]
        f = jobs[k][0]
        # which grasp file the report is of, so that a resume never reuses a stale one
        report["grasps_sha256"] = file_sha256(f)
        write_report(report, out_dir / f"{f.stem}.json", overwrite=True)
        _count(entries[k], report)
        if on_set is not None:
            on_set(f.stem, entries[k])

    for entry in entries:  # the sets already settled (resumed, or failed to load) first
        if "error" in entry and on_set is not None:
            on_set(entry["name"], entry)
    if to_run:
        # one pool for every set: a worker's start-up (~1.4 s) is paid once, not per set
        evaluate_grasp_sets([(gs, obj) for _, gs, obj in to_run], config, workers=n_workers, seed=seed,
                            hand_urdf=hand_urdf, on_report=done)
    sets = entries
    n_grasps = sum(s["num_grasps"] for s in sets)
    n_ok = sum(s["num_success"] for s in sets)
    n_top = sum(bool(s["top1_success"]) for s in sets)
    summary = {
        "schema": FOLDER_SCHEMA,
        "seed": int(seed),
        "first": None if first is None else int(first),
        "protocol": config.to_dict(),
        "summary": {
            "num_sets": len(sets),
            "num_failed_sets": sum(1 for s in sets if s["error"]),
            "num_grasps": n_grasps,
            "num_success": n_ok,
            "success_rate": n_ok / n_grasps if n_grasps else None,
            "top1_success": n_top,
            "top1_success_rate": n_top / len(sets),
        },
        "sets": sets,
    }
    write_text_atomic(summary_path, json.dumps(summary, indent=1, allow_nan=False) + "\n", overwrite=True)
    return summary
