"""self_collision_loss (Warp kernel, CPU here) against the dense torch formula, values and gradients."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from touchgrasp.kernels import LossConfig, self_collision_loss, semantic_losses
from touchgrasp.kernels import losses as losses_mod


def reference(centers, radii, pairs, mu=1.0):
    """Eq. 5 written out with dense gathers, in the dtype given (the former implementation)."""
    pairs = torch.as_tensor(pairs, dtype=torch.int64)
    radii = torch.as_tensor(radii, dtype=centers.dtype)
    if pairs.numel() == 0:
        return centers.new_zeros(centers.shape[0])
    ci, cj = centers[:, pairs[:, 0]], centers[:, pairs[:, 1]]
    dist = torch.sqrt(((ci - cj) ** 2).sum(-1) + 1e-12)
    delta = radii[pairs[:, 0]] + radii[pairs[:, 1]]
    w = mu if isinstance(mu, float) else torch.as_tensor(mu, dtype=centers.dtype)
    return (w * torch.relu(delta - dist)).sum(-1)


def random_spheres(b, k, p, seed, dtype=torch.float32, spread=0.05):
    g = torch.Generator().manual_seed(seed)
    centers = (torch.rand(b, k, 3, generator=g, dtype=torch.float64) * spread).to(dtype)
    radii = (0.004 + 0.008 * torch.rand(k, generator=g, dtype=torch.float64)).to(dtype)
    pairs = torch.randint(0, k, (p, 2), generator=g)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    return centers, radii, pairs


def check(centers, radii, pairs, mu, rtol=1e-5, atol=1e-6, gtol=1e-4):
    """Values and gradients (of a per-grasp weighted sum) of the kernel against float64 torch."""
    b = centers.shape[0]
    c = centers.detach().clone().requires_grad_(True)
    loss = self_collision_loss(c, radii, pairs, mu)
    assert loss.shape == (b,) and loss.dtype == centers.dtype
    c64 = centers.detach().double().requires_grad_(True)
    mu64 = mu if isinstance(mu, float) else torch.as_tensor(mu).double()
    ref = reference(c64, radii.double(), pairs, mu64)
    np.testing.assert_allclose(loss.detach().double().numpy(), ref.detach().numpy(),
                               rtol=rtol, atol=atol)
    weights = torch.linspace(0.5, 2.0, b, dtype=torch.float64)
    (g,) = torch.autograd.grad((loss * weights.to(loss.dtype)).sum(), c)
    (g_ref,) = torch.autograd.grad((ref * weights).sum(), c64)
    assert g.dtype == centers.dtype and torch.isfinite(g).all()
    np.testing.assert_allclose(g.double().numpy(), g_ref.numpy(), rtol=gtol, atol=gtol)
    return loss, ref


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("mu", ["scalar", "per_pair", "list"])
def test_random_spheres_match_the_torch_formula(dtype, mu):
    # the Shadow Hand's sizes: 103 spheres, 3150 pairs (more pairs than the kernel's stride)
    centers, radii, pairs = random_spheres(6, 103, 3200, seed=1, dtype=dtype)
    p = pairs.shape[0]
    weights = {"scalar": 2.5,
               "per_pair": torch.linspace(0.1, 3.0, p, dtype=dtype),
               "list": np.linspace(0.1, 3.0, p).tolist()}[mu]
    loss, ref = check(centers, radii, pairs, weights)
    assert (ref > 0).all(), "the test leaves grasps without overlap"


@pytest.mark.parametrize("p", [1, 7, 63, 64, 65, 200])
def test_pair_counts_around_the_thread_stride(p):
    centers, radii, _ = random_spheres(5, 12, 1, seed=p, spread=0.02)
    g = torch.Generator().manual_seed(100 + p)
    pairs = torch.randint(0, 12, (p, 2), generator=g)
    check(centers, radii, pairs, 1.0)


def test_coincident_centres_and_self_pairs_have_finite_gradients():
    centers, radii, _ = random_spheres(3, 6, 1, seed=2)
    centers[:, 1] = centers[:, 0]          # coincident centres, overlapping by r0 + r1 - 1e-6
    centers[0, 4] = centers[0, 3]          # coincident in one grasp only
    pairs = torch.tensor([[0, 1], [1, 0], [3, 4], [2, 2], [0, 5], [4, 3]])
    loss, ref = check(centers, radii, pairs, 1.0)
    # grasp 1: pair (0, 1) twice + the self-pair (2, 2) at least
    assert loss[1] >= 2 * (radii[0] + radii[1]) + 2 * radii[2] - 1e-5


def test_empty_pairs_and_empty_batch():
    centers, radii, _ = random_spheres(4, 5, 1, seed=3)
    c = centers.clone().requires_grad_(True)
    for pairs in (torch.zeros(0, 2, dtype=torch.int64), [], np.zeros((0, 2), dtype=np.int32)):
        out = self_collision_loss(c, radii, pairs, 1.0)
        assert out.shape == (4,) and torch.all(out == 0)
    out = self_collision_loss(torch.zeros(0, 5, 3, requires_grad=True), radii,
                              torch.tensor([[0, 1]]), 1.0)
    assert out.shape == (0,)
    out.sum().backward()


def test_no_overlap_is_zero_with_zero_gradient():
    centers = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [0.0, 0.2, 0]]], requires_grad=True)
    loss = self_collision_loss(centers, torch.full((3,), 0.01), torch.tensor([[0, 1], [1, 2]]))
    assert loss.item() == 0.0
    loss.sum().backward()
    assert torch.all(centers.grad == 0)


def test_no_grad_gives_the_same_values_and_nan_propagates():
    centers, radii, pairs = random_spheres(4, 20, 150, seed=4)
    c = centers.clone().requires_grad_(True)
    with torch.no_grad():
        quiet = self_collision_loss(c, radii, pairs, 1.0)
    torch.testing.assert_close(quiet, self_collision_loss(c, radii, pairs, 1.0).detach())
    centers[2, pairs[0, 0]] = float("nan")
    out = self_collision_loss(centers, radii, pairs, 1.0)
    assert torch.isnan(out[2]) and torch.isfinite(out[[0, 1, 3]]).all()


def test_pair_indices_are_checked_on_cpu():
    centers, radii, _ = random_spheres(2, 5, 1, seed=5)
    for bad in ([[0, 5]], [[-1, 2]]):
        with pytest.raises(ValueError, match="pair indices"):
            self_collision_loss(centers, radii, torch.tensor(bad), 1.0)
    with pytest.raises(ValueError, match=r"\[P,2\]"):
        self_collision_loss(centers, radii, torch.tensor([0, 1, 2]), 1.0)


def test_differentiable_radii_and_weights_take_the_torch_formula():
    centers, radii, pairs = random_spheres(3, 10, 60, seed=6, spread=0.03)
    r = radii.clone().requires_grad_(True)
    mu = torch.linspace(0.5, 1.5, pairs.shape[0]).requires_grad_(True)
    loss = self_collision_loss(centers, r, pairs, mu)
    (gr, gm) = torch.autograd.grad(loss.sum(), [r, mu])
    r2, mu2 = radii.clone().requires_grad_(True), mu.detach().clone().requires_grad_(True)
    ref = reference(centers, r2, pairs, mu2)
    (gr2, gm2) = torch.autograd.grad(ref.sum(), [r2, mu2])
    torch.testing.assert_close(loss, ref)
    torch.testing.assert_close(gr, gr2)
    torch.testing.assert_close(gm, gm2)


def test_semantic_losses_use_the_kernel(monkeypatch):
    centers, radii, pairs = random_spheres(4, 30, 400, seed=7, spread=0.04)
    mu = torch.linspace(0.5, 1.5, pairs.shape[0])

    def no_torch(*a, **k):
        raise AssertionError("the torch fallback ran")

    monkeypatch.setattr(losses_mod, "_self_collision_torch", no_torch)
    c = centers.clone().requires_grad_(True)
    out = semantic_losses(keypoints=torch.zeros(4, 16, 3), sphere_centers=c, sphere_radii=radii,
                          sphere_pairs=pairs, config=LossConfig(mu=mu, lambda_self=3.0))
    torch.testing.assert_close(out["total"], 3.0 * out["self_collision"])
    torch.testing.assert_close(out["self_collision"], reference(centers, radii, pairs, mu),
                               rtol=1e-5, atol=1e-6)
    out["total"].sum().backward()
    assert c.grad is not None and c.grad.abs().sum() > 0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_the_torch_formula():
    centers, radii, pairs = random_spheres(64, 103, 3150, seed=8)
    mu = torch.linspace(0.5, 1.5, pairs.shape[0])
    c = centers.cuda().requires_grad_(True)
    loss = self_collision_loss(c, radii.cuda(), pairs.cuda(), mu.cuda())
    (g,) = torch.autograd.grad(loss.sum(), c)
    c64 = centers.double().requires_grad_(True)
    ref = reference(c64, radii.double(), pairs, mu.double())
    (g_ref,) = torch.autograd.grad(ref.sum(), c64)
    assert loss.device.type == "cuda"
    np.testing.assert_allclose(loss.detach().cpu().double().numpy(), ref.detach().numpy(),
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(g.cpu().double().numpy(), g_ref.numpy(), rtol=1e-4, atol=1e-4)
