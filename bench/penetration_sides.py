"""Which side of the contact the penetration metric sees: hand in object against object in hand.

The evaluation's ``penetration_mm`` (touchgrasp.quality.metrics) is the deepest hand surface
sample inside the object. An object thinner than a finger (a scissors blade, a stapler's arm) can
lie wholly inside the finger with every hand sample outside it, so that metric reads ~0 while the
simulation, which separates the two solids, reads the finger's half-thickness. This script
measures, for the first grasp of each set of a folder, both sides against the simulated
placement penetration of a ``touchgrasp evaluate`` run:

- hand in object: the set's ``penetration_mm`` metric;
- object in hand: the deepest of SAMPLES object surface points behind the tangent plane of the
  nearest hand surface sample (the metric ``object_penetration_mm``, which uses 2,048; grasp sets
  written before it have no such metric, so it is computed here);

and prints them per category with their rank correlation with the simulated depth.

    python bench/penetration_sides.py --grasps G --sim S --objects OBJECTS
"""
from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path

import numpy as np
import torch


def object_in_hand(hand, gs, vertices, faces, samples: int) -> float:
    """Deepest object surface sample inside the hand of grasp 0 of ``gs`` (mm): the metric
    ``object_penetration_mm`` with ``samples`` object samples."""
    from touchgrasp.hand.description import FINGER_JOINT_NAMES
    from touchgrasp.quality.contacts import depth_inside_hand
    from touchgrasp.quality.metrics import object_surface_samples

    pts = object_surface_samples(vertices, faces, samples)
    cols = [gs.joint_names.index(n) for n in FINGER_JOINT_NAMES]
    st = hand.forward(torch.tensor(gs.q[:1, cols], dtype=torch.float32), torch.tensor(gs.R[:1], dtype=torch.float32),
                      torch.tensor(gs.T[:1], dtype=torch.float32))
    return float(depth_inside_hand(st.surface_points[None], st.surface_normals[None], pts[None])[0, 0]) * 1000.0


def main() -> None:
    from scipy.stats import spearmanr

    from touchgrasp.dataset.store import load
    from touchgrasp.grasps import GraspSet
    from touchgrasp.hand.model import HandModel

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grasps", required=True, type=Path, help="folder of grasp sets")
    ap.add_argument("--sim", required=True, type=Path, help="touchgrasp evaluate's output folder for it")
    ap.add_argument("--objects", required=True, type=Path, help="folder of the objects' annotation USD files")
    ap.add_argument("--samples", type=int, default=20000, help="object surface samples per object")
    a = ap.parse_args()
    hand = HandModel.shadow()
    rows = []
    for table in sorted(a.sim.glob("*.csv")):
        name = table.stem
        gs = GraspSet.load(a.grasps / f"{name}.npz")
        first = next(csv.DictReader(table.open(encoding="utf-8")))
        if not first["penetration_mm"]:
            continue  # the grasp could not be placed (its error is in the report)
        ann = load(a.objects / f"{gs.object}.usdc")
        rows.append((re.sub(r"_\d+$", "", gs.object), float(gs.metrics["penetration_mm"][0]),
                     object_in_hand(hand, gs, ann.vertices, ann.faces, a.samples), float(first["penetration_mm"])))
    cats = sorted({r[0] for r in rows})
    print(f"{len(rows)} first grasps of {a.grasps}")
    print("| category | grasps | hand in object (mm) | object in hand (mm) | simulated (mm) |")
    print("|---|---:|---:|---:|---:|")
    for c in cats + ["all"]:
        sel = np.array([r[1:] for r in rows if c in ("all", r[0])])
        print(f"| {c} | {len(sel)} | {sel[:, 0].mean():.1f} | {sel[:, 1].mean():.1f} | {sel[:, 2].mean():.1f} |")
    v = np.array([r[1:] for r in rows])
    both = np.maximum(v[:, 0], v[:, 1])
    for label, x in (("hand in object", v[:, 0]), ("object in hand", v[:, 1]), ("the deeper of the two", both)):
        over = np.mean((x > 5.0) == (v[:, 2] > 5.0))
        print(f"{label}: Spearman {spearmanr(x, v[:, 2])[0]:.2f} with the simulated depth; "
              f"agrees with it on > 5 mm for {100 * over:.1f} % of grasps")


if __name__ == "__main__":
    main()
