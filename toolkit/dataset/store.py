"""The USD annotation store: one ObjectAnnotation per ``.usda``/``.usdc`` file.

Layout (GUIDE §3; docs/formats.md shows a real file)::

    /Object                 Xform, defaultPrim; touchgrasp:name|category|source|license
                            attributes, customData touchgrasp:metadata, LabelsAPI class=category
    /Object/Mesh            Mesh (triangles, point3f metres), uniform displayColor of task 1
    /Object/Mesh/<subset>   GeomSubset, family touchgrasp:area:<task>, elementType face,
                            familyType partition; touchgrasp:areaName, touchgrasp:code (int),
                            touchgrasp:codeText, primvars:displayColor, LabelsAPI part=area name

Stage metadata: metersPerUnit 1, upAxis Z. Task and area order are the authored child order of
the subsets. Points are stored as float32 (the USD point type): a round trip returns the
vertices rounded to float32. The same annotation always gives the same bytes (no timestamps,
sorted dictionaries), so generated datasets can be rebuilt and compared file for file.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from touchgrasp.codes import MAX_CODE, SemanticCode
from touchgrasp.dataset.annotation import Area, ObjectAnnotation, Task
from touchgrasp.errors import AnnotationError, TouchgraspError
from touchgrasp.io import atomic_path

FAMILY_PREFIX = "touchgrasp:area:"
ROOT_PATH = "/Object"
MESH_PATH = "/Object/Mesh"
SUFFIXES = (".usda", ".usdc", ".usd")

_ROOT_ATTRS = ("name", "category", "source", "license")
_IDENT_RE = re.compile(r"[^A-Za-z0-9_]")
_TASK_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

# Distinct, readable colours for functional areas; code-0 areas are grey.
_PALETTE = np.array(
    [
        [0.90, 0.30, 0.25],
        [0.20, 0.55, 0.90],
        [0.95, 0.70, 0.15],
        [0.35, 0.75, 0.35],
        [0.65, 0.40, 0.85],
        [0.10, 0.75, 0.75],
        [0.90, 0.45, 0.70],
        [0.55, 0.40, 0.25],
    ]
)
_GREY = np.array([0.62, 0.62, 0.62])


def area_colors(areas: list[Area]) -> np.ndarray:
    """[K,3] RGB in 0..1, one per area: grey for code 0, else the palette in area order."""
    out = np.empty((len(areas), 3))
    k = 0
    for i, a in enumerate(areas):
        if a.code.is_empty:
            out[i] = _GREY
        else:
            out[i] = _PALETTE[k % len(_PALETTE)]
            k += 1
    return out


def subset_prim_name(task: str, area: str, taken: set[str]) -> str:
    """A valid, unique USD prim name for an area's subset (the area name itself is an attribute)."""
    base = _IDENT_RE.sub("_", f"{task}__{area}") or "area"
    if base[0].isdigit():
        base = "_" + base
    name, k = base, 1
    while name in taken:
        name = f"{base}_{k}"
        k += 1
    taken.add(name)
    return name


def _import_pxr():
    from pxr import Sdf, Usd, UsdGeom, UsdSemantics, Vt

    return Sdf, Usd, UsdGeom, UsdSemantics, Vt


