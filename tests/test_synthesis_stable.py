"""Stable mode: 64 code-free grasps of which at least half are in force closure, with QM
recomputed from contacts found by trimesh (not the toolkit's distance field)."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from touchgrasp import objects
from touchgrasp.hand import HandModel
from touchgrasp.quality import epsilon, object_center_and_radius
from touchgrasp.synthesis import synthesize


def _independent_qm(gs, ann):
    """QM from the saved grasps with contacts found by trimesh (not the toolkit's SDF)."""
    model = HandModel.shadow()
    mesh = trimesh.Trimesh(ann.vertices, ann.faces, process=False)
    c, r = object_center_and_radius(ann.vertices, ann.faces)
    st = model.forward(torch.tensor(gs.q), torch.tensor(gs.R), torch.tensor(gs.T))
    pts = st.contact_points.double().numpy()
    out = []
    for b in range(len(gs)):
        closest, dist, tri = trimesh.proximity.closest_point(mesh, pts[b])
        inside = mesh.contains(pts[b])
        near = (dist <= 0.005) | inside
        out.append(epsilon(closest[near], -mesh.face_normals[tri[near]], torque_scale=r, center=c))
    return np.array(out)


@pytest.mark.slow
def test_stable_mode_gives_force_closure():
    ann = objects.generate("bottle", seed=0)
    gs = synthesize(ann, None, num=64, seed=0, mode="stable")
    assert gs.method == "optimise/stable" and int(gs.code) == 0
    qm = _independent_qm(gs, ann)
    assert np.mean(qm > 0) >= 0.5
    assert np.mean(gs.metrics["qm"] > 0) >= 0.5
