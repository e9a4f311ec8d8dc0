"""The semantic contact losses of functional grasping (seed eqs. 2-6), per grasp.

Each term is returned per grasp [B]. The mesh distances come from `BatchedAreaSet` /
`BatchedMeshSDF` (Warp); the self-collision term is one Warp kernel over the sphere pairs
(`_wp_collision`); the rest is elementwise torch on the kernels' outputs.
`semantic_losses` evaluates all of them and the weighted total in one call.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch.autograd.function import once_differentiable

from . import _runtime
from .areas import AreaDistances, BatchedAreaSet
from .sdf import BatchedMeshSDF, MeshSDF


@dataclass
class LossConfig:
    """Weights of the semantic losses (distances in metres, angles in radians).

    alpha: attraction weight α_j per part (one float for all parts, or P values).
    gamma: repulsion weight γ_j per part; beta: repulsion distance β_j (metres) below which a
        part is pushed away from faces it must not touch; epsilon: ε of eq. 3 (keeps the log
        finite on contact: the largest per-part repulsion is log(β/ε) ≈ 4.6 by default).
    mu: self-collision weight μ (per pair or one value).
    lambda_*: weights of the terms in the total (eq. 6 plus penetration and contact).
    penetration_max_dist: bound of the signed query for surface samples; samples deeper than
        this inside the object come back `far` and count as not penetrating, so keep it above
        the object's inner radius (the default covers hand-sized objects).
    penetration_approximate_beyond: metres or None (exact, the default): samples the node grid
        proves deeper than this take its trilinear depth (BatchedMeshSDF.penetration_depth),
        which spares the exact search its most expensive points.
    """

    alpha: "float | Sequence[float]" = 1.0
    gamma: "float | Sequence[float]" = 1.0
    beta: "float | Sequence[float]" = 0.01
    epsilon: float = 1e-4
    mu: "float | Sequence[float]" = 1.0
    lambda_attraction: float = 1.0
    lambda_repulsion: float = 0.1
    lambda_angle: float = 1.0
    lambda_self: float = 1.0
    lambda_penetration: float = 10.0
    lambda_contact: float = 0.0
    penetration_max_dist: float = 1.0
    penetration_approximate_beyond: "float | None" = None


TERMS = ("attraction", "repulsion", "angle", "self_collision", "penetration", "contact")


def _per_part(value, like: torch.Tensor) -> "torch.Tensor | float":
    # Plain numbers stay Python floats: building a CUDA tensor from host data on every call
    # would copy host to device and stall the stream. Per-part sequences are converted (pass
    # a tensor already on the device to avoid that copy in a hot loop).
    if isinstance(value, (int, float)):
        return float(value)
    return torch.as_tensor(value, dtype=like.dtype, device=like.device)


def attraction_loss(d: AreaDistances, alpha=1.0) -> torch.Tensor:
    """Eq. 2: Σ_j α_j · dis(k_j, o_j) over parts with an attraction target -> [B]."""
    w = _per_part(alpha, d.attraction)
    return (w * torch.where(d.attraction_valid, d.attraction, torch.zeros_like(d.attraction))).sum(-1)


def repulsion_loss(d: AreaDistances, gamma=1.0, beta=0.01, epsilon=1e-4) -> torch.Tensor:
    """Eq. 3: Σ_j γ_j · max(log(β_j / (dis(k_j, õ_j) + ε)), 0) over parts with something to avoid."""
    g = _per_part(gamma, d.repulsion)
    b = _per_part(beta, d.repulsion)
    term = torch.clamp(torch.log(b / (d.repulsion + epsilon)), min=0.0)
    return (g * torch.where(d.repulsion_valid, term, torch.zeros_like(term))).sum(-1)


def angle_loss(q: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """Eq. 4: Σ_n max(θ_n − θ_max, 0) + max(θ_min − θ_n, 0) for q [B,J], limits [J] -> [B]."""
    lower = torch.as_tensor(lower, dtype=q.dtype, device=q.device)
    upper = torch.as_tensor(upper, dtype=q.dtype, device=q.device)
    return (torch.relu(q - upper) + torch.relu(lower - q)).sum(-1)


def self_collision_loss(centers: torch.Tensor, radii: torch.Tensor, pairs: torch.Tensor,
                        mu=1.0) -> torch.Tensor:
    """Eq. 5: Σ_(i,j) μ · max(r_i + r_j − |c_i − c_j|, 0) over pairs [P,2] of spheres [B,K,3].

    |c_i − c_j| = sqrt(|c_i − c_j|² + 1e-12), which keeps the gradient finite (zero) for
    coincident centres. mu: one value, or one per pair ([P]). Differentiable w.r.t. the centres:
    one Warp kernel (CPU or CUDA) forms the per-grasp sum and its gradient at once, in float32
    (float64 centres come back as float64). Pair indices are checked on CPU, trusted on CUDA.
    Radii or weights that need a gradient themselves, weights of another shape than [P], and
    devices other than CPU/CUDA take the plain torch formula (`_self_collision_torch`).
    """
    if not isinstance(centers, torch.Tensor) or centers.ndim != 3 or centers.shape[-1] != 3 \
            or not centers.is_floating_point():
        shape = tuple(centers.shape) if isinstance(centers, torch.Tensor) else None
        raise ValueError(f"self_collision_loss: centers must be a float [B,K,3] tensor, got {shape}")
    pairs = torch.as_tensor(pairs, device=centers.device, dtype=torch.int64)
    if pairs.numel() == 0:
        return centers.new_zeros(centers.shape[0])
    if pairs.ndim != 2 or pairs.shape[1] != 2:
        raise ValueError(f"self_collision_loss: pairs must be [P,2], got {tuple(pairs.shape)}")
    radii = torch.as_tensor(radii, device=centers.device)
    mu_pair = None
    if not isinstance(mu, (int, float)):
        mu_pair = torch.as_tensor(mu, device=centers.device)
    warp_path = (
        centers.device.type in ("cpu", "cuda")
        and not radii.requires_grad
        and radii.shape == (centers.shape[1],)
        and (mu_pair is None or (not mu_pair.requires_grad
                                 and mu_pair.numel() in (1, pairs.shape[0])
                                 and mu_pair.ndim <= 1))
    )
    if not warp_path:
        return _self_collision_torch(centers, radii, pairs, mu)
    if centers.device.type == "cpu":
        k = centers.shape[1]
        if int(pairs.min()) < 0 or int(pairs.max()) >= k:
            raise ValueError(f"self_collision_loss: pair indices must lie in [0, {k}), found "
                             f"{int(pairs.min())}..{int(pairs.max())}")
    dtype = centers.dtype
    c32 = centers.to(torch.float32).contiguous()
    r32 = radii.to(torch.float32).contiguous()
    pairs = pairs.contiguous()  # int64, as the hand model keeps them: no conversion per call
    if mu_pair is not None:
        # a device tensor stays there: no host copy (a one-value tensor is spread over the pairs)
        mu_pair = mu_pair.to(torch.float32).reshape(-1).expand(pairs.shape[0]).contiguous()
    # the gradient is written only when a backward can follow (not under no_grad)
    want_grad = torch.is_grad_enabled() and c32.requires_grad
    loss = _SelfCollisionFn.apply(c32, r32, pairs, mu_pair,
                                  0.0 if mu_pair is not None else float(mu), want_grad)
    return loss.to(dtype)


def _self_collision_torch(centers, radii, pairs, mu=1.0) -> torch.Tensor:
    """Eq. 5 as dense torch gathers ([B,P,3]): the fallback of `self_collision_loss`."""
    pairs = torch.as_tensor(pairs, device=centers.device, dtype=torch.int64)
    radii = torch.as_tensor(radii, dtype=centers.dtype, device=centers.device)
    if pairs.numel() == 0:
        return centers.new_zeros(centers.shape[0])
    ci, cj = centers[:, pairs[:, 0]], centers[:, pairs[:, 1]]
    # the small constant keeps the gradient of |c_i - c_j| finite for coincident centres
    dist = torch.sqrt(((ci - cj) ** 2).sum(-1) + 1e-12)
    delta = radii[pairs[:, 0]] + radii[pairs[:, 1]]
    w = _per_part(mu, dist)
    return (w * torch.relu(delta - dist)).sum(-1)


# Threads per grasp of the self-collision kernel (each sums every STRIDE-th pair; see the
# kernel's comment): a multiple of the 32-lane warp, so a warp never spans two grasps.
_SELF_STRIDE = 64


def _launch_self_collision(centers, radii, pairs, mu_pair, mu, with_grad):
    device = _runtime.torch_device(centers.device)
    b, k = centers.shape[:2]
    loss = torch.zeros(b, dtype=torch.float32, device=device)
    grad = torch.zeros(b, k, 3, dtype=torch.float32, device=device) if with_grad else None
    if b == 0 or k == 0:
        return loss, grad
    wp = _runtime.warp()
    a = _runtime.as_wp
    n = pairs.shape[0]
    stride = _SELF_STRIDE if n >= _SELF_STRIDE else n
    _runtime.launch(
        _runtime.wp_collision().sphere_pair_overlap, (b, stride),
        [a(centers, wp.vec3), a(radii), a(pairs), None if mu_pair is None else a(mu_pair),
         float(mu), int(mu_pair is not None), int(stride), int(with_grad), a(loss),
         None if grad is None else a(grad, wp.vec3)],
        device,
    )
    return loss, grad


class _SelfCollisionFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, centers, radii, pairs, mu_pair, mu, want_grad):
        # the kernel writes d loss_b / d centers_b only when a backward can follow
        with_grad = bool(want_grad and ctx.needs_input_grad[0])
        loss, grad = _launch_self_collision(centers, radii, pairs, mu_pair, mu, with_grad)
        if with_grad:
            ctx.save_for_backward(grad)
        return loss

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_loss):
        (grad,) = ctx.saved_tensors
        return grad_loss[:, None, None] * grad, None, None, None, None, None


def penetration_loss(signed_distance: torch.Tensor, far: torch.Tensor | None = None) -> torch.Tensor:
    """Σ over samples of the depth inside the object (−sdf where sdf < 0), sdf [B,S] -> [B]."""
    depth = torch.relu(-signed_distance)
    if far is not None:
        depth = torch.where(far, torch.zeros_like(depth), depth)
    return depth.sum(-1)


def contact_loss(distance: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Σ over contact candidates of their (unsigned) distance to the surface, [B,C] -> [B]."""
    if mask is not None:
        distance = torch.where(mask.to(torch.bool), distance, torch.zeros_like(distance))
    return distance.sum(-1)


