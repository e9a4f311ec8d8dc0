"""Contacts of a posed hand on an object: the evaluation protocol's "hand collision geometry within
5 mm of the surface", as points on the object with inward mesh normals and the touching part.

The hand's contact candidates (``HandModel`` contact points, several per part) and its part
keypoints are queried against the object's distance field (``touchgrasp.kernels.MeshSDF``); each
candidate whose signed distance is at most ``threshold`` (penetrating ones included) gives one
contact at its closest point on the surface, with the closest face's normal turned inward.
``max_per_part`` keeps the nearest few per part, so a palm lying flat does not flood the grasp
wrench space with near-identical wrenches.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

CONTACT_THRESHOLD = 0.005  # metres (docs/evaluation.md)


@dataclass
class Contacts:
    """The contacts of one grasp: K of them."""

    points: np.ndarray  # [K,3] on the object surface, object frame, metres
    normals: np.ndarray  # [K,3] unit, pointing into the object
    parts: np.ndarray  # [K] int64 index into touchgrasp.codes.PARTS
    distance: np.ndarray  # [K] signed distance of the hand point (negative: penetrating)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def touching_parts(self) -> np.ndarray:
        """Sorted unique part indices in contact."""
        return np.unique(self.parts)


def object_sdf(vertices, faces, device="cpu", max_dist: float = 1.0):
    """The signed distance field used for contacts and penetration (``kernels.MeshSDF``)."""
    from touchgrasp.kernels import MeshSDF

    return MeshSDF(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), device=device,
                   max_dist=max_dist, sign="normal")  # fmt: skip


# a hand surface sample stands for the skin within about this of it sideways (the samples' spacing)
INSIDE_HAND_LATERAL = 0.004  # metres


def depth_inside_hand(surface: torch.Tensor, surface_normals: torch.Tensor, points: torch.Tensor,
                      lateral: float = INSIDE_HAND_LATERAL) -> torch.Tensor:
    """[B,K] the deepest of ``points`` inside each posed hand (metres, 0 for none): a point's
    depth is the one behind the tangent plane of its nearest hand surface sample, counted where
    it lies within ``lateral`` of that sample sideways. The other side of a penetration measured
    with hand samples against the object: a part thinner than a finger can lie inside it with
    every hand sample outside the object. surface/surface_normals [B,K,S,3] (outward normals),
    points [B,N,3]."""
    B, K, S, _ = surface.shape
    res = torch.zeros(B, K, device=surface.device)
    for b in range(B):
        p = points[b].float()
        for k in range(K):  # [N, S] distances per hand: 2,048 x 1,024 floats are 8 MB
            s, n = surface[b, k].float(), surface_normals[b, k].float()
            dist, idx = torch.cdist(p, s).min(-1)
            side = ((p - s[idx]) * n[idx]).sum(-1)
            off = (dist.square() - side.square()).clamp_min(0).sqrt()
            inside = (side < 0) & (off <= lateral)
            res[b, k] = (-side).masked_fill(~inside, 0.0).max()
    return res


def candidate_points(model, state) -> tuple[torch.Tensor, np.ndarray]:
    """[B,C+16,3] contact candidates then keypoints, and the part of each column."""
    pts = torch.cat([state.contact_points, state.keypoints], dim=1)
    part = np.concatenate([_np(model.contact_part).astype(np.int64), np.arange(state.keypoints.shape[1])])
    return pts, part


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def hand_contacts(
    model,
    q,
    R,
    T,
    sdf,
    threshold: float = CONTACT_THRESHOLD,
    max_per_part: int | None = 4,
    state=None,
) -> list[Contacts]:
    """Contacts of B posed hands (q [B,J], R [B,3,3]|[B,6], T [B,3]) on the object of ``sdf``
    (a ``MeshSDF``, see :func:`object_sdf`). Returns one :class:`Contacts` per grasp."""
    with torch.no_grad():
        if state is None:
            state = model.forward(torch.as_tensor(q, dtype=model.dtype, device=model.device),
                                  torch.as_tensor(R, dtype=model.dtype, device=model.device),
                                  torch.as_tensor(T, dtype=model.dtype, device=model.device))  # fmt: skip
        pts, part = candidate_points(model, state)
        b, c = pts.shape[:2]
        r = sdf.query(pts.reshape(-1, 3).float())
        dist = _np(r.distance).reshape(b, c).astype(np.float64)
        far = _np(r.far).reshape(b, c)
        closest = _np(r.closest).reshape(b, c, 3).astype(np.float64)
        normal = _np(r.normal).reshape(b, c, 3).astype(np.float64)
    out = []
    for i in range(b):
        ok = (dist[i] <= threshold) & ~far[i]
        idx = np.flatnonzero(ok)
        if max_per_part is not None and idx.size:
            keep = []
            for p in np.unique(part[idx]):
                mine = idx[part[idx] == p]
                keep.extend(mine[np.argsort(dist[i, mine], kind="stable")[:max_per_part]])
            idx = np.sort(np.asarray(keep, dtype=np.int64))
        n = -normal[i, idx]
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        out.append(Contacts(points=closest[i, idx], normals=n, parts=part[idx], distance=dist[i, idx]))
    return out
