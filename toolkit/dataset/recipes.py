"""Annotation by script: a TOML (or YAML) recipe → an ObjectAnnotation (docs/annotation.md).

A recipe names the mesh (a path relative to the recipe, or ``ycb:NAME`` under the YCB root),
its units and pose normalisation, the category, and per task an ordered list of areas, each a
selector (touchgrasp.dataset.selectors) and a code. Areas are applied in order; an area only
takes faces an earlier area already holds when it names that area in ``take_from``. Whatever no
area takes falls into the task's code-0 area (``rest``, default name "rest").

Errors are RecipeError (an AnnotationError) that start with ``recipe.toml:LINE:`` and name the
task and area.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from touchgrasp.codes import CodeError, SemanticCode
from touchgrasp.dataset.annotation import Area, ObjectAnnotation
from touchgrasp.dataset.categories import CATEGORIES
from touchgrasp.dataset.selectors import MeshFaces, SelectorError, describe, select
from touchgrasp.errors import AnnotationError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
_TOP_KEYS = {"name", "category", "source", "license", "mesh", "tasks", "metadata"}
_MESH_KEYS = {"path", "units", "scale", "center", "align", "rotate_deg", "translate"}
_TASK_KEYS = {"areas", "rest"}
_AREA_KEYS = {"name", "code", "parts", "intentions", "select", "take_from"}


class RecipeError(AnnotationError):
    """A recipe that cannot be turned into an annotation; the message names file and line."""


@dataclass
class Recipe:
    path: Path
    text: str
    data: dict

    # ---------------------------------------------------------------- where things are
    def _lines(self) -> list[str]:
        return self.text.splitlines()

    @property
    def is_yaml(self) -> bool:
        return self.path.suffix in (".yaml", ".yml")

    def line_of_key(self, key: str, table: str | None = None) -> int | None:
        """1-based line of ``key = ...`` (inside ``[table]`` when given; YAML: ``key:``)."""
        if self.is_yaml:
            pat = re.compile(rf"^\s*{re.escape(key)}\s*:")
            start = 0
            if table is not None:
                start = next((i for i, l in enumerate(self._lines()) if re.match(rf"^{re.escape(table)}\s*:", l)), 0)
            for i, line in enumerate(self._lines()[start:], start + 1):
                if pat.match(line):
                    return i
            return None
        current = None
        for i, line in enumerate(self._lines(), 1):
            s = line.strip()
            if s.startswith("["):
                current = s.strip("[] ")
                continue
            if re.match(rf"{re.escape(key)}\s*=", s) and (table is None or current == table):
                return i
        return None

    def line_of_task(self, task: str) -> int | None:
        if self.is_yaml:
            pat = re.compile(rf"^\s+[\"']?{re.escape(task)}[\"']?\s*:")
        else:
            pat = re.compile(rf"^\s*\[\[?\s*tasks\.[\"']?{re.escape(task)}[\"']?(\.areas)?\s*\]\]?")
        for i, line in enumerate(self._lines(), 1):
            if pat.match(line):
                return i
        return None

    def line_of_area(self, task: str, index: int, name: str | None) -> int | None:
        """Line of the ``index``-th ``[[tasks.<task>.areas]]`` header, else of its name."""
        pat = re.compile(rf"^\s*\[\[\s*tasks\.[\"']?{re.escape(task)}[\"']?\.areas\s*\]\]")
        seen = -1
        for i, line in enumerate(self._lines(), 1):
            if pat.match(line):
                seen += 1
                if seen == index:
                    return i
        if name is not None:
            pat = re.compile(rf"\bname\s*[=:]\s*[\"']?{re.escape(str(name))}[\"']?\s*(#.*)?$")
            for i, line in enumerate(self._lines(), 1):
                if pat.search(line):
                    return i
        return self.line_of_task(task)

    def error(self, message: str, line: int | None = None) -> RecipeError:
        where = f"{self.path}:{line}" if line else f"{self.path}"
        return RecipeError(f"{where}: {message}")

    def area_error(self, task: str, index: int, name, message: str) -> RecipeError:
        label = f"area {name!r}" if name else f"area #{index + 1}"
        return self.error(f"task {task!r}, {label}: {message}", self.line_of_area(task, index, name))


def read_recipe(path: str | os.PathLike) -> Recipe:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RecipeError(f"{path}: no such recipe file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise RecipeError(f"{path}: cannot read the recipe ({e})") from None
    if path.suffix in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            line = mark.line + 1 if mark is not None else "?"
            raise RecipeError(f"{path}:{line}: not valid YAML ({str(e).splitlines()[0]})") from None
        if not isinstance(data, dict):
            raise RecipeError(f"{path}: a recipe is a mapping of keys (category, mesh, tasks)")
    else:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            m = re.search(r"line (\d+)", str(e))
            raise RecipeError(f"{path}:{m.group(1) if m else '?'}: not valid TOML ({e})") from None
    r = Recipe(path, text, data)
    extra = set(data) - _TOP_KEYS
    if extra:
        k = sorted(extra)[0]
        raise r.error(
            f"unknown key(s) {', '.join(sorted(extra))}; allowed: {', '.join(sorted(_TOP_KEYS))}",
            r.line_of_key(k) or r.line_of_task(k),
        )
    return r


# ------------------------------------------------------------------------------- the mesh
def resolve_mesh_path(recipe: Recipe, ycb_root: str | os.PathLike | None) -> tuple[Path, dict]:
    """The mesh file a recipe names, and the YCB meta.json contents when it is a YCB object."""
    mesh = recipe.data.get("mesh")
    if not isinstance(mesh, dict) or "path" not in mesh:
        raise recipe.error("a recipe needs a [mesh] table with 'path'", recipe.line_of_task("mesh"))
    src = str(mesh["path"])
    line = recipe.line_of_key("path", "mesh")
    if src.startswith("ycb:"):
        if ycb_root is None:
            from touchgrasp.paths import ycb_root as default_root

            ycb_root = default_root()
        if ycb_root is None:
            raise recipe.error(
                f"mesh {src!r} needs the YCB root: pass --ycb-root or set TOUCHGRASP_YCB_ROOT", line
            )
        folder = Path(ycb_root) / src[4:]
        path = folder / "mesh.obj"
        if not path.is_file():
            raise recipe.error(f"mesh {src!r}: {path} does not exist", line)
        meta_file = folder / "meta.json"
        meta = json.loads(meta_file.read_text()) if meta_file.is_file() else {}
        return path, meta
    path = (recipe.path.parent / src).resolve()
    if not path.is_file():
        raise recipe.error(f"mesh file {src!r} does not exist (looked for {path})", line)
    return path, {}


def _principal_axes(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Rows: the surface's principal axes, largest spread first, signs fixed, right-handed."""
    tri = vertices[faces]
    w = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    c = tri.mean(axis=1)
    mean = (w[:, None] * c).sum(0) / w.sum()
    d = c - mean
    cov = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / w.sum()
    vals, vecs = np.linalg.eigh(cov)
    axes = vecs[:, ::-1].T.copy()
    for k in range(2):
        # The farther extreme of the surface along each axis is on its positive side.
        p = (vertices - mean) @ axes[k]
        if -p.min() > p.max():
            axes[k] = -axes[k]
    axes[2] = np.cross(axes[0], axes[1])
    return axes


