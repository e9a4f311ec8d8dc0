"""Rotation helpers in torch: batched over leading dimensions, differentiable, any float dtype.

Conventions:
- matrices act on column vectors (``p_world = R @ p_local``);
- the 6D representation (Zhou et al., CVPR 2019) is the first two *columns* of R, concatenated:
  ``[R00, R10, R20, R01, R11, R21]``; Gram-Schmidt maps any 6-vector back to a rotation;
- quaternions are ``(w, x, y, z)``, scalar first;
- axis-angle is a 3-vector, the unit axis times the angle in radians.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from touchgrasp.errors import TouchgraspError


class RotationError(TouchgraspError, ValueError):
    """A rotation given in a shape that is neither 3x3 nor 6D (or 4 / 3 where asked)."""


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """[..., 6] -> [..., 3, 3] by Gram-Schmidt on the two given columns."""
    if d6.shape[-1] != 6:
        raise RotationError(f"a 6D rotation has 6 numbers in its last dimension, found {tuple(d6.shape)}")
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = F.normalize(a1, dim=-1)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)


def matrix_to_rotation_6d(R: torch.Tensor) -> torch.Tensor:
    """[..., 3, 3] -> [..., 6]: the first two columns."""
    _check_matrix(R)
    return torch.cat((R[..., :, 0], R[..., :, 1]), dim=-1)


def as_matrix(R: torch.Tensor) -> torch.Tensor:
    """Accept a rotation as [..., 3, 3] or 6D [..., 6]; return [..., 3, 3]."""
    if R.shape[-1] == 6:
        return rotation_6d_to_matrix(R)
    _check_matrix(R)
    return R


def quaternion_to_matrix(quat: torch.Tensor) -> torch.Tensor:
    """(w, x, y, z) [..., 4] -> [..., 3, 3]; the quaternion need not be normalised."""
    if quat.shape[-1] != 4:
        raise RotationError(f"a quaternion has 4 numbers (w, x, y, z), found {tuple(quat.shape)}")
    w, x, y, z = F.normalize(quat, dim=-1).unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(quat.shape[:-1] + (3, 3))


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """[..., 3, 3] -> unit (w, x, y, z) with w >= 0.

    Computes the four candidate quaternions (one per largest diagonal term) and keeps the best
    conditioned one, so the result and its gradient stay finite for every rotation.
    """
    _check_matrix(R)
    m = R
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # 4 q_i^2 for i = w, x, y, z
    q_abs4 = torch.stack(
        (1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22), dim=-1
    )
    q_abs = torch.sqrt(torch.clamp(q_abs4, min=1e-12))
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    cands = torch.stack(
        (
            torch.stack((q_abs4[..., 0], d21, d02, d10), -1),
            torch.stack((d21, q_abs4[..., 1], s01, s02), -1),
            torch.stack((d02, s01, q_abs4[..., 2], s12), -1),
            torch.stack((d10, s02, s12, q_abs4[..., 3]), -1),
        ),
        dim=-2,
    ) / (2 * q_abs[..., :, None])
    best = q_abs.argmax(dim=-1)
    quat = torch.gather(cands, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    quat = F.normalize(quat, dim=-1)
    return torch.where(quat[..., :1] < 0, -quat, quat)


def axis_angle_to_quaternion(aa: torch.Tensor) -> torch.Tensor:
    """[..., 3] -> (w, x, y, z); smooth through the zero rotation."""
    if aa.shape[-1] != 3:
        raise RotationError(f"an axis-angle vector has 3 numbers, found {tuple(aa.shape)}")
    angle_sq = (aa * aa).sum(-1, keepdim=True)
    small = angle_sq < 1e-8
    angle = torch.sqrt(torch.where(small, torch.ones_like(angle_sq), angle_sq))
    half = 0.5 * angle
    # sin(a/2)/a, with its Taylor series near 0 so the gradient stays finite
    k = torch.where(small, 0.5 - angle_sq / 48.0, torch.sin(half) / angle)
    w = torch.where(small, 1.0 - angle_sq / 8.0, torch.cos(half))
    return torch.cat((w, aa * k), dim=-1)


def quaternion_to_axis_angle(quat: torch.Tensor) -> torch.Tensor:
    """(w, x, y, z) [..., 4] -> [..., 3], angle in [0, pi]."""
    if quat.shape[-1] != 4:
        raise RotationError(f"a quaternion has 4 numbers (w, x, y, z), found {tuple(quat.shape)}")
    quat = F.normalize(quat, dim=-1)
    quat = torch.where(quat[..., :1] < 0, -quat, quat)
    xyz = quat[..., 1:]
    s_sq = (xyz * xyz).sum(-1, keepdim=True)
    small = s_sq < 1e-12
    s = torch.sqrt(torch.where(small, torch.ones_like(s_sq), s_sq))
    angle = 2.0 * torch.atan2(s, quat[..., :1])
    # angle / sin(angle/2) -> 2 as the rotation vanishes
    k = torch.where(small, 2.0 / quat[..., :1], angle / s)
    return xyz * k


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    return quaternion_to_matrix(axis_angle_to_quaternion(aa))


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    return quaternion_to_axis_angle(matrix_to_quaternion(R))


def random_rotations(
    n: int, seed: int = 0, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"
) -> torch.Tensor:
    """n rotation matrices [n, 3, 3], uniform over SO(3) (normalised Gaussian quaternions)."""
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n, 4, generator=g, dtype=torch.float64)
    return quaternion_to_matrix(q).to(dtype=dtype, device=device)


def _check_matrix(R: torch.Tensor) -> None:
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise RotationError(f"a rotation is [..., 3, 3] or 6D [..., 6], found {tuple(R.shape)}")
