"""How much simulated success the pick rules leave: every hypothesis of each item in SAPIEN.

The evaluation writes each item's K hypotheses (draw 0, in the network's own order) with
``--grasps-out``; ``touchgrasp evaluate`` runs all of them. This script recomputes the same
hypotheses (same weights, data and seed; it refuses sets that do not match), measures the
mesh-free pick values on the input cloud (touchgrasp.models.pick: cloud attraction, cloud QM and
cloud penetration, the deepest hand sample behind the cloud) and reports, per rule, the SAPIEN
success of its first hypothesis per item, with the share of items where some hypothesis succeeds
(the ceiling of any pick). Rules that read the mesh (the set's analytic metrics) are marked so:
they are references, not picks a robot can make. ``--jitter MM`` and ``--clear MM`` match an
evaluation run with the same flags (``evaluate_grasp(jitter_mm=, clear_mm=)``): the hypotheses are
then the cleared ones, and every cloud value is measured on them (the score head's order is the
network's, from before clearing, as in the sets).

    python -m touchgrasp.models.evaluate --grasp W --splits test --observations full \\
        --data BUNDLE --grasps-out G -o G.eval --pick score
    touchgrasp evaluate G --objects OBJECTS -o S
    python bench/pick_sim.py --weights W --data BUNDLE --grasps G --sim S
    # the planner's cleared hypotheses on clean clouds: evaluate with --jitter 0 --clear 1 --pick
    # score (the sets then lie in G/clear1mm, in the score head's order), and pass the same flags here
    python bench/pick_sim.py --data BUNDLE --grasps G/clear1mm --sim S --jitter 0 --clear 1
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
import torch


def hypotheses(weights: str, data: str, jitter_mm: float | None = None,
               clear_mm: float | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Per item ``<object>__<task>``: its draw-0 hypotheses in the network's own order, with the
    cloud pick values (``score`` the negated log-softmax, ``attraction``, ``qm`` as −ε,
    ``penetration`` in mm, ``palm_distance`` from the cloud's centroid in mm); with ``clear_mm``,
    of the hypotheses cleared as the evaluation clears them."""
    from touchgrasp.models.clearance import clear_network_grasps, mesh_frame_cloud
    from touchgrasp.models.evaluate import _draws, _eval_dataset, predict_hypotheses
    from touchgrasp.hand.solid import HandSolid
    from touchgrasp.models.pick import HypothesisPicker, cloud_penetration
    from touchgrasp.models.train import model_from_checkpoint
    from touchgrasp.quality.contacts import depth_inside_hand
    from touchgrasp.quality.metrics import object_surface_samples

    model, ck = model_from_checkpoint(weights)
    ds, _ = _eval_dataset(ck, "test", "full", 0, None, 0, None, data, jitter_mm)
    picker = HypothesisPicker("score")  # the order of sets written with --pick score (index order without a head)
    hand = HypothesisPicker("attraction").hand
    also = [HypothesisPicker("attraction", hand=hand), HypothesisPicker("qm", hand=hand)]  # one hand model
    solid = HandSolid(hand)
    items = {}
    for _, group in _draws(ds, 16, 1, 1):
        b = group[0]
        q, R, T, values = predict_hypotheses(model, group, None, None, picker, also)  # the sets' order
        points, normals = mesh_frame_cloud(b)  # where predict_hypotheses returns the grasps
        B, K = q.shape[:2]
        if clear_mm is not None:
            q, T, _ = clear_network_grasps(group, q, R, T, clear_mm, hand, solid)
            with torch.no_grad():  # the cloud values of the grasps that will be executed
                known: dict = {}
                for p in also:
                    known[p.rule] = p.values({"q": q, "R": R, "T": T}, points, b["touch"], normals, known=known)
            values.update(known)
        with torch.no_grad():
            st = hand.forward(q.reshape(B * K, -1), R.reshape(B * K, 3, 3), T.reshape(B * K, 3))
            surf = st.surface_points.reshape(B, K, -1, 3)
            pen = cloud_penetration(surf, points, normals)
            swallowed = depth_inside_hand(surf, st.surface_normals.reshape(B, K, -1, 3), points)
            # the cloud inside the hand's primitives (exact), and the mesh's own samples (the metric)
            in_solid = solid.depth(st, points.repeat_interleave(K, dim=0)).max(-1).values.reshape(B, K)
        for i in range(B):
            bi, task = ds.items[int(b["item_index"][i])]
            ann = ds.banks[bi].annotation
            with torch.no_grad():
                mesh_in = solid.depth(hand.forward(q[i], R[i], T[i]),
                                      object_surface_samples(ann.vertices, ann.faces)).max(-1).values
            items[f"{ds.banks[bi].annotation.name}__{task}"] = {
                "q": q[i].numpy(), "score": values["score"][i].numpy(), "attraction": values["attraction"][i].numpy(),
                "qm": values["qm"][i].numpy(), "penetration": pen[i].numpy() * 1000.0,
                "inside_hand": swallowed[i].numpy() * 1000.0, "inside_solid": in_solid[i].numpy() * 1000.0,
                "mesh_inside_solid": mesh_in.numpy() * 1000.0,
                "palm_distance": (T[i] - points[i].mean(0)).norm(dim=-1).numpy() * 1000.0}
    return items


