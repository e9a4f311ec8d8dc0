"""Rotations as networks see them: the 6D representation (first two columns of R) and back.

Gram-Schmidt on the two predicted columns gives a proper rotation for any input that is not
degenerate, so the network output needs no constraint (Zhou et al., CVPR 2019).
"""
from __future__ import annotations

import torch

from touchgrasp.hand.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix


# one implementation of the 6D convention: the hand model's (same column order, Gram-Schmidt)
rotation_from_6d = rotation_6d_to_matrix
rotation_to_6d = matrix_to_rotation_6d


def rotation_about_z(angle: torch.Tensor) -> torch.Tensor:
    """[...] angles (radians) -> [..., 3, 3] rotations about the gravity axis Z."""
    c, s = torch.cos(angle), torch.sin(angle)
    z, o = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack(
        [torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1), torch.stack([z, z, o], -1)], -2
    )
