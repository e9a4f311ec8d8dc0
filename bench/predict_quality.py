"""Benchmark: what `touchgrasp predict -n N` hands a user, for one or more grasp weights.

For every (object, task) item of a split: ``predict_grasps(ann, task, N)`` with the given weights
(the shipped ones by default), full cloud, ground-truth codes, ranked by the semantic loss on the
annotation as `predict` does, and cleared as it does (touchgrasp.models.clearance; its figures in
docs/benchmarks.md from before 2026-12-21 are of grasps as predicted, `--no-clear` reproduces
them); scored by touchgrasp.quality.metrics. Rows: all N grasps, and the
first one (the grasp a user takes first). Unlike eval-model's table this measures the planner's
output after its own ranking, so weights with and without a score head compare on equal terms.

    python bench/predict_quality.py --weights shipped runs/grasp_cpu --split test -n 8 --threads 2
"""
from __future__ import annotations

import time

import numpy as np

from _common import machine, parse, split_items, split_parser


def main() -> None:
    ap = split_parser(__doc__.split("\n\n")[0])
    ap.add_argument("--weights", nargs="+", default=["shipped"], help="checkpoints, run folders or weights files; 'shipped'")
    ap.add_argument("-n", "--num", type=int, default=8)
    ap.add_argument("--rank-by", nargs="+", default=["total"], help="predict's orders to compare (models.config.RANK_TERMS)")
    ap.add_argument("--no-clear", action="store_true", help="the grasps as predicted (predict --no-clear)")
    a = parse(ap)

    from touchgrasp.models.predict import predict_grasps
    from touchgrasp.quality.metrics import grasp_metrics

    items = split_items(a.split, a.max_items)
    print(f"# {len(items)} items of the {a.split} split, predict -n {a.num}; {machine(a.device)}", flush=True)
    print("\n| weights | rank by | rows | grasps | s per item | Mean DoC (cm) | QM>0 | mean QM (≥ 0) | code sat. | pen. ≤ 1 mm |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for w in a.weights:
        ck = None if w == "shipped" else w
        for by in a.rank_by:
            per, t = [], 0.0
            for ann, task in items:
                t0 = time.perf_counter()
                gs = predict_grasps(ann, task, a.num, checkpoint=ck, device=a.device, seed=0, rank_by=by,
                                    **({"clear_mm": None} if a.no_clear else {}))
                t += time.perf_counter() - t0
                per.append(grasp_metrics(gs.q, gs.R, gs.T, ann, task))
            for rows, sl in ((f"all {a.num}", slice(None)), ("first", slice(0, 1))):
                m = {k: np.concatenate([x[k][sl] for x in per]) for k in ("doc_cm", "qm", "code_satisfaction", "penetration_mm")}
                qm = np.clip(np.nan_to_num(m["qm"], nan=-1.0), 0, None)
                print(f"| {w} | {by} | {rows} | {len(m['qm'])} | {t / len(items):.2f} | {np.nanmean(m['doc_cm']):.3f} | "
                      f"{(m['qm'] > 0).mean():.1%} | {qm.mean():.4f} | {np.nanmean(m['code_satisfaction']):.1%} | "
                      f"{(m['penetration_mm'] <= 1.0).mean():.1%} |", flush=True)


if __name__ == "__main__":
    main()
