"""Benchmark: the network's grasps as starts of the synthesis optimiser, against its own starts.

For every (object, task) item of a split, K grasps three ways, each timed: the raw network
(shipped weights, full cloud, ground-truth codes), the network followed by ``--steps`` of the
optimiser's late schedule (``predict_grasps(optimise_steps=N)``, planner "network+optimise"),
and the optimiser alone from its sampled starts with the same steps and with 200 (its
default). All are scored by touchgrasp.quality.metrics on the same hand model.

    python bench/network_init.py --split test --steps 100 --grasps 8 --threads 2
"""
from __future__ import annotations

import time

import numpy as np

from _common import machine, parse, split_items, split_parser


def main() -> None:
    ap = split_parser(__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--grasps", type=int, default=8)
    a = parse(ap)

    from touchgrasp.models.predict import predict_grasps
    from touchgrasp.quality.metrics import grasp_metrics
    from touchgrasp.synthesis import synthesize

    items = split_items(a.split, a.max_items)
    print(f"# {len(items)} items of the {a.split} split x {a.grasps} grasps; optimiser steps {a.steps}; {machine(a.device)}", flush=True)
    rows = {name: {"t": 0.0, "m": []} for name in ("network", f"network+optimise{a.steps}", f"optimise{a.steps}", "optimise200")}
    for ann, task in items:
        t0 = time.perf_counter()
        raw = predict_grasps(ann, task, a.grasps, device=a.device, seed=0, clear_mm=None)  # the raw network
        t_raw = time.perf_counter() - t0
        rows["network"]["t"] += t_raw
        rows["network"]["m"].append(grasp_metrics(raw.q, raw.R, raw.T, ann, task))
        t0 = time.perf_counter()
        gs = predict_grasps(ann, task, a.grasps, device=a.device, seed=0, optimise_steps=a.steps)
        rows[f"network+optimise{a.steps}"]["t"] += time.perf_counter() - t0
        rows[f"network+optimise{a.steps}"]["m"].append(gs.metrics)
        for steps in (a.steps, 200):
            t0 = time.perf_counter()
            gs = synthesize(ann, task, num=a.grasps, seed=0, steps=steps, device=a.device)
            rows[f"optimise{steps}"]["t"] += time.perf_counter() - t0
            rows[f"optimise{steps}"]["m"].append(gs.metrics)
        print(f"  {ann.name}/{task} done", flush=True)
    print("\n| planner | grasps | s per item | Mean DoC (cm) | code sat. | code ≥ 90% and pen ≤ 2 mm | pen ≤ 2 mm | QM>0 |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        m = {k: np.concatenate([x[k] for x in r["m"]]) for k in ("doc_cm", "code_satisfaction", "penetration_mm", "qm")}
        ok = (m["code_satisfaction"] >= 0.9) & (m["penetration_mm"] <= 2.0)
        print(f"| {name} | {len(m['qm'])} | {r['t'] / len(items):.2f} | {np.nanmean(m['doc_cm']):.3f} | "
              f"{np.nanmean(m['code_satisfaction']):.1%} | {ok.mean():.1%} | {(m['penetration_mm'] <= 2).mean():.1%} | "
              f"{(m['qm'] > 0).mean():.1%} |")


if __name__ == "__main__":
    main()
