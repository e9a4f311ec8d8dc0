"""The kernels on real scanned meshes (YCB, ../shared/assets): distances and signs vs brute force."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from test_kernels_reference import unsigned_brute, winding_number_brute
from touchgrasp.kernels import MeshSDF

# a can, a box, a thin-walled mug and a bowl: curved, flat, and walls a few millimetres thick
OBJECTS = ("005_tomato_soup_can", "003_cracker_box", "025_mug", "024_bowl")


@pytest.mark.shared_assets
@pytest.mark.slow
@pytest.mark.parametrize("name", OBJECTS)
def test_ycb_signed_distance_matches_brute_force(ycb_root, name):
    path = ycb_root / name / "mesh.obj"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    mesh = trimesh.load(path, force="mesh", process=False)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    rng = np.random.default_rng(0)
    # near the surface (the scale of hand contacts) and anywhere in the bounding box
    on, fi = trimesh.sample.sample_surface(mesh, 150, seed=1)
    near = on + np.asarray(mesh.face_normals)[fi] * rng.uniform(-0.004, 0.004, size=(150, 1))
    lo, hi = v.min(0), v.max(0)
    box = rng.uniform(lo, hi, size=(150, 3))
    pts = np.concatenate([near, box])
    dist, _, _, _ = unsigned_brute(torch.tensor(pts), v, f)
    w = winding_number_brute(pts, v, f)
    clear = ((w - 0.5).abs() > 0.2) & (dist > 1e-5)
    ref = torch.where(w > 0.5, -dist, dist)
    p = torch.tensor(pts, dtype=torch.float32)
    for sign in ("normal", "winding"):
        r = MeshSDF(v, f, sign=sign).query(p)
        np.testing.assert_allclose(r.distance.abs().numpy(), dist.numpy(), atol=3e-6)
        agree = (np.sign(r.distance.numpy()) == np.sign(ref.numpy()))[clear.numpy()]
        assert agree.all(), f"{name}, sign={sign}: {int((~agree).sum())} signs differ"
    assert clear.sum() > 250
