"""The optimiser with and without the object-in-hand term, judged in SAPIEN.

``SynthesisConfig.w_object_penetration`` pushes the object's surface samples out of the hand's
collision primitives (touchgrasp.hand.solid); without it only the hand's surface samples are
pushed out of the object, which misses a part thinner than a finger inside it. For each object
and each weight this synthesises the same starts (same seed), measures the grasps' metrics and
executes every grasp in SAPIEN (docs/evaluation.md protocol), and prints per object and weight:
synthesis seconds (and their ratio to weight 0's, in the same process), the valid share
(quality.valid_mask), the mean hand-in-object and object-in-hand depths, the mean code
satisfaction, the QM>0 share, the share placed deeper than 5 mm in SAPIEN and the SAPIEN success.

    python bench/object_penetration.py --objects scissors_000,stapler_000 --weights 0,30 --num 16
"""
from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", default="scissors_000,stapler_000,camera_000,pitcher_000",
                    help="bundled object names (annotations/objects), comma-separated")
    ap.add_argument("--weights", default="0,30", help="values of w_object_penetration, comma-separated; the "
                    "first is the baseline of the time ratio")
    ap.add_argument("--margin", type=float, default=0.0, help="object_penetration_margin (metres) of the runs with a weight")
    ap.add_argument("--num", type=int, default=16, help="grasps per object and weight")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2, help="SAPIEN worker processes")
    a = ap.parse_args()

    from dataclasses import replace

    from touchgrasp.dataset.store import load
    from touchgrasp.hand import HandModel
    from touchgrasp.annotations import objects_dir
    from touchgrasp.quality import valid_mask
    from touchgrasp.sim import evaluate_grasps, sim_object
    from touchgrasp.synthesis import SynthesisConfig, synthesize

    weights = [float(w) for w in a.weights.split(",")]
    model = HandModel.shadow(num_surface_points=SynthesisConfig().num_surface_points)
    print(f"{platform.machine()} CPU, {torch.get_num_threads()} threads; {a.num} grasps per object and weight, "
          f"{a.steps} steps, seed {a.seed}, margin {1000 * a.margin:g} mm")
    print("| object | w | synth s | x w0 | valid | hand in object mm | object in hand mm | code sat | QM>0 "
          "| placed > 5 mm | SAPIEN success |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    totals: dict[float, list] = {w: [] for w in weights}
    for name in a.objects.split(","):
        ann = load(objects_dir() / f"{name}.usdc")
        task = next(iter(ann.tasks))
        sim = sim_object(ann.name, ann.vertices, ann.faces, seed=0)
        base = None
        for w in weights:  # warm-up: kernels compile, BVHs build (not timed)
            synthesize(ann, task, num=2, seed=a.seed, config=replace(SynthesisConfig(steps=2), w_object_penetration=w),
                       model=model, with_metrics=False)
        for w in weights:
            cfg = replace(SynthesisConfig(steps=a.steps), w_object_penetration=w, object_penetration_margin=a.margin)
            t0 = time.perf_counter()
            gs = synthesize(ann, task, num=a.num, seed=a.seed, config=cfg, model=model)
            dt = time.perf_counter() - t0
            base = base or dt
            m = gs.metrics
            rep = evaluate_grasps(gs, sim, workers=a.workers, seed=0)
            per = rep["grasps"]
            ok = np.array([bool(g.get("success")) for g in per])
            deep = np.array([(g.get("penetration_mm") or 0.0) > 5.0 for g in per])
            row = [float(valid_mask(m).mean()), float(np.mean(m["penetration_mm"])),
                   float(np.mean(m["object_penetration_mm"])), float(np.nanmean(m["code_satisfaction"])),
                   float(np.mean(m["qm"] > 0)), float(deep.mean()), float(ok.mean())]
            totals[w].append(row)
            print(f"| {name} | {w:g} | {dt:.1f} | {dt / base:.2f} | {100 * row[0]:.0f} % | {row[1]:.1f} | {row[2]:.1f} "
                  f"| {row[3]:.2f} | {100 * row[4]:.0f} % | {100 * row[5]:.0f} % | {100 * row[6]:.0f} % |", flush=True)
    for w, rows in totals.items():
        r = np.mean(rows, axis=0)
        print(f"| all | {w:g} | | | {100 * r[0]:.0f} % | {r[1]:.1f} | {r[2]:.1f} | {r[3]:.2f} | {100 * r[4]:.0f} % "
              f"| {100 * r[5]:.0f} % | {100 * r[6]:.0f} % |")


if __name__ == "__main__":
    main()
