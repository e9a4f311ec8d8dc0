"""Which side of the contact the penetration metric sees: hand in object against object in hand.

The evaluation's ``penetration_mm`` (touchgrasp.quality.metrics) is the deepest hand surface
sample inside the object. An object thinner than a finger (a scissors blade, a stapler's arm) can
lie wholly inside the finger with every hand sample outside it, so that metric reads ~0 while the
simulation, which separates the two solids, reads the finger's half-thickness. This script
measures, for the first grasp of each set of a folder, both sides against the simulated
placement penetration of a ``touchgrasp evaluate`` run:

- hand in object: the set's ``penetration_mm`` metric;
- object in hand, by samples: the deepest of SAMPLES object surface points behind the tangent
  plane of the nearest hand surface sample (``quality.contacts.depth_inside_hand``);
- object in hand, exact: the deepest of the same points inside the hand's collision primitives
  (``touchgrasp.hand.solid.HandSolid``, the solid the simulator collides);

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


def object_in_hand(hand, solid, gs, vertices, faces, samples: int) -> tuple[float, float]:
    """Deepest object surface sample inside the hand of grasp 0 of ``gs`` (mm), (by the tangent
    planes of the hand's surface samples, inside its collision primitives)."""
    from touchgrasp.hand.description import FINGER_JOINT_NAMES
    from touchgrasp.quality.contacts import depth_inside_hand
    from touchgrasp.quality.metrics import object_surface_samples

    pts = object_surface_samples(vertices, faces, samples)
    cols = [gs.joint_names.index(n) for n in FINGER_JOINT_NAMES]
    st = hand.forward(torch.tensor(gs.q[:1, cols], dtype=torch.float32), torch.tensor(gs.R[:1], dtype=torch.float32),
                      torch.tensor(gs.T[:1], dtype=torch.float32))
    by_samples = float(depth_inside_hand(st.surface_points[None], st.surface_normals[None], pts[None])[0, 0])
    return by_samples * 1000.0, float(solid.depth(st, pts).max()) * 1000.0


def main() -> None:
    from scipy.stats import spearmanr

    from touchgrasp.dataset.store import load
    from touchgrasp.grasps import GraspSet
    from touchgrasp.hand.model import HandModel
    from touchgrasp.hand.solid import HandSolid

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grasps", required=True, type=Path, help="folder of grasp sets")
    ap.add_argument("--sim", required=True, type=Path, help="touchgrasp evaluate's output folder for it")
    ap.add_argument("--objects", required=True, type=Path, help="folder of the objects' annotation USD files")
    ap.add_argument("--samples", type=int, default=20000, help="object surface samples per object")
    a = ap.parse_args()
    hand = HandModel.shadow()
    solid = HandSolid(hand)
    rows = []
    for table in sorted(a.sim.glob("*.csv")):
        name = table.stem
        gs = GraspSet.load(a.grasps / f"{name}.npz")
        first = next(csv.DictReader(table.open(encoding="utf-8")))
        if not first["penetration_mm"]:
            continue  # the grasp could not be placed (its error is in the report)
        ann = load(a.objects / f"{gs.object}.usdc")
        rows.append((re.sub(r"_\d+$", "", gs.object), float(gs.metrics["penetration_mm"][0]),
                     *object_in_hand(hand, solid, gs, ann.vertices, ann.faces, a.samples),
                     float(first["penetration_mm"])))
    cats = sorted({r[0] for r in rows})
    print(f"{len(rows)} first grasps of {a.grasps}")
    print("| category | grasps | hand in object (mm) | object in hand, samples (mm) | object in hand, exact (mm) "
          "| simulated (mm) |")
    print("|---|---:|---:|---:|---:|---:|")
    for c in cats + ["all"]:
        sel = np.array([r[1:] for r in rows if c in ("all", r[0])])
        print(f"| {c} | {len(sel)} | " + " | ".join(f"{x:.1f}" for x in sel.mean(0)) + " |")
    v = np.array([r[1:] for r in rows])
    sim = v[:, 3]
    for label, x in (("hand in object", v[:, 0]), ("object in hand, samples", v[:, 1]),
                     ("object in hand, exact", v[:, 2]), ("the deeper of hand in object and samples", v[:, :2].max(1)),
                     ("the deeper of hand in object and exact", v[:, [0, 2]].max(1))):
        over = np.mean((x > 5.0) == (sim > 5.0))
        print(f"{label}: Spearman {spearmanr(x, sim)[0]:.2f} with the simulated depth; "
              f"agrees with it on > 5 mm for {100 * over:.1f} % of grasps")


if __name__ == "__main__":
    main()
