"""Rotations as networks see them: the 6D representation (first two columns of R) and back.

Gram-Schmidt on the two predicted columns gives a proper rotation for any input that is not
degenerate, so the network output needs no constraint (Zhou et al., CVPR 2019).
"""
from __future__ import annotations

import math

import torch


def rotation_from_6d(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """[..., 6] (column 1 then column 2) -> [..., 3, 3] rotation matrices."""
    a1, a2 = x[..., 0:3], x[..., 3:6]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(eps)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(eps)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def rotation_to_6d(R: torch.Tensor) -> torch.Tensor:
    """[..., 3, 3] -> [..., 6]: the first two columns, column-major."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def rotation_about_z(angle: torch.Tensor) -> torch.Tensor:
    """[...] angles (radians) -> [..., 3, 3] rotations about the gravity axis Z."""
    c, s = torch.cos(angle), torch.sin(angle)
    z, o = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack(
        [torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1), torch.stack([z, z, o], -1)], -2
    )


def geodesic_angle(Ra: torch.Tensor, Rb: torch.Tensor) -> torch.Tensor:
    """Angle (radians) of Ra^T Rb; [..., 3, 3] pairs -> [...]."""
    tr = (Ra.transpose(-1, -2) @ Rb).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.acos(((tr - 1) / 2).clamp(-1 + 1e-7, 1 - 1e-7))


def random_rotation_z(n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    angle = torch.rand(n, generator=generator, dtype=torch.float64) * (2 * math.pi)
    return rotation_about_z(angle)
