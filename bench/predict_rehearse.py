"""The cost of predict's rehearsed path with its defaults (three clouds, two more fallback rounds)
against one cloud without rounds, the path before 2026-12-22, in the same process.

For each item of the bundled split (the first ``--max-items``): one untimed run with the defaults
builds every rebuilt shape and fills the CoACD cache, so both timed runs pay the same shape costs
(the Poisson surfaces, the cached convex parts); then `predict_grasps(ann, task, -n,
rehearse=True, rehearse_fallback=True)` runs with the defaults and with ``rehearse_clouds=1,
rehearse_fallback_rounds=0``, alternating which goes first. The table gives each one's seconds,
their ratio, the rehearsal simulations each ran on the main shape and
whether they return the same grasp.

    python bench/predict_rehearse.py [--split test] [--max-items 12] [-n 1] [--threads 1]
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, parse, split_items, split_parser  # noqa: E402


def sims(gs) -> int:
    """Rehearsal simulations on the main shape that a returned set records: the network's
    candidates tried, and each fallback step's ("k of T tried" in its provenance)."""
    import re

    fallback = gs.provenance.get("rehearsal_fallback", "")
    return int(gs.provenance.get("rehearsal_tried", 0)) + sum(int(t) for t in re.findall(r"of (\d+) tried", fallback))


def main() -> None:
    from touchgrasp.models.predict import predict_grasps

    ap = split_parser(__doc__.split("\n\n")[0])
    ap.add_argument("-n", type=int, default=1)
    a = parse(ap)
    items = split_items(a.split, a.max_items)
    arms = {"defaults": {}, "one cloud, no rounds": {"rehearse_clouds": 1, "rehearse_fallback_rounds": 0}}
    print(f"{machine(a.device)}; {len(items)} items of the {a.split} split, -n {a.n}\n")
    print("| item | s, defaults | s, one cloud | ratio | main-shape sims, defaults | main-shape sims, one cloud | same grasp |")
    print("|---|---:|---:|---:|---:|---:|---|")
    total = {k: 0.0 for k in arms}
    same_count = 0
    for k, (ann, task) in enumerate(items):
        def run(kw):
            return predict_grasps(ann, task, a.n, device=a.device, seed=0, rehearse=True, rehearse_fallback=True, **kw)

        run({})  # untimed: every shape built, the CoACD cache filled
        got, secs = {}, {}
        for name in (list(arms) if k % 2 == 0 else list(arms)[::-1]):
            t0 = time.perf_counter()
            got[name] = run(arms[name])
            secs[name] = time.perf_counter() - t0
            total[name] += secs[name]
        d, o = got["defaults"], got["one cloud, no rounds"]
        same = bool(np.array_equal(d.q, o.q) and np.array_equal(d.T, o.T))
        same_count += same
        print(f"| {ann.name} / {task} | {secs['defaults']:.1f} | {secs['one cloud, no rounds']:.1f} | "
              f"{secs['defaults'] / secs['one cloud, no rounds']:.2f} | {sims(d)} | {sims(o)} | {'yes' if same else 'no'} |",
              flush=True)
    d, o = total["defaults"], total["one cloud, no rounds"]
    print(f"\ntotal: defaults {d:.1f} s, one cloud {o:.1f} s, ratio {d / max(o, 1e-9):.2f}; "
          f"{same_count} of {len(items)} return the same grasp")


if __name__ == "__main__":
    main()
