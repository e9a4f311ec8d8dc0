"""Benchmark: seconds to sample 2,048 surface points (with normals, area and code) for 129 objects.

Objects: the annotation files under --objects (default: the bundled annotations/objects when
present), else --count generated stand-ins of about 5,000 faces (icospheres with three areas).
Baseline in the same run: trimesh.sample.sample_surface plus the per-point code lookup.

    .venv/bin/python bench/sample.py [--objects DIR | --generated] [--n 2048] [--count 129]
                                     [--device cpu|cuda]
"""
from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")


def stand_ins(count: int):
    import trimesh

    from touchgrasp.dataset import Area, ObjectAnnotation

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)  # 5,120 faces
    anns = []
    for i in range(count):
        rng = np.random.default_rng(i)
        v = sphere.vertices * rng.uniform(0.5, 2.0, size=3)
        z = v[sphere.faces].mean(1)[:, 2]
        top, mid = np.flatnonzero(z > 0.02), np.flatnonzero(np.abs(z) <= 0.02)
        rest = np.flatnonzero(z < -0.02)
        ann = ObjectAnnotation(f"obj{i:03d}", "bottle", v, sphere.faces)
        ann.add_task("use", [Area("cap", 524296, top), Area("body", 65553, mid), Area("rest", 0, rest)])
        anns.append(ann)
    return anns


def timed(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=Path, default=None)
    ap.add_argument("--generated", action="store_true",
                    help="Use --count generated 5,120-face stand-ins even if the bundle exists.")
    ap.add_argument("--n", type=int, default=2048)
    ap.add_argument("--count", type=int, default=129)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    args = ap.parse_args()

    import torch
    import trimesh

    from touchgrasp.dataset import AnnotationDataset, find_annotations, load, sample_points

    torch.set_num_threads(1)
    folder = args.objects
    if folder is None and not args.generated:
        bundled = Path(__file__).resolve().parent.parent / "annotations" / "objects"
        folder = bundled if bundled.is_dir() and find_annotations(bundled) else None
    t0 = time.perf_counter()
    if folder is not None:
        anns = [load(p) for p in find_annotations(folder)]
        what = f"{len(anns)} objects from {folder}"
    else:
        anns = stand_ins(args.count)
        what = f"{len(anns)} generated stand-ins"
    t_load = time.perf_counter() - t0
    faces = np.mean([a.num_faces for a in anns])

    def ours():
        for k, a in enumerate(anns):
            sample_points(a, n=args.n, seed=k)

    def baseline():
        for k, a in enumerate(anns):
            mesh = trimesh.Trimesh(a.vertices, a.faces, process=False)
            pts, face = trimesh.sample.sample_surface(mesh, args.n, seed=k)
            codes = a.face_codes()[face]
            _ = mesh.face_normals[face], pts, codes

    ds = AnnotationDataset(anns, n=args.n, seed=0)
    dev = torch.device(args.device)

    def dataset():
        for i in range(len(ds)):
            item = ds[i]
            item["points"].to(dev), item["touch"].to(dev)
        if dev.type == "cuda":
            torch.cuda.synchronize()

    rows = [
        ("trimesh sample_surface + code lookup (baseline)", timed(baseline, args.repeat)),
        ("touchgrasp sample_points", timed(ours, args.repeat)),
        (f"AnnotationDataset items -> {args.device}", timed(dataset, args.repeat)),
    ]
    base = rows[0][1]
    print(f"sampling {args.n} points for {what} (mean {faces:.0f} faces); best of {args.repeat}")
    print(f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, "
          f"1 thread; load {t_load:.2f} s")
    print(f"{'method':<52} {'seconds':>8} {'ms/object':>10} {'speed-up':>9}")
    for name, sec in rows:
        print(f"{name:<52} {sec:>8.3f} {1000 * sec / len(anns):>10.2f} {base / sec:>8.1f}x")


if __name__ == "__main__":
    main()
