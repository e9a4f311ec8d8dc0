"""Small annotated objects for the model tests, built here with trimesh (no bundled data)."""
from __future__ import annotations

import numpy as np
import trimesh

from touchgrasp.codes import SemanticCode
from touchgrasp.dataset.annotation import Area, ObjectAnnotation


def _annotate(name, category, mesh, rules):
    """rules: [(area name, code parts, predicate on face normals and centres)] then the rest."""
    n, c = mesh.face_normals, mesh.triangles_center
    left = np.ones(len(mesh.faces), dtype=bool)
    areas = []
    for area, parts, pred in rules:
        sel = pred(n, c) & left
        left &= ~sel
        areas.append(Area(area, SemanticCode.from_parts(parts, ["firmly_touch"]), np.flatnonzero(sel)))
    areas.append(Area("rest", SemanticCode(0), np.flatnonzero(left)))
    ann = ObjectAnnotation(name, category, mesh.vertices, mesh.faces, source="test", license="CC0")
    ann.add_task("hold", areas)
    return ann


def toy_objects(n: int = 3) -> list[ObjectAnnotation]:
    out = []
    for i in range(n):
        s = 1.0 + 0.15 * i
        box = trimesh.creation.box([0.06 * s, 0.04 * s, 0.10 * s]).subdivide().subdivide()
        box.apply_translation([0.0, 0.0, 0.05 * s])
        out.append(_annotate(f"toy_box_{i}", "box", box, [
            ("top", ["thumb_distal", "index_distal"], lambda n, c: n[:, 2] > 0.9),
        ]))
        cyl = trimesh.creation.cylinder(radius=0.03 * s, height=0.12 * s, sections=24).subdivide()
        out.append(_annotate(f"toy_can_{i}", "can", cyl, [
            ("body", ["thumb_distal", "index_distal", "middle_distal", "palm"], lambda n, c: (np.abs(n[:, 2]) < 0.5) & (c[:, 0] > 0)),
        ]))
    return out[:n]


def test_toys_are_valid_annotations():
    for ann in toy_objects(3):
        assert ann.problems() == []
