"""Input checks and conversions shared by the mesh classes: arrays in, float32/int32 out."""
from __future__ import annotations

import numpy as np
import torch


def mesh_arrays(vertices, faces, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Validated (vertices [V,3] float32, faces [F,3] int32) numpy copies; ValueError on bad input."""
    v = vertices.detach().cpu().numpy() if isinstance(vertices, torch.Tensor) else np.asarray(vertices)
    f = faces.detach().cpu().numpy() if isinstance(faces, torch.Tensor) else np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise ValueError(f"{what}: vertices must be a non-empty [V,3] array, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise ValueError(f"{what}: faces must be a non-empty [F,3] array, got shape {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{what}: faces must be integers, got {f.dtype}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what}: vertices contain NaN or infinity")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise ValueError(
            f"{what}: face indices must lie in [0, {v.shape[0] - 1}], found {f.min()}..{f.max()}"
        )
    return np.ascontiguousarray(v, dtype=np.float32), np.ascontiguousarray(f, dtype=np.int32)


def query_points(points: torch.Tensor, what: str) -> torch.Tensor:
    """[N,3] float32 contiguous view/copy of the query points (autograd follows the cast)."""
    if not isinstance(points, torch.Tensor):
        raise TypeError(f"{what}: points must be a torch.Tensor, got {type(points).__name__}")
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{what}: points must have shape [N,3], got {tuple(points.shape)}")
    if not points.is_floating_point():
        raise ValueError(f"{what}: points must be floating point, got {points.dtype}")
    return points.to(torch.float32).contiguous()
