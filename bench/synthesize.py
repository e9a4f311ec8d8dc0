"""Valid grasps per second of the batched optimiser for growing batch sizes.

A grasp is valid when its penetration is at most 1 mm, every code bit is satisfied (code
satisfaction 100%) and it is in force closure (QM > 0) — docs/evaluation.md. The table gives,
per batch size, the synthesis time (optimisation, pre-grasp and squeeze), the evaluation time
(metrics; QM by qhull on the CPU, only for grasps that pass the other checks), valid grasps per second of synthesis and end to end, the
ratio of the synthesis rate to the smallest batch's (the baseline measured in the same run) and,
on CUDA, the peak GPU memory of the synthesis.

    .venv/bin/python bench/synthesize.py --device cpu --batches 64 --steps 200
    .venv/bin/python bench/synthesize.py --device cuda --batches 64,256,1024,4096,8192
    python bench/synthesize.py --device cuda --data runs/clouds.npz --object bottle_000   # no manifold3d
"""
from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--batches", default="64,256,1024,4096,8192", help="comma-separated batch sizes")
    ap.add_argument("--object", default="bottle", help="procedural category (touchgrasp objects list), or with "
                    "--data an object name of the bundle (e.g. bottle_000)")
    ap.add_argument("--data", default=None, help="cloud bundle .npz (touchgrasp.models.data) to take the object "
                    "from, for machines without the procedural generators' manifold3d")
    ap.add_argument("--task", default=None, help="task (default: the object's first)")
    ap.add_argument("--mode", default="functional", choices=["functional", "stable"])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    ap.add_argument("--eval-max", type=int, default=0,
                    help="check validity on a random sample of this many grasps of a larger batch and "
                         "scale the valid count (marked ~); 0: check every grasp")
    args = ap.parse_args()
    if args.eval_max < 0:
        ap.error(f"--eval-max must be >= 0, found {args.eval_max}")
    if args.threads:
        torch.set_num_threads(args.threads)

    from touchgrasp.hand import HandModel
    from touchgrasp.quality import grasp_metrics, valid_mask
    from touchgrasp.synthesis import SynthesisConfig, synthesize

    if args.data:
        from touchgrasp.models.data import load_bundle

        anns = {a.name: a for a in load_bundle(args.data, "all")[0]}
        if args.object not in anns:
            raise SystemExit(f"{args.data}: no object {args.object!r}; e.g. {', '.join(sorted(anns)[:5])}")
        ann = anns[args.object]
    else:
        from touchgrasp import objects

        ann = objects.generate(args.object, seed=0)
    task = ann.task(args.task).name if args.mode == "functional" else None
    cfg = SynthesisConfig(steps=args.steps)
    model = HandModel.shadow(device=args.device, num_surface_points=cfg.num_surface_points)
    eval_model = HandModel.shadow(device=args.device)
    if args.device == "cuda":
        card = torch.cuda.get_device_name()
    else:
        card = f"{platform.machine()} CPU, {torch.get_num_threads()} threads"
    print(f"object {ann.name} task {task} mode {args.mode} steps {args.steps} on {card}", flush=True)
    # warm-up: kernels compile, BVHs build
    t0 = time.perf_counter()
    synthesize(ann, task, num=8, seed=args.seed, mode=args.mode, config=SynthesisConfig(steps=2),
               model=model, with_metrics=False)  # fmt: skip
    print(f"warm-up (compile, BVHs) {time.perf_counter() - t0:.1f} s", flush=True)
    head = f"{'batch':>6} {'synth s':>8} {'eval s':>8} {'valid':>6} {'valid/s':>8} {'e2e/s':>7} {'x base':>7} {'peak GiB':>9}"
    print(head, flush=True)
    if args.eval_max:
        print(f"(~: batches over {args.eval_max} grasps checked on a random sample of {args.eval_max}; "
              "their valid count, eval s and rates are scaled estimates)", flush=True)
    rows = []
    base = float("nan")
    for b in [int(x) for x in args.batches.split(",")]:
        if args.device == "cuda":
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
        t0 = time.perf_counter()
        gs = synthesize(ann, task, num=b, seed=args.seed, mode=args.mode, config=cfg, model=model,
                        with_metrics=False)  # fmt: skip
        if args.device == "cuda":
            torch.cuda.synchronize()
        t_syn = time.perf_counter() - t0
        peak = torch.cuda.max_memory_allocated() / 2**30 if args.device == "cuda" else float("nan")
        t0 = time.perf_counter()
        # the CPU-side checks (qhull per grasp) cost far more than a GPU batch's synthesis: a
        # random sample (not the first grasps: the set may come sorted by loss) estimates the count
        n = b
        pick = np.arange(b)
        if args.eval_max and b > args.eval_max:
            n = args.eval_max
            pick = np.sort(np.random.default_rng(args.seed).choice(b, n, replace=False))
        q, R, T = gs.q[pick], gs.R[pick], gs.T[pick]
        # QM (qhull per grasp, the costly check) only for grasps that pass the cheap ones
        m = grasp_metrics(q, R, T, ann, task, model=eval_model, qm_for=np.zeros(n, bool))
        m["qm"] = np.full(n, -1.0)
        pre = valid_mask(m, require_force_closure=False)
        if pre.any():
            m["qm"][pre] = grasp_metrics(q[pre], R[pre], T[pre], ann, task, model=eval_model)["qm"]
        t_eval = (time.perf_counter() - t0) * b / n  # scaled to the whole batch
        valid = int(round(valid_mask(m).sum() * b / n))
        rate = valid / t_syn
        if not rows:
            base = rate if rate > 0 else float("nan")
        rows.append(b)
        ratio = rate / base if base == base and base > 0 else float("nan")
        # each row as soon as its batch is done: a run cut short keeps what it measured
        mark = "~" if n < b else " "
        print(f"{b:6d} {t_syn:8.2f} {t_eval:8.2f} {mark}{valid:5d} {rate:8.2f} {valid / (t_syn + t_eval):7.2f} "
              f"{ratio:7.2f} {peak:9.2f}", flush=True)


if __name__ == "__main__":
    main()
