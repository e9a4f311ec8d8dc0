"""The posed hand as a solid: how deep given points lie inside its collision primitives.

The hand's collision geometry is a union of primitives (capsules on the phalanges, boxes on the
palm, a cylinder and boxes on the forearm): the same shapes the simulator collides. A point's
depth inside the hand is the largest depth inside any of them, ``max_p relu(-sdf_p(x))``, exact
for these shapes (no surface samples, no tangent planes). This is the penetration's other side:
the hand's surface samples tested against the object miss a part thinner than a finger that lies
inside it; the object's surface samples tested against this solid do not.

``HandSolid.depth(state, points)`` is differentiable w.r.t. the hand's pose (through the link
frames of ``HandModel.forward``). It finds each point's deepest primitive without a graph, in
chunks, and recomputes only the points found inside with one, so memory follows the points
that are inside, not points x primitives x grasps.
"""
from __future__ import annotations

import numpy as np
import torch

_KINDS = ("sphere", "capsule", "cylinder", "box")
# grasps x primitives x points evaluated at once in the search without a graph (~64 MB of floats)
_CHUNK_ENTRIES = 1 << 22


class HandSolid:
    """The union of a HandModel's collision primitives, moved by its link frames."""

    def __init__(self, model):
        prims = model.collision_geometry()
        if not prims:
            raise ValueError(f"HandSolid: the hand model {model!r} has no collision primitive")
        dev, dt = model.device, model.dtype
        self.link = torch.as_tensor([model.link_index(p.link) for p in prims], device=dev)
        self.kind = torch.as_tensor([_KINDS.index(p.kind) for p in prims], device=dev)
        size = np.zeros((len(prims), 3))
        for i, p in enumerate(prims):
            size[i, : len(p.size)] = p.size
        self.size = torch.as_tensor(size, dtype=dt, device=dev)
        tf = np.stack([p.transform for p in prims])
        self.rot = torch.as_tensor(tf[:, :3, :3], dtype=dt, device=dev)  # primitive in its link frame
        self.pos = torch.as_tensor(tf[:, :3, 3], dtype=dt, device=dev)
        # the search evaluates each kind's own formula on its own primitives (one formula for
        # all, chosen per entry, costs every formula on every entry: ~10x on the CPU)
        self._groups = [(k, torch.as_tensor(np.flatnonzero(self.kind.cpu().numpy() == k), device=dev))
                        for k in range(len(_KINDS)) if (self.kind == k).any()]

    @property
    def num_primitives(self) -> int:
        return int(self.link.shape[0])

    def frames(self, state) -> tuple[torch.Tensor, torch.Tensor]:
        """([B,P,3,3], [B,P,3]) each primitive's frame in the object frame."""
        lr, lp = state.link_rot[:, self.link], state.link_pos[:, self.link]
        return lr @ self.rot, (lr @ self.pos[..., None])[..., 0] + lp

    def depth(self, state, points: torch.Tensor) -> torch.Tensor:
        """[B,N] depth (metres, >= 0) of ``points`` [B,N,3] (or [N,3] for every grasp) inside the
        hands of ``state`` (a HandState of B grasps); 0 outside."""
        rot, pos = self.frames(state)
        B = rot.shape[0]
        pts = points.to(rot.dtype)
        if pts.ndim == 2:
            pts = pts[None].expand(B, -1, -1)
        if pts.ndim != 3 or pts.shape[0] != B or pts.shape[-1] != 3:
            raise ValueError(f"HandSolid.depth: points must be [N,3] or [{B},N,3], got {tuple(points.shape)}")
        N, P = pts.shape[1], self.num_primitives
        best = torch.empty(B, N, dtype=rot.dtype, device=rot.device)
        which = torch.empty(B, N, dtype=torch.long, device=rot.device)
        step = max(1, _CHUNK_ENTRIES // max(1, P * N))
        with torch.no_grad():
            for s in range(0, B, step):
                e = min(B, s + step)
                sdf = torch.empty(e - s, P, N, dtype=rot.dtype, device=rot.device)
                for k, idx in self._groups:
                    # [b,Pk,N,3] the points in each primitive's frame
                    local = (pts[s:e, None] - pos[s:e, idx, None]) @ rot[s:e, idx]
                    sdf[:, idx] = _kind_sdf(k, self.size[idx][None, :, None], local)
                best[s:e], which[s:e] = sdf.min(1)
        out = torch.zeros(B, N, dtype=rot.dtype, device=rot.device)
        bi, ni = torch.nonzero(best < 0, as_tuple=True)
        if bi.numel() == 0:
            return out + 0.0 * pos.sum()  # keeps the graph: a zero gradient, not none
        pi = which[bi, ni]
        local = ((pts[bi, ni] - pos[bi, pi])[:, None] @ rot[bi, pi])[:, 0]
        sdf = local.new_zeros(local.shape[0])
        kind = self.kind[pi]
        for k, _ in self._groups:
            sel = kind == k
            if sel.any():
                sdf[sel] = _kind_sdf(k, self.size[pi[sel]], local[sel])
        return out.index_put((bi, ni), torch.relu(-sdf))


def _kind_sdf(kind: int, size: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Signed distance of points ``p`` [...,3] to primitives of one kind (index in _KINDS),
    ``size`` [...,3] broadcasting against p's leading dims: the formulas of
    touchgrasp.hand.geometry.primitive_sdf, component by component (no stacked temporaries)."""
    x, y, z = p.unbind(-1)
    r, half = size[..., 0], 0.5 * size[..., 1]
    if _KINDS[kind] == "sphere":
        return (x * x + y * y + z * z).sqrt() - r
    if _KINDS[kind] == "capsule":
        dz = z - torch.maximum(torch.minimum(z, half), -half)
        return (x * x + y * y + dz * dz).sqrt() - r
    if _KINDS[kind] == "cylinder":
        a, b = (x * x + y * y).sqrt() - r, z.abs() - half
        return torch.maximum(a, b).clamp_max(0) + (a.clamp_min(0).square() + b.clamp_min(0).square()).sqrt()
    a, b, c = x.abs() - 0.5 * size[..., 0], y.abs() - 0.5 * size[..., 1], z.abs() - 0.5 * size[..., 2]
    inner = torch.maximum(torch.maximum(a, b), c).clamp_max(0)
    return inner + (a.clamp_min(0).square() + b.clamp_min(0).square() + c.clamp_min(0).square()).sqrt()

