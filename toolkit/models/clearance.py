"""Clearing a grasp before it is executed: the hand moved out of the object it was placed in.

The network places the hand on the object's surface, and some of its grasps sink into it: a
blade inside a finger, a palm a few millimetres into a box. The simulation protocol fails every
grasp placed more than 5 mm into the object, however well it would hold (docs/evaluation.md),
and a real hand cannot be placed there at all. :func:`clear_grasps` moves each such grasp out,
judged on the object's point cloud alone (what the planner sees, no mesh): a few Adam steps on
the joint angles and the palm's position (the rotation is kept) that minimise

- the cloud points inside the hand's collision primitives (``touchgrasp.hand.solid.HandSolid``,
  exact for capsules and boxes) deeper than the margin, and
- the hand's surface samples behind the cloud (behind the tangent plane of their nearest point,
  the test of ``touchgrasp.models.pick.cloud_penetration``) deeper than the margin,

each squared, with a small pull towards the predicted pose. A grasp stops moving as soon as
both depths are within the margin; a grasp already clear is returned unchanged, bit for bit.
The joints stay within their limits. The deepest point decides, so on a noisy cloud the grasp
is moved off the noise too (a cloud with 2 mm of jitter moves the palm a few mm further).

The planner then squeezes from the cleared pose (touchgrasp.sim.closing), so the fingers close
on the object again: clearing costs little grip. On fresh objects (seeds 860-875, 384 items) it
raised the simulated success of the network's own pick from 59.1 to 69.8 %, 48 items won and 7
lost (docs/benchmarks.md, "Clearing the pick before execution").
"""
from __future__ import annotations

from touchgrasp.errors import TouchgraspError, check_non_negative

# torch loads on first use: the CLI reads PLANNER_CLEAR_MM and check_clear at start-up

CLEAR_MARGIN_MM = 1.0  # clear_grasps' default margin
# the network planner's clearing (`touchgrasp predict --clear MM`, `--no-clear`; None would be
# off): chosen on seeds 840-855 and confirmed on fresh seeds 860-875 (docs/benchmarks.md)
PLANNER_CLEAR_MM: float | None = 1.0
CLEAR_STEPS = 40
# Adam's steps: radians for the joints, metres for the palm (40 steps move it at most ~2 cm)
LR_JOINTS = 0.01
LR_PALM = 5e-4
# the loss: depths (m) squared, scaled to order one; the pull towards the predicted pose
DEPTH_WEIGHT = 1e4
JOINT_PULL = 1e-3
PALM_PULL = 10.0
# hand samples x cloud points per distance query without a graph (~64 MB of floats)
_CHUNK_ENTRIES = 1 << 24


def check_clear(margin_mm) -> None:
    """Refuses a margin that is not a finite depth >= 0 (None: no clearing)."""
    check_non_negative(margin_mm, "the clearing margin (--clear, clear_mm)", "mm")


