"""Hand-object contacts read from the simulation, grouped by code part, and what they mean.

Owns: reading ``scene.get_contacts()`` into arrays (positions, normals into the object,
normal impulses, separations, the code part of the hand link), ε on them (the quality
package's Ferrari–Canny ε, behind :func:`simulated_epsilon`), code satisfaction in
simulation (which parts the code requires versus which touch) and penetration.

Conventions: a contact point counts when its separation is below ``SimConfig.contact_distance``;
penetration is ``max(0, -separation)`` over the hand-object points; normals point into the
object (the direction the hand pushes), as touchgrasp.quality expects.
"""
from __future__ import annotations

import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from touchgrasp.codes import PARTS, SemanticCode


@dataclass
class SimContacts:
    """Hand-object contact points of one instant."""

    points: np.ndarray  # [K,3] world = object frame at rest
    normals: np.ndarray  # [K,3] unit, into the object
    impulses: np.ndarray  # [K] normal impulse of the last step, N s
    separations: np.ndarray  # [K] m, negative = penetration
    parts: np.ndarray  # [K] int64 index into PARTS, -1 for links of no part
    links: list[str]  # [K] hand link names

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def within(self, distance: float) -> "SimContacts":
        keep = self.separations < distance
        return SimContacts(
            self.points[keep], self.normals[keep], self.impulses[keep], self.separations[keep],
            self.parts[keep], [l for l, k in zip(self.links, keep) if k],
        )

    @property
    def penetration(self) -> float:
        """Deepest penetration (m), 0 without overlap."""
        return float(max(0.0, -float(self.separations.min()))) if len(self) else 0.0

    def parts_in_contact(self) -> list[str]:
        idx = sorted(set(int(p) for p in self.parts if p >= 0))
        return [PARTS[i] for i in idx]


def read_contacts(sim_scene) -> SimContacts:
    """Every hand-object contact point SAPIEN reports for the last step."""
    hand = sim_scene.hand
    body_entity = sim_scene.body.entity
    pts, nrm, imp, sep, parts, links = [], [], [], [], [], []
    part_index = {p: i for i, p in enumerate(PARTS)}
    for c in sim_scene.contacts():
        e0, e1 = c.bodies[0].entity, c.bodies[1].entity
        if e0 is body_entity and hand.is_hand_entity(e1):
            hand_entity, sign = e1, 1.0
        elif e1 is body_entity and hand.is_hand_entity(e0):
            hand_entity, sign = e0, -1.0
        else:
            continue
        # SAPIEN's normal points from the second body into the first: kept when the object is
        # the first body, flipped otherwise, so it always points from the hand into the object.
        part = hand.part_of_entity(hand_entity)
        for p in c.points:
            pts.append(np.asarray(p.position, dtype=np.float64))
            nrm.append(sign * np.asarray(p.normal, dtype=np.float64))
            imp.append(float(np.linalg.norm(p.impulse)))
            sep.append(float(p.separation))
            parts.append(part_index[part] if part is not None else -1)
            links.append(hand_entity.name)
    if not pts:
        z = np.zeros((0, 3))
        return SimContacts(z, z.copy(), np.zeros(0), np.zeros(0), np.zeros(0, np.int64), [])
    pts_a = np.array(pts)
    # PhysX lists contact pairs in no fixed order: sort the points so that everything derived
    # from them (merging, ε, sums) is the same whenever the physics is.
    r = np.round(pts_a, 7)
    order = np.lexsort((np.array(sep), r[:, 2], r[:, 1], r[:, 0]))
    return SimContacts(
        pts_a[order], np.array(nrm)[order], np.array(imp)[order], np.array(sep)[order],
        np.array(parts, np.int64)[order], [links[i] for i in order],
    )


def simulated_epsilon(contacts: SimContacts, center: np.ndarray, radius: float, mu: float) -> float:
    """Ferrari–Canny ε (L1, 8 friction-cone edges) of simulated contacts; −1 without closure.

    Contacts within ``MERGE_DISTANCE`` of an earlier one are dropped first: PhysX reports up to
    four points per touching patch, nearly the same wrenches, and the 6-D hull's cost grows
    fast with the number of points (27 contacts: ~0.2 s; 11: ~50 ms on 2 CPU cores).
    """
    if len(contacts) < 2:
        return -1.0
    p, n = _merge_close(contacts.points, contacts.normals, MERGE_DISTANCE)
    return float(epsilon_module().epsilon(p, n, mu=mu, num_edges=8, torque_scale=radius, center=center))