def _as_batched(sdf):
    return sdf.batched if isinstance(sdf, MeshSDF) else sdf


def semantic_losses(
    *,
    keypoints: torch.Tensor,
    areas: BatchedAreaSet | None = None,
    task_index: "torch.Tensor | int" = 0,
    sdf: BatchedMeshSDF | MeshSDF | None = None,
    object_index: "torch.Tensor | int" = 0,
    surface_points: torch.Tensor | None = None,
    q: torch.Tensor | None = None,
    q_lower: torch.Tensor | None = None,
    q_upper: torch.Tensor | None = None,
    sphere_centers: torch.Tensor | None = None,
    sphere_radii: torch.Tensor | None = None,
    sphere_pairs: torch.Tensor | None = None,
    contact_points: torch.Tensor | None = None,
    contact_mask: torch.Tensor | None = None,
    config: LossConfig | None = None,
) -> dict[str, torch.Tensor]:
    """All semantic losses per grasp: a dict of [B] tensors, keys TERMS plus "total".

    keypoints [B,P,3] with `areas` (a BatchedAreaSet or AreaSet) and task_index [B] give the
    attraction and repulsion terms; surface_points [B,S,3] with `sdf` (BatchedMeshSDF or MeshSDF)
    and object_index [B] give penetration; q [B,J] with q_lower/q_upper [J] give the angle term;
    sphere_centers [B,K,3], sphere_radii [K], sphere_pairs [P,2] the self-collision term;
    contact_points [B,C,3] (optional contact_mask [B,C]) with `sdf` the contact term.
    A term whose inputs are not given is zero. Everything is differentiable w.r.t. the hand
    quantities; total = Σ λ_term · term (LossConfig).
    """
    cfg = config or LossConfig()
    b = keypoints.shape[0]
    zeros = keypoints.new_zeros(b)
    out = {name: zeros for name in TERMS}
    if areas is not None:
        batch = areas.batched if hasattr(areas, "batched") else areas
        # the repulsion term is zero beyond β: its search need not look farther
        beta = cfg.beta if isinstance(cfg.beta, (int, float)) else float(torch.as_tensor(cfg.beta).max())
        d = batch.query(keypoints, task_index, repulsion_max_dist=float(beta))
        out["attraction"] = attraction_loss(d, cfg.alpha)
        out["repulsion"] = repulsion_loss(d, cfg.gamma, cfg.beta, cfg.epsilon)
    if q is not None:
        if q_lower is None or q_upper is None:
            raise ValueError("the angle loss needs q_lower and q_upper with q")
        out["angle"] = angle_loss(q, q_lower, q_upper)
    if sphere_centers is not None:
        if sphere_radii is None or sphere_pairs is None:
            raise ValueError("the self-collision loss needs sphere_radii and sphere_pairs")
        out["self_collision"] = self_collision_loss(sphere_centers, sphere_radii, sphere_pairs,
                                                    cfg.mu)
    field_ = _as_batched(sdf) if sdf is not None else None
    if surface_points is not None or contact_points is not None:
        if field_ is None:
            raise ValueError("penetration and contact losses need an sdf (MeshSDF/BatchedMeshSDF)")
    if surface_points is not None:
        out["penetration"] = _signed_term(field_, surface_points, object_index,
                                          cfg.penetration_max_dist, cfg.penetration_approximate_beyond)
    if contact_points is not None:
        out["contact"] = _contact_term(field_, contact_points, object_index, contact_mask)
    out["total"] = (
        cfg.lambda_attraction * out["attraction"]
        + cfg.lambda_repulsion * out["repulsion"]
        + cfg.lambda_angle * out["angle"]
        + cfg.lambda_self * out["self_collision"]
        + cfg.lambda_penetration * out["penetration"]
        + cfg.lambda_contact * out["contact"]
    )
    return out


def _flat_index(index, b: int, s: int, device) -> "torch.Tensor | int":
    if isinstance(index, torch.Tensor):
        return index.to(device).reshape(b, 1).expand(b, s).reshape(-1)
    return index


def _signed_term(field_: BatchedMeshSDF, points, object_index, max_dist, approximate_beyond=None) -> torch.Tensor:
    depth = field_.penetration_depth(points, object_index, max_dist=max_dist, approximate_beyond=approximate_beyond)
    return depth.sum(-1)


def _contact_term(field_: BatchedMeshSDF, points, object_index, mask) -> torch.Tensor:
    b, c = points.shape[:2]
    r = field_.query(points.reshape(-1, 3), _flat_index(object_index, b, c, points.device),
                     signed=False)
    # far candidates keep the constant max_dist: counted, without gradient
    return contact_loss(r.distance.reshape(b, c), mask)