def hand_behind_cloud(surface, points, normals, trees: list | None = None):
    """[B,S] how deep each hand surface sample [B,S,3] lies behind the cloud [B,N,3] (outward
    normals [B,N,3]): behind the tangent plane of its nearest point, counted within CLOUD_INSIDE
    behind it and CLOUD_LATERAL sideways (``pick.cloud_penetration``'s test), 0 elsewhere.
    Differentiable w.r.t. ``surface``; the nearest points are found without a graph, by
    ``trees`` (one scipy cKDTree of each cloud, :func:`cloud_trees`) when given."""
    import torch

    from touchgrasp.models.pick import CLOUD_INSIDE, CLOUD_LATERAL

    B, S, _ = surface.shape
    idx = torch.empty(B, S, dtype=torch.long, device=surface.device)
    with torch.no_grad():
        if trees is not None:
            query = surface.detach().double().cpu().numpy()
            for b in range(B):
                idx[b] = torch.as_tensor(trees[b].query(query[b])[1], device=surface.device)
        else:
            step = max(1, _CHUNK_ENTRIES // max(1, S * points.shape[1]))
            for s in range(0, B, step):
                idx[s : s + step] = torch.cdist(surface[s : s + step], points[s : s + step]).argmin(-1)
    p = points.gather(1, idx[..., None].expand(-1, -1, 3))
    n = normals.gather(1, idx[..., None].expand(-1, -1, 3))
    d = surface - p
    side = (d * n).sum(-1)
    lateral = (d.square().sum(-1) - side.square()).clamp_min(0).sqrt()
    inside = (side < 0) & (side >= -CLOUD_INSIDE) & (lateral <= CLOUD_LATERAL)
    return torch.where(inside, -side, torch.zeros_like(side))


def cloud_trees(points) -> list:
    """One scipy cKDTree per cloud of ``points`` [B,N,3] (a tensor): on the CPU the nearest-point
    search of :func:`hand_behind_cloud` is then much cheaper than a distance matrix, with the same
    points (the whole clearing 2.7x faster on docs/benchmarks.md's worst case)."""
    from scipy.spatial import cKDTree

    arr = points.detach().double().cpu().numpy()
    return [cKDTree(arr[b]) for b in range(arr.shape[0])]


def clear_grasps(hand, q, R, T, points, normals, margin_mm: float = CLEAR_MARGIN_MM, steps: int = CLEAR_STEPS,
                 solid=None):
    """Grasps ``q`` [B,J], ``R`` [B,3,3], ``T`` [B,3] (the cloud's frame) moved out of the cloud
    ``points`` / ``normals`` ([N,3] for all, or [B,N,3] each; outward normals) to within
    ``margin_mm``. ``hand``: a HandModel (its device and dtype are used); ``solid``: its HandSolid
    to reuse. Returns (q, T, info) as tensors: info holds, per grasp, ``depth_before_mm`` and
    ``depth_after_mm`` (the deeper of the two depths) and ``steps`` (the steps it moved). The
    margin is not guaranteed: a grasp still deeper after ``steps`` is returned where the last
    step left it, which can be deeper than where it started (the squared depths summed over the
    points fall, the deepest point need not: the bundled stapler's deepest grasps).
    Grasps that never move are returned as given, joint limits included."""
    import torch

    from touchgrasp.hand.solid import HandSolid

    check_clear(margin_mm)
    if int(steps) < 0:
        raise TouchgraspError(f"clearing steps must be >= 0, found {steps}")
    solid = solid if solid is not None else HandSolid(hand)
    dev, dt = hand.device, hand.dtype
    q0 = torch.as_tensor(q, device=dev).detach().to(dt)
    T0 = torch.as_tensor(T, device=dev).detach().to(dt)
    R = torch.as_tensor(R, device=dev).detach().to(dt)
    B = q0.shape[0] if q0.ndim == 2 else -1
    if q0.ndim != 2 or R.shape != (B, 3, 3) or T0.shape != (B, 3):
        raise TouchgraspError(f"clear_grasps: q, R, T must be [B,J], [B,3,3], [B,3], found "
                              f"{tuple(q0.shape)}, {tuple(R.shape)}, {tuple(T0.shape)}")
    pts = torch.as_tensor(points, device=dev).detach().to(dt)
    nrm = torch.as_tensor(normals, device=dev).detach().to(dt)
    if pts.ndim == 2:
        pts, nrm = pts[None].expand(B, -1, -1), nrm[None].expand(B, -1, -1)
    if pts.shape != nrm.shape or pts.ndim != 3 or pts.shape[0] != B or pts.shape[-1] != 3 or pts.shape[1] == 0:
        raise TouchgraspError(f"clear_grasps: points and normals must be [N,3] or [{B},N,3] with N > 0, "
                              f"found {tuple(pts.shape)} and {tuple(nrm.shape)}")
    margin = float(margin_mm) / 1000.0
    if B == 0:
        return q0, T0, {"depth_before_mm": q0.new_zeros(0), "depth_after_mm": q0.new_zeros(0),
                        "steps": torch.zeros(0, dtype=torch.long, device=dev)}
    # the clouds do not move: on the CPU their search trees are built once
    trees = cloud_trees(pts) if pts.device.type == "cpu" else None
    lo, hi = hand.limits(q0.shape[-1])
    qv, Tv = q0.clone().requires_grad_(True), T0.clone().requires_grad_(True)
    opt = torch.optim.Adam([{"params": [qv], "lr": LR_JOINTS}, {"params": [Tv], "lr": LR_PALM}])
    active = torch.ones(B, dtype=torch.bool, device=dev)
    moved = torch.zeros(B, dtype=torch.long, device=dev)
    deepest = torch.zeros(B, dtype=dt, device=dev)
    before = None
    for step in range(int(steps) + 1):
        # only the grasps still too deep are posed: the others keep their pose and depth
        idx = torch.nonzero(active, as_tuple=True)[0]
        with torch.enable_grad():
            state = hand.forward(qv[idx], R[idx], Tv[idx])
            obj = solid.depth(state, pts[idx])  # [b,N] cloud points inside the hand
            hnd = hand_behind_cloud(state.surface_points, pts[idx], nrm[idx],
                                    None if trees is None else [trees[i] for i in idx.tolist()])  # [b,S] the hand inside the cloud
        deepest[idx] = torch.maximum(obj.amax(-1), hnd.amax(-1)).detach()
        if before is None:
            before = deepest.clone()
        still = deepest[idx] > margin
        active[idx] = still
        if step == int(steps) or not bool(active.any()):
            break
        with torch.enable_grad():  # a caller's no_grad does not stop the steps
            per = DEPTH_WEIGHT * ((obj - margin).relu().square().sum(-1) + (hnd - margin).relu().square().sum(-1))
            per = per + JOINT_PULL * (qv[idx] - q0[idx]).square().sum(-1) + PALM_PULL * (Tv[idx] - T0[idx]).square().sum(-1)
            opt.zero_grad()
            # a grasp's loss depends on its own pose only, so the batch moves each as if alone
            (per * still).sum().backward()
        keep_q, keep_T = qv.detach().clone(), Tv.detach().clone()
        opt.step()
        with torch.no_grad():
            # grasps already clear keep their pose (Adam's momentum would move them on)
            qv.copy_(torch.where(active[:, None], torch.maximum(torch.minimum(qv, hi), lo), keep_q))
            Tv.copy_(torch.where(active[:, None], Tv, keep_T))
        moved += active.long()
    info = {"depth_before_mm": before * 1000.0, "depth_after_mm": deepest * 1000.0, "steps": moved}
    return qv.detach(), Tv.detach(), info


def mesh_frame_cloud(batch: dict):
    """(points, normals) [B,N,3] of a collated batch's input clouds in the annotation's mesh frame,
    where ``models.evaluate.predict_hypotheses`` returns the grasps (undoing the rotation about
    gravity and the centring of the network's input)."""
    rz = batch["rotation_z"].float()
    return batch["points"].float() @ rz + batch["centre"].float()[:, None], batch["normals"].float() @ rz


def clear_network_grasps(batches: list[dict], q, R, T, margin_mm: float, hand, solid=None):
    """(q, T) [B,K,...] of a network's grasps (mesh frame, as ``models.evaluate.predict_hypotheses``
    returns them) cleared of each item's input cloud: the points of all its inputs (``batches``,
    collated dataset items with ``points``, ``normals``, ``rotation_z`` and ``centre``) mapped to
    the mesh frame. Returns (q, T, info) as :func:`clear_grasps` does, info's entries [B,K]."""
    import torch

    clouds = [mesh_frame_cloud(b) for b in batches]
    points, normals = torch.cat([c[0] for c in clouds], 1), torch.cat([c[1] for c in clouds], 1)
    B, K = q.shape[:2]
    qc, Tc, info = clear_grasps(hand, q.reshape(B * K, -1), R.reshape(B * K, 3, 3), T.reshape(B * K, 3),
                                points.repeat_interleave(K, 0), normals.repeat_interleave(K, 0), margin_mm, solid=solid)
    info = {k: v.reshape(B, K) for k, v in info.items()}
    return qc.to(q.dtype).reshape(q.shape), Tc.to(T.dtype).reshape(T.shape), info
