"""Forward kinematics of a kinematic tree in one Warp kernel per pass, differentiable in torch.

    tree = KinematicTree(parent [L], joint_col [L], origin [L,4,4], axis [L,3], root [4,4])
    rot, pos = tree.forward(q [B,J], R [B,3,3], T [B,3])   # [B,L,3,3], [B,L,3]

Link l's frame in the base frame is R · root · Π origin_k · Rot(axis_k, q[:, joint_col[k]]) along
its chain (joint_col -1: a fixed joint). One thread per batch element walks the tree, so a pass
is one launch whatever the depth; the torch alternative needs a few kernels per tree level and
per pass, which is what dominates large GPU batches. Runs in float32 (float64 input is computed
in float32 and returned as float64: use the torch FK where float64 accuracy matters).
Plain arrays in, plain arrays out: nothing of the rest of touchgrasp is needed.
"""
from __future__ import annotations

import numpy as np
import torch

from . import _runtime


class KinematicTree:
    """Constant tree arrays, uploaded once per device."""

    def __init__(self, parent, joint_col, origin, axis, root=None):
        parent = np.asarray(parent, dtype=np.int64)
        L = len(parent)
        if L < 1 or parent[0] != -1 or np.any(parent[1:] < 0) or np.any(parent[1:] >= np.arange(1, L)):
            raise ValueError("parent must list -1 for link 0 and, for every other link, an earlier link")
        origin = np.asarray(origin, dtype=np.float64).reshape(L, 4, 4)
        axis = np.asarray(axis, dtype=np.float64).reshape(L, 3)
        col = np.asarray(joint_col, dtype=np.int64).reshape(L)
        A = origin[:, :3, :3]
        K = np.zeros((L, 3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
        root = np.eye(4) if root is None else np.asarray(root, dtype=np.float64)
        self.num_links = L
        self.num_joints = int(col.max()) + 1 if (col >= 0).any() else 0
        self._np = {
            "col": col.astype(np.int32), "parent": np.where(parent < 0, 0, parent).astype(np.int32),
            "A": A.astype(np.float32), "Bm": (A @ K).astype(np.float32), "Cm": (A @ K @ K).astype(np.float32),
            "origin_t": origin[:, :3, 3].astype(np.float32),
        }  # fmt: skip
        self._root_R = root[:3, :3].astype(np.float32)
        self._root_t = root[:3, 3].astype(np.float32)
        self._dev: dict[torch.device, list] = {}

    def __getstate__(self):
        # the per-device uploads hold Warp descriptors (not picklable): rebuilt on first use
        state = dict(self.__dict__)
        state["_dev"] = {}
        return state

    def _args(self, device: torch.device) -> list:
        args = self._dev.get(device)
        if args is None:
            wp = _runtime.warp()
            keep = {k: torch.as_tensor(v, device=device).contiguous() for k, v in self._np.items()}
            vec = {"A": wp.mat33, "Bm": wp.mat33, "Cm": wp.mat33, "origin_t": wp.vec3}
            args = [keep] + [
                _runtime.as_wp(keep[k], vec.get(k, wp.int32)) for k in ("col", "parent", "A", "Bm", "Cm", "origin_t")
            ] + [wp.mat33(*self._root_R.reshape(-1).tolist()), wp.vec3(*self._root_t.tolist())]  # fmt: skip
            self._dev[device] = args
        return args[1:]

    def forward(self, q: torch.Tensor, R: torch.Tensor, T: torch.Tensor):
        """Link rotations [B,L,3,3] and positions [B,L,3]; differentiable w.r.t. q, R, T."""
        B = q.shape[0]
        if q.ndim != 2 or q.shape[1] < self.num_joints:
            raise ValueError(f"q must be [B, >= {self.num_joints}], got {tuple(q.shape)}")
        if R.shape != (B, 3, 3) or T.shape != (B, 3):
            raise ValueError(f"R must be [{B},3,3] and T [{B},3], got {tuple(R.shape)} and {tuple(T.shape)}")
        dtype = q.dtype
        rot, pos = _TreeFKFn.apply(q.float().contiguous(), R.float().contiguous(), T.float().contiguous(), self)
        return rot.to(dtype), pos.to(dtype)


class _TreeFKFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, q, R, T, tree):
        device = _runtime.torch_device(q.device)
        wp = _runtime.warp()
        k = _runtime.wp_module("_wp_fk")
        B, L = q.shape[0], tree.num_links
        rot = torch.empty(B, L, 3, 3, dtype=torch.float32, device=device)
        pos = torch.empty(B, L, 3, dtype=torch.float32, device=device)
        if B:
            a = _runtime.as_wp
            _runtime.launch(k.tree_fk_forward, B, [a(q), *tree._args(device), a(R, wp.mat33), a(T, wp.vec3),
                                                  a(rot, wp.mat33), a(pos, wp.vec3)], device)  # fmt: skip
        ctx.tree = tree
        ctx.save_for_backward(q, rot)
        return rot, pos

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_rot, g_pos):
        q, rot = ctx.saved_tensors
        tree = ctx.tree
        device = rot.device
        wp = _runtime.warp()
        k = _runtime.wp_module("_wp_fk")
        B = q.shape[0]
        # the kernel accumulates into these in place, so they must be private copies
        g_rot = torch.zeros_like(rot) if g_rot is None else g_rot.float().contiguous().clone()
        g_pos = torch.zeros_like(rot[..., 0]) if g_pos is None else g_pos.float().contiguous().clone()
        g_q = torch.zeros_like(q)
        g_R = torch.empty(B, 3, 3, dtype=torch.float32, device=device)
        g_T = torch.empty(B, 3, dtype=torch.float32, device=device)
        if B:
            a = _runtime.as_wp
            _runtime.launch(k.tree_fk_backward, B, [a(q), *tree._args(device), a(rot, wp.mat33),
                                                   a(g_rot, wp.mat33), a(g_pos, wp.vec3), a(g_q),
                                                   a(g_R, wp.mat33), a(g_T, wp.vec3)], device)  # fmt: skip
        return g_q, g_R, g_T, None
