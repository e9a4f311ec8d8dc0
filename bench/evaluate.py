"""Benchmark of simulated grasp evaluation (touchgrasp.sim): grasps per second per core.

Measures, on a procedural bottle and perturbed copies of a hand-made wrap grasp:

- set-up: CoACD decomposition (cold, cache off) and the first scene build;
- per grasp, after the first grasp of the object: CPU seconds split into the physics rebuild
  (``reset``), placement + closing + squeeze + settle (``close``), the six force directions
  (``forces``) and the contact analysis (``contacts``);
- grasps/s/core with every direction run for the full 2 s (``rest_exit=False``, the baseline
  of the ratios), for the default protocol (``rest_exit``: a held direction stops once the
  object is at rest under the load and cannot leave the bounds before the end), and for a
  coarser physics setting (timestep 1/60 s, 10 solver iterations), against the target of 10;
- worker start-up: a spawned worker of the pool until its scene is ready, against a process
  that imports what workers used to (the quality package, hence torch, and the CLI);
- ``--soundness N``: the evidence for ``rest_exit``: N perturbed wrap grasps on each of
  several procedural and dataset objects (friction 0.3-0.5), run with and without it;
  outcomes per direction must agree, and the drift after the early stop is reported;
- optionally the process pool's throughput (``--workers 1 2 4``), wall clock.

PhysX runs on the CPU here whatever ``--device`` says (SAPIEN's GPU PhysX is a different
system with batched scenes); ``--device`` is accepted so every bench script takes it.

    python bench/evaluate.py --grasps 20 --device cpu
    python bench/evaluate.py --grasps 20 --soundness 6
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


def run_inline(config, obj, grasps, names, code, closing):
    from touchgrasp.sim import SimScene, execute_grasp

    t = time.perf_counter()
    sim = SimScene(config)
    sim.set_object(obj)
    build = time.perf_counter() - t
    # The first grasp of the object (as in a worker: the closing directions come from the parent).
    execute_grasp(sim, names, *grasps[0], code=code, task="hold", closing=closing[0])
    timings: dict = {}
    successes = 0
    cpu0 = time.process_time()
    for i, (q, R, T) in enumerate(grasps[1:], 1):
        r = execute_grasp(sim, names, q, R, T, code=code, task="hold", timings=timings, closing=closing[i])
        successes += bool(r["success"])
    cpu = time.process_time() - cpu0
    return build, cpu, timings, successes


def _import_modules(names) -> None:
    import importlib

    for n in names:
        importlib.import_module(n)


def worker_startup(obj, names, code) -> tuple[float, float]:
    """Seconds until a pool worker is ready, and for a process importing the old worker set."""
    import multiprocessing as mp

    from touchgrasp.sim import SimConfig, default_hand_urdf
    from touchgrasp.sim.batch import _Worker
    from touchgrasp.sim.scene import link_parts, urdf_link_names

    ctx = mp.get_context("spawn")
    urdf = default_hand_urdf()
    init = {"config": SimConfig(), "hand_urdf": str(urdf), "part_of_link": link_parts(urdf_link_names(urdf)),
            "sim_object": obj, "joint_names": list(names), "code": int(code), "task": "hold", "directions": ["-z"]}
    t = time.perf_counter()
    w = _Worker(ctx, init, frozenset())
    w.conn.poll(600)
    w.conn.recv()
    new = time.perf_counter() - t
    w.stop()
    t = time.perf_counter()
    p = ctx.Process(target=_import_modules, args=(["touchgrasp.cli", "touchgrasp.quality", "touchgrasp.sim", "sapien"],))
    p.start()
    p.join()
    old = time.perf_counter() - t
    return new, old


# The wrap grasp adapted to other round bodies standing upright (object z up): the palm
# along the body, at the body's radius plus the palm's half thickness.
WRAP_THUMB = {"THJ4": 1.1, "THJ2": 0.3, "THJ1": 0.3}


def soundness(n: int, seed: int) -> None:
    """rest_exit against the full 2 s on perturbed grasps over several objects and frictions."""
    from pathlib import Path

    from touchgrasp import objects
    from touchgrasp.sim import SimConfig, SimScene, execute_grasp, load_sim_object, sim_object
    from touchgrasp.sim.protocol import default_closing

    cases = []
    for cat, s in [("bottle", 0), ("bottle", 1), ("bottle", 2), ("spray_can", 0), ("spray_can", 3), ("flashlight", 0)]:
        ann = objects.generate(cat, seed=s)
        cases.append((sim_object(ann.name, ann.vertices, ann.faces, annotation=ann), 0.5))
    data = Path(__file__).resolve().parents[1] / "annotations" / "objects"
    for f in ("bottle_003.usdc", "spray_can_002.usdc"):
        if (data / f).is_file():
            cases.append((load_sim_object(data / f), 0.5))
    ann = objects.generate("bottle", seed=0, **BOTTLE)
    bottle = sim_object(ann.name, ann.vertices, ann.faces, annotation=ann)
    cases += [(bottle, 0.3), (bottle, 0.35)]
    rng = np.random.default_rng(seed)
    R = R_PALM_FROM_OBJECT.T
    directions = mismatches = held = exits = successes = grasps = 0
    extra_drift, extra_rot = [], []
    cpu = {"full": 0.0, "rest": 0.0}
    for obj, mu in cases:
        v = obj.vertices
        mid = (v[:, 2] > 0.03) & (v[:, 2] < 0.10)
        radius = float(np.max(np.linalg.norm(v[mid, :2], axis=1)))
        full = SimConfig(static_friction=mu, dynamic_friction=mu, rest_exit=False)
        sims = {}
        for label, cfg in (("full", full), ("rest", full.replace(rest_exit=True))):
            sims[label] = SimScene(cfg)
            sims[label].set_object(obj)
        names = sims["full"].hand.joint_names
        fingers = dict(FINGERS, **WRAP_THUMB)
        for k in range(n):
            q = np.array([fingers.get(j, 0.0) if (k % 2 or not j.startswith("TH")) else 0.0 for j in names])
            q = q + rng.normal(0, 0.06, len(names)) * (q != 0)
            T = -R @ np.array([-0.05, -(0.0125 + radius), 0.06]) + rng.normal(0, 0.005, 3)
            closing = default_closing(names, q)
            out = {}
            for label, sim in sims.items():
                t = time.process_time()
                out[label] = execute_grasp(sim, names, q, R, T, code=0, closing=closing)
                cpu[label] += time.process_time() - t
            a, b = out["full"], out["rest"]
            grasps += 1
            successes += a["success"]
            mismatches += a["success"] != b["success"]
            for d, fa in a["directions"].items():
                fb = b["directions"][d]
                directions += 1
                held += fa["success"]
                mismatches += fa["success"] != fb["success"]
                if "rest_exit_s" in fb:
                    exits += 1
                    extra_drift.append(fa["drift_m"] - fb["drift_m"])
                    extra_rot.append(fa["rotation_deg"] - fb["rotation_deg"])
    print()
    print(f"rest_exit soundness: {grasps} grasps on {len(cases)} object/friction cases, {directions} directions")
    print()
    print("| grasps (successes) | directions (held) | outcome mismatches | early stops | max extra drift mm "
          "| max extra rotation deg | CPU full s | CPU rest_exit s | ratio |")
    print("|---|---|---|---|---|---|---|---|---|")
    print(f"| {grasps} ({successes}) | {directions} ({held}) | {mismatches} | {exits} "
          f"| {1000 * max(extra_drift, default=0):.3f} | {max(extra_rot, default=0):.3f} "
          f"| {cpu['full']:.1f} | {cpu['rest']:.1f} | {cpu['full'] / max(cpu['rest'], 1e-9):.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grasps", type=int, default=20, help="grasps per configuration (plus one warm-up)")
    ap.add_argument("--workers", type=int, nargs="*", default=[], help="also time the process pool")
    ap.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--soundness", type=int, default=0, metavar="N",
                    help="also compare rest_exit with the full 2 s on N grasps per object case")
    args = ap.parse_args()

    from touchgrasp import objects
    from touchgrasp.grasps import GraspSet
    from touchgrasp.sim import SimConfig, SimScene, convex_decomposition, evaluate_grasps, sim_object
    from touchgrasp.sim.protocol import default_closing

    ann = objects.generate("bottle", seed=0, **BOTTLE)
    code = ann.task("hold").area("body").code
    base = SimConfig()
    t = time.perf_counter()
    hulls = convex_decomposition(ann.vertices, ann.faces, base.coacd_params, args.seed, cache=False)
    coacd_s = time.perf_counter() - t
    obj = sim_object(ann.name, ann.vertices, ann.faces, config=base, hulls=hulls, annotation=ann)
    names = SimScene(base).hand.joint_names
    grasps = make_grasps(names, args.grasps + 1, args.seed)
    closing = default_closing(names, np.stack([g[0] for g in grasps]))

    machine = f"{platform.machine()} {os.cpu_count()} CPUs"
    print(f"# touchgrasp.sim evaluation benchmark ({machine}; PhysX on CPU, --device {args.device} unused)")
    print(f"object: procedural bottle, {len(ann.faces)} faces, {len(hulls)} convex parts; "
          f"CoACD cold {coacd_s:.2f} s")
    print()
    print("| setting | first scene build ms | grasps/s/core | ratio to full duration | ratio to target 10 "
          "| reset % | close % | forces % | contacts % | success |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    full = base.replace(rest_exit=False)
    settings = [("full duration (dt 1/120, 20 it)", full),
                ("default (rest_exit)", base),
                ("coarse (dt 1/60, 10 it), full duration", full.replace(timestep=1 / 60, solver_position_iterations=10)),
                ("coarse + rest_exit", base.replace(timestep=1 / 60, solver_position_iterations=10))]
    baseline = None
    for label, config in settings:
        build, cpu, timings, ok = run_inline(config, obj, grasps, names, code, closing)
        rate = args.grasps / cpu
        baseline = baseline or rate
        total = sum(timings.values())
        split = " | ".join(f"{100 * timings.get(k, 0) / total:.0f}" for k in ("reset", "close", "forces", "contacts"))
        print(f"| {label} | {1000 * build:.1f} | {rate:.2f} | {rate / baseline:.2f} | {rate / TARGET:.2f} "
              f"| {split} | {ok}/{args.grasps} |")
    new, old = worker_startup(obj, names, code)
    print()
    print("| worker start-up | seconds | ratio to the old import set |")
    print("|---|---|---|")
    print(f"| old import set (CLI + touchgrasp.quality with torch + sapien), spawned | {old:.2f} | 1.00 |")
    print(f"| pool worker until its scene is ready (touchgrasp.sim.worker) | {new:.2f} | {old / new:.2f} |")
    if args.soundness:
        soundness(args.soundness, args.seed)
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
