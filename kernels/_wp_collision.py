"""The Warp kernel of the self-collision loss: overlap of sphere pairs, per grasp, with its gradient.

A Warp module of its own (no mesh queries; kept apart from `_wp_kernels` so each compiles
alone). Like the mesh kernels it writes the gradient in the forward pass, so the torch backward
is one multiply. Imported lazily through `_runtime.wp_collision()` once Warp is initialised.
"""
from __future__ import annotations

import warp as wp

# Gradients are formed in the forward kernel; no Warp adjoint code is needed (faster compile).
wp.set_module_options({"enable_backward": False})

# Added under the square root of |c_i - c_j|^2, as the torch formula does: it keeps the
# direction (c_i - c_j) / |c_i - c_j| finite (zero) for coincident centres.
DIST_EPS = wp.constant(1.0e-12)


@wp.kernel
def sphere_pair_overlap(
    centers: wp.array2d(dtype=wp.vec3),
    radii: wp.array(dtype=float),
    pairs: wp.array2d(dtype=wp.int64),
    mu_pair: wp.array(dtype=float),
    mu: float,
    per_pair: int,
    stride: int,
    with_grad: int,
    loss: wp.array(dtype=float),
    grad: wp.array2d(dtype=wp.vec3),
):
    # Launched over (B, stride): thread (b, c) takes pairs c, c + stride, c + 2 stride, ... of
    # grasp b. Why not one thread per (grasp, pair): 13M threads (B = 4096, P = 3150) would each
    # do one overlap test and then need one atomic add on loss[b] per term: 3150 threads
    # contending for every address. Why not one thread per grasp looping all pairs: 4096
    # threads leave most of an H100 idle (it holds ~270k resident threads) and each walks
    # 3150 dependent iterations. In between, a warp of 32..64 threads works on one grasp: at
    # each step the lanes read consecutive pairs (coalesced), the grasp's K centres (1.2 KB for
    # K = 103) stay in L1, each thread sums ~P / stride terms in a register and adds once to
    # loss[b], and B x stride threads fill the GPU. Most pairs of a hand do not overlap, so the
    # gradient atomics (only on overlap) are rare.
    b, c = wp.tid()
    n = pairs.shape[0]
    total = float(0.0)
    p = c
    while p < n:
        i = int(pairs[p, 0])
        j = int(pairs[p, 1])
        diff = centers[b, i] - centers[b, j]
        dist = wp.sqrt(wp.dot(diff, diff) + DIST_EPS)
        gap = radii[i] + radii[j] - dist
        # relu: no term and no gradient at gap <= 0 (torch's relu has zero slope at 0);
        # written as not(<=) so a NaN gap reaches the loss as in the torch formula
        if not (gap <= 0.0):
            w = mu
            if per_pair != 0:
                w = mu_pair[p]
            total = total + w * gap
            if with_grad != 0:
                # d(w (r_i + r_j - dist)) / d c_i = -w (c_i - c_j) / dist, and + for c_j
                g = diff * (w / dist)
                wp.atomic_sub(grad, b, i, g)
                wp.atomic_add(grad, b, j, g)
        p = p + stride
    if total != 0.0:
        wp.atomic_add(loss, b, total)
