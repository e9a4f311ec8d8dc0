"""A learned pick of the network's hypotheses: a classifier of SAPIEN success on mesh-free values.

The research version, on sets written before the evaluation stored the values: it recomputes
them from the weights and the bundle. The shipped rule is touchgrasp.models.ranker (pick
``learned``), fitted and cross-validated by ``python -m touchgrasp.models.ranker_fit`` on sets that
carry their values.

The pick rules of touchgrasp.models.pick are written by hand; this bench asks how much a learned
one would add (docs/benchmarks.md, "The evaluation's input noise": on cleared hypotheses it won
32 items and lost 13 of 384 on fresh objects, at a cost in code satisfaction). Each hypothesis is
described by the values bench/pick_sim.py measures on the input cloud (the score head's value,
cloud attraction, cloud QM, cloud penetration, the cloud's depth inside the hand and inside its
solid, the palm's distance from the cloud's centroid) and its mean finger joint angle; the label
is its SAPIEN success from an all-hypotheses simulation run. scikit-learn's
HistGradientBoostingClassifier (default settings, random_state 0) then picks each item's most
likely hypothesis.

    # cross-validation on one all-hypotheses run, folds grouped by object seed
    python bench/pick_ranker.py cv --data BUNDLE --grasps G --sim S [--jitter 0 --clear 1]
    # fit on one run, pick on another set's grasps (a folder of its picks first, to simulate)
    python bench/pick_ranker.py apply --data BUNDLE --grasps G --sim S [--jitter 0 --clear 1] \\
        --new-data BUNDLE2 --new-grasps G2 --out PICKS
    touchgrasp evaluate PICKS --objects OBJECTS2 -o SIM2 --first 1

G and S as for bench/pick_sim.py (the evaluation's --grasps-out sets, written with --pick score, every grasp simulated);
``--jitter`` and ``--clear`` must match the evaluation that wrote them.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pick_sim import hypotheses, simulated  # noqa: E402

from touchgrasp.models.ranker import FEATURES as RANKER_FEATURES  # noqa: E402

# the shipped rule's values in its order; pick_sim's hypotheses carry all but flexion, which is q's
FEATURES = tuple(f for f in RANKER_FEATURES if f != "flexion")
assert RANKER_FEATURES == (*FEATURES, "flexion"), "bench/pick_ranker.py appends flexion last"


def features(items: dict) -> tuple[np.ndarray, list[str]]:
    """[sum of K over items, F] features in sorted item order, and each row's item name."""
    rows, names = [], []
    for n in sorted(items):
        h = items[n]
        rows.append(np.stack([np.asarray(h[k], dtype=float) for k in FEATURES] + [h["q"].mean(1)], 1))
        names += [n] * len(h["q"])
    # cloud QM is +inf-free but NaN-able on degenerate contacts; the classifier needs numbers
    return np.nan_to_num(np.concatenate(rows), nan=0.0, posinf=1e3, neginf=-1e3), names


def first_by(prob: np.ndarray, names: list[str]) -> dict[str, int]:
    """Each item's hypothesis of highest probability (its index in the set's order)."""
    out, start = {}, 0
    for n in dict.fromkeys(names):
        k = names.count(n)
        out[n] = int(np.argmax(prob[start:start + k]))
        start += k
    return out


def paired(base: dict[str, bool], other: dict[str, bool]) -> str:
    from touchgrasp.models.compare import sign_test

    w = sum(other[n] and not base[n] for n in base)
    lost = sum(base[n] and not other[n] for n in base)
    p = sign_test(w, lost)
    return f"{sum(other.values())} against {sum(base.values())} of {len(base)}: {w} won, {lost} lost (one-sided p = {p:.2g})"


def main() -> None:
    from sklearn.ensemble import HistGradientBoostingClassifier

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["cv", "apply"])
    ap.add_argument("--weights", default="toolkit/models/weights/grasp.safetensors")
    ap.add_argument("--data", required=True, help="the cloud bundle the training sets were written from")
    ap.add_argument("--grasps", required=True, type=Path)
    ap.add_argument("--sim", required=True, type=Path,
                    help="touchgrasp evaluate's output for --grasps (all grasps)")
    ap.add_argument("--jitter", type=float, default=None)
    ap.add_argument("--clear", type=float, default=None)
    ap.add_argument("--folds", type=int, default=4)
    ap.add_argument("--new-data", help="apply: the bundle of the set to pick on")
    ap.add_argument("--new-grasps", type=Path, help="apply: its --grasps-out sets")
    ap.add_argument("--out", type=Path, help="apply: folder for the sets with the ranker's pick first, and picks.json")
    a = ap.parse_args()
    items = hypotheses(a.weights, a.data, a.jitter, a.clear)
    sim = simulated(items, a.grasps, a.sim)
    X, names = features(items)
    y = np.concatenate([sim[n]["success"] for n in sorted(items)])
    own = {n: bool(sim[n]["success"][0]) for n in sorted(items)}
    if a.mode == "cv":
        # folds of whole object seeds (the names end in _<seed>__<task>), so no object is seen twice
        seed_of = np.array([int(n.split("__")[0].rsplit("_", 1)[1]) for n in names])
        seeds = sorted(set(seed_of))
        if len(seeds) < a.folds:
            raise SystemExit(f"{len(seeds)} object seeds for {a.folds} folds")
        prob = np.zeros(len(y))
        for f in range(a.folds):
            test = np.isin(seed_of, seeds[f::a.folds])
            clf = HistGradientBoostingClassifier(random_state=0).fit(X[~test], y[~test])
            prob[test] = clf.predict_proba(X[test])[:, 1]
        picks = first_by(prob, names)
        ranked = {n: bool(sim[n]["success"][j]) for n, j in picks.items()}
        ceiling = sum(bool(sim[n]["success"].any()) for n in sim)
        print(f"{a.folds}-fold CV by seed, the ranker's pick against the own pick: {paired(own, ranked)}; "
              f"ceiling {ceiling}")
        return
    if a.new_data is None or a.new_grasps is None or a.out is None:
        raise SystemExit("apply needs --new-data, --new-grasps and --out")
    from touchgrasp.grasps import GraspSet

    clf = HistGradientBoostingClassifier(random_state=0).fit(X, y)
    new = hypotheses(a.weights, a.new_data, a.jitter, a.clear)
    Xn, nn = features(new)
    picks = first_by(clf.predict_proba(Xn)[:, 1], nn)
    a.out.mkdir(parents=True, exist_ok=True)
    for n, j in picks.items():
        gs = GraspSet.load(a.new_grasps / f"{n}.npz")
        if not np.allclose(gs.q, new[n]["q"], atol=1e-4):
            raise SystemExit(f"{a.new_grasps / n}.npz: not the hypotheses of these weights, data and flags")
        gs.subset([j] + [i for i in range(len(gs)) if i != j]).save(a.out / f"{n}.npz", overwrite=True)
    (a.out / "picks.json").write_text(json.dumps(picks, indent=1) + "\n", encoding="utf-8")
    print(f"{len(picks)} sets with the ranker's pick first in {a.out} ({sum(j != 0 for j in picks.values())} "
          "changed); simulate them with `touchgrasp evaluate DIR --first 1`")


if __name__ == "__main__":
    main()
