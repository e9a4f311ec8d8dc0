"""Summaries of a folder of annotation files: listing, per-file validation, statistics."""
from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from touchgrasp.dataset.annotation import ObjectAnnotation
from touchgrasp.dataset.store import _read, find_annotations
from touchgrasp.errors import TouchgraspError


@dataclass
class FileReport:
    path: Path
    annotation: ObjectAnnotation | None
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def annotation_files(target: str | os.PathLike) -> list[Path]:
    """A single annotation file, or every one under a folder; error when there is none."""
    target = Path(target)
    if target.is_file():
        return [target]
    if not target.exists():
        raise TouchgraspError(f"{target}: no such file or folder")
    files = find_annotations(target)
    if not files:
        raise TouchgraspError(f"{target}: no annotation files (.usda, .usdc) in this folder")
    return files


def validate_files(files: list[Path], progress=None) -> list[FileReport]:
    """Read and check every file; duplicate object names across files are problems too."""
    reports = []
    for p in progress(files) if progress else files:
        ann, problems = _read(Path(p))
        reports.append(FileReport(Path(p), ann if not problems else None, problems))
    seen: dict[str, Path] = {}
    for r in reports:
        if r.annotation is None:
            continue
        other = seen.setdefault(r.annotation.name, r.path)
        if other != r.path:
            r.problems.append(f"object name {r.annotation.name!r} is also used by {other}")
    return reports


def stats(anns: list[ObjectAnnotation]) -> dict:
    """Objects per category, tasks and areas, code histogram, face counts."""
    faces = np.array([a.num_faces for a in anns], dtype=np.int64)
    per_cat = Counter(a.category for a in anns)
    tasks = Counter(t for a in anns for t in a.tasks)
    codes = Counter(str(ar.code) for a in anns for t in a.tasks.values() for ar in t.areas)
    n_areas = [len(t.areas) for a in anns for t in a.tasks.values()]
    return {
        "objects": len(anns),
        "categories": dict(sorted(per_cat.items())),
        "tasks": dict(sorted(tasks.items())),
        "areas": int(sum(n_areas)),
        "areas_per_task": {
            "min": int(min(n_areas, default=0)),
            "mean": float(np.mean(n_areas)) if n_areas else 0.0,
            "max": int(max(n_areas, default=0)),
        },
        "codes": dict(codes.most_common()),
        "faces": {
            "total": int(faces.sum()),
            "min": int(faces.min()) if faces.size else 0,
            "mean": float(faces.mean()) if faces.size else 0.0,
            "max": int(faces.max()) if faces.size else 0,
        },
    }
