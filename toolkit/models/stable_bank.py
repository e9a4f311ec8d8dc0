"""Grasp banks for stage-1 pre-training: optimiser grasps per object (or per task) of a split.

The seed pre-trains on GraspIt grasps; touchgrasp synthesises its own with the optimiser.
``--mode stable`` (the default) uses ``mode="stable"`` (force-closure energy, no code) and writes
one GraspSet per object, ``<folder>/<object>.npz``, keeping only grasps that are stable by the
shared metrics (QM > 0 and penetration within ``max_penetration_mm``): the regression term pulls
the network towards the nearest of them, so an unstable grasp in the bank would be a wrong target.

``--mode functional`` synthesises each task's grasps (its codes) and writes
``<folder>/<object>__<task>.npz``, keeping those that are also on target (code satisfaction
≥ ``min_code_satisfaction``). This is an extension of the seed's recipe (``train.functional_grasps``):
the optimiser acts as the teacher of stage 1, still without human grasp labels.

``--mode network`` writes the same ``<object>__<task>.npz`` files, filtered the same way, from a
trained grasp network's hypotheses (``--weights``, default the shipped ones) after ``--steps`` of
the optimiser started from them (the planner network+optimise): targets near the network's own
modes, for ``loss.regression_stage2`` to distil the optimiser's refinement into the network.

    python -m touchgrasp.models.stable_bank runs/stable --split train --num 32 --steps 150
    python -m touchgrasp.models.stable_bank runs/functional --mode functional --num 24
    python -m touchgrasp.models.stable_bank runs/distil --mode network --num 8 --steps 100

``--top-qm K`` keeps, of the grasps that pass, the K of highest ε (``qm``) per file: a bank of
the teacher's firmest grasps, meant to pull the network towards force closure with margin rather
than towards any grasp that merely closes (one round towards it did not, docs/benchmarks.md).
Each file records its cut (provenance ``bank_top_qm``, "all" without one), and a rerun over a
folder cut otherwise is refused rather than mixing the two.

Files that exist are skipped (a stopped run resumes where it was); ``--shard i/n`` splits the
objects (or object-task items) between processes. Each is seeded by ``seed`` plus its index in
the sorted list, so sharding does not change what is produced.
"""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from touchgrasp.errors import TouchgraspError, check_count
from touchgrasp.grasps import GraspSet


MODES = ("stable", "functional", "network")


def build_bank(folder, source: str = "bundled", split: str = "train", num: int = 32, steps: int = 150,
               seed: int = 0, device: str = "cpu", max_penetration_mm: float = 2.0,
               shard: tuple[int, int] = (0, 1), progress: bool = False, mode: str = "stable",
               min_code_satisfaction: float = 0.9, weights=None, top_qm: int | None = None) -> dict[str, int]:
    """Synthesise and filter grasps for every object (``mode="stable"``) or every object's task
    (``"functional"``; ``"network"``: started from the grasp network ``weights``, None = the
    shipped one) of ``split``; {file stem: grasps kept}. ``top_qm``: keep at most that many of the
    passing grasps per file, those of highest ε (None: all)."""
    from touchgrasp.models.data import load_bundle, load_objects
    from touchgrasp.synthesis import synthesize

    folder = Path(folder)
    k, n = shard
    if not (n >= 1 and 0 <= k < n):
        raise ValueError(f"shard {k}/{n}: need 0 <= i < n")
    if mode not in MODES:
        raise ValueError(f"mode {mode!r}: expected one of {', '.join(MODES)}")
    if top_qm is not None:
        top_qm = check_count(top_qm, "top_qm (--top-qm)")
    cut = "all" if top_qm is None else str(top_qm)
    if weights is not None and mode != "network":
        raise ValueError(f"weights {weights}: only the network mode starts from a network (mode {mode!r})")
    folder.mkdir(parents=True, exist_ok=True)  # after the checks: a refused call leaves nothing behind
    # a cloud bundle (.npz) carries the meshes and areas: no USD reader needed on a GPU node
    anns = load_bundle(source, split)[0] if str(source).endswith(".npz") else load_objects(source, split)
    anns = sorted(anns, key=lambda a: a.name)
    if mode == "stable":
        jobs = [(ann, None, ann.name) for ann in anns]
    else:  # functional, network: one file per task
        jobs = [(ann, t, bank_stem(ann.name, t)) for ann in anns for t in sorted(ann.tasks)]
    network = None
    if mode == "network":
        from touchgrasp.models import weights as shipped_weights
        from touchgrasp.models.predict import predict_grasps
        from touchgrasp.models.train import load_checkpoint

        # read once, not once per task (predict_grasps takes the checkpoint dict as it is)
        network = load_checkpoint(weights if weights is not None else shipped_weights.shipped("grasp"))
    kept: dict[str, int] = {}
    for i, (ann, task, stem) in enumerate(jobs):
        if i % n != k:
            continue
        out = folder / f"{stem}.npz"
        if out.exists():
            # a bank built before the cut was recorded is uncut
            theirs = GraspSet.load(out).provenance.get("bank_top_qm", "all")
            if theirs != cut:
                raise ValueError(f"{out}: a bank file cut to {theirs} grasps of highest ε (--top-qm), this run asks "
                                 f"{cut}; use another folder, or the same --top-qm")
            continue
        if network is not None:
            # the network's own grasps (then the optimiser's), as the banks always held: no clearing
            gs = predict_grasps(ann, task, num, checkpoint=network, device=device, seed=seed + i,
                                optimise_steps=steps, clear_mm=None)
        else:
            gs = synthesize(ann, task, num=num, seed=seed + i, mode=mode, device=device, steps=steps,
                            progress=False)
        m = gs.metrics
        good = (np.asarray(m["qm"]) > 0) & (np.asarray(m["penetration_mm"]) <= max_penetration_mm)
        if mode != "stable":
            good &= np.asarray(m["code_satisfaction"]) >= min_code_satisfaction - 1e-9
        idx = np.flatnonzero(good)
        if top_qm is not None:
            idx = firmest(m["qm"], idx, top_qm)
        kept[stem] = int(idx.size)
        # An object with no stable grasp still gets its (empty) file, so a rerun does not retry it
        # forever; the bank reader treats zero grasps as "no regression target".
        kept_set = gs.subset(idx)
        dataclasses.replace(kept_set, provenance=dict(kept_set.provenance, bank_top_qm=cut)).save(out)
        if progress:
            print(f"{stem}: {int(idx.size)}/{num} kept", flush=True)
    return kept