# ------------------------------------------------------------------------------------- save
def save(ann: ObjectAnnotation, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write ``ann`` to ``path`` (.usda text or .usdc binary), atomically.

    Raises AnnotationError if the annotation is invalid (it is checked before writing) and
    TouchgraspError if ``path`` exists and ``overwrite`` is False.
    """
    path = Path(path)
    if path.suffix not in SUFFIXES:
        raise AnnotationError(f"{path}: unknown USD extension {path.suffix!r}; use .usda or .usdc")
    problems = ann.problems()
    problems += [
        f"task name {t!r} is not an identifier (letters, digits, '_'; USD family names need it)"
        for t in ann.tasks
        if not _TASK_RE.match(t)
    ]
    if problems:
        raise AnnotationError(f"object {ann.name!r} not saved to {path}: " + "; ".join(problems))
    layer = _build_layer(ann, path.suffix)
    with atomic_path(path, overwrite=overwrite) as tmp:
        if not layer.Export(str(tmp)):
            raise TouchgraspError(f"{path}: USD could not write the file")
    return path


def _build_layer(ann: ObjectAnnotation, suffix: str):
    Sdf, Usd, UsdGeom, UsdSemantics, Vt = _import_pxr()
    # An anonymous layer with the target's format; Export writes it without a registry entry,
    # so saving the same path twice never sees a cached old layer.
    layer = Sdf.Layer.CreateAnonymous("touchgrasp" + (".usda" if suffix == ".usd" else suffix))
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)

    root = UsdGeom.Xform.Define(stage, ROOT_PATH)
    stage.SetDefaultPrim(root.GetPrim())
    rp = root.GetPrim()
    for key in _ROOT_ATTRS:
        rp.CreateAttribute(f"touchgrasp:{key}", Sdf.ValueTypeNames.String, custom=True).Set(
            str(getattr(ann, key))
        )
    if ann.metadata:
        rp.SetCustomDataByKey(
            "touchgrasp:metadata", {str(k): str(v) for k, v in sorted(ann.metadata.items())}
        )
    labels = UsdSemantics.LabelsAPI.Apply(rp, "class")
    labels.CreateLabelsAttr().Set(Vt.TokenArray([ann.category]))

    mesh = UsdGeom.Mesh.Define(stage, MESH_PATH)
    pts = np.ascontiguousarray(ann.vertices, dtype=np.float32)
    mesh.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(ann.num_faces, 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr().Set(
        Vt.IntArray.FromNumpy(np.ascontiguousarray(ann.faces.reshape(-1), dtype=np.int32))
    )
    mesh.CreateSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr().Set(UsdGeom.Tokens.rightHanded)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mesh.CreateExtentAttr().Set(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))

    first = ann.task()
    face_rgb = area_colors(first.areas)[first.face_area(ann.num_faces)].astype(np.float32)
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.uniform
    )
    pv.Set(Vt.Vec3fArray.FromNumpy(face_rgb))

    taken: set[str] = set()
    for tname, task in ann.tasks.items():
        family = FAMILY_PREFIX + tname
        colors = area_colors(task.areas)
        for area, rgb in zip(task.areas, colors):
            sub = UsdGeom.Subset.Define(
                stage, f"{MESH_PATH}/{subset_prim_name(tname, area.name, taken)}"
            )
            sub.CreateElementTypeAttr().Set(UsdGeom.Tokens.face)
            sub.CreateFamilyNameAttr().Set(family)
            sub.CreateIndicesAttr().Set(
                Vt.IntArray.FromNumpy(np.ascontiguousarray(area.faces, dtype=np.int32))
            )
            sp = sub.GetPrim()
            sp.CreateAttribute("touchgrasp:areaName", Sdf.ValueTypeNames.String, custom=True).Set(
                area.name
            )
            sp.CreateAttribute("touchgrasp:code", Sdf.ValueTypeNames.Int, custom=True).Set(
                int(area.code)
            )
            sp.CreateAttribute("touchgrasp:codeText", Sdf.ValueTypeNames.String, custom=True).Set(
                str(area.code)
            )
            sp.CreateAttribute(
                "primvars:displayColor", Sdf.ValueTypeNames.Color3fArray, custom=True
            ).Set(Vt.Vec3fArray.FromNumpy(rgb.reshape(1, 3).astype(np.float32)))
            part = UsdSemantics.LabelsAPI.Apply(sp, "part")
            part.CreateLabelsAttr().Set(Vt.TokenArray([area.name]))
        UsdGeom.Subset.SetFamilyType(mesh, family, UsdGeom.Tokens.partition)
    return layer


# ------------------------------------------------------------------------------------- load
def load(path: str | os.PathLike) -> ObjectAnnotation:
    """Read and validate an annotation file; AnnotationError naming the file and every problem."""
    ann, problems = _read(Path(path))
    if problems:
        raise AnnotationError(f"{path}: " + "; ".join(problems))
    assert ann is not None
    return ann


def check(path: str | os.PathLike) -> list[str]:
    """Every problem of an annotation file (empty when it loads cleanly); never raises for bad data."""
    return _read(Path(path))[1]


def _read(path: Path) -> tuple[ObjectAnnotation | None, list[str]]:
    if not path.is_file():
        return None, ["no such file"]
    if path.suffix not in SUFFIXES:
        return None, [f"not a USD file (extension {path.suffix!r}; expected .usda or .usdc)"]
    Sdf, Usd, UsdGeom, UsdSemantics, Vt = _import_pxr()
    from pxr import Tf

    try:
        # Anonymous: read from disk every time, never from the layer registry's cache.
        layer = Sdf.Layer.OpenAsAnonymous(str(path))
    except Tf.ErrorException as e:
        return None, [f"not a readable USD file (truncated or another format): {_first_line(e)}"]
    if layer is None:
        return None, ["not a readable USD file (truncated or another format)"]
    stage = Usd.Stage.Open(layer)

    root = stage.GetDefaultPrim()
    if not root:
        return None, ["no defaultPrim (expected /Object)"]
    mesh_prim = root.GetChild("Mesh")
    if not mesh_prim or not mesh_prim.IsA(UsdGeom.Mesh):
        if str(root.GetPath()) == "/World":  # touchgrasp export-usd writes scenes under /World
            return None, ["a scene (defaultPrim /World, as touchgrasp export-usd writes), not an object "
                          "annotation (defaultPrim /Object with its Mesh)"]
        return None, [f"no Mesh under the defaultPrim (expected {root.GetPath()}/Mesh)"]
    mesh = UsdGeom.Mesh(mesh_prim)

    problems: list[str] = []
    pts = mesh.GetPointsAttr().Get()
    counts = mesh.GetFaceVertexCountsAttr().Get()
    idx = mesh.GetFaceVertexIndicesAttr().Get()
    vertices = np.asarray(pts, dtype=np.float64).reshape(-1, 3) if pts else np.zeros((0, 3))
    counts = np.asarray(counts, dtype=np.int64) if counts else np.zeros(0, np.int64)
    idx = np.asarray(idx, dtype=np.int64) if idx else np.zeros(0, np.int64)
    if counts.size and np.any(counts != 3):
        return None, [f"mesh {mesh_prim.GetPath()} is not all triangles (face vertex counts {sorted(set(counts.tolist()))[:5]})"]
    if idx.size != 3 * counts.size:
        return None, [
            f"mesh {mesh_prim.GetPath()}: {idx.size} face vertex indices for {counts.size} triangles"
        ]
    faces = idx.reshape(-1, 3)

    meta = {}
    for key in _ROOT_ATTRS:
        attr = root.GetAttribute(f"touchgrasp:{key}")
        meta[key] = str(attr.Get()) if attr and attr.Get() is not None else ""
    extra = root.GetCustomDataByKey("touchgrasp:metadata") or {}

    tasks: dict[str, Task] = {}
    for sub in UsdGeom.Subset.GetAllGeomSubsets(mesh):
        family = sub.GetFamilyNameAttr().Get() or ""
        if not family.startswith(FAMILY_PREFIX):
            continue
        tname = family[len(FAMILY_PREFIX):]
        sp = sub.GetPrim()
        aname_attr = sp.GetAttribute("touchgrasp:areaName")
        aname = aname_attr.Get() if aname_attr else None
        if not aname:
            aname = sub.GetPath().name
        where = f"task {tname!r}, area {aname!r}"
        if sub.GetElementTypeAttr().Get() != UsdGeom.Tokens.face:
            problems.append(f"{where}: elementType is {sub.GetElementTypeAttr().Get()!r}, expected 'face'")
            continue
        code_attr = sp.GetAttribute("touchgrasp:code")
        value = code_attr.Get() if code_attr else None
        if value is None:
            problems.append(f"{where}: no touchgrasp:code attribute")
            continue
        if isinstance(value, bool) or not isinstance(value, int):
            problems.append(f"{where}: touchgrasp:code must be an int, found {type(value).__name__}")
            continue
        if not 0 <= value <= MAX_CODE:
            problems.append(f"{where}: code {value} is outside 20 bits (0..{MAX_CODE})")
            continue
        code = SemanticCode.from_int(value)
        text_attr = sp.GetAttribute("touchgrasp:codeText")
        text = text_attr.Get() if text_attr else None
        if text is None:
            problems.append(f"{where}: no touchgrasp:codeText attribute (expected {str(code)!r})")
        elif text != str(code):
            problems.append(
                f"{where}: codeText {text!r} disagrees with code {int(code)} (= {str(code)!r})"
            )
        indices = sub.GetIndicesAttr().Get()
        faces_of = np.asarray(indices, dtype=np.int64) if indices else np.zeros(0, np.int64)
        if faces_of.size and np.unique(faces_of).size != faces_of.size:
            problems.append(f"{where}: repeated face indices")
        tasks.setdefault(tname, Task(tname, [])).areas.append(Area(aname, code, faces_of))

    for tname in tasks:
        family = FAMILY_PREFIX + tname
        ftype = UsdGeom.Subset.GetFamilyType(mesh, family)
        if ftype != UsdGeom.Tokens.partition:
            problems.append(f"task {tname!r}: familyType is {ftype!r}, expected 'partition'")
        ok, reason = UsdGeom.Subset.ValidateFamily(mesh, UsdGeom.Tokens.face, family)
        if not ok:
            problems.append(f"task {tname!r}: family {family} is not a valid partition: {reason.strip()}")

    ann = ObjectAnnotation(
        name=meta["name"] or path.stem,
        category=meta["category"],
        vertices=vertices,
        faces=faces,
        tasks=tasks,
        source=meta["source"],
        license=meta["license"],
        metadata={str(k): str(v) for k, v in dict(extra).items()},
    )
    problems.extend(p for p in ann.problems() if p not in problems)
    return ann, problems


def _first_line(e: Exception) -> str:
    text = str(e).strip().splitlines()
    return text[-1].strip() if text else type(e).__name__


def find_annotations(folder: str | os.PathLike) -> list[Path]:
    """Annotation files directly in ``folder`` or below, sorted by path."""
    folder = Path(folder)
    if not folder.is_dir():
        raise TouchgraspError(f"{folder}: not a folder")
    return sorted(p for p in folder.rglob("*") if p.suffix in SUFFIXES and p.is_file()
                  and not p.name.startswith("."))
