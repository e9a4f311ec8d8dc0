"""Cost of clearing the network's grasps (touchgrasp.models.clearance) and of the learned pick
(touchgrasp.models.ranker) against predicting them.

For one bundled object and task this times, on one device: the shipped network's forward pass
on B inputs (the baseline, measured in the same process; K hypotheses each), and
``clear_network_grasps`` on its B x K grasps with the input clouds (2,048 points each), as
``predict_grasps`` and ``evaluate_grasp(clear_mm=)`` call it, then the learned pick's values and
utility of the cleared grasps (``--rank-by learned``, ``--pick learned``). It also prints how many
grasps moved and their depths before and after, on the cloud.

    python bench/clearance.py --batches 1,2,16 --object stapler_000 --task staple
"""
from __future__ import annotations

import argparse
import platform
import time

import torch


def timed(fn, device: str, repeat: int = 3) -> float:
    """Best seconds per call of ``fn`` over ``repeat`` calls (after one warm-up call)."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        if device == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if device == "cuda":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--batches", default="1,2,16", help="comma-separated numbers of inputs (x K grasps each)")
    ap.add_argument("--object", default="stapler_000", help="a bundled object")
    ap.add_argument("--task", default=None)
    ap.add_argument("--margin", type=float, default=1.0, help="mm")
    a = ap.parse_args()

    from touchgrasp.annotations import objects_dir
    from touchgrasp.dataset import load
    from touchgrasp.hand import HandModel
    from touchgrasp.hand.solid import HandSolid
    from touchgrasp.models import weights
    from touchgrasp.models.clearance import clear_network_grasps
    from touchgrasp.models.data import CloudDataset, collate
    from touchgrasp.models.losses import to_mesh_frame
    from touchgrasp.models.train import model_from_checkpoint

    dev = a.device
    card = torch.cuda.get_device_name() if dev == "cuda" else f"{platform.machine()} CPU, {torch.get_num_threads()} threads"
    ann = load(next(objects_dir().glob(f"{a.object}.usd*")))
    task = a.task or ann.task_names[0]
    model, ck = model_from_checkpoint(weights.shipped("grasp"))
    model.to(dev).eval()
    d = ck["config"]["data"]
    ds = CloudDataset([ann], num_points=d["num_points"], observation="full", rotate_z=True, jitter=0.0, seed=0,
                      area_vocab=ck["meta"]["area_vocab"])
    hand = HandModel.shadow(device=dev)
    solid = HandSolid(hand)
    print(f"# {a.object} / {task}, {card}, K = {model.K}, margin {a.margin} mm")
    from touchgrasp.models.pick import score_values
    from touchgrasp.models.ranker import batch_features, load_pick

    learned = load_pick()
    print("| inputs | grasps | network forward (s) | clearing (s) | clearing / forward | learned pick (s) | "
          "learned pick / forward | moved | deepest before (mm) | deepest after (mm) |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for B in [int(x) for x in a.batches.split(",")]:
        items = []
        for p in range(B):
            ds.set_epoch(p)
            items.append(ds[0])
        b = {k: v.to(dev) for k, v in collate(items).items()}

        def forward():
            with torch.no_grad():
                return model(b["points"], b["normals"], b["touch"])

        out = forward()
        R, T = to_mesh_frame(out["R"].float(), out["T"].float(), b["rotation_z"], b["centre"])
        q = out["q"].float()
        K = q.shape[1]
        result = {}

        def clear():
            result["r"] = clear_network_grasps([b], q, R, T, a.margin, hand, solid)

        t_fwd, t_clear = timed(forward, dev), timed(clear, dev)
        qc, Tc, info = result["r"]
        def pick():
            return learned.utility(batch_features(b, None, qc, R, Tc, score_values(out), hand, solid))

        t_pick = timed(pick, dev)
        moved = int((info["steps"] > 0).sum())
        print(f"| {B} | {B * K} | {t_fwd:.3f} | {t_clear:.3f} | {t_clear / t_fwd:.1f}x | {t_pick:.3f} | "
              f"{t_pick / t_fwd:.1f}x | {moved} | "
              f"{float(info['depth_before_mm'].max()):.1f} | {float(info['depth_after_mm'].max()):.1f} |")


if __name__ == "__main__":
    main()
