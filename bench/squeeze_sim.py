"""Simulated success of a planner's squeeze: the same grasps, executed with other squeeze targets.

For a folder of grasp sets (e.g. the network's picks that ``python -m touchgrasp.models.compare``
or ``touchgrasp eval-model --grasps-out`` writes, or the optimiser's sets), the first ``--first``
grasps of every set are written once per squeeze value with the network planner's targets
(touchgrasp.sim.closing.squeeze_targets: q opened by 0.2 and closed on by S rad along the
protocol's closing direction, clipped to the joint limits), once with no targets (the protocol's
default, 0.15) and, with ``--own``, once with the sets' own targets (e.g. those of
``touchgrasp synthesize --targets contact``), and each folder is run in SAPIEN (the protocol of docs/evaluation.md). The table pairs
every variant with the default grasp by grasp: grasps won (success only with the variant) and
lost, a one-sided sign test, and the successes per category and by the simulated object's mass.

    python bench/squeeze_sim.py GRASPS_DIR OUT_DIR --objects OBJECTS --squeeze 0.3,0.5,0.8
    python bench/squeeze_sim.py OPTIMISER_SETS OUT_DIR --first 16 --own --squeeze 0.5
    # OPTIMISER_SETS: touchgrasp synthesize OBJECT.usda -n 16 --targets contact -o OPTIMISER_SETS/OBJECT.npz

Only clipped closing targets are written here; the development runs of docs/benchmarks.md with
unclipped targets or contacts moved D inward used squeeze_and_pregrasp by hand (kept with the run).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import platform
from collections import defaultdict
from pathlib import Path


OWN = "own"  # the sets' own targets


def write_variant(src: Path, out: Path, squeeze, first: int) -> None:
    from touchgrasp.grasps import GraspSet
    from touchgrasp.sim.closing import squeeze_targets

    out.mkdir(parents=True, exist_ok=True)
    for p in sorted(src.glob("*.npz")):
        g = GraspSet.load(p)
        g = g.subset(list(range(min(first, len(g)))))
        if squeeze != OWN:
            q_pre, q_sq = squeeze_targets(g.joint_names, g.q, squeeze)
            g = dataclasses.replace(g, q_pregrasp=q_pre, q_squeeze=q_sq)
        elif g.q_squeeze is None:
            raise SystemExit(f"{p}: --own, but the set has no q_squeeze of its own")
        g.save(out / p.name, overwrite=True)


def successes(sim_dir: Path) -> dict[str, bool]:
    """Per grasp ``<set>#<index>``: its simulated success."""
    out = {}
    for f in sorted(sim_dir.glob("*.json")):
        if f.name == "summary.json":
            continue
        report = json.loads(f.read_text(encoding="utf-8"))
        for g in report["grasps"]:
            out[f"{f.stem}#{g['index']}"] = bool(g["success"])
    return out


def masses(src: Path, objects: str | None, seed: int) -> dict[str, float]:
    """Per item: the simulated object's mass (kg; the CoACD parts come from the cache the runs filled)."""
    from touchgrasp.grasps import GraspSet
    from touchgrasp.sim import find_object, load_sim_object

    by_object, out = {}, {}
    for p in sorted(src.glob("*.npz")):
        g = GraspSet.load(p)
        if g.object not in by_object:
            by_object[g.object] = load_sim_object(find_object(g.object, g.annotation, objects, p.parent), seed=seed).mass
        out[p.stem] = by_object[g.object]
    return out  # per set; grasps are "<set>#<index>"


MASS_BINS = ((0.0, 0.1), (0.1, 0.2), (0.2, 0.4), (0.4, float("inf")))


def category(item: str) -> str:
    return item.split("#")[0].rsplit("__", 1)[0].rsplit("_", 1)[0]  # <category>_<seed>__<task>#<index>


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("grasps", help="folder of grasp sets, one per item")
    ap.add_argument("out", help="folder for the variants and their simulation reports (resumable)")
    ap.add_argument("--objects", default=None, help="folder of the objects, when the sets name no annotation file")
    ap.add_argument("--squeeze", default="0.3,0.5,0.8", help="comma-separated squeeze values, rad")
    ap.add_argument("--first", type=int, default=1, help="grasps per set (default: the first, a planner's pick)")
    ap.add_argument("--own", action="store_true", help="also run the sets' own q_pregrasp / q_squeeze")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    from touchgrasp.models.compare import sign_test
    from touchgrasp.sim.folder import evaluate_folder

    src, out = Path(a.grasps), Path(a.out)
    values = [None] + ([OWN] if a.own else []) + [float(v) for v in a.squeeze.split(",") if v.strip()]
    result = {}
    for s in values:
        name = "protocol" if s is None else (OWN if s == OWN else f"squeeze_{s:g}")
        write_variant(src, out / name, s, a.first)
        evaluate_folder(out / name, out / f"sim_{name}", objects_dir=a.objects, workers=a.workers, seed=a.seed,
                        first=a.first, resume=True)
        result[name] = successes(out / f"sim_{name}")
    base = result["protocol"]
    items = sorted(base)
    print(f"# {len(items)} grasps (the first {a.first} per set) of {src}; {platform.machine()} CPU, SAPIEN "
          "(docs/evaluation.md)\n")
    print("| squeeze | success | grasps won | grasps lost | p (one-sided) |")
    print("|---|---:|---:|---:|---:|")
    for name, r in result.items():
        won = sum(r[i] and not base[i] for i in items)
        lost = sum(base[i] and not r[i] for i in items)
        label = {"protocol": "protocol default (0.15)", OWN: "the sets' own"}.get(name) or name.split("_", 1)[1]
        print(f"| {label} | {sum(r[i] for i in items)} ({100 * sum(r[i] for i in items) / len(items):.1f} %) | "
              f"{won} | {lost} | {sign_test(won, lost):.2g} |")
    mass = masses(src, a.objects, a.seed)
    print("\n| mass (kg) | grasps | " + " | ".join(result) + " |")
    print("|---|---:|" + "---:|" * len(result))
    for lo, hi in MASS_BINS:
        sel = [i for i in items if lo < mass[i.split("#")[0]] <= hi]
        if sel:
            print(f"| {lo:g}-{hi:g} | {len(sel)} | " + " | ".join(
                f"{100 * sum(r[i] for i in sel) / len(sel):.1f} %" for r in result.values()) + " |")
    per = defaultdict(lambda: defaultdict(int))
    for i in items:
        per[category(i)]["grasps"] += 1
        for name, r in result.items():
            per[category(i)][name] += r[i]
    print("\n| category | grasps | " + " | ".join(result) + " |")
    print("|---|---:|" + "---:|" * len(result))
    for c in sorted(per):
        print(f"| {c} | {per[c]['grasps']} | " + " | ".join(str(per[c][n]) for n in result) + " |")


if __name__ == "__main__":
    main()
