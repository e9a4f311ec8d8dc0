"""Benchmark of simulated grasp evaluation (touchgrasp.sim): grasps per second per core.

Measures, on a procedural bottle and perturbed copies of a hand-made wrap grasp:

- set-up: CoACD decomposition (cold, cache off) and the first scene build;
- per grasp, after the first grasp of the object: CPU seconds split into the physics rebuild
  (``reset``), placement + closing + squeeze + settle (``close``), the six force directions
  (``forces``) and the contact analysis (``contacts``);
- grasps/s/core for the default protocol (the baseline of the ratios), with ``rest_exit``
  (held directions stop once the object is at rest under the load), and for a coarser
  physics setting (timestep 1/60 s, 10 solver iterations), against the target of 10;
- optionally the process pool's throughput (``--workers 1 2 4``), wall clock.

PhysX runs on the CPU here whatever ``--device`` says (SAPIEN's GPU PhysX is a different
system with batched scenes); ``--device`` is accepted so every bench script takes it.

    python bench/evaluate.py --grasps 20 --device cpu
    python bench/evaluate.py --grasps 64 --workers 1 4 16
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

# Hand-made wrap grasp of the bottle (the same one tests/test_sim.py checks): the bottle lies
# across the palm, four fingers wrapped around it.
BOTTLE = dict(height=0.16, diameter=0.055)
R_PALM_FROM_OBJECT = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
OBJECT_IN_PALM = np.array([-0.05, -0.04, 0.06])
FINGERS = {
    "FFJ3": 1.23, "FFJ2": 0.59, "FFJ1": 1.55, "MFJ3": 1.20, "MFJ2": 0.58, "MFJ1": 1.55,
    "RFJ3": 1.21, "RFJ2": 0.47, "RFJ1": 1.55, "LFJ3": 1.15, "LFJ2": 0.38, "LFJ1": 1.55,
}
TARGET = 10.0  # grasps / s / core (issue 7)


def make_grasps(names, n: int, seed: int):
    rng = np.random.default_rng(seed)
    R = R_PALM_FROM_OBJECT.T
    T0 = -R @ OBJECT_IN_PALM
    q0 = np.array([FINGERS.get(j, 0.0) for j in names])
    Ts = T0 + rng.normal(0.0, 0.004, size=(n, 3))
    qs = q0 + rng.normal(0.0, 0.04, size=(n, len(names))) * (q0 != 0)
    return [(qs[i], R, Ts[i]) for i in range(n)]


def run_inline(config, obj, grasps, names, code):
    from touchgrasp.sim import SimScene, execute_grasp

    t = time.perf_counter()
    sim = SimScene(config)
    sim.set_object(obj)
    build = time.perf_counter() - t
    execute_grasp(sim, names, *grasps[0], code=code, task="hold")  # the first grasp of the object
    timings: dict = {}
    successes = 0
    cpu0 = time.process_time()
    for q, R, T in grasps[1:]:
        r = execute_grasp(sim, names, q, R, T, code=code, task="hold", timings=timings)
        successes += bool(r["success"])
    cpu = time.process_time() - cpu0
    return build, cpu, timings, successes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grasps", type=int, default=20, help="grasps per configuration (plus one warm-up)")
    ap.add_argument("--workers", type=int, nargs="*", default=[], help="also time the process pool")
    ap.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from touchgrasp import objects
    from touchgrasp.grasps import GraspSet
    from touchgrasp.sim import SimConfig, SimScene, convex_decomposition, evaluate_grasps, sim_object

    ann = objects.generate("bottle", seed=0, **BOTTLE)
    code = ann.task("hold").area("body").code
    base = SimConfig()
    t = time.perf_counter()
    hulls = convex_decomposition(ann.vertices, ann.faces, base.coacd_params, args.seed, cache=False)
    coacd_s = time.perf_counter() - t
    obj = sim_object(ann.name, ann.vertices, ann.faces, config=base, hulls=hulls, annotation=ann)
    names = SimScene(base).hand.joint_names
    grasps = make_grasps(names, args.grasps + 1, args.seed)

    machine = f"{platform.machine()} {os.cpu_count()} CPUs"
    print(f"# touchgrasp.sim evaluation benchmark ({machine}; PhysX on CPU, --device {args.device} unused)")
    print(f"object: procedural bottle, {len(ann.faces)} faces, {len(hulls)} convex parts; "
          f"CoACD cold {coacd_s:.2f} s")
    print()
    print("| setting | first scene build ms | grasps/s/core | ratio to default | ratio to target 10 "
          "| reset % | close % | forces % | contacts % | success |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    settings = [("default (dt 1/120, 20 it)", base),
                ("default + rest_exit", base.replace(rest_exit=True)),
                ("coarse (dt 1/60, 10 it)", base.replace(timestep=1 / 60, solver_position_iterations=10)),
                ("coarse + rest_exit", base.replace(timestep=1 / 60, solver_position_iterations=10, rest_exit=True))]
    baseline = None
    for label, config in settings:
        build, cpu, timings, ok = run_inline(config, obj, grasps, names, code)
        rate = args.grasps / cpu
        baseline = baseline or rate
        total = sum(timings.values())
        split = " | ".join(f"{100 * timings.get(k, 0) / total:.0f}" for k in ("reset", "close", "forces", "contacts"))
        print(f"| {label} | {1000 * build:.1f} | {rate:.2f} | {rate / baseline:.2f} | {rate / TARGET:.2f} "
              f"| {split} | {ok}/{args.grasps} |")
    if args.workers:
        gs = GraspSet(object=ann.name, task="hold", code=code, joint_names=names,
                      q=np.stack([g[0] for g in grasps]), R=np.stack([g[1] for g in grasps]),
                      T=np.stack([g[2] for g in grasps]))
        print()
        print("| pool workers | wall s (incl. worker start) | grasps/s | grasps/s/worker | ratio to 1 worker |")
        print("|---|---|---|---|---|")
        one = None
        for w in args.workers:
            t = time.perf_counter()
            evaluate_grasps(gs, obj, base, workers=w, seed=args.seed)
            wall = time.perf_counter() - t
            rate = len(gs) / wall
            one = one or rate
            print(f"| {w} | {wall:.1f} | {rate:.2f} | {rate / w:.2f} | {rate / one:.2f} |")


if __name__ == "__main__":
    main()
