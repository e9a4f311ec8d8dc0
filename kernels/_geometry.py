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


def _welded(vertices: np.ndarray) -> np.ndarray:
    """Index of each vertex's position class: vertices closer than 1e-7 of the box diagonal are one."""
    v = vertices.astype(np.float64)
    span = float(np.linalg.norm(v.max(0) - v.min(0))) or 1.0
    _, weld = np.unique(np.round(v / (1e-7 * span)).astype(np.int64), axis=0, return_inverse=True)
    return weld.reshape(-1)


def is_closed_outward(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Whether a mesh bounds a volume with outward faces: after welding, every directed edge
    appears once and its reverse once (closed, consistently oriented), and the enclosed volume
    is positive. Only then is the pseudo-normal sign exact and the signed distance 1-Lipschitz."""
    wf = _welded(vertices)[faces.astype(np.int64)]
    edges = np.concatenate([wf[:, [0, 1]], wf[:, [1, 2]], wf[:, [2, 0]]])
    edges = edges[edges[:, 0] != edges[:, 1]]
    if len(edges) == 0:
        return False
    directed, counts = np.unique(edges, axis=0, return_counts=True)
    if np.any(counts != 1):
        return False
    key = lambda e: e[:, 0] * (int(wf.max()) + 1) + e[:, 1]  # noqa: E731
    if not np.array_equal(np.sort(key(directed)), np.sort(key(directed[:, ::-1]))):
        return False
    c = vertices.astype(np.float64)[faces.astype(np.int64)]
    volume = np.einsum("ij,ij->i", c[:, 0], np.cross(c[:, 1], c[:, 2])).sum() / 6.0
    return bool(volume > 0)


def feature_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle-weighted pseudo-normals of a mesh's vertices [V,3] and face edges [F,3,3].

    Edge k of a face is the one opposite its vertex k; its normal is the sum of the normals of
    all faces sharing it. Vertices are welded by position first, so meshes stored with split
    vertices (per-face copies) still get the normals of their closed surface. These are the
    normals whose sign test is exact for watertight meshes (Baerentzen and Aanaes).
    """
    v = vertices.astype(np.float64)
    f = faces.astype(np.int64)
    weld = _welded(vertices)
    wf = weld[f]
    corners = v[f]  # [F,3,3]
    n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    unit = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    vertex_sum = np.zeros((weld.max() + 1, 3))
    for k in range(3):
        e1 = corners[:, (k + 1) % 3] - corners[:, k]
        e2 = corners[:, (k + 2) % 3] - corners[:, k]
        denom = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
        cos = np.divide((e1 * e2).sum(1), denom, out=np.ones(len(f)), where=denom > 0)
        angle = np.arccos(np.clip(cos, -1.0, 1.0))
        np.add.at(vertex_sum, wf[:, k], angle[:, None] * unit)
    pairs = np.stack([np.sort(np.stack([wf[:, (k + 1) % 3], wf[:, (k + 2) % 3]], 1), axis=1)
                      for k in range(3)], axis=1).reshape(-1, 2)  # [F*3,2]
    _, edge_id = np.unique(pairs, axis=0, return_inverse=True)
    edge_id = edge_id.reshape(-1)
    edge_sum = np.zeros((edge_id.max() + 1, 3))
    np.add.at(edge_sum, edge_id, np.repeat(unit, 3, axis=0))
    vertex_normals = vertex_sum[weld]
    edge_normals = edge_sum[edge_id].reshape(-1, 3, 3)
    return vertex_normals.astype(np.float32), edge_normals.astype(np.float32)
