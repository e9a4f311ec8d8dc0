"""Benchmark of touchgrasp.kernels: Warp (CPU, CUDA) against a brute-force torch reference.

Workload per mesh: B grasps x (16 keypoints + S hand-surface samples) near the surface of a
noisy geodesic sphere (5 cm radius) of F faces.
  query       signed distance + closest point of all B*(16+S) points (MeshSDF), fwd / fwd+bwd;
              query_warp_normal / query_none: the same forward with sign="warp_normal" / "none"
  losses      semantic_losses (attraction, repulsion, angle, self-collision, penetration) for B
              grasps, forward + backward w.r.t. keypoints, surface samples, joints and spheres;
              with --hand the grasps are the real Shadow Hand (touchgrasp.hand.HandModel.shadow,
              forward kinematics outside the timed call) posed around the mesh, else synthetic
              samples drawn over the whole surface with 24 fake spheres and 64 pairs
  term:*      each loss term alone, forward + backward, on the same grasps (Warp backends):
              areas (the one area query behind attraction and repulsion), angle, self (the Warp
              self-collision kernel; "x torch" is over the dense torch formula, term:self_torch),
              penetration at the config's bound and at the other config's bound
  grid        SDFGrid.sample of the same points (dense grid, trilinear), fwd+bwd, with its error
The torch reference evaluates every point against every triangle; it runs on a subset of the
points (--ref-points / --ref-grasps) and its time is scaled linearly (it is exactly linear in the
number of points). Ratios compare Warp with the reference on the same device.

    python bench/kernels.py --device cpu --faces 5000 --grasps 4 --repeats 3     # small, CPU
    python bench/kernels.py --device cuda                                          # H100 run
    python bench/kernels.py --device cuda --hand                                   # hand grasps
    python bench/kernels.py --device cpu --faces 5000 --grasps 8 --surface 1024 --repeats 2 --hand
"""
from __future__ import annotations

import argparse
import datetime
import importlib.util
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


def load_kernels():
    try:
        import touchgrasp.kernels as tk
    except ImportError:
        # a bare checkout (no installed package): load kernels/ on its own, it needs nothing else
        spec = importlib.util.spec_from_file_location(
            "touchgrasp_kernels", ROOT / "kernels" / "__init__.py",
            submodule_search_locations=[str(ROOT / "kernels")])
        tk = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = tk
        spec.loader.exec_module(tk)
    return tk


tk = load_kernels()

# -------------------------------------------------------------------------------------------
# shapes and workloads (made here: the GPU machine has no trimesh)


def geodesic_sphere(target_faces: int, radius: float = 0.05, noise: float = 0.1, seed: int = 0):
    """Icosahedron with each edge cut in n (20 n^2 faces ~ target), projected on a bumpy sphere."""
    n = max(1, round(math.sqrt(target_faces / 20)))
    t = (1 + 5 ** 0.5) / 2
    ico_v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                      [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
                     dtype=np.float64)
    ico_f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                      [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                      [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                      [8, 6, 7], [9, 8, 1]])
    ij = [(i, j) for i in range(n + 1) for j in range(n + 1 - i)]
    local = {p: k for k, p in enumerate(ij)}
    tris = []
    for i in range(n):
        for j in range(n - i):
            tris.append((local[(i, j)], local[(i + 1, j)], local[(i, j + 1)]))
            if i + j + 1 < n:
                tris.append((local[(i + 1, j)], local[(i + 1, j + 1)], local[(i, j + 1)]))
    ij = np.array(ij, dtype=np.float64) / n
    tris = np.array(tris)
    pts, faces = [], []
    for k, (a, b, c) in enumerate(ico_f):
        A, B, C = ico_v[a], ico_v[b], ico_v[c]
        pts.append(A + np.outer(ij[:, 0], B - A) + np.outer(ij[:, 1], C - A))
        faces.append(tris + k * len(ij))
    pts = np.concatenate(pts)
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    _, first, inverse = np.unique(np.round(pts, 9), axis=0, return_index=True,
                                  return_inverse=True)
    verts = pts[first]
    faces = inverse.reshape(-1)[np.concatenate(faces)]
    rng = np.random.default_rng(seed)
    k = rng.normal(size=(6, 3)) * 3
    phase = rng.uniform(0, 2 * np.pi, size=6)
    bump = np.sin(verts @ k.T + phase).mean(1)
    return verts * (radius * (1 + noise * bump))[:, None], faces