def epsilon_module():
    """touchgrasp.quality.epsilon, without running touchgrasp.quality's ``__init__``.

    The quality package's ``__init__`` imports its metrics, which import torch (seconds per
    worker process); ``epsilon.py`` itself needs only numpy and scipy. Where the package is
    already loaded (the parent process, tests) its module is used; elsewhere the same file is
    loaded on its own under a private name.
    """
    loaded = sys.modules.get("touchgrasp.quality.epsilon")
    if loaded is not None:
        return loaded
    name = "touchgrasp.sim._quality_epsilon"
    module = sys.modules.get(name)
    if module is None:
        package = importlib.util.find_spec("touchgrasp.quality")  # imports only `touchgrasp`
        path = Path(list(package.submodule_search_locations)[0]) / "epsilon.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
    return module


MERGE_DISTANCE = 0.008  # m: ε moves by ~3% against all points (bench), the hull time by 4x


def _merge_close(points: np.ndarray, normals: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Greedy, order-preserving: keep a point unless it lies within ``tol`` of a kept one."""
    keep: list[int] = []
    for i in range(len(points)):
        if not keep or np.min(np.linalg.norm(points[keep] - points[i], axis=1)) > tol:
            keep.append(i)
    return points[keep], normals[keep]


def code_satisfaction(contacts: SimContacts, code: SemanticCode, annotation=None, task: str | None = None) -> dict:
    """Code parts required versus in contact; with an annotation, on the right area.

    Without an annotation a required part is satisfied when it touches the object. With one,
    it must touch a face whose area's code includes that part; a part touching an area whose
    code excludes it is a wrong contact (GUIDE §5).
    """
    code = SemanticCode.coerce(code)
    required = list(code.parts)
    touching = contacts.parts_in_contact()
    satisfied: list[str]
    wrong: list[str] = []
    if annotation is not None and len(contacts):
        face_codes = annotation.face_codes(task)
        face = _closest_faces(annotation, contacts.points)
        ok_parts, wrong_set = set(), set()
        for k in range(len(contacts)):
            pi = int(contacts.parts[k])
            if pi < 0:
                continue
            part = PARTS[pi]
            if SemanticCode(int(face_codes[face[k]])).touches(part):
                ok_parts.add(part)
            else:
                wrong_set.add(part)
        satisfied = [p for p in required if p in ok_parts]
        wrong = sorted(wrong_set - ok_parts, key=PARTS.index)
    else:
        satisfied = [p for p in required if p in touching]
    return {
        "parts_required": required,
        "parts_in_contact": touching,
        "parts_satisfied": satisfied,
        "parts_missing": [p for p in required if p not in satisfied],
        "wrong_contact_parts": wrong,
        "code_satisfaction": (len(satisfied) / len(required)) if required else None,
    }


_MESH_CACHE: dict[int, object] = {}


def _closest_faces(annotation, points: np.ndarray) -> np.ndarray:
    import trimesh

    # One trimesh per annotation (its spatial index is the slow part), kept while it lives.
    key = id(annotation)
    cached = _MESH_CACHE.get(key)
    if cached is None or cached[0] is not annotation:
        _MESH_CACHE.clear()
        cached = (annotation, annotation.to_trimesh())
        _MESH_CACHE[key] = cached
    _, _, tri = trimesh.proximity.closest_point(cached[1], np.asarray(points, dtype=np.float64))
    return np.asarray(tri, dtype=np.int64)


def part_forces(contacts: SimContacts, timestep: float) -> dict[str, float]:
    """Normal force (N) per code part: the step's impulse over the time step."""
    out: dict[str, float] = {}
    for pi, imp in zip(contacts.parts, contacts.impulses):
        if pi >= 0:
            out[PARTS[pi]] = out.get(PARTS[pi], 0.0) + float(imp) / timestep
    return {p: round(out[p], 6) for p in PARTS if p in out}