def _principal_axes_z(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Rows: a rotation about Z putting the surface's largest horizontal spread along x."""
    flat = vertices.copy()
    flat[:, 2] = 0.0
    tri = flat[faces]
    w = np.linalg.norm(np.cross(vertices[faces][:, 1] - vertices[faces][:, 0],
                                vertices[faces][:, 2] - vertices[faces][:, 0]), axis=1)
    c = tri.mean(axis=1)[:, :2]
    mean = (w[:, None] * c).sum(0) / w.sum()
    d = c - mean
    cov = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / w.sum()
    _, vecs = np.linalg.eigh(cov)
    x = np.array([vecs[0, 1], vecs[1, 1], 0.0])
    p = (vertices[:, :2] - mean) @ x[:2]
    if -p.min() > p.max():
        x = -x
    z = np.array([0.0, 0.0, 1.0])
    return np.stack([x, np.cross(z, x), z])


def load_recipe_mesh(recipe: Recipe, ycb_root=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Vertices (metres, normalised pose) and faces of a recipe's mesh, plus provenance."""
    import trimesh

    path, meta = resolve_mesh_path(recipe, ycb_root)
    mesh = recipe.data["mesh"]
    extra = set(mesh) - _MESH_KEYS
    if extra:
        raise recipe.error(
            f"[mesh]: unknown key(s) {', '.join(sorted(extra))}; allowed: {', '.join(sorted(_MESH_KEYS))}",
            recipe.line_of_key(sorted(extra)[0], "mesh"),
        )
    try:
        tm = trimesh.load(path, force="mesh", process=True, validate=False)
    except Exception as e:  # trimesh raises many types for unreadable files
        raise recipe.error(f"mesh {path.name}: cannot be read ({e})", recipe.line_of_key("path", "mesh")) from None
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise recipe.error(f"mesh {path.name}: no triangles", recipe.line_of_key("path", "mesh"))
    v = np.asarray(tm.vertices, dtype=np.float64)
    f = np.asarray(tm.faces, dtype=np.int64)

    if "units" in mesh and "scale" in mesh:
        raise recipe.error("[mesh]: give 'units' or 'scale', not both", recipe.line_of_key("scale", "mesh"))
    if "units" in mesh:
        if mesh["units"] not in UNITS:
            raise recipe.error(
                f"[mesh]: unknown units {mesh['units']!r}; known: {', '.join(UNITS)}",
                recipe.line_of_key("units", "mesh"),
            )
        v = v * UNITS[mesh["units"]]
    elif "scale" in mesh:
        v = v * float(mesh["scale"])

    align = mesh.get("align", "none")
    if align == "principal":
        v = v @ _principal_axes(v, f).T
    elif align == "principal_z":
        v = v @ _principal_axes_z(v, f).T
    elif align != "none":
        raise recipe.error(f"[mesh]: align must be 'none', 'principal' or 'principal_z', found {align!r}",
                           recipe.line_of_key("align", "mesh"))
    if "rotate_deg" in mesh:
        from scipy.spatial.transform import Rotation

        R = Rotation.from_euler("xyz", np.asarray(mesh["rotate_deg"], float), degrees=True).as_matrix()
        v = v @ R.T
    center = mesh.get("center", "none")
    if center == "bbox":
        v = v - 0.5 * (v.min(0) + v.max(0))
    elif center == "centroid":
        tri = v[f]
        w = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        v = v - (w[:, None] * tri.mean(1)).sum(0) / w.sum()
    elif center != "none":
        raise recipe.error(f"[mesh]: center must be 'none', 'bbox' or 'centroid', found {center!r}",
                           recipe.line_of_key("center", "mesh"))
    if "translate" in mesh:
        v = v + np.asarray(mesh["translate"], float)
    prov = {
        "mesh_source": str(mesh["path"]),
        "mesh_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "meta": meta,
    }
    return v, f, prov


# ------------------------------------------------------------------------------ the areas
def _area_code(recipe: Recipe, task: str, k: int, spec: dict) -> SemanticCode:
    name = spec.get("name")
    has_code = "code" in spec
    has_names = "parts" in spec or "intentions" in spec
    if has_code == has_names:
        raise recipe.area_error(task, k, name, "give either 'code' or 'parts'/'intentions'")
    try:
        if has_code:
            return SemanticCode.coerce(spec["code"])
        return SemanticCode.from_parts(spec.get("parts", []), spec.get("intentions", []))
    except CodeError as e:
        raise recipe.area_error(task, k, name, str(e)) from None


def annotate(recipe: Recipe | str | os.PathLike, ycb_root=None) -> ObjectAnnotation:
    """Build the annotation a recipe describes (nothing is written)."""
    r = recipe if isinstance(recipe, Recipe) else read_recipe(recipe)
    d = r.data
    category = d.get("category")
    if category is None:
        raise r.error(f"no 'category' key; give one of {', '.join(CATEGORIES)}", None)
    if category not in CATEGORIES:
        raise r.error(f"unknown category {category!r}; known: {', '.join(CATEGORIES)}",
                      r.line_of_key("category"))
    tasks = d.get("tasks")
    if not isinstance(tasks, dict) or not tasks:
        raise r.error("a recipe needs at least one task ([[tasks.<name>.areas]])")
    vertices, faces, prov = load_recipe_mesh(r, ycb_root)
    meta = prov.pop("meta")
    ann = ObjectAnnotation(
        name=str(d.get("name", r.path.stem)),
        category=category,
        vertices=vertices,
        faces=faces,
        source=str(d.get("source", meta.get("source", prov["mesh_source"]))),
        license=str(d.get("license", meta.get("license", ""))),
        metadata={"recipe": r.path.name, **prov, **{str(k): str(v) for k, v in d.get("metadata", {}).items()}},
    )
    for tname, tspec in tasks.items():
        ann.add_task(tname, _task_areas(r, tname, tspec, vertices, faces))
    problems = ann.problems()
    if problems:
        raise r.error("; ".join(problems))
    return ann


def _task_areas(r: Recipe, tname: str, tspec, vertices, faces) -> list[Area]:
    if not isinstance(tspec, dict) or not isinstance(tspec.get("areas"), list) or not tspec["areas"]:
        raise r.error(f"task {tname!r} needs a list of areas ([[tasks.{tname}.areas]])",
                      r.line_of_task(tname))
    extra = set(tspec) - _TASK_KEYS
    if extra:
        raise r.error(f"task {tname!r}: unknown key(s) {', '.join(sorted(extra))}; allowed: areas, rest",
                      r.line_of_task(tname))
    F = len(faces)
    mesh = MeshFaces(vertices, faces, base_dir=r.path.parent)
    owner = np.full(F, -1, dtype=np.int64)
    names: list[str] = []
    codes: list[SemanticCode] = []
    for k, spec in enumerate(tspec["areas"]):
        name = spec.get("name") if isinstance(spec, dict) else None
        if not isinstance(spec, dict) or not isinstance(name, str) or not name:
            raise r.area_error(tname, k, name, "an area needs a 'name' (a string)")
        extra = set(spec) - _AREA_KEYS
        if extra:
            raise r.area_error(tname, k, name, f"unknown key(s) {', '.join(sorted(extra))}; "
                               f"allowed: {', '.join(sorted(_AREA_KEYS))}")
        if name in names:
            raise r.area_error(tname, k, name, "an earlier area has the same name")
        codes.append(_area_code(r, tname, k, spec))
        if "select" not in spec:
            raise r.area_error(tname, k, name, "an area needs a 'select' selector")
        take_from = spec.get("take_from", [])
        take_from = [take_from] if isinstance(take_from, str) else list(take_from)
        for t in take_from:
            if t not in names:
                raise r.area_error(tname, k, name, f"take_from names {t!r}, not an earlier area "
                                   f"of this task (earlier: {names})")
        try:
            mask = select(spec["select"], mesh)
        except SelectorError as e:
            raise r.area_error(tname, k, name, str(e)) from None
        if not mask.any():
            raise r.area_error(tname, k, name, f"selector selects nothing: {describe(spec['select'])}")
        free = owner == -1
        for t in take_from:
            free |= owner == names.index(t)
        new = mask & free
        if not new.any():
            held = sorted({names[i] for i in owner[mask] if i >= 0})
            raise r.area_error(tname, k, name, f"every face it selects belongs to earlier area(s) "
                               f"{held}; add take_from = {held} to take them")
        owner[new] = k
        names.append(name)
        mesh.areas = {n: owner == i for i, n in enumerate(names)}
    for i, n in enumerate(names):
        if not (owner == i).any():
            raise r.area_error(tname, i, n, "all its faces were taken by later areas (take_from)")
    rest_name = tspec.get("rest", "rest")
    areas = [Area(n, c, np.flatnonzero(owner == i)) for i, (n, c) in enumerate(zip(names, codes))]
    if (owner == -1).any():
        if rest_name in names:
            raise r.error(f"task {tname!r}: the code-0 area name {rest_name!r} is also an area's "
                          "name; set rest = \"...\" to another name", r.line_of_task(tname))
        areas.append(Area(str(rest_name), SemanticCode(0), np.flatnonzero(owner == -1)))
    return areas


def area_table(ann: ObjectAnnotation) -> list[dict]:
    """Per task and area: face count and share of the surface area (for --check)."""
    tri = ann.vertices[ann.faces]
    w = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = w.sum()
    rows = []
    for t in ann.tasks.values():
        for a in t.areas:
            rows.append({
                "task": t.name,
                "area": a.name,
                "code": str(a.code),
                "faces": int(a.faces.size),
                "share": float(w[a.faces].sum() / total) if total > 0 else 0.0,
            })
    return rows