def surface_points_normals(v, f, count, rng):
    """Points on the surface (area-weighted) and the unit normals of their faces."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    area = np.linalg.norm(n, axis=1)
    face = rng.choice(len(f), size=count, p=area / area.sum())
    r1, r2 = rng.uniform(size=(2, count))
    s = np.sqrt(r1)
    p = (1 - s)[:, None] * a[face] + (s * (1 - r2))[:, None] * b[face] + (s * r2)[:, None] * c[face]
    return p, n[face] / area[face, None]


def surface_samples(v, f, count, rng, offset=0.005):
    """Points on the surface (area-weighted) moved along the face normal by U(-offset, offset)."""
    p, normal = surface_points_normals(v, f, count, rng)
    return p + normal * rng.uniform(-offset, offset, size=(count, 1))


def morton_order(points):
    """Indices sorting points [N,3] along a Z-order curve (10 bits per axis)."""
    lo, hi = points.min(0), points.max(0)
    q = ((points - lo) / np.maximum(hi - lo, 1e-12) * 1023).astype(np.uint64)
    code = np.zeros(len(points), dtype=np.uint64)
    for bit in range(10):
        for axis in range(3):
            code |= ((q[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return np.argsort(code, kind="stable")


LOSS_CONFIG = None  # set by --loss-config (main)
LOSS_CONFIG_NAME = "train"
COHERENT = False  # set by --coherent: hand-like sample order (neighbours query neighbours)
HAND = False  # set by --hand: the losses' grasps are the real hand model posed around the mesh


def areas_of(v, f, num_areas=4):
    centre = v[f].mean(1)
    ang = np.arctan2(centre[:, 1], centre[:, 0])
    label = np.minimum(((ang + np.pi) / (2 * np.pi) * num_areas).astype(int), num_areas - 1)
    areas = [np.flatnonzero(label == a) for a in range(num_areas)]
    rng = np.random.default_rng(1)
    masks = (rng.uniform(size=(num_areas, 16)) < 0.3).astype(np.uint8)
    masks[0] = 0
    return areas, masks


def hand_batch(v, f, b, s, device, seed=0):
    if HAND:
        return hand_model_batch(v, f, b, s, device, seed)
    rng = np.random.default_rng(seed)
    kp = surface_samples(v, f, b * 16, rng, offset=0.02).reshape(b, 16, 3)
    surf = surface_samples(v, f, b * s, rng).reshape(b, s, 3)
    if COHERENT:
        surf = np.stack([g[morton_order(g)] for g in surf])
    g = torch.Generator().manual_seed(seed)
    k = 24
    pairs = torch.randint(0, k, (64, 2), generator=g)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    x = dict(
        keypoints=torch.tensor(kp, dtype=torch.float32),
        surface_points=torch.tensor(surf, dtype=torch.float32),
        q=torch.rand(b, 24, generator=g) * 3 - 1.5,
        q_lower=torch.full((24,), -1.0),
        q_upper=torch.full((24,), 1.0),
        sphere_centers=torch.rand(b, k, 3, generator=g) * 0.1,
        sphere_radii=torch.full((k,), 0.01),
        sphere_pairs=pairs,
    )
    return {n: t.to(device) for n, t in x.items()}


_HAND_MODELS: dict = {}


def hand_model(device, num_surface):
    """touchgrasp.hand.HandModel.shadow on `device` with `num_surface` samples (built once)."""
    key = (str(device), num_surface)
    if key not in _HAND_MODELS:
        try:
            from touchgrasp.hand.model import HandModel
        except ImportError as e:
            raise SystemExit(f"--hand needs the touchgrasp package (touchgrasp.hand): {e}")
        _HAND_MODELS[key] = HandModel.shadow(device=device, num_surface_points=num_surface)
    return _HAND_MODELS[key]


def hand_model_batch(v, f, b, s, device, seed=0):
    """B Shadow Hand grasps around the mesh: the hand model's own keypoints, surface samples
    and self-collision spheres, for random in-limit joints.

    Each palm is placed with its keypoint (the centre of the palmar face) U(1, 3) cm off a
    random surface point along the outward normal, the palmar side (-y of the palm) facing the
    object, rolled at random about the normal; q = model.random_q(B, seed) [B,22], limits
    model.limits(22). The forward kinematics runs here, outside the timed calls: the outputs
    come back detached (`with_grad` makes them leaves).
    """
    from touchgrasp.codes import PARTS

    model = hand_model(device, s)
    rng = np.random.default_rng(seed)
    p, n = surface_points_normals(v, f, b, rng)
    # the test shape is star-shaped about the origin: outward is away from it
    n = np.where((np.einsum("bi,bi->b", n, p) < 0)[:, None], -n, n)
    u = np.cross(n, rng.normal(size=(b, 3)))          # fingers' direction (palm z), random roll
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    # palm frame -> object: columns x = y × z, y = n (so the palmar -y faces -n), z = u
    R = np.stack([np.cross(n, u), n, u], axis=-1)
    target = p + n * rng.uniform(0.01, 0.03, size=(b, 1))
    q = model.random_q(b, seed)
    lower, upper = model.limits(q.shape[-1])
    with torch.no_grad():
        palm_kp = model.forward(q[:1]).keypoints[0, PARTS.index("palm")].double().cpu().numpy()
        T = target - R @ palm_kp
        st = model.forward(q, torch.as_tensor(R, dtype=model.dtype, device=model.device),
                           torch.as_tensor(T, dtype=model.dtype, device=model.device))
        x = dict(
            keypoints=st.keypoints, surface_points=st.surface_points, q=q, q_lower=lower,
            q_upper=upper, sphere_centers=st.sphere_centers, sphere_radii=model.sphere_radii,
            sphere_pairs=model.self_collision_pairs,
        )
        return {k: t.detach().to(device).contiguous() for k, t in x.items()}


def loss_config(name):
    """LossConfig as the project's consumers build it, and a line saying so.

    train: toolkit/models/losses.py GraspObjective (beta 0.01, every lambda 1, the default
    penetration_max_dist 1.0 m); synthesis: toolkit/synthesis/optimiser.py `_losses` with the
    SynthesisConfig defaults (penetration_max_dist 0.04 m, the optimiser's weights; the
    penetration ramp at full weight).
    """
    if name == "train":
        cfg = tk.LossConfig(beta=0.01, lambda_attraction=1.0, lambda_repulsion=1.0,
                            lambda_angle=1.0, lambda_self=1.0, lambda_penetration=1.0)
        return cfg, ("LossConfig as GraspObjective (training) builds it: beta=0.01, all lambda=1, "
                     f"penetration_max_dist={cfg.penetration_max_dist} m (the default)")
    try:
        from touchgrasp.synthesis.optimiser import SynthesisConfig
    except ImportError as e:
        raise SystemExit(f"--loss-config synthesis needs the touchgrasp package: {e}")
    sc = SynthesisConfig()
    # the optimiser passes alpha as a list (copied to the device every call); one value here
    alpha = sc.part_weights[0] if len(set(sc.part_weights)) == 1 else list(sc.part_weights)
    cfg = tk.LossConfig(alpha=alpha, lambda_attraction=sc.w_attraction,
                        lambda_repulsion=sc.w_repulsion, lambda_angle=sc.w_limits,
                        lambda_self=sc.w_self, lambda_penetration=sc.w_penetration,
                        lambda_contact=0.0, penetration_max_dist=sc.penetration_max_dist,
                        beta=sc.repulsion_beta)
    return cfg, ("LossConfig as the synthesis optimiser builds it (SynthesisConfig defaults): "
                 f"beta={cfg.beta}, penetration_max_dist={cfg.penetration_max_dist} m")


# the other consumer's penetration bound, timed alone in the breakdown
OTHER_PEN_BOUND = {"train": 0.04, "synthesis": 1.0}

GRAD = ("keypoints", "surface_points", "q", "sphere_centers")

# -------------------------------------------------------------------------------------------
# the torch reference (brute force over all triangles)


class TorchReference:
    def __init__(self, v, f, device, chunk_elems):
        self.v = torch.tensor(v, dtype=torch.float32, device=device)
        self.f = torch.tensor(f, dtype=torch.int64, device=device)
        self.chunk_elems = chunk_elems

    def _closest(self, p, a, b, c):
        # Ericson's closest point on triangle, vectorised over [n, F]
        ab, ac, ap = b - a, c - a, p - a
        d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
        bp = p - b
        d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
        cp = p - c
        d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
        va = d3 * d6 - d5 * d4
        vb = d5 * d2 - d1 * d6
        vc = d1 * d4 - d3 * d2
        tiny = 1e-30
        denom = 1.0 / (va + vb + vc + tiny)
        v_ = vb * denom
        w_ = vc * denom
        res = a + ab * v_.unsqueeze(-1) + ac * w_.unsqueeze(-1)
        # edges and vertices
        t_ab = (d1 / (d1 - d3 + tiny)).clamp(0, 1)
        t_ac = (d2 / (d2 - d6 + tiny)).clamp(0, 1)
        t_bc = ((d4 - d3) / ((d4 - d3) + (d5 - d6) + tiny)).clamp(0, 1)
        on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        on_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        res = torch.where(on_bc.unsqueeze(-1), b + (c - b) * t_bc.unsqueeze(-1), res)
        res = torch.where(on_ac.unsqueeze(-1), a + ac * t_ac.unsqueeze(-1), res)
        res = torch.where(on_ab.unsqueeze(-1), a + ab * t_ab.unsqueeze(-1), res)
        res = torch.where(((d6 >= 0) & (d5 <= d6)).unsqueeze(-1), c, res)
        res = torch.where(((d3 >= 0) & (d4 <= d3)).unsqueeze(-1), b, res)
        res = torch.where(((d1 <= 0) & (d2 <= 0)).unsqueeze(-1), a, res)
        return res

    def signed(self, points, faces=None):
        """Signed distance [N] (sign from the closest face's normal), differentiable."""
        f = self.f if faces is None else self.f[faces]
        a, b, c = (self.v[f[:, i]].unsqueeze(0) for i in range(3))
        n = torch.cross(b - a, c - a, dim=-1)
        step = max(1, self.chunk_elems // max(1, f.shape[0]))
        best = []
        # the search over all triangles needs no graph; the winner is re-evaluated with one
        with torch.no_grad():
            for s in range(0, points.shape[0], step):
                p = points[s:s + step].unsqueeze(1)
                cl = self._closest(p, a, b, c)
                best.append(((p - cl) ** 2).sum(-1).argmin(1))
        best = torch.cat(best)
        p = points.unsqueeze(1)
        cbest = self._closest(p, a[0, best].unsqueeze(1), b[0, best].unsqueeze(1),
                              c[0, best].unsqueeze(1))[:, 0]
        diff = points - cbest
        dist = torch.sqrt((diff ** 2).sum(-1) + 1e-20)
        sign = torch.sign((diff * n[0, best]).sum(-1)).detach()
        return torch.where(sign < 0, -dist, dist)

    def losses(self, x, areas, masks, cfg):
        kp = x["keypoints"]
        b = kp.shape[0]
        l_att = kp.new_zeros(b)
        l_rep = kp.new_zeros(b)
        functional = masks.any(1)
        for j in range(16):
            o = [a for a in range(len(areas)) if functional[a] and masks[a, j]]
            r = [a for a in range(len(areas)) if functional[a] and not masks[a, j]]
            if o:
                fo = torch.as_tensor(np.concatenate([areas[a] for a in o]), device=kp.device)
                l_att = l_att + cfg.alpha * self.signed(kp[:, j], fo).abs()
            if r:
                fr = torch.as_tensor(np.concatenate([areas[a] for a in r]), device=kp.device)
                d = self.signed(kp[:, j], fr).abs()
                l_rep = l_rep + cfg.gamma * torch.relu(torch.log(cfg.beta / (d + cfg.epsilon)))
        q = x["q"]
        l_ang = (torch.relu(q - x["q_upper"]) + torch.relu(x["q_lower"] - q)).sum(-1)
        c, pr = x["sphere_centers"], x["sphere_pairs"]
        dist = torch.sqrt(((c[:, pr[:, 0]] - c[:, pr[:, 1]]) ** 2).sum(-1) + 1e-12)
        l_self = cfg.mu * torch.relu(x["sphere_radii"][pr[:, 0]] + x["sphere_radii"][pr[:, 1]]
                                     - dist).sum(-1)
        sp = x["surface_points"]
        sd = self.signed(sp.reshape(-1, 3)).reshape(sp.shape[:2])
        # samples with no face within the bound count as not penetrating, as in the kernels
        l_pen = torch.where(sd.abs() <= cfg.penetration_max_dist, torch.relu(-sd), 0 * sd).sum(-1)
        return (cfg.lambda_attraction * l_att + cfg.lambda_repulsion * l_rep
                + cfg.lambda_angle * l_ang + cfg.lambda_self * l_self
                + cfg.lambda_penetration * l_pen)


# -------------------------------------------------------------------------------------------
# timing


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device, repeats, warmup=2):
    """Mean seconds per call (CUDA events on the GPU, wall clock on the CPU)."""
    for _ in range(warmup):
        fn()
    sync(device)
    if device.type == "cuda":
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        for _ in range(repeats):
            fn()
        end.record()
        sync(device)
        return start.elapsed_time(end) / 1e3 / repeats
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def term_calls(x, aset, sdf, cfg):
    """Each loss term alone, forward + backward w.r.t. its hand inputs (leaves of x)."""
    kp, sp, q, c = (x[n] for n in GRAD)

    def areas():
        kp.grad = None
        d = aset.query(kp)
        (tk.attraction_loss(d, cfg.alpha)
         + tk.repulsion_loss(d, cfg.gamma, cfg.beta, cfg.epsilon)).sum().backward()

    def angle():
        q.grad = None
        tk.angle_loss(q, x["q_lower"], x["q_upper"]).sum().backward()

    def self_collision(fn=tk.self_collision_loss):
        c.grad = None
        fn(c, x["sphere_radii"], x["sphere_pairs"], cfg.mu).sum().backward()

    def penetration(bound):
        def run():
            sp.grad = None
            sdf.penetration_depth(sp, max_dist=bound,
                                  approximate_beyond=cfg.penetration_approximate_beyond).sum().backward()
        return run

    other = OTHER_PEN_BOUND[LOSS_CONFIG_NAME]
    return {
        "areas": areas, "angle": angle, "self": self_collision,
        "self_torch": lambda: self_collision(tk.losses._self_collision_torch),
        f"pen@{cfg.penetration_max_dist:g}m": penetration(cfg.penetration_max_dist),
        f"pen@{other:g}m": penetration(other),
    }


def with_grad(x):
    return {n: (t.detach().clone().requires_grad_(True) if n in GRAD else t)
            for n, t in x.items()}


def bench_mesh(faces_target, backends, args, rows):
    v, f = geodesic_sphere(faces_target, seed=faces_target)
    nf = len(f)
    areas, masks = areas_of(v, f)
    cfg = LOSS_CONFIG
    b, s = args.grasps, args.surface
    n_points = b * (16 + s)
    rng = np.random.default_rng(0)
    pts_np = surface_samples(v, f, n_points, rng)
    if COHERENT:
        pts_np = pts_np[morton_order(pts_np)]
    pts_all = torch.tensor(pts_np, dtype=torch.float32)
    results = {}
    for backend in backends:
        kind, dev_name = backend.split("-")
        device = torch.device(dev_name)
        label = f"{kind}-{dev_name}"
        try:
            if kind == "warp":
                sdf = tk.MeshSDF(v, f, device=device, max_dist=args.max_dist)
                aset = tk.AreaSet(v, f, areas, masks, device=device)
                pts = pts_all.to(device)
                pg = pts.clone().requires_grad_(True)

                def fwd():
                    sdf.query(pts)

                def fwd_bwd():
                    pg.grad = None
                    sdf.query(pg).distance.sum().backward()

                x = with_grad(hand_batch(v, f, b, s, device))

                def losses():
                    for t in GRAD:
                        x[t].grad = None
                    out = tk.semantic_losses(areas=aset, sdf=sdf, config=cfg, **x)
                    out["total"].sum().backward()

                t_fwd = timed(fwd, device, args.repeats)
                t_fb = timed(fwd_bwd, device, args.repeats)
                t_loss = timed(losses, device, args.repeats)
                scale_q = scale_l = 1.0
                other = {f"term:{name}": timed(fn, device, args.repeats)
                         for name, fn in term_calls(x, aset, sdf, cfg).items()}
                for sign in ("warp_normal", "none"):
                    alt = tk.MeshSDF(v, f, device=device, max_dist=args.max_dist, sign=sign)
                    other[f"query_{sign}"] = timed(lambda: alt.query(pts), device, args.repeats)
                grid = sdf.grid(resolution=args.grid_res)

                def grid_fb():
                    pg.grad = None
                    grid.sample(pg).sum().backward()

                t_grid = timed(grid_fb, device, args.repeats)
                # correctness on this device: Warp against the brute-force reference
                ref = TorchReference(v, f, device, args.ref_chunk // 8)
                n_check = args.check_points if dev_name == "cuda" else args.check_points // 16
                probe = pts[:n_check].clone().requires_grad_(True)
                d_w = sdf.query(probe, max_dist=1.0).distance
                (g_w,) = torch.autograd.grad(d_w.sum(), probe)
                probe_ref = probe.detach().clone().requires_grad_(True)
                d_r = ref.signed(probe_ref)
                (g_r,) = torch.autograd.grad(d_r.sum(), probe_ref)
                away = d_r.detach().abs() > 1e-4  # directions are resolved away from the surface
                d_w, d_r = d_w.detach(), d_r.detach()
                # and the losses of the first grasps: relative error of the per-grasp total
                b_chk = min(b, args.ref_grasps if dev_name == "cuda" else args.ref_grasps_cpu)
                xs = hand_batch(v, f, b_chk, s, device)
                with torch.no_grad():
                    l_w = tk.semantic_losses(areas=aset, sdf=sdf, config=cfg, **xs)["total"]
                    l_r = ref.losses(xs, areas, masks, cfg)
                rel = float(((l_w - l_r).abs() / l_r.abs().clamp(min=1e-9)).max())
                check = (float((d_w.abs() - d_r.abs()).abs().max()),
                         float((torch.sign(d_w) == torch.sign(d_r)).float().mean()),
                         float(torch.nn.functional.cosine_similarity(g_w[away], g_r[away]).min()),
                         rel)
                with torch.no_grad():
                    probe = pts[: min(len(pts), 65536)]
                    err = (grid.sample(probe) - sdf.query(probe, max_dist=1.0).distance).abs()
                grid_err = (float(err.mean()), float(err.max()))
            else:
                ref = TorchReference(v, f, device, args.ref_chunk if dev_name == "cuda"
                                     else args.ref_chunk // 8)
                n_ref = min(n_points, args.ref_points if dev_name == "cuda" else args.ref_points_cpu)
                pts = pts_all[:n_ref].to(device)
                pg = pts.clone().requires_grad_(True)

                def fwd():
                    with torch.no_grad():
                        ref.signed(pts)

                def fwd_bwd():
                    pg.grad = None
                    ref.signed(pg).sum().backward()

                b_ref = min(b, args.ref_grasps if dev_name == "cuda" else args.ref_grasps_cpu)
                x = with_grad(hand_batch(v, f, b_ref, s, device))

                def losses():
                    for t in GRAD:
                        x[t].grad = None
                    ref.losses(x, areas, masks, cfg).sum().backward()

                reps = max(1, args.repeats // 4)
                t_fwd = timed(fwd, device, reps, warmup=1)
                t_fb = timed(fwd_bwd, device, reps, warmup=1)
                t_loss = timed(losses, device, reps, warmup=1)
                scale_q, scale_l = n_points / n_ref, b / b_ref
                t_grid, grid_err, check, other = None, None, None, {}
        except Exception as e:  # a backend missing on this machine (e.g. Warp's CPU compiler)
            print(f"  {label} on {nf} faces: not available ({type(e).__name__}: {e})".rstrip(),
                  file=sys.stderr)
            continue
        results[label] = dict(query_fwd=t_fwd * scale_q, query_fwd_bwd=t_fb * scale_q,
                              losses=t_loss * scale_l, grid=t_grid, grid_err=grid_err,
                              extrapolated=scale_q > 1 or scale_l > 1, check=check, **other)
    for label, r in results.items():
        dev_name = label.split("-")[1]
        base = results.get(f"torch-{dev_name}")
        works = [("query_fwd", n_points), ("query_fwd_bwd", n_points),
                 ("query_warp_normal", n_points), ("query_none", n_points), ("losses", b)]
        works += [(w, b) for w in r if w.startswith("term:")] + [("grid", n_points)]
        for work, n in works:
            t = r.get(work)
            if t is None:
                continue
            ref_work = "query_fwd" if work.startswith("query_") and work != "query_fwd_bwd" else work
            ratio = (base[ref_work] / t if base and base.get(ref_work) and label.startswith("warp")
                     else None)
            if work == "term:self":  # the kernel over the dense torch formula, same device
                ratio = r["term:self_torch"] / t
            rows.append(dict(faces=nf, work=work, backend=label, ms=t * 1e3, rate=n / t,
                             unit="grasps/s" if work == "losses" or work.startswith("term:")
                             else "queries/s",
                             ratio=ratio, extrapolated=r["extrapolated"],
                             grid_err=r["grid_err"] if work == "grid" else None,
                             check=r["check"] if work == "query_fwd" else None))


TERM_NOTES = {
    "term:areas": "attraction + repulsion: one area query serves both",
    "term:angle": "joint limits (torch)",
    "term:self": "Warp kernel; x torch = over term:self_torch",
    "term:self_torch": "the dense torch formula ([B,P,3] gathers), for comparison",
    "term:pen": "penetration_depth at this bound",
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", choices=["cpu", "cuda", "all"], default="all",
                    help="cpu: Warp-CPU and torch-CPU; cuda: Warp-CUDA and torch-CUDA; all: both")
    ap.add_argument("--faces", default="5000,10000,20000,50000",
                    help="comma-separated face counts of the test meshes")
    ap.add_argument("--grasps", type=int, default=4096, help="grasps B per call")
    ap.add_argument("--surface", type=int, default=1024, help="hand-surface samples per grasp")
    ap.add_argument("--repeats", type=int, default=20, help="timed calls per measurement")
    ap.add_argument("--max-dist", type=float, default=0.02,
                    help="near-surface bound of the query benchmark (metres)")
    ap.add_argument("--grid-res", type=int, default=128, help="resolution of the dense grid")
    ap.add_argument("--ref-points", type=int, default=16384,
                    help="points the CUDA torch reference runs on (time scaled to all points)")
    ap.add_argument("--ref-points-cpu", type=int, default=512)
    ap.add_argument("--ref-grasps", type=int, default=8, help="grasps for the CUDA torch loss reference")
    ap.add_argument("--ref-grasps-cpu", type=int, default=1)
    ap.add_argument("--ref-chunk", type=int, default=1 << 23,
                    help="point x face pairs per chunk of the CUDA reference (memory bound)")
    ap.add_argument("--check-points", type=int, default=4096,
                    help="points of the Warp-vs-reference correctness check (1/16 of it on CPU)")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch default)")
    ap.add_argument("--coherent", action="store_true",
                    help="sort the samples along a Z-order curve, as a hand model's per-link "
                         "samples are (default: random order, the worst case for a GPU)")
    ap.add_argument("--hand", action="store_true",
                    help="the losses' grasps are the real Shadow Hand (HandModel.shadow: 16 "
                         "keypoints, --surface samples in the model's link-by-link order, 103 "
                         "spheres / 3150 pairs, 22 joints in their limits), palms 1-3 cm off the "
                         "surface facing it (default: synthetic samples, 24 spheres, 64 pairs)")
    ap.add_argument("--loss-config", choices=["train", "synthesis"], default="train",
                    help="LossConfig as GraspObjective (train, penetration_max_dist 1.0 m) or "
                         "the synthesis optimiser (0.04 m) builds it")
    ap.add_argument("--approximate-beyond", type=float, default=None,
                    help="LossConfig.penetration_approximate_beyond (m): deep samples take the node "
                         "grid's trilinear depth (default: every depth exact)")
    args = ap.parse_args(argv)
    global COHERENT, HAND, LOSS_CONFIG, LOSS_CONFIG_NAME
    COHERENT = args.coherent
    HAND = args.hand
    LOSS_CONFIG_NAME = args.loss_config
    LOSS_CONFIG, config_line = loss_config(args.loss_config)
    if args.approximate_beyond is not None:
        import dataclasses

        LOSS_CONFIG = dataclasses.replace(LOSS_CONFIG, penetration_approximate_beyond=args.approximate_beyond)
        config_line += (f"; penetration_approximate_beyond={args.approximate_beyond} m (deep samples: "
                        "the grid's trilinear depth; the torch reference stays exact)")
    if args.threads:
        torch.set_num_threads(args.threads)
    devices = ["cpu", "cuda"] if args.device == "all" else [args.device]
    if "cuda" in devices and not torch.cuda.is_available():
        if args.device == "cuda":
            ap.error("--device cuda: torch sees no CUDA device")
        devices.remove("cuda")
    backends = [f"{k}-{d}" for d in devices for k in ("torch", "warp")]
    import warp

    card = torch.cuda.get_device_name() if "cuda" in devices else platform.processor() or "cpu"
    print(f"# touchgrasp.kernels benchmark  {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC")
    print(f"# device: {card}; torch {torch.__version__} ({torch.get_num_threads()} CPU threads); "
          f"warp {warp.config.version}")
    print(f"# B={args.grasps} grasps x (16 keypoints + {args.surface} surface samples), "
          f"near-surface max_dist={args.max_dist} m, grid {args.grid_res}^3, "
          f"{'coherent' if args.coherent else 'random'} sample order")
    if args.hand:
        m = hand_model("cpu", args.surface)
        print(f"# losses: hand workload, HandModel.shadow: 16 keypoints, {m.num_surface_points} "
              f"surface samples (model order), {m.num_spheres} spheres / "
              f"{len(m.self_collision_pairs)} pairs, q [B,{m.num_joints}] random in the limits; "
              "palm 1-3 cm off the surface along the outward normal, facing it; FK not timed")
    else:
        print("# losses: synthetic workload: 16 keypoints within 2 cm, samples within 5 mm of the "
              "whole surface, 24 random spheres / 64 pairs, q [B,24]")
    print(f"# {config_line}")
    rows = []
    for nf in [int(s) for s in args.faces.split(",") if s]:
        bench_mesh(nf, backends, args, rows)
    head = f"{'faces':>6} {'workload':<18} {'backend':<11} {'ms/call':>10} {'rate':>12} {'unit':<10} {'x torch':>8}  note"
    print(head)
    print("-" * len(head))
    for r in rows:
        ratio = f"{r['ratio']:.1f}" if r["ratio"] else "-"
        note = "reference timed on a subset, scaled" if r["extrapolated"] else ""
        note = TERM_NOTES.get(r["work"].split("@")[0], note)
        if r["check"]:
            e, agree, cos, rel = r["check"]
            note = (f"vs reference: |d| err {e * 1e6:.2f} um, sign agrees {agree:.2%}, "
                    f"grad cos >= {cos:.4f}, losses rel err {rel:.1e}")
        if r["grid_err"]:
            note = f"|grid - exact| mean {r['grid_err'][0] * 1e3:.3f} mm, max {r['grid_err'][1] * 1e3:.3f} mm"
        print(f"{r['faces']:>6} {r['work']:<18} {r['backend']:<11} {r['ms']:>10.3f} "
              f"{r['rate']:>12.3e} {r['unit']:<10} {ratio:>8}  {note}")
    print("\n# per-term breakdown, fwd+bwd each alone (Warp backends; ms, share of all losses)")
    for key in dict.fromkeys((r["faces"], r["backend"]) for r in rows if r["work"] == "losses"):
        mine = {r["work"]: r["ms"] for r in rows if (r["faces"], r["backend"]) == key}
        if not key[1].startswith("warp") or "losses" not in mine:
            continue
        other = f"term:pen@{OTHER_PEN_BOUND[LOSS_CONFIG_NAME]:g}m"
        terms = sorted(((w[5:], t) for w, t in mine.items()
                        if w.startswith("term:") and w not in ("term:self_torch", other)),
                       key=lambda wt: -wt[1])
        parts = ", ".join(f"{w} {t:.3f} ({t / mine['losses']:.0%})" for w, t in terms)
        print(f"  {key[0]:>6} faces {key[1]}: all losses {mine['losses']:.3f} ms = {parts}; "
              f"not in it: {other[5:]} (the other config's bound) {mine[other]:.3f}, "
              f"dense torch self-collision {mine['term:self_torch']:.3f}")
    cuda_rows = [r for r in rows if r["backend"] == "warp-cuda"]
    if cuda_rows:
        print("\n# targets (Warp-CUDA)")
        near = [r for r in cuda_rows if r["work"] == "query_fwd"]
        ten = min(near, key=lambda r: abs(r["faces"] - 10000))
        print(f"  near-surface queries/s on {ten['faces']} faces: {ten['rate']:.3e} "
              f"(target >= 1e9: {'met' if ten['rate'] >= 1e9 else 'NOT met'})")
        loss = [r for r in cuda_rows if r["work"] == "losses"]
        if args.grasps == 4096:
            worst = max(loss, key=lambda r: r["ms"])
            print(f"  all losses fwd+bwd, 4096 grasps ({'hand' if args.hand else 'synthetic'} "
                  f"workload, --loss-config {args.loss_config}): {worst['ms']:.2f} ms worst over "
                  f"meshes (target <= 5 ms: {'met' if worst['ms'] <= 5 else 'NOT met'})")
        ratios = [r["ratio"] for r in cuda_rows if r["ratio"]]
        if ratios:
            print(f"  speed-up over the torch reference on the same GPU: min {min(ratios):.0f}x "
                  f"(target >= 20x: {'met' if min(ratios) >= 20 else 'NOT met'})")


if __name__ == "__main__":
    main()
