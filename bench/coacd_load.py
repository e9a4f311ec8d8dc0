"""The first load of a folder's objects for simulation: CoACD one object at a time against in parallel.

``touchgrasp evaluate DIR`` (``touchgrasp.sim.folder.evaluate_folder``) loads every object of
its sets before the simulation pool starts; for new objects this is their CoACD decomposition,
1-20 s of one core each (it runs in a child process). ``load_objects`` runs up to ``threads`` of
them at once. This times both on the same objects, each run in a fresh cache so that every
decomposition is computed, the serial run first (the baseline, in the same process), and checks
that both give the same convex parts.

    python bench/coacd_load.py --objects 8 --threads 2
"""
from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=8, help="N bundled objects, spread over the categories")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    from touchgrasp.annotations import objects_dir
    from touchgrasp.dataset import find_annotations
    from touchgrasp.sim import SimConfig
    from touchgrasp.sim.folder import load_objects

    every = sorted(find_annotations(objects_dir()))
    paths = every[:: max(1, len(every) // a.objects)][: a.objects]  # spread over the categories
    config = SimConfig()
    times, runs = {}, {}
    for threads in (1, a.threads):
        with tempfile.TemporaryDirectory(prefix="touchgrasp-bench-coacd-") as cache:
            os.environ["TOUCHGRASP_CACHE"] = cache
            t0 = time.perf_counter()
            runs[threads] = load_objects(paths, config, a.seed, threads)
            times[threads] = time.perf_counter() - t0
    # load_objects gives an object's error in its place: report it, compare the loaded ones
    failed = {t: sorted(p.stem for p in paths if isinstance(r[p], Exception)) for t, r in runs.items()}
    loaded = [p for p in paths if not any(isinstance(r[p], Exception) for r in runs.values())]
    same = failed[1] == failed[a.threads] and all(
        len(runs[1][p].hulls) == len(runs[a.threads][p].hulls)
        and all(np.array_equal(x, y) for x, y in zip(runs[1][p].hulls, runs[a.threads][p].hulls))
        for p in loaded
    )
    for t, names in failed.items():
        for n in names:
            print(f"# {t} thread(s): {n} failed to load: {runs[t][next(p for p in paths if p.stem == n)]}")
    print(f"# {len(paths)} bundled objects ({', '.join(p.stem for p in paths)}), {platform.machine()} CPU, {os.cpu_count()} cores")
    print("| threads | wall (s) | s per object | speed-up |")
    print("|---:|---:|---:|---:|")
    for threads in (1, a.threads):
        print(f"| {threads} | {times[threads]:.1f} | {times[threads] / len(paths):.2f} | {times[1] / times[threads]:.2f}x |")
    print(f"same convex parts: {same} ({len(loaded)} of {len(paths)} objects compared)")


if __name__ == "__main__":
    main()
