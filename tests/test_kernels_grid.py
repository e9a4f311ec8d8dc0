"""SDFGrid: exact at the nodes, bounded interpolation error, gradients close to the exact ones."""
from __future__ import annotations

import numpy as np
import torch
import trimesh

from test_kernels_reference import signed_brute
from touchgrasp.kernels import MeshSDF, SDFGrid


def sphere(radius=0.05):
    m = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_grid_nodes_hold_the_exact_signed_distance():
    v, f = sphere()
    grid = MeshSDF(v, f).grid(resolution=9, padding=0.01)
    r = grid.resolution[0]
    idx = np.stack(np.meshgrid(*[np.arange(r)] * 3, indexing="ij"), -1).reshape(-1, 3)
    nodes = grid.origin.double().numpy() + idx * grid.spacing.double().numpy()
    ref = signed_brute(torch.tensor(nodes), v, f)[0].numpy()
    np.testing.assert_allclose(grid.values.reshape(-1).numpy(), ref, atol=2e-6)
    # sampling at a node returns the node value
    np.testing.assert_allclose(grid.sample(torch.tensor(nodes, dtype=torch.float32)).numpy(),
                               ref, atol=2e-6)


def test_trilinear_error_is_within_a_cell_and_gradients_follow_the_field():
    v, f = sphere()
    sdf = MeshSDF(v, f)
    grid = sdf.grid(resolution=32, padding=0.01)
    h = float(grid.spacing.max())
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.058, 0.058, size=(400, 3))
    p = torch.tensor(pts, dtype=torch.float32, requires_grad=True)
    approx = grid.sample(p)
    ref = signed_brute(torch.tensor(pts), v, f)[0].numpy()
    err = np.abs(approx.detach().numpy() - ref)
    # a 1-Lipschitz field blended from corners at most a half cell diagonal away
    assert err.max() <= 0.5 * np.sqrt(3) * h
    (g,) = torch.autograd.grad(approx.sum(), p)
    exact = sdf.query(p.detach().clone().requires_grad_(True))
    q = p.detach().clone().requires_grad_(True)
    (g_exact,) = torch.autograd.grad(sdf.query(q).distance.sum(), q)
    away = np.linalg.norm(pts, axis=1) > 0.02  # off the medial point of the sphere
    cos = torch.nn.functional.cosine_similarity(g, g_exact, dim=1).numpy()[away]
    assert np.median(cos) > 0.99 and cos.min() > 0.8
    assert exact.distance.shape == approx.shape


def test_outside_the_grid_adds_the_distance_to_the_box():
    v, f = sphere()
    grid = MeshSDF(v, f).grid(resolution=16, padding=0.005)
    p = torch.tensor([[0.5, 0.0, 0.0], [0.0, -0.3, 0.0]])
    ref = signed_brute(p.double(), v, f)[0].numpy()
    np.testing.assert_allclose(grid.sample(p).numpy(), ref, atol=2e-3)
    assert isinstance(grid, SDFGrid)
