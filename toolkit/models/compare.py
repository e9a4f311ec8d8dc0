"""Two grasp networks side by side on fresh held-out objects, item by item, in SAPIEN.

The comparison behind every "ship it or not" of docs/benchmarks.md, as one command::

    python -m touchgrasp.models.compare A B OUT --seeds 500-515 [--categories bottle,...]

1. ``OUT/objects``: new procedural objects (``touchgrasp dataset extend --seeds S --as test
   --no-bundled``: seeds the bundled dataset does not use, so no network has seen them);
2. ``OUT/clouds.npz``: their cloud bundle (``--views`` rendered views each);
3. for each network, ``OUT/grasps_{a,b}``: its grasps per (object, task) item (full clouds,
   ground-truth codes, one draw, the network's own pick first), then ``OUT/sim_{a,b}``: SAPIEN on
   each item's first grasp (touchgrasp.sim.folder, the protocol of docs/evaluation.md);
4. ``OUT/compare.json`` and ``compare.md``: each network's rates of force closure (QM > 0) and
   simulated success of its pick, and the paired counts, items where B succeeds and A fails
   ("B won") and the reverse, with a one-sided sign test each way.

The pairing is the point: both networks face the same items, so the items they split are the
evidence, not two rates with their own noise. Every stage is kept on disk; ``resume`` continues
an interrupted run (the simulation resumes set by set). Building a fresh set per question keeps
a set from being looked at twice.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

from touchgrasp.errors import TouchgraspError
from touchgrasp.io import write_text_atomic
from touchgrasp.models.clearance import PLANNER_CLEAR_MM, check_clear
from touchgrasp.sim.closing import PLANNER_SQUEEZE, add_squeeze_arguments, check_squeeze, squeeze_argument

COMPARE_SCHEMA = "touchgrasp.models.compare/1"


def sign_test(wins: int, losses: int) -> float:
    """One-sided sign test: the probability of ``wins`` or more of ``wins + losses`` fair coin
    flips (1.0 when no item was split)."""
    n = int(wins) + int(losses)
    if n == 0:
        return 1.0
    return sum(math.comb(n, k) for k in range(int(wins), n + 1)) / 2.0 ** n


def _network_items(grasps_dir: Path, sim_dir: Path) -> dict[str, dict]:
    """Per item (set name): the pick's QM > 0 (from the grasp set's metrics) and its SAPIEN success."""
    from touchgrasp.grasps import GraspSet

    sim = json.loads((sim_dir / "summary.json").read_text(encoding="utf-8"))
    items = {}
    for s in sim["sets"]:
        gs = GraspSet.load(grasps_dir / f"{s['name']}.npz")
        items[s["name"]] = {"qm_positive": bool(gs.metrics["qm"][0] > 0), "sapien_success": bool(s["top1_success"]),
                            "sim_error": s["error"]}
    return items


def compare(
    a: str | os.PathLike,
    b: str | os.PathLike,
    out_dir: str | os.PathLike,
    seeds: list[int],
    categories: list[str] | None = None,
    views: int = 2,
    workers: int | None = None,
    seed: int = 0,
    resume: bool = False,
    quiet: bool = True,
    squeeze: float | None = PLANNER_SQUEEZE,
    clear_mm: float | None = PLANNER_CLEAR_MM,
) -> dict:
    """Compare grasp networks ``a`` and ``b`` (checkpoints, run folders or weights files) on new
    objects of ``seeds`` (and ``categories``, default all); returns and writes the result. Both
    networks' sets carry the planner's squeeze ``squeeze`` (None: the protocol's default) and
    are cleared to ``clear_mm`` (touchgrasp.models.clearance; None: as the network placed them)."""
    from touchgrasp.models.data import export_bundle
    from touchgrasp.models.evaluate import evaluate_grasp
    from touchgrasp.objects.extend import extend
    from touchgrasp.sim.folder import evaluate_folder

    check_squeeze(squeeze)  # before anything is written
    check_clear(clear_mm)
    out = Path(out_dir)
    for ck in (a, b):
        if not Path(ck).exists():
            raise TouchgraspError(f"{ck}: no such checkpoint, run folder or weights file")
    if out.exists() and any(out.iterdir()) and not resume:
        raise TouchgraspError(f"{out}: exists and is not empty; pass --resume to continue the run there")
    # what the run compares; a resumed run must be the same comparison
    spec = {"a": str(a), "b": str(b), "seeds": list(map(int, seeds)), "categories": categories, "views": int(views),
            "seed": int(seed), "squeeze": None if squeeze is None else float(squeeze),
            "clear_mm": None if clear_mm is None else float(clear_mm)}
    spec_path = out / "run.json"
    if resume and spec_path.is_file():
        before = json.loads(spec_path.read_text(encoding="utf-8"))
        before.setdefault("squeeze", None)  # runs from before the planner's squeeze ran the protocol's
        before.setdefault("clear_mm", None)  # and cleared nothing
        if before != spec:
            changed = ", ".join(k for k in sorted(set(spec) | set(before)) if before.get(k) != spec.get(k))
            raise TouchgraspError(f"{spec_path}: that run compared other settings ({changed}); use another folder")
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(spec_path, json.dumps(spec, indent=1) + "\n", overwrite=True)
    objects, bundle = out / "objects", out / "clouds.npz"
    if not (objects / "split.json").is_file():
        extend(objects, seeds, categories, role="test", with_bundled=False, overwrite=resume)
    if not bundle.is_file():
        export_bundle(bundle, str(objects), splits=("test",), partial_views=int(views), seed=seed)
    result_items = {}
    for name, ck in (("a", a), ("b", b)):
        grasps, sim = out / f"grasps_{name}", out / f"sim_{name}"
        done = out / f"grasps_{name}.done"
        if not done.is_file():
            # the grasp sets of an interrupted evaluation are rewritten whole, then marked done
            evaluate_grasp(ck, "test", observation="full", source=str(bundle), grasps_out=grasps, overwrite=True,
                           seed=seed, quiet=quiet, squeeze=squeeze, clear_mm=clear_mm,
                           pick="score")  # each network's own pick: the learned one was fitted on the shipped network
            write_text_atomic(done, str(ck) + "\n", overwrite=True)
        evaluate_folder(grasps, sim, objects_dir=objects, workers=workers, seed=seed, first=1, resume=True)
        result_items[name] = _network_items(grasps, sim)
    names = sorted(result_items["a"])
    if names != sorted(result_items["b"]):
        raise TouchgraspError(f"{out}: the two networks' items differ (an interrupted run of another set?)")
    result = {"schema": COMPARE_SCHEMA, **spec, "items": len(names)}
    for key in ("qm_positive", "sapien_success"):
        ra = [result_items["a"][n][key] for n in names]
        rb = [result_items["b"][n][key] for n in names]
        b_won = sum(y and not x for x, y in zip(ra, rb))
        b_lost = sum(x and not y for x, y in zip(ra, rb))
        result[key] = {"a": sum(ra), "b": sum(rb), "a_rate": sum(ra) / len(names), "b_rate": sum(rb) / len(names),
                       "b_won": b_won, "b_lost": b_lost, "p_b_better": sign_test(b_won, b_lost),
                       "p_a_better": sign_test(b_lost, b_won)}
    result["per_item"] = {n: {"a": result_items["a"][n], "b": result_items["b"][n]} for n in names}
    write_text_atomic(out / "compare.json", json.dumps(result, indent=1, allow_nan=False) + "\n", overwrite=True)
    write_text_atomic(out / "compare.md", markdown(result), overwrite=True)
    return result


def markdown(result: dict) -> str:
    rows = ["| measure (own top-1, one draw) | A | B | B won | B lost | p (B better) | p (A better) |",
            "|---|---|---|---|---|---|---|"]
    for key, label in (("qm_positive", "QM > 0"), ("sapien_success", "SAPIEN success")):
        r = result[key]
        rows.append(f"| {label} | {r['a']} ({100 * r['a_rate']:.1f} %) | {r['b']} ({100 * r['b_rate']:.1f} %) | "
                    f"{r['b_won']} | {r['b_lost']} | {r['p_b_better']:.3g} | {r['p_a_better']:.3g} |")
    head = f"A: {result['a']}\nB: {result['b']}\n{result['items']} items, seeds {result['seeds'][0]}-{result['seeds'][-1]}\n\n"
    return head + "\n".join(rows) + "\n"


def main(argv: list[str] | None = None) -> None:
    import argparse

    from touchgrasp.objects.extend import parse_seeds

    ap = argparse.ArgumentParser(description="Compare two grasp networks item by item on fresh procedural objects "
                                             "(force closure and SAPIEN success of each one's pick, sign tests).")
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("out", help="folder for the objects, grasps, simulation reports and compare.json/.md")
    ap.add_argument("--seeds", required=True, help="generator seeds the bundled dataset does not use, e.g. 500-515")
    ap.add_argument("--categories", default="", help="comma-separated categories (default: all)")
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resume", action="store_true")
    add_squeeze_arguments(ap, "the planner's squeeze in both networks' sets (rad along the closing direction)")
    cl = ap.add_mutually_exclusive_group()
    cl.add_argument("--clear", type=float, default=PLANNER_CLEAR_MM,
                    help="clear both networks' grasps out of the input cloud to within MM (touchgrasp predict's)")
    cl.add_argument("--no-clear", action="store_true", help="the grasps as the networks placed them")
    a = ap.parse_args(argv)
    cats = [c.strip() for c in a.categories.split(",") if c.strip()] or None
    try:
        r = compare(a.a, a.b, a.out, parse_seeds(a.seeds), cats, views=a.views, workers=a.workers, seed=a.seed,
                    resume=a.resume, quiet=False, squeeze=squeeze_argument(a),
                    clear_mm=None if a.no_clear else a.clear)
    except TouchgraspError as e:
        raise SystemExit(f"error: {e}") from None
    print(markdown(r))


if __name__ == "__main__":
    main()
