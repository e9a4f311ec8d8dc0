"""semantic_losses and its terms against formulas evaluated on brute-force distances."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from test_kernels_areas import P, brute_regions, keypoints_near, object_with_areas, random_masks
from test_kernels_reference import signed_brute, unsigned_brute
from touchgrasp.kernels import (
    TERMS,
    AreaSet,
    BatchedAreaSet,
    BatchedMeshSDF,
    LossConfig,
    MeshSDF,
    angle_loss,
    self_collision_loss,
    semantic_losses,
)

B, S, K, J, C = 5, 48, 8, 24, 6


def hand_inputs(seed=0, dtype=torch.float32):
    v, f, areas = object_with_areas()
    rng = np.random.default_rng(seed)
    g = torch.Generator().manual_seed(seed)
    kp = torch.tensor(keypoints_near(v, B, seed), dtype=dtype)
    surface = torch.tensor(rng.normal(size=(B, S, 3)) * 0.045, dtype=dtype)  # many inside
    q = (torch.rand(B, J, generator=g, dtype=torch.float64) * 3 - 1.5).to(dtype)
    lower = torch.full((J,), -1.0, dtype=dtype)
    upper = torch.linspace(0.2, 1.2, J, dtype=dtype)
    centers = (torch.rand(B, K, 3, generator=g, dtype=torch.float64) * 0.04).to(dtype)
    radii = torch.linspace(0.006, 0.012, K, dtype=dtype)
    pairs = torch.tensor([[0, 1], [0, 5], [2, 3], [2, 7], [4, 6], [1, 7], [3, 3 + 2]])
    contacts = torch.tensor(rng.normal(size=(B, C, 3)) * 0.05, dtype=dtype)
    contact_mask = torch.tensor(rng.uniform(size=(B, C)) < 0.7)
    return (v, f, areas), dict(keypoints=kp, surface_points=surface, q=q, q_lower=lower,
                               q_upper=upper, sphere_centers=centers, sphere_radii=radii,
                               sphere_pairs=pairs, contact_points=contacts,
                               contact_mask=contact_mask)


def reference_losses(x, geom, masks, cfg):
    """Eqs. 2-6 written out in float64 over brute-force distances."""
    v, f, areas = geom
    kp = x["keypoints"]
    att, ok_att, rep, ok_rep, _ = brute_regions(kp, v, f, areas, masks, masks.any(1))
    alpha = torch.as_tensor(cfg.alpha, dtype=torch.float64)
    gamma = torch.as_tensor(cfg.gamma, dtype=torch.float64)
    beta = torch.as_tensor(cfg.beta, dtype=torch.float64)
    l_att = (alpha * att * ok_att).sum(1)
    rep_term = torch.log(beta / (rep + cfg.epsilon))
    l_rep = (gamma * torch.where(ok_rep & (rep_term > 0), rep_term, torch.zeros_like(rep))).sum(1)
    q, lo, hi = x["q"], x["q_lower"], x["q_upper"]
    l_angle = (torch.where(q > hi, q - hi, 0 * q) + torch.where(q < lo, lo - q, 0 * q)).sum(1)
    c, r, pr = x["sphere_centers"], x["sphere_radii"], x["sphere_pairs"]
    l_self = torch.zeros(B, dtype=torch.float64)
    for i, j in pr.tolist():
        gap = r[i] + r[j] - (c[:, i] - c[:, j]).norm(dim=-1)
        l_self = l_self + cfg.mu * torch.where(gap > 0, gap, 0 * gap)
    sd = signed_brute(x["surface_points"].reshape(-1, 3), v, f)[0].reshape(B, S)
    l_pen = torch.where(sd < 0, -sd, 0 * sd).sum(1)
    cd = unsigned_brute(x["contact_points"].reshape(-1, 3), v, f)[0].reshape(B, C)
    l_con = (cd * x["contact_mask"]).sum(1)
    out = dict(attraction=l_att, repulsion=l_rep, angle=l_angle, self_collision=l_self,
               penetration=l_pen, contact=l_con)
    out["total"] = (cfg.lambda_attraction * l_att + cfg.lambda_repulsion * l_rep
                    + cfg.lambda_angle * l_angle + cfg.lambda_self * l_self
                    + cfg.lambda_penetration * l_pen + cfg.lambda_contact * l_con)
    return out


DIFFERENTIABLE = ("keypoints", "surface_points", "q", "sphere_centers", "contact_points")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_all_terms_and_gradients_match_the_equations(dtype):
    geom, x = hand_inputs(seed=1, dtype=dtype)
    v, f, areas = geom
    masks = random_masks(len(areas), seed=3)
    # per-part weights, and a beta large enough for the repulsion term to be active
    cfg = LossConfig(alpha=np.linspace(0.5, 1.5, P), gamma=np.linspace(1.0, 2.0, P), beta=0.05,
                     mu=2.0, lambda_contact=0.5)
    for name in DIFFERENTIABLE:
        x[name].requires_grad_(True)
    out = semantic_losses(areas=AreaSet(v, f, areas, masks), sdf=MeshSDF(v, f), config=cfg, **x)
    assert set(out) == set(TERMS) | {"total"}
    x64 = {k: (t.detach().double().requires_grad_(k in DIFFERENTIABLE)
               if t.is_floating_point() else t) for k, t in x.items()}
    ref = reference_losses(x64, geom, masks, cfg)
    for name in ref:
        assert out[name].shape == (B,) and out[name].dtype == dtype
        assert ref[name].abs().sum() > 0, f"the test leaves {name} inactive"
        np.testing.assert_allclose(out[name].detach().double().numpy(), ref[name].detach().numpy(),
                                   rtol=1e-4, atol=1e-5, err_msg=name)
    weights = torch.arange(1, B + 1, dtype=torch.float64)
    grads = torch.autograd.grad((out["total"] * weights.to(dtype)).sum(),
                                [x[n] for n in DIFFERENTIABLE])
    grads_ref = torch.autograd.grad((ref["total"] * weights).sum(), [x64[n] for n in DIFFERENTIABLE])
    for name, g, gr in zip(DIFFERENTIABLE, grads, grads_ref):
        assert g.dtype == dtype
        np.testing.assert_allclose(g.double().numpy(), gr.numpy(), rtol=1e-3, atol=2e-3,
                                   err_msg=name)


def test_batched_objects_and_tasks_in_one_call():
    geom_a, x = hand_inputs(seed=2)
    va, fa, areas_a = geom_a
    vb, fb, areas_b = object_with_areas(subdivisions=1, radius=0.03, num_areas=3)
    masks_a, masks_b = random_masks(len(areas_a), 4), random_masks(3, 5)
    areas = BatchedAreaSet([(va, fa, areas_a, masks_a), (vb, fb, areas_b, masks_b)])
    sdf = BatchedMeshSDF([(va, fa), (vb, fb)])
    index = torch.tensor([0, 1, 1, 0, 1])
    out = semantic_losses(areas=areas, task_index=index, sdf=sdf, object_index=index, **x)
    for k, (geom, masks) in enumerate([(geom_a, masks_a), ((vb, fb, areas_b), masks_b)]):
        sel = index == k
        xs = {n: (t[sel].double() if t.ndim and t.shape[0] == B and n not in ("sphere_radii",)
                  else t.double() if t.is_floating_point() else t) for n, t in x.items()}
        xs["sphere_pairs"] = x["sphere_pairs"]
        ref = reference_losses_for(xs, geom, masks, int(sel.sum()))
        for name in ("attraction", "repulsion", "penetration", "contact"):
            np.testing.assert_allclose(out[name][sel].detach().numpy(), ref[name].numpy(),
                                       rtol=1e-4, atol=1e-5, err_msg=name)


def reference_losses_for(xs, geom, masks, b):
    global B
    saved, B = B, b
    try:
        return reference_losses(xs, geom, masks, LossConfig(lambda_contact=1.0))
    finally:
        B = saved


def test_missing_terms_are_zero_and_config_weights_the_total():
    geom, x = hand_inputs(seed=3)
    v, f, areas = geom
    only_q = semantic_losses(keypoints=x["keypoints"], q=x["q"], q_lower=x["q_lower"],
                             q_upper=x["q_upper"], config=LossConfig(lambda_angle=3.0))
    for name in TERMS:
        if name != "angle":
            assert torch.all(only_q[name] == 0)
    torch.testing.assert_close(only_q["total"], 3.0 * only_q["angle"])
    with pytest.raises(ValueError, match="sdf"):
        semantic_losses(keypoints=x["keypoints"], surface_points=x["surface_points"])
    with pytest.raises(ValueError, match="q_lower"):
        semantic_losses(keypoints=x["keypoints"], q=x["q"])


def test_analytic_cases():
    # joint limits: 0.3 above the upper limit of joint 0 and 0.2 below the lower one of joint 1
    q = torch.tensor([[1.3, -0.7, 0.0]])
    assert angle_loss(q, torch.tensor([-1.0, -0.5, -1.0]), torch.ones(3)).item() == \
        pytest.approx(0.5)
    # two spheres of radius 1 cm whose centres are 1.5 cm apart overlap by 5 mm; a far pair: 0
    c = torch.tensor([[[0.0, 0, 0], [0.015, 0, 0], [1.0, 0, 0]]])
    r = torch.tensor([0.01, 0.01, 0.01])
    loss = self_collision_loss(c, r, torch.tensor([[0, 1], [0, 2]]), mu=2.0)
    assert loss.item() == pytest.approx(0.01, abs=1e-7)
    # two flat areas: part 0 must touch area 0, part 1 area 1. Part 0 hovers 2 cm above area 0
    # (attraction 0.02, area 1 is far: no repulsion); part 1 lies on area 1 (attraction 0);
    # part 2 touches nothing and lies on area 1: the largest repulsion, log(beta / eps).
    # The other parts are far from both areas (no attraction target, repulsion clamped to 0).
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [1, 3, 4]])
    masks = np.zeros((2, P), dtype=np.uint8)
    masks[0, 0] = 1
    masks[1, 1] = 1
    kp = torch.zeros(1, P, 3)
    kp[0, :, 2] = 5.0
    kp[0, 0] = torch.tensor([0.2, 0.2, 0.02])
    kp[0, 1] = torch.tensor([1.5, 0.3, 0.0])
    kp[0, 2] = torch.tensor([1.5, 0.3, 0.0])
    cfg = LossConfig(alpha=1.0, gamma=1.0, beta=0.01, epsilon=1e-4)
    out = semantic_losses(keypoints=kp, areas=AreaSet(v, f, [[0], [1]], masks), config=cfg)
    assert out["attraction"].item() == pytest.approx(0.02, abs=1e-6)
    # (float32 closest points on a 2 m triangle are ~2e-7 m off the exact point)
    assert out["repulsion"].item() == pytest.approx(math.log(0.01 / 1e-4), rel=1e-3)