def simulated(items: dict, grasps: Path, sim: Path) -> dict[str, dict[str, np.ndarray]]:
    """Per item: SAPIEN success, held, simulated placement penetration of each hypothesis (the
    ``touchgrasp evaluate`` CSV of the set) and its analytic QM and penetration (the set's
    metrics); refuses a set whose grasps are not the recomputed hypotheses."""
    from touchgrasp.grasps import GraspSet

    res = {}
    for name, h in items.items():
        gs, table = GraspSet.load(grasps / f"{name}.npz"), sim / f"{name}.csv"
        if not table.is_file():
            raise SystemExit(f"{table}: no simulation report for {name} (run touchgrasp evaluate on {grasps})")
        if gs.q.shape != h["q"].shape or not np.allclose(gs.q, h["q"], atol=1e-4):
            raise SystemExit(f"{grasps / name}.npz: not the hypotheses of these weights and data (other seed or run?)")
        rows = list(csv.DictReader(table.open(encoding="utf-8")))
        if len(rows) != len(gs):
            raise SystemExit(f"{table}: {len(rows)} rows for {len(gs)} grasps (run without --first)")
        res[name] = {"success": np.array([r["success"] == "True" for r in rows]),
                     "held": np.array([r["held_all_directions"] == "True" for r in rows]),
                     "sim_penetration": np.array([float(r["penetration_mm"] or "nan") for r in rows]),
                     "mesh_qm": gs.metrics["qm"], "mesh_penetration": gs.metrics["penetration_mm"]}
    return res


