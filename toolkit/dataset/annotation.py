"""ObjectAnnotation: one object mesh segmented, per task, into functional areas with codes.

This is the in-memory form every layer exchanges (plain numpy arrays and dataclasses); the USD
store (touchgrasp.dataset.store) reads and writes it. Per task the areas partition the faces:
every face belongs to exactly one area; faces no part should touch sit in an area with code 0.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from touchgrasp.codes import SemanticCode
from touchgrasp.errors import AnnotationError


@dataclass(frozen=True)
class Area:
    """A functional area: a name, its code and the (sorted, unique) indices of its faces."""

    name: str
    code: SemanticCode
    faces: np.ndarray  # [K] int64

    def __post_init__(self) -> None:
        faces = np.unique(np.asarray(self.faces, dtype=np.int64).reshape(-1))
        object.__setattr__(self, "faces", faces)
        object.__setattr__(self, "code", SemanticCode.coerce(self.code))


@dataclass
class Task:
    """One use of the object (e.g. ``hold``, ``open``): its areas, a partition of the faces."""

    name: str
    areas: list[Area]

    def area(self, name: str) -> Area:
        for a in self.areas:
            if a.name == name:
                return a
        raise KeyError(f"task {self.name!r} has no area {name!r}; areas: {[a.name for a in self.areas]}")

    def face_area(self, num_faces: int) -> np.ndarray:
        """[F] int64: the index (into ``areas``) of each face's area; -1 where none (invalid)."""
        out = np.full(num_faces, -1, dtype=np.int64)
        for i, a in enumerate(self.areas):
            out[a.faces] = i
        return out

    @property
    def codes(self) -> list[SemanticCode]:
        return [a.code for a in self.areas]


@dataclass
class ObjectAnnotation:
    """An object mesh (metres, Z up) with per-task functional areas and provenance."""

    name: str
    category: str
    vertices: np.ndarray  # [V,3] float64, metres
    faces: np.ndarray  # [F,3] int64
    tasks: dict[str, Task] = field(default_factory=dict)
    source: str = ""
    license: str = ""
    metadata: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64).reshape(-1, 3)

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def task_names(self) -> list[str]:
        return list(self.tasks)

    def task(self, name: str | None = None) -> Task:
        """The named task; with ``None``, the first (default) task."""
        if not self.tasks:
            raise AnnotationError(f"object {self.name!r} has no tasks")
        if name is None:
            return next(iter(self.tasks.values()))
        try:
            return self.tasks[name]
        except KeyError:
            raise AnnotationError(
                f"object {self.name!r} has no task {name!r}; tasks: {', '.join(self.tasks)}"
            ) from None

    def add_task(self, name: str, areas: Iterable[Area]) -> Task:
        t = Task(name, list(areas))
        self.tasks[name] = t
        return t

    def face_area(self, task: str | None = None) -> np.ndarray:
        return self.task(task).face_area(self.num_faces)

    def face_codes(self, task: str | None = None) -> np.ndarray:
        """[F] int64: the 20-bit code of each face's area for a task."""
        t = self.task(task)
        codes = np.array([int(a.code) for a in t.areas], dtype=np.int64)
        return codes[t.face_area(self.num_faces)]

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    def problems(self) -> list[str]:
        """Every inconsistency found (empty list when valid). The store's validation uses it."""
        from touchgrasp.dataset.categories import CATEGORIES

        errs: list[str] = []
        if self.vertices.shape[0] == 0 or self.faces.shape[0] == 0:
            errs.append("empty mesh (no vertices or no faces)")
        if not np.all(np.isfinite(self.vertices)):
            bad = int(np.argwhere(~np.isfinite(self.vertices).all(axis=1))[0, 0])
            errs.append(f"non-finite vertex coordinate (first at vertex {bad})")
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            errs.append(
                f"face index out of range: indices span {self.faces.min()}..{self.faces.max()} "
                f"but the mesh has {len(self.vertices)} vertices"
            )
        if self.category not in CATEGORIES:
            errs.append(f"unknown category {self.category!r}; known: {', '.join(CATEGORIES)}")
        if not self.tasks:
            errs.append("no tasks (no touchgrasp:area:<task> subset family)")
        F = self.num_faces
        for tname, t in self.tasks.items():
            counts = np.zeros(F, dtype=np.int64)
            for a in t.areas:
                if a.faces.size == 0:
                    errs.append(f"task {tname!r}: area {a.name!r} is empty")
                    continue
                if a.faces.min() < 0 or a.faces.max() >= F:
                    errs.append(f"task {tname!r}: area {a.name!r} has face index out of range 0..{F - 1}")
                    continue
                counts[a.faces] += 1
            if np.any(counts > 1):
                errs.append(
                    f"task {tname!r}: areas overlap (not a partition): {int((counts > 1).sum())} faces in several areas"
                )
            if np.any(counts == 0):
                errs.append(
                    f"task {tname!r}: {int((counts == 0).sum())} faces in no area (not a partition; "
                    "put non-functional faces in an area with code 0)"
                )
            names = [a.name for a in t.areas]
            if len(set(names)) != len(names):
                errs.append(f"task {tname!r}: duplicate area names {names}")
        return errs
