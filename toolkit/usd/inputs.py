"""What ``export-usd`` and ``review`` read besides the grasp file: the object's annotation and
the evaluation report (simulated contacts and per-grasp results).

Report (``touchgrasp evaluate`` writes it; docs/formats.md): a JSON object whose ``grasps`` is
a list with one entry per grasp of the set, in the set's order. Of each entry this module
reads the numbers and booleans (as per-grasp metrics ``sim/<key>``, booleans as 0/1), the lists
of part names (as text notes, and their lengths as metrics ``sim/num_<key>``), ``error`` and the
contacts, given
either as a list of ``{"point": [x,y,z], "normal": [x,y,z], "link": name}`` or as arrays
``{"points": [[x,y,z],...], "normals": [...], "links": [...]}`` (object frame, normals into the
object).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from touchgrasp.errors import TouchgraspError
from touchgrasp.grasps import GraspSet
from touchgrasp.usd.scene import GraspContacts


def bundled_objects_dir() -> Path | None:
    """The folder of the bundled annotated objects, when the package ships them."""
    try:
        import touchgrasp.annotations as pkg
    except ImportError:  # pragma: no cover
        return None
    for attr in ("objects_dir", "OBJECTS_DIR"):
        v = getattr(pkg, attr, None)
        if v is not None:
            v = v() if callable(v) else v
            return Path(v)
    cand = Path(pkg.__file__).parent / "objects"
    return cand if cand.is_dir() else None


def find_annotation(grasps: GraspSet, grasps_path: str | os.PathLike | None = None,
                    objects_dir: str | os.PathLike | None = None) -> Path:
    """The annotation file of a grasp set's object: its ``annotation`` entry, else by name in
    ``objects_dir`` (default: the bundled objects)."""
    from touchgrasp.shapes import PROVENANCE_KEY
    from touchgrasp.sim.object import find_object

    folder = objects_dir if objects_dir is not None else bundled_objects_dir()
    base = Path(grasps_path).parent if grasps_path is not None else None
    # the file of the shape the set was planned on, not only of its name (touchgrasp.shapes)
    path = find_object(grasps.object, grasps.annotation, folder, base=base, shape=grasps.provenance.get(PROVENANCE_KEY))
    if path.suffix not in (".usda", ".usdc", ".usd"):
        raise TouchgraspError(
            f"object {grasps.object!r}: {path} is a bare mesh; export and review need its annotation "
            "(.usda/.usdc with functional areas): pass --objects DIR holding it"
        )
    return path


def load_annotation(grasps: GraspSet, grasps_path=None, objects_dir=None):
    from touchgrasp.dataset import load

    ann = load(find_annotation(grasps, grasps_path, objects_dir))
    if grasps.task and grasps.task not in ann.tasks:
        raise TouchgraspError(
            f"object {ann.name!r} has no task {grasps.task!r} (tasks: {', '.join(ann.tasks)}); "
            "is this the annotation the grasps were made for?"
        )
    return ann


def _contacts_of(entry: dict, where: str) -> GraspContacts | None:
    c = entry.get("contacts")
    if c is None:
        return None
    try:
        if isinstance(c, dict):
            P = np.asarray(c.get("points", []), dtype=np.float64).reshape(-1, 3)
            N = np.asarray(c.get("normals", []), dtype=np.float64).reshape(-1, 3)
            links = [str(s) for s in c.get("links", [])] or None
        else:
            P = np.asarray([x["point"] for x in c], dtype=np.float64).reshape(-1, 3)
            N = np.asarray([x["normal"] for x in c], dtype=np.float64).reshape(-1, 3)
            links = [str(x.get("link", "")) for x in c] if c and "link" in c[0] else None
    except (KeyError, TypeError, ValueError) as e:
        raise TouchgraspError(f"{where}: malformed contacts ({e})") from None
    if P.shape != N.shape:
        raise TouchgraspError(f"{where}: {len(P)} contact points but {len(N)} normals")
    return GraspContacts(P, N, links)


SIM_PREFIX = "sim/"
# the note of a grasp a report did not run (evaluate --first): no figures, not a failure
NOT_SIMULATED = "not simulated (the report is of some grasps only: evaluate --first)"


def read_report(path: str | os.PathLike, grasps: GraspSet, prefix: str = SIM_PREFIX, grasps_path=None):
    """(contacts per grasp or None, metrics name -> [N], notes per grasp: name -> text) from an
    evaluation report for ``grasps``; contacts is None when no record carries any.

    Metric names get ``prefix`` (``sim/success``, ``sim/penetration_mm``): the simulation's
    figures never mix with the grasp file's own metrics of the same name (``penetration_mm`` of
    the analytic check). A report of another object or task is refused, and so is one whose
    ``grasps_sha256`` (written by ``touchgrasp evaluate`` on a folder) is not of ``grasps_path``.
    Records are matched by their ``index``: a report of some grasps only (``evaluate --first N``)
    leaves the others NaN, with the note that they were not simulated."""
    path = Path(path)
    if not path.is_file():
        raise TouchgraspError(f"{path}: no such report")
    try:
        report = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise TouchgraspError(f"{path}: not a JSON report ({e})") from None
    entries = report.get("grasps") if isinstance(report, dict) else None
    if not isinstance(entries, list):
        raise TouchgraspError(f"{path}: a report is a JSON object with a 'grasps' list")
    n = len(grasps)
    of = report.get("grasp_set") if isinstance(report.get("grasp_set"), dict) else {}
    for key, mine in (("object", grasps.object), ("task", grasps.task)):
        theirs = of.get(key)
        if theirs is not None and mine and str(theirs) != str(mine):
            raise TouchgraspError(f"{path}: a report of {key} {theirs!r}, the grasp set is of {mine!r}; "
                                  "give the report of this grasp file")
    sha = report.get("grasps_sha256")
    if sha and grasps_path is not None and Path(grasps_path).is_file():
        from touchgrasp.io import file_sha256

        if file_sha256(grasps_path) != sha:
            raise TouchgraspError(f"{path}: simulated another version of {grasps_path} (grasps_sha256 differs); "
                                  "evaluate the file again")
    entries = _by_index(entries, n, path, grasps.object)
    contacts = [None if e is None else _contacts_of(e, f"{path}: grasp {i}") for i, e in enumerate(entries)]
    if all(c is None for c in contacts):
        contacts = None  # a report without contact positions: nothing to draw, not "no contacts"
    flat: list[dict[str, float]] = []
    notes: list[dict[str, str]] = []
    for e in entries:
        values: dict[str, float] = {}
        note: dict[str, str] = {}
        if e is None:  # a grasp the report did not run: no figures, and a note saying why
            flat.append(values)
            notes.append({"error": NOT_SIMULATED})
            continue
        for k, v in e.items():
            if k in ("index", "grasp", "contacts"):
                continue
            if isinstance(v, (bool, int, float)):
                values[k] = float(v)
            elif isinstance(v, list) and all(isinstance(x, str) for x in v):
                note[k] = ", ".join(v) or "none"
                values[f"num_{k}"] = float(len(v))
            elif k == "error" and v:
                note[k] = str(v)
        flat.append(values)
        notes.append(note)
    names: list[str] = []
    for values in flat:
        names += [k for k in values if k not in names]
    # A value a grasp lacks (an errored grasp, a null) is NaN: judged as failing, not as 0.
    metrics = {prefix + k: np.array([v.get(k, np.nan) for v in flat], dtype=np.float64) for k in names}
    return contacts, metrics, notes


def _by_index(entries: list, n: int, path: Path, name: str) -> list:
    """The report's records in the grasp set's order, None for a grasp it does not hold. Records
    without an ``index`` must be one per grasp, in order."""
    if not any(isinstance(e, dict) and "index" in e for e in entries):
        if len(entries) != n:
            raise TouchgraspError(f"{path}: {len(entries)} grasps in the report, {n} in the grasp set "
                                  f"of {name!r}; was it evaluated from this file?")
        return list(entries)
    out: list = [None] * n
    for e in entries:
        i = e.get("index") if isinstance(e, dict) else None
        if not isinstance(i, int) or isinstance(i, bool) or not 0 <= i < n:
            raise TouchgraspError(f"{path}: a record with index {i!r}, the grasp set of {name!r} has {n} grasps; "
                                  "was it evaluated from this file?")
        if out[i] is not None:
            raise TouchgraspError(f"{path}: two records of grasp {i}")
        out[i] = e
    return out


def as_grasp_contacts(found) -> list[GraspContacts]:
    """touchgrasp.quality.contacts.Contacts (per grasp) as the exporter's GraspContacts, each
    contact named by its hand part."""
    from touchgrasp.codes import PARTS

    return [GraspContacts(np.asarray(c.points), np.asarray(c.normals), [PARTS[int(p)] for p in c.parts])
            for c in found]
