"""Stable grasp bank for stage-1 pre-training: force-closure grasps per object of a split.

The seed pre-trains on GraspIt grasps; touchgrasp synthesises its own with the optimiser's
``mode="stable"`` (force-closure energy, no code). This writes one GraspSet per object,
``<folder>/<object>.npz``, keeping only grasps that are stable by the shared metrics (QM > 0 and
penetration within ``max_penetration_mm``): the regression term pulls the network towards the
nearest of them, so an unstable grasp in the bank would be a wrong target.

    python -m touchgrasp.models.stable_bank runs/stable --split train --num 32 --steps 150

Objects whose file exists are skipped (a stopped run resumes where it was); ``--shard i/n``
splits the objects between processes. Each object is seeded by ``seed`` plus its index in the
sorted object list, so sharding does not change what is produced.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def build_bank(folder, source: str = "bundled", split: str = "train", num: int = 32, steps: int = 150,
               seed: int = 0, device: str = "cpu", max_penetration_mm: float = 2.0,
               shard: tuple[int, int] = (0, 1), progress: bool = False) -> dict[str, int]:
    """Synthesise and filter stable grasps for every object of ``split``; {object: grasps kept}."""
    from touchgrasp.models.data import load_objects
    from touchgrasp.synthesis import synthesize

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    k, n = shard
    if not (n >= 1 and 0 <= k < n):
        raise ValueError(f"shard {k}/{n}: need 0 <= i < n")
    anns = sorted(load_objects(source, split), key=lambda a: a.name)
    kept: dict[str, int] = {}
    for i, ann in enumerate(anns):
        if i % n != k:
            continue
        out = folder / f"{ann.name}.npz"
        if out.exists():
            continue
        gs = synthesize(ann, None, num=num, seed=seed + i, mode="stable", device=device, steps=steps,
                        progress=False)
        m = gs.metrics
        good = (np.asarray(m["qm"]) > 0) & (np.asarray(m["penetration_mm"]) <= max_penetration_mm)
        kept[ann.name] = int(good.sum())
        # An object with no stable grasp still gets its (empty) file, so a rerun does not retry it
        # forever; the bank reader treats zero grasps as "no regression target".
        gs.subset(np.flatnonzero(good)).save(out)
        if progress:
            print(f"{ann.name}: {int(good.sum())}/{num} stable", flush=True)
    return kept


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m touchgrasp.models.stable_bank", description=__doc__.split("\n\n")[0])
    p.add_argument("folder", help="output folder of <object>.npz grasp sets")
    p.add_argument("--source", default="bundled", help="bundled, or a folder of annotations with split.json")
    p.add_argument("--split", default="train", choices=["train", "test", "all"])
    p.add_argument("--num", type=int, default=32, help="grasps synthesised per object (before filtering)")
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--max-penetration-mm", type=float, default=2.0)
    p.add_argument("--shard", default="0/1", help="i/n: this process takes objects i, i+n, ...")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    a = p.parse_args(argv)
    if a.threads:
        import torch

        torch.set_num_threads(a.threads)
    try:
        k, n = (int(x) for x in a.shard.split("/"))
    except ValueError:
        p.error(f"--shard {a.shard!r}: expected i/n, e.g. 0/2")
    kept = build_bank(a.folder, a.source, a.split, a.num, a.steps, a.seed, a.device, a.max_penetration_mm,
                      (k, n), progress=True)
    total = sum(kept.values())
    print(f"{len(kept)} objects synthesised, {total} stable grasps kept ({a.folder})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