def rules(h: dict, s: dict) -> dict[str, list[np.ndarray]]:
    """Each rule as lexicographic keys over an item's hypotheses (lower first; ties in the
    score head's order, which is the sets' order)."""
    closes = h["qm"] < 0
    out = {"own pick (score head)": [],
           "cloud attraction": [h["attraction"]],
           "cloud QM": [h["qm"]],
           "cloud closure, then attraction (closing)": [~closes, h["attraction"]],
           "least cloud penetration": [h["penetration"]]}
    for t in (2.0, 3.0, 5.0):
        out[f"cloud penetration <= {t:g} mm first"] = [h["penetration"] > t]
        out[f"closing with cloud penetration <= {t:g} mm first"] = [~(closes & (h["penetration"] <= t)), ~closes,
                                                                     h["attraction"]]
    deep = np.maximum(h["penetration"], h["inside_hand"])
    out["least cloud depth inside the hand"] = [h["inside_hand"]]
    for t in (3.0, 5.0):
        out[f"cloud points <= {t:g} mm inside the hand first"] = [h["inside_hand"] > t]
        out[f"the deeper side <= {t:g} mm first"] = [deep > t]
    for t in (3.0, 4.0, 5.0):
        out[f"cloud points <= {t:g} mm inside the hand's solid first"] = [h["inside_solid"] > t]
        out[f"closing with the cloud <= {t:g} mm inside the solid first"] = [~(closes & (h["inside_solid"] <= t)),
                                                                             ~closes, h["attraction"]]
    out["[mesh] object <= 5 mm inside the hand's solid first"] = [h["mesh_inside_solid"] > 5.0]
    out["[mesh] highest QM"] = [-np.nan_to_num(s["mesh_qm"], nan=-1.0)]
    out["[mesh] penetration <= 5 mm first"] = [s["mesh_penetration"] > 5.0]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="toolkit/models/weights/grasp.safetensors")
    ap.add_argument("--data", required=True, help="the cloud bundle (or folder) the sets were written from")
    ap.add_argument("--grasps", required=True, type=Path, help="the evaluation's --grasps-out folder")
    ap.add_argument("--sim", required=True, type=Path, help="touchgrasp evaluate's output folder for it (all grasps)")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--jitter", type=float, default=None, help="the evaluation's --jitter (mm; default: the config's)")
    ap.add_argument("--clear", type=float, default=None, help="the evaluation's --clear (mm; default: none)")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    items = hypotheses(a.weights, a.data, a.jitter, a.clear)
    sim = simulated(items, a.grasps, a.sim)
    names = sorted(items)
    K = len(items[names[0]]["q"])
    every = np.concatenate([sim[n]["success"] for n in names])
    print(f"{a.weights} on {a.data}: {len(names)} items x K = {K}; {100 * every.mean():.1f} % of hypotheses "
          f"succeed in SAPIEN; some hypothesis succeeds for {100 * np.mean([sim[n]['success'].any() for n in names]):.1f} "
          "% of items (the ceiling of any pick)")
    print("| pick (first hypothesis per item) | SAPIEN success | held, all six | placed > 5 mm | QM>0 (mesh) |")
    print("|---|---:|---:|---:|---:|")
    table: dict[str, list] = {}
    for n in names:
        for rule, keys in rules(items[n], sim[n]).items():
            j = int(np.lexsort([np.asarray(k, dtype=float) for k in keys][::-1])[0]) if keys else 0
            s = sim[n]
            table.setdefault(rule, []).append((s["success"][j], s["held"][j], s["sim_penetration"][j] > 5.0,
                                               s["mesh_qm"][j] > 0))
    for rule, rows in table.items():
        r = 100 * np.mean(np.asarray(rows, dtype=float), 0)
        print(f"| {rule} | {r[0]:.1f} % | {r[1]:.1f} % | {r[2]:.1f} % | {r[3]:.1f} % |")
    from scipy.stats import spearmanr

    sim_pen = np.concatenate([sim[n]["sim_penetration"] for n in names])
    ok = np.isfinite(sim_pen)
    for label, v in (("cloud", np.concatenate([items[n]["penetration"] for n in names])),
                     ("cloud inside the hand", np.concatenate([items[n]["inside_hand"] for n in names])),
                     ("cloud inside the hand's solid", np.concatenate([items[n]["inside_solid"] for n in names])),
                     ("mesh inside the hand's solid", np.concatenate([items[n]["mesh_inside_solid"] for n in names])),
                     ("mesh (analytic)", np.concatenate([sim[n]["mesh_penetration"] for n in names]))):
        print(f"Spearman rank correlation of the {label} depth with the simulated one: "
              f"{spearmanr(v[ok], sim_pen[ok])[0]:.2f} ({int(ok.sum())} grasps)")


if __name__ == "__main__":
    main()
