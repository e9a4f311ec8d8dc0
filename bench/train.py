"""Benchmark of the grasp network: training samples/s and inference grasps/s.

    python bench/train.py --device cpu  --batches 1,4,16,64 --train-steps 3
    python bench/train.py --device cuda --batches 1,4,16,64,256,1024,4096

Training: full optimisation steps (network, hand FK, Warp losses, AdamW) of a config's stage 2
without its bank regression (so no grasp bank is needed) on the first ``--objects`` training
objects; the PointNet++ ablation is the baseline of the ratio column. Inference: network
forward passes for B objects (chunks of ``--chunk``), grasps/s = B x K / time; B = 1 is the
baseline of the ratio column. Peak GPU memory is reported on CUDA.
"""
from __future__ import annotations

import argparse
import platform
import time

import torch


def _sync(dev):
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def train_rate(cfg, ds, dev, steps: int, batch_size: int) -> tuple[float, float]:
    from touchgrasp.models.data import collate
    from touchgrasp.models.train import build_model, make_objective, model_meta, step_loss, to_device

    torch.manual_seed(0)
    model = build_model(cfg, model_meta(cfg, ds)).to(dev)
    obj = make_objective(cfg, ds, dev)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    batches = [to_device(collate([ds[(s * batch_size + i) % len(ds)] for i in range(batch_size)]), dev) for s in range(steps + 2)]
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    t0 = 0.0
    for s, b in enumerate(batches):
        if s == 2:  # two warm-up steps (kernel compilation, allocator)
            _sync(dev)
            t0 = time.perf_counter()
        loss, _ = step_loss(model, b, obj, cfg, dev)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
    _sync(dev)
    rate = steps * batch_size / (time.perf_counter() - t0)
    peak = torch.cuda.max_memory_allocated(dev) / 2**20 if dev.type == "cuda" else 0.0
    return rate, peak


@torch.no_grad()
def infer_rate(model, ds, dev, B: int, chunk: int, repeats: int) -> float:
    from touchgrasp.models.data import collate

    items = collate([ds[i % len(ds)] for i in range(min(B, chunk))])
    items = {k: v.to(dev) for k, v in items.items()}
    amp = dev.type == "cuda"

    def run():
        done = 0
        while done < B:
            n = min(chunk, B - done)
            with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=amp):
                model(items["points"][:n], items["normals"][:n], items["touch"][:n])
            done += n

    run()
    _sync(dev)
    t0 = time.perf_counter()
    for _ in range(repeats):
        run()
    _sync(dev)
    return repeats * B * model.K / (time.perf_counter() - t0)


def main() -> None:
    from touchgrasp.models.config import load_config
    from touchgrasp.models.train import build_model, make_dataset, model_meta

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--config", default="grasp")
    ap.add_argument("--objects", type=int, default=8)
    ap.add_argument("--batches", default="1,4,16,64,256,1024,4096")
    ap.add_argument("--chunk", type=int, default=256)
    ap.add_argument("--train-batch", type=int, default=0, help="default: the config's batch size")
    ap.add_argument("--train-steps", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--data", default="bundled", help="bundled, a folder of annotations, or a cloud bundle .npz")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    machine = torch.cuda.get_device_name(dev) if dev.type == "cuda" else f"{torch.get_num_threads()}-thread {platform.machine()} CPU"
    # stage-2 steps (the four losses + penetration), with no bank to load: a benchmark needs none
    no_banks = {"stage1_epochs": 0, "stage1_fraction": 0.0, "stable_grasps": "", "functional_grasps": ""}
    cfg = load_config(a.config, {"data": {"max_objects": a.objects, "source": a.data}, "train": no_banks,
                                 "loss": {"regression_stage2": 0.0}})
    ds = make_dataset(cfg, "train", 0)
    tb = a.train_batch or int(cfg["train"]["batch_size"])
    print(f"# grasp network benchmark on {machine}; config {cfg['name']}, N={cfg['data']['num_points']} points, "
          f"K={cfg['model']['hypotheses']} hypotheses, torch {torch.__version__}")
    print("\n| training | batch | samples/s | ratio vs PointNet++ | peak GPU MiB |\n|---|---|---|---|---|")
    cfg_pn = load_config("grasp_pointnet2", {"data": {"max_objects": a.objects, "num_points": cfg["data"]["num_points"], "source": a.data}})
    base, peak_b = train_rate(cfg_pn, ds, dev, a.train_steps, tb)
    rate, peak = train_rate(cfg, ds, dev, a.train_steps, tb)
    print(f"| PointNet++ (baseline) | {tb} | {base:.1f} | 1.00 | {peak_b:.0f} |")
    print(f"| {cfg['model']['backbone']} ({cfg['name']}) | {tb} | {rate:.1f} | {rate / base:.2f} | {peak:.0f} |")
    torch.manual_seed(0)
    model = build_model(cfg, model_meta(cfg, ds)).to(dev).eval()
    print("\n| inference B | grasps/s | ratio vs B=1 |\n|---|---|---|")
    b1 = None
    for B in [int(x) for x in a.batches.split(",")]:
        r = infer_rate(model, ds, dev, B, a.chunk, a.repeats)
        b1 = b1 or r
        print(f"| {B} | {r:.1f} | {r / b1:.2f} |", flush=True)
    if dev.type == "cuda":
        print(f"\npeak GPU memory (inference): {torch.cuda.max_memory_allocated(dev) / 2**20:.0f} MiB")


if __name__ == "__main__":
    main()
