"""Where the penetration query's time goes: BatchedMeshSDF.penetration_depth with and without the
node grid, on three kinds of samples, forward + backward.

Workloads per mesh (the noisy geodesic sphere of bench/kernels.py, 5 cm radius, F faces), B
grasps x S samples:
  hand       the Shadow Hand's own surface samples (HandModel.shadow, model order), random
             in-limit joints, the palm 1-3 cm off the surface facing it (bench/kernels.py --hand)
  near       samples within 5 mm of the surface on both sides, random order
  near-z     the same samples sorted along a Z-order curve (neighbours query neighbours)
With --approximate-beyond D[,D...] a second table times each grid again with
penetration_depth(..., approximate_beyond=D) and gives its error against the exact depths.
For each node-grid resolution (0 = no grid: the near search, shrunk box and ray of before) the
time per call and the samples/s; "x grid 0" is the grid-0 time in the same process over this
one's. The branch columns say where the samples go with the grid: outside the mesh's box,
proved outside by their nearest node, or searched (and how many of those are inside).

    python bench/penetration.py --device cpu --faces 5000 --grasps 16 --threads 1
    python bench/penetration.py --device cuda                     # 4,096 grasps x 1,024 samples
"""
from __future__ import annotations

import argparse
import datetime
import importlib.util
import platform
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent


def bench_kernels():
    """bench/kernels.py as a module (its shapes, workloads and timer)."""
    spec = importlib.util.spec_from_file_location("bench_kernels", HERE / "kernels.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def branches(sdf, points: torch.Tensor) -> dict[str, float]:
    """Fractions of samples [N,3] (mesh 0) outside the box, proved outside by a node, searched,
    and inside — the kernel's decisions, recomputed in torch from the node grid."""
    g = sdf.nodes(points.device)
    n = g.resolution
    lo, h = g.lo[0], g.step[0]
    off = torch.tensor(g.offset, device=points.device)
    hi = torch.as_tensor(sdf.mesh(0)[0].max(0), device=points.device)
    in_box = ((points > lo) & (points < hi)).all(1)
    idx = torch.clamp(torch.floor((points - lo) / h - off + 0.5).long(), 0, n - 1)
    r = (points - (lo + (idx + off) * h)).norm(dim=1)
    k = (idx[:, 0] * n + idx[:, 1]) * n + idx[:, 2]
    proved = in_box & (g.sign[k] > 0) & (g.distance[k] - r > 1e-5)
    searched = in_box & ~proved
    depth = sdf.penetration_depth(points[None], 0)[0]
    return {"out of box": float((~in_box).float().mean()), "proved out": float(proved.float().mean()),
            "searched": float(searched.float().mean()), "inside": float((depth > 0).float().mean())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--faces", default="5000,10000,50000")
    ap.add_argument("--grasps", type=int, default=4096)
    ap.add_argument("--surface", type=int, default=1024)
    ap.add_argument("--node-grids", default="0,16,32,64", help="resolutions; 0 = no grid (baseline)")
    ap.add_argument("--workloads", default="hand,near,near-z")
    ap.add_argument("--max-dist", type=float, default=1.0, help="penetration_max_dist (training: 1 m)")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--approximate-beyond", default="",
                    help="comma-separated depths (m): also time each node grid with approximate_beyond")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    kb = bench_kernels()
    tk = kb.tk
    device = torch.device(a.device)
    grids = [int(x) for x in a.node_grids.split(",")]
    if 0 not in grids:
        grids = [0] + grids
    card = torch.cuda.get_device_name(device) if device.type == "cuda" else f"{platform.machine()} CPU"
    import warp

    print(f"# {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, {card}, torch "
          f"{torch.__version__}, warp {warp.__version__}; {a.grasps} grasps x {a.surface} samples, "
          f"max_dist {a.max_dist} m, fwd+bwd, mean of {a.repeats}")
    beyonds = [float(x) for x in a.approximate_beyond.split(",") if x]
    print("| faces | workload | node grid | ms/call | samples/s | x grid 0 | build (s) | out of box "
          "| proved out | searched | inside |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    approx_rows = []
    for faces in (int(x) for x in a.faces.split(",")):
        v, f = kb.geodesic_sphere(faces, seed=faces)
        rng = np.random.default_rng(0)
        for work in a.workloads.split(","):
            if work == "hand":
                kb.HAND = True
                pts = kb.hand_batch(v, f, a.grasps, a.surface, device)["surface_points"]
            else:
                p = kb.surface_samples(v, f, a.grasps * a.surface, rng)
                if work == "near-z":
                    p = p[kb.morton_order(p)]
                elif work != "near":
                    raise SystemExit(f"unknown workload {work!r}")
                pts = torch.tensor(p, dtype=torch.float32, device=device).reshape(a.grasps, a.surface, 3)
            pg = pts.detach().clone().requires_grad_(True)
            base = None
            reference = None
            for ng in grids:
                kb.sync(device)
                t0 = datetime.datetime.now()
                sdf = tk.BatchedMeshSDF([(v, f)], device=device, node_grid=ng)
                sdf.inner_bound(device)
                kb.sync(device)
                build = (datetime.datetime.now() - t0).total_seconds()

                def call():
                    pg.grad = None
                    sdf.penetration_depth(pg, 0, max_dist=a.max_dist).sum().backward()

                t = kb.timed(call, device, a.repeats)
                depth = sdf.penetration_depth(pts, 0, max_dist=a.max_dist)
                if reference is None:
                    reference = depth
                elif not torch.allclose(depth, reference, atol=1e-6, rtol=0):
                    raise SystemExit(f"node grid {ng}: depths differ from grid 0 by "
                                     f"{(depth - reference).abs().max().item():.3g} m")
                base = base or t
                frac = branches(sdf, pts.reshape(-1, 3)) if ng else {}
                cols = " | ".join(f"{100 * frac[k]:.1f} %" if frac else "-"
                                  for k in ("out of box", "proved out", "searched", "inside"))
                print(f"| {len(f):,} | {work} | {ng or '-'} | {t * 1e3:.2f} | {pts.numel() / 3 / t:.2e} "
                      f"| {base / t:.2f} | {build:.2f} | {cols} |", flush=True)
                for beyond in beyonds if ng else []:
                    def approx_call():
                        pg.grad = None
                        sdf.penetration_depth(pg, 0, max_dist=a.max_dist, approximate_beyond=beyond).sum().backward()

                    ta = kb.timed(approx_call, device, a.repeats)
                    err = (sdf.penetration_depth(pts, 0, max_dist=a.max_dist, approximate_beyond=beyond)
                           - reference).abs()
                    changed = err > 1e-6
                    approx_rows.append(
                        f"| {len(f):,} | {work} | {ng} | {beyond * 1e3:g} | {ta * 1e3:.2f} | {base / ta:.2f} "
                        f"| {t / ta:.2f} | {100 * changed.float().mean():.2f} % | {err.max() * 1e3:.3f} "
                        f"| {(err[changed].mean() if changed.any() else err.sum()) * 1e3:.3f} |")
    if approx_rows:
        print("\napproximate_beyond (deep samples take the grid's trilinear depth): time and error "
              "against the exact depth of the same process")
        print("| faces | workload | node grid | beyond (mm) | ms/call | x grid 0 | x exact, same grid "
              "| samples changed | max error (mm) | mean error of changed (mm) |")
        print("|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
        print("\n".join(approx_rows))


if __name__ == "__main__":
    main()
