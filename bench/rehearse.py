"""The cost of a rehearsal (touchgrasp.sim.rehearsal.rehearse): one pool for a set's whole
rehearsal against a pool per round of ``workers`` grasps, as the rehearsal ran until 2026-12-21.

For each grasp set of ``--sets`` (sorted; the first ``--items``), the shape is rebuilt from a full
cloud of its object (cached CoACD, outside the timing), then rehearsed both ways on it with the
same ``-n`` and ``--workers``, alternating which goes first. Both must put the same grasp first
(they try in the same order); the table gives the seconds of each and their ratio, with the
simulations each ran.

    python bench/rehearse.py --sets DIR --objects DIR [--glob 'bottle_*'] [--items 12] [-n 1] [--workers 1]

DIR: a folder of grasp sets (e.g. `touchgrasp eval-model ... --grasps-out`) and one of their
objects' annotations.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def per_round(gs, shape, want: int, workers: int) -> tuple[int, int]:
    """The rehearsal's order as it ran before: ``max(want, workers)`` grasps at a time, each round
    through a fresh pool (evaluate_grasps), until ``want`` held. (first grasp's index, sims)."""
    from touchgrasp.sim.batch import evaluate_grasps

    holds, start, step = {}, 0, max(want, workers)
    while start < len(gs) and sum(holds.values()) < want:
        idx = list(range(start, min(len(gs), start + step)))
        for g in evaluate_grasps(gs, shape, workers=workers, indices=idx)["grasps"]:
            holds[int(g["index"])] = bool(g.get("success"))
        start += step
    held = [i for i in sorted(holds) if holds[i]][:want]
    return (held[0] if held else 0), len(holds)


def main(argv=None) -> None:
    from touchgrasp.grasps import GraspSet
    from touchgrasp.sim.object import find_object, object_mesh
    from touchgrasp.sim.rehearsal import rehearse, shape_or_none

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", required=True, type=Path)
    ap.add_argument("--objects", required=True, type=Path)
    ap.add_argument("--items", type=int, default=12)
    ap.add_argument("--glob", default="*.npz", help="which sets of --sets (e.g. 'bottle_*')")
    ap.add_argument("-n", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args(argv)
    files = sorted(a.sets.glob(a.glob))[: a.items]
    if not files:
        sys.exit(f"{a.sets}: no grasp sets (*.npz)")
    print(f"| set | grasps | sims, a pool per round | sims, one pool | s, a pool per round | s, one pool | ratio |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    tot_old = tot_new = 0.0
    for k, f in enumerate(files):
        gs = GraspSet.load(f)
        shape = shape_or_none(*object_mesh(find_object(gs.object, gs.annotation, a.objects, base=f.parent)), seed=0)
        if shape is None:
            continue
        runs = {}
        for way in (("old", "new") if k % 2 == 0 else ("new", "old")):
            t0 = time.perf_counter()
            if way == "old":
                first, sims = per_round(gs, shape, a.n, a.workers)
            else:
                out = rehearse(gs, shape, want=a.n, workers=a.workers)
                first = int(np.flatnonzero((gs.q == out.q[0]).all(axis=1))[0])
                sims = int(out.provenance["rehearsal_tried"])
            runs[way] = (first, sims, time.perf_counter() - t0)
        if runs["old"][0] != runs["new"][0]:
            sys.exit(f"{f.name}: the two ways put different grasps first ({runs['old'][0]} and {runs['new'][0]})")
        (_, s_old, t_old), (_, s_new, t_new) = runs["old"], runs["new"]
        tot_old += t_old
        tot_new += t_new
        print(f"| {f.stem} | {len(gs)} | {s_old} | {s_new} | {t_old:.1f} | {t_new:.1f} | {t_old / t_new:.2f} |", flush=True)
    print(f"\ntotal: a pool per round {tot_old:.1f} s, one pool {tot_new:.1f} s, ratio {tot_old / max(tot_new, 1e-9):.2f}")


if __name__ == "__main__":
    main()
