"""A dense signed-distance grid sampled trilinearly: the fast, approximate twin of MeshSDF.

The grid nodes are filled once with MeshSDF's exact query; `sample` is plain differentiable torch
(8 gathers and a blend), so it runs wherever the grid tensor lives. Its error against the exact
query is measured in tests/test_kernels_grid.py and reported in docs/kernels.md: it is exact at the
nodes, and between them it rounds off edges and corners by up to about half a cell diagonal.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class SDFGrid:
    """values [R0,R1,R2] signed distances at nodes origin + (i,j,k) * spacing (metres)."""

    values: torch.Tensor
    origin: torch.Tensor  # [3]
    spacing: torch.Tensor  # [3]

    @classmethod
    def from_sdf(cls, sdf, resolution: int = 64, padding: float = 0.01, device=None,
                 chunk: int = 1 << 18) -> "SDFGrid":
        """Sample a MeshSDF's mesh on a resolution^3 grid over its bounding box + `padding`.

        The nodes take their sign from the winding number whatever the MeshSDF's sign method:
        grid nodes often fall on symmetry planes and centres of objects, exactly where the
        pseudo-normal sign is undecided (many faces at the same distance).
        """
        from .sdf import BatchedMeshSDF

        if int(resolution) < 2:
            raise ValueError(f"grid resolution must be at least 2, got {resolution}")
        r = int(resolution)
        dev = torch.device(device) if device is not None else sdf.device
        v = sdf.vertices.astype(np.float64)
        lo = v.min(axis=0) - padding
        hi = v.max(axis=0) + padding
        spacing = (hi - lo) / (r - 1)
        axes = [torch.linspace(float(lo[i]), float(hi[i]), r, dtype=torch.float32, device=dev)
                for i in range(3)]
        nodes = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, 3)
        bound = float(np.linalg.norm(hi - lo)) + 1e-3
        exact = BatchedMeshSDF([(sdf.vertices, sdf.faces)], device=dev, max_dist=bound,
                               sign="none" if sdf.sign == "none" else "winding")
        out = torch.empty(nodes.shape[0], dtype=torch.float32, device=dev)
        with torch.no_grad():
            for s in range(0, nodes.shape[0], chunk):
                out[s:s + chunk] = exact.query(nodes[s:s + chunk], 0).distance
        return cls(
            values=out.reshape(r, r, r),
            origin=torch.tensor(lo, dtype=torch.float32, device=dev),
            spacing=torch.tensor(spacing, dtype=torch.float32, device=dev),
        )

    @property
    def resolution(self) -> tuple[int, int, int]:
        return tuple(self.values.shape)

    def to(self, device) -> "SDFGrid":
        return SDFGrid(self.values.to(device), self.origin.to(device), self.spacing.to(device))

    def _limits(self) -> tuple[torch.Tensor, torch.Tensor]:
        # made once on the grid's device: a host tensor per call would cost a copy and a sync
        cached = getattr(self, "_cached_limits", None)
        if cached is None or cached[0].device != self.values.device:
            size = torch.tensor(self.values.shape, dtype=torch.float32).to(self.values.device)
            cached = (self.origin + self.spacing * (size - 1), size - 2)
            self._cached_limits = cached
        return cached

    def sample(self, points: torch.Tensor) -> torch.Tensor:
        """Trilinear signed distance at points [N,3] -> [N], differentiable w.r.t. the points.

        Outside the grid the value at the nearest boundary point plus the distance to the box
        (an upper bound of the true distance far away; the sign stays that of the boundary).
        """
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must have shape [N,3], got {tuple(points.shape)}")
        dtype = points.dtype
        p = points.to(torch.float32)
        lo = self.origin
        hi, last_cell = self._limits()
        inside = torch.minimum(torch.maximum(p, lo), hi)
        outside = torch.sqrt(((p - inside) ** 2).sum(-1) + 1e-20) - 1e-10
        u = (inside - lo) / self.spacing
        i0 = torch.minimum(torch.floor(u).detach(), last_cell).clamp(min=0)
        t = u - i0
        i0 = i0.long()
        r1, r2 = self.values.shape[1], self.values.shape[2]
        flat = self.values.reshape(-1)
        x, y, z = i0.unbind(-1)
        tx, ty, tz = t.unbind(-1)

        def at(dx, dy, dz):
            return flat[((x + dx) * r1 + (y + dy)) * r2 + (z + dz)]

        c00 = at(0, 0, 0) * (1 - tx) + at(1, 0, 0) * tx
        c10 = at(0, 1, 0) * (1 - tx) + at(1, 1, 0) * tx
        c01 = at(0, 0, 1) * (1 - tx) + at(1, 0, 1) * tx
        c11 = at(0, 1, 1) * (1 - tx) + at(1, 1, 1) * tx
        c0 = c00 * (1 - ty) + c10 * ty
        c1 = c01 * (1 - ty) + c11 * ty
        value = c0 * (1 - tz) + c1 * tz
        return (value + outside.clamp(min=0)).to(dtype)
