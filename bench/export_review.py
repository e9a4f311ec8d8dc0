"""Benchmark of the exporters: USD scene export and rerun review, seconds per grasp set.

On a bundled object (default: the electric drill) and N random in-limit grasps, best of
``--repeat`` runs each:

- baseline: writing the object's annotation alone with the store (``touchgrasp.dataset.save``,
  .usda), the part of every scene that does not depend on the grasps;
- ``export_scene`` to .usda and .usdc, with and without ``physics``;
- ``write_review`` (hand posing included), bare and with 8 contacts per grasp and their
  friction cones.

The hand's forward kinematics runs on ``--device`` (cpu or cuda); USD authoring and rerun
logging are CPU work either way, so on a GPU machine only the posing part moves.

    python bench/export_review.py --grasps 1 8 32 --device cpu
    python bench/export_review.py --grasps 8 64 256 --device cuda
"""
from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def _grasps(model, ann, task, n: int, seed: int):
    from touchgrasp.grasps import GraspSet

    q = model.random_q(n, seed=seed).double().cpu().numpy()
    R = _rotations(n, seed)
    centre = ann.vertices.mean(axis=0)
    rng = np.random.default_rng(seed)
    T = centre + rng.normal(0.0, 0.05, (n, 3))
    code = max(ann.task(task).codes, key=lambda c: bin(int(c)).count("1"))
    return GraspSet(ann.name, task, code, model.joint_names, q, R, T, method="bench", seed=seed,
                    metrics={"qm": rng.uniform(-1, 0.1, n), "penetration_mm": rng.uniform(0, 3, n)})


def _rotations(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)  # fmt: skip


def _contacts(ann, n: int, k: int, seed: int):
    """k surface points per grasp with inward normals (stand-ins for simulated contacts)."""
    import trimesh

    from touchgrasp.usd import GraspContacts

    mesh = ann.to_trimesh()
    pts, face = trimesh.sample.sample_surface(mesh, n * k, seed=seed)
    nrm = -mesh.face_normals[face]
    return [GraspContacts(pts[i * k:(i + 1) * k], nrm[i * k:(i + 1) * k]) for i in range(n)]


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--object", default="electric_drill_000")
    ap.add_argument("--task", default="use")
    ap.add_argument("--grasps", type=int, nargs="+", default=[1, 8, 32])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    import torch

    from touchgrasp import annotations
    from touchgrasp.dataset import save
    from touchgrasp.hand import HandModel
    from touchgrasp.usd import export_scene
    from touchgrasp.viewers import pose_hand, write_review

    torch.set_num_threads(1)
    ann = annotations.load(args.object)
    model = HandModel.shadow(device=args.device, dtype=torch.float64)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = _best(lambda: save(ann, tmp / "object.usda", overwrite=True), args.repeat)
        rows = [("object annotation (store)", 0, base)]
        for n in args.grasps:
            gs = _grasps(model, ann, args.task, n, args.seed)
            contacts = _contacts(ann, n, 8, args.seed)
            cases = [
                ("export .usda", lambda: export_scene(tmp / "s.usda", gs, ann, hand=model, overwrite=True)),
                ("export .usdc", lambda: export_scene(tmp / "s.usdc", gs, ann, hand=model, overwrite=True)),
                ("export .usda --physics",
                 lambda: export_scene(tmp / "p.usda", gs, ann, hand=model, physics=True, overwrite=True)),
                ("review", lambda: write_review(tmp / "r.rrd", gs, ann, hand=pose_hand(gs, model), overwrite=True)),
                ("review + 8 contacts + cones",
                 lambda: write_review(tmp / "c.rrd", gs, ann, hand=pose_hand(gs, model), contacts=contacts,
                                      friction_cones=True, overwrite=True)),
            ]
            for name, fn in cases:
                rows.append((name, n, _best(fn, args.repeat)))
        size = (tmp / "s.usda").stat().st_size / 1e6

    print(f"machine: {platform.processor() or platform.machine()}, torch threads 1, device {args.device}, "
          f"object {args.object} ({ann.num_faces} faces), best of {args.repeat}")
    print(f"{'case':<30} {'grasps':>6} {'seconds':>9} {'ms/grasp':>9} {'x baseline':>10}")
    for name, n, secs in rows:
        per = f"{1000 * secs / n:9.1f}" if n else f"{'':>9}"
        print(f"{name:<30} {n:>6} {secs:>9.3f} {per} {secs / base:>10.1f}")
    print(f"scene .usda of {args.grasps[-1]} grasps: {size:.1f} MB")


if __name__ == "__main__":
    main()