def firmest(qm, idx, k: int) -> np.ndarray:
    """The at most ``k`` (a whole number >= 1) of the grasps ``idx`` with the highest ε
    ``qm[idx]``, in planner order.

    A stable sort keeps the planner's order among equal ε; a NaN ε (none computed) ranks below
    every other. ``build_bank(top_qm=k)`` applies it to the grasps that pass the filter, and a bank
    already built can be cut the same way."""
    k = check_count(k, "k (--top-qm)")
    idx = np.asarray(idx, dtype=np.int64).reshape(-1)
    if idx.size <= k:
        return idx
    eps = np.asarray(qm, dtype=np.float64)[idx]
    # -ε ascending, NaN last (argsort puts NaN at the end), planner order among equals
    return np.sort(idx[np.argsort(-eps, kind="stable")[:k]])


def bank_stem(obj: str, task: str | None) -> str:
    """File stem of a bank entry: ``<object>`` (stable) or ``<object>__<task>`` (functional)."""
    return obj if task is None else f"{obj}__{task}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m touchgrasp.models.stable_bank", description=__doc__.split("\n\n")[0])
    p.add_argument("folder", help="output folder of <object>.npz grasp sets")
    p.add_argument("--source", default="bundled",
                   help="bundled, a folder of annotations with split.json, or a cloud bundle .npz")
    p.add_argument("--split", default="train", choices=["train", "test", "all"])
    p.add_argument("--mode", default="stable", choices=MODES,
                   help="stable: force closure per object; functional: each task's codes per object-task; "
                        "network: functional, started from the grasp network's hypotheses")
    p.add_argument("--weights", default=None,
                   help="network mode: grasp checkpoint, run folder or weights file (default: the shipped weights)")
    p.add_argument("--num", type=int, default=32, help="grasps synthesised per object or task (before filtering)")
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--max-penetration-mm", type=float, default=2.0)
    p.add_argument("--min-code-satisfaction", type=float, default=0.9, help="functional mode: share of code bits met")
    p.add_argument("--top-qm", type=int, default=None, metavar="K",
                   help="keep only the K grasps of highest epsilon (qm) of each file among those that pass")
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
    try:
        kept = build_bank(a.folder, a.source, a.split, a.num, a.steps, a.seed, a.device, a.max_penetration_mm,
                          (k, n), progress=True, mode=a.mode, min_code_satisfaction=a.min_code_satisfaction,
                          weights=a.weights, top_qm=a.top_qm)
    except (ValueError, TouchgraspError) as e:
        raise SystemExit(f"error: {e}") from None
    total = sum(kept.values())
    print(f"{len(kept)} {'objects' if a.mode == 'stable' else 'tasks'} synthesised, {total} grasps kept ({a.folder})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
