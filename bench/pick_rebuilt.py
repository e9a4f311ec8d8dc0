"""Simulation before execution: the learned pick among the hypotheses that hold on a shape rebuilt from the cloud.

A planner with a full cloud can rebuild a shape from it and simulate its hypotheses there before
executing one. This bench measures that pick against the learned pick on sets whose every
hypothesis was simulated on the true mesh (docs/benchmarks.md, "Simulating on the cloud's own
shape"):

- the shape (touchgrasp.sim.rehearsal): open3d's Poisson surface (``--depth``, default 7) of a
  2,048-point surface sample of the object's mesh with its face normals (seed 0; a full cloud,
  which the evaluation does not store), decimated to ``--faces`` (1,500), cut into convex parts by
  the protocol's CoACD, with the protocol's density on its own volume;
- each hypothesis of the set (the evaluation's ``--grasps-out`` sets, written with ``--clear 1
  --pick score``, with their pre-grasp and squeeze) under the simulation protocol on that shape;
- the learned pick fitted (touchgrasp.models.ranker_fit, ``--code``) on the ``--train`` pairs, so
  the ``--held`` pair must not be among them; the rebuilt-shape pick is the hypothesis of highest
  learned utility among those that hold on the shape, else the learned pick's.

    python bench/pick_rebuilt.py --train G1:S1 G2:S2 ... --held G:S [--seeds 860-863] --out RESULT_DIR

G:S as for ``python -m touchgrasp.models.ranker_fit``: a set folder and its simulation of every
grasp on the true meshes. RESULT_DIR/res.json holds each item's outcomes (rebuilt and true) and
utilities, written after each item: a rerun continues where it stopped. ~6 s an item on the
2-core CPU (the 8 simulations and CoACD).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

def rebuilt_shape(annotation: str, depth: int, faces: int):
    """(vertices, faces) of the rebuilt shape of the object's full cloud
    (touchgrasp.sim.rehearsal, depth then one less); None when both fail."""
    from touchgrasp.dataset import load
    from touchgrasp.sim.rehearsal import full_cloud
    from touchgrasp.sim.rehearsal import rebuilt_shape as poisson
    from touchgrasp.sim.scene import SimulationError

    ann = load(annotation)
    try:
        return poisson(*full_cloud(ann.vertices, ann.faces, seed=0), depth=depth, faces=faces)[:2]
    except SimulationError as e:
        print(f"  {annotation}: {e}", file=sys.stderr)
        return None


def _seeds(text: str | None):
    if not text:
        return None
    lo, _, hi = text.partition("-")
    return set(range(int(lo), int(hi or lo) + 1))


def main(argv=None) -> None:
    from touchgrasp.dataset import load
    from touchgrasp.grasps import GraspSet
    from touchgrasp.models import ranker_fit
    from touchgrasp.models.compare import sign_test
    from touchgrasp.models.ranker import FEATURES
    from touchgrasp.sim.batch import evaluate_grasps
    from touchgrasp.sim.object import sim_object

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", nargs="+", required=True, metavar="GRASPS:SIMULATION")
    ap.add_argument("--held", required=True, metavar="GRASPS:SIMULATION")
    ap.add_argument("--seeds", help="only the held pair's objects of these seeds, e.g. 860-863")
    ap.add_argument("--depth", type=int, default=7)
    ap.add_argument("--faces", type=int, default=1500)
    ap.add_argument("--out", required=True, type=Path)
    a = ap.parse_args(argv)
    held = ranker_fit._pairs([a.held])[0]
    train = ranker_fit._pairs(a.train)
    if any(Path(g).resolve() == Path(held[0]).resolve() for g, _ in train):
        raise SystemExit("error: the held pair is among --train: its learned pick would be fitted on it")
    model = ranker_fit.fit(ranker_fit.training_table(train), code=True, seed=0)
    seeds = _seeds(a.seeds)
    files = [f for f in sorted(Path(held[0]).glob("*.npz"))
             if seeds is None or int(f.stem.split("__")[0].rsplit("_", 1)[1]) in seeds]
    a.out.mkdir(parents=True, exist_ok=True)
    path = a.out / "res.json"
    res = json.loads(path.read_text()) if path.exists() else {}
    shapes: dict[str, object] = {}
    t0 = time.time()
    for i, f in enumerate(files):
        if f.stem in res:
            continue
        gs = GraspSet.load(f)
        if gs.annotation not in shapes:
            shape = rebuilt_shape(gs.annotation, a.depth, a.faces)
            shapes[gs.annotation] = None if shape is None else sim_object(load(gs.annotation).name + "_rebuilt", *shape)
        if shapes[gs.annotation] is None:  # no shape: every hypothesis "fails" there, the learned pick decides
            rebuilt = [False] * len(gs)
        else:
            rebuilt = [bool(g["success"]) for g in evaluate_grasps(gs, shapes[gs.annotation], workers=1, seed=0)["grasps"]]
        true = json.loads((Path(held[1]) / f"{f.stem}.json").read_text())
        X = np.stack([gs.metrics[f"pick_{k}"] for k in FEATURES], 1)
        res[f.stem] = {"rebuilt": rebuilt, "true": [bool(g["success"]) for g in true["grasps"]],
                       "utility": model.utility(X).tolist(), "score": gs.metrics["pick_score"].tolist()}
        path.write_text(json.dumps(res))  # after each item: a rerun goes on from here
        print(f"{i + 1}/{len(files)} {f.stem}: holds on the rebuilt shape {sum(rebuilt)}, on the mesh "
              f"{sum(res[f.stem]['true'])} ({time.time() - t0:.0f} s)", flush=True)
    own = learned = rebuilt_pick = ceiling = won = lost = agree = total = 0
    for name in (f.stem for f in files):
        r = res[name]
        rb, tr, u, score = (np.asarray(r[k]) for k in ("rebuilt", "true", "utility", "score"))
        first = int(np.argmax(u))
        held_there = np.flatnonzero(rb)
        pick = int(held_there[np.argmax(u[held_there])]) if len(held_there) else first
        own += tr[int(np.argmin(score))]
        learned += tr[first]
        rebuilt_pick += tr[pick]
        ceiling += tr.any()
        won += tr[pick] and not tr[first]
        lost += tr[first] and not tr[pick]
        agree += int((rb == tr).sum())
        total += len(tr)
    print(f"{len(files)} items: own pick {own}, learned {learned}, learned among those holding on the rebuilt shape "
          f"{rebuilt_pick} ({won} won / {lost} lost, one-sided p = {sign_test(won, lost):.2g}), ceiling {ceiling}; "
          f"per hypothesis the rebuilt shape agrees with the mesh for {100 * agree / max(total, 1):.1f} %")


if __name__ == "__main__":
    main()
