"""Warp kernels of tree forward kinematics: one thread per batch element walks the whole tree.

Links come in breadth-first order (a parent before its children), link 0 the root. A link's
local rotation at joint angle a is A + sin(a) B + (1 - cos(a)) C (Rodrigues folded with the
fixed origin rotation: B = A K, C = A K^2, K = [axis]x); R_c = R_p local_c, t_c = R_p o_c + t_p.
The backward kernel is written by hand (reverse sweep from the tips), as the torch version of
the same recursion is. Imported lazily by `touchgrasp.kernels.fk` once Warp is initialised.
"""
from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def tree_fk_forward(
    q: wp.array2d(dtype=float),  # [B, J]
    col: wp.array(dtype=wp.int32),  # [L] column of q driving each link, -1: fixed/root
    parent: wp.array(dtype=wp.int32),  # [L]
    A: wp.array(dtype=wp.mat33),  # [L]
    Bm: wp.array(dtype=wp.mat33),
    Cm: wp.array(dtype=wp.mat33),
    origin_t: wp.array(dtype=wp.vec3),  # [L]
    root_R: wp.mat33,
    root_t: wp.vec3,
    R: wp.array(dtype=wp.mat33),  # [B]
    T: wp.array(dtype=wp.vec3),  # [B]
    rot: wp.array2d(dtype=wp.mat33),  # [B, L] out
    pos: wp.array2d(dtype=wp.vec3),  # [B, L] out
):
    b = wp.tid()
    Rb = R[b]
    rot[b, 0] = Rb * root_R
    pos[b, 0] = Rb * root_t + T[b]
    for l in range(1, rot.shape[1]):
        p = parent[l]
        c = col[l]
        loc = A[l]
        if c >= 0:
            a = q[b, c]
            loc = A[l] + wp.sin(a) * Bm[l] + (1.0 - wp.cos(a)) * Cm[l]
        Rp = rot[b, p]
        rot[b, l] = Rp * loc
        pos[b, l] = Rp * origin_t[l] + pos[b, p]


@wp.kernel
def tree_fk_backward(
    q: wp.array2d(dtype=float),
    col: wp.array(dtype=wp.int32),
    parent: wp.array(dtype=wp.int32),
    A: wp.array(dtype=wp.mat33),
    Bm: wp.array(dtype=wp.mat33),
    Cm: wp.array(dtype=wp.mat33),
    origin_t: wp.array(dtype=wp.vec3),
    root_R: wp.mat33,
    root_t: wp.vec3,
    rot: wp.array2d(dtype=wp.mat33),  # forward output
    g_rot: wp.array2d(dtype=wp.mat33),  # [B, L] in: d/d rot; overwritten (accumulator)
    g_pos: wp.array2d(dtype=wp.vec3),  # [B, L] in: d/d pos; overwritten (accumulator)
    g_q: wp.array2d(dtype=float),  # [B, J] out (zero-initialised)
    g_R: wp.array(dtype=wp.mat33),  # [B] out
    g_T: wp.array(dtype=wp.vec3),  # [B] out
):
    b = wp.tid()
    for k in range(rot.shape[1] - 1):
        l = rot.shape[1] - 1 - k
        p = parent[l]
        c = col[l]
        gR = g_rot[b, l]
        gt = g_pos[b, l]
        loc = A[l]
        if c >= 0:
            a = q[b, c]
            sa = wp.sin(a)
            ca = wp.cos(a)
            loc = A[l] + sa * Bm[l] + (1.0 - ca) * Cm[l]
            # d loc / d a = cos(a) B + sin(a) C; d L / d a = <R_p^T gR, d loc / d a>
            g_loc = wp.transpose(rot[b, p]) * gR
            dloc = ca * Bm[l] + sa * Cm[l]
            g = float(0.0)
            for i in range(3):
                for j in range(3):
                    g += g_loc[i, j] * dloc[i, j]
            g_q[b, c] = g_q[b, c] + g
        g_rot[b, p] = g_rot[b, p] + gR * wp.transpose(loc) + wp.outer(gt, origin_t[l])
        g_pos[b, p] = g_pos[b, p] + gt
    g0 = g_rot[b, 0]
    t0 = g_pos[b, 0]
    g_R[b] = g0 * wp.transpose(root_R) + wp.outer(t0, root_t)
    g_T[b] = t0
