"""Cost of the object-in-hand depth (touchgrasp.hand.solid.HandSolid) against the hand's FK.

For B posed hands (random joint vectors, palms around an object of N surface points) this
times, on one device: the forward kinematics alone (the baseline, measured in the same process),
HandSolid.depth, and depth + backward through the FK (what a training or optimiser step adds).
On CUDA it also checks the depths against the CPU's on the same inputs.

    python bench/hand_solid.py --device cpu --batches 64,256 --points 512
    python bench/hand_solid.py --device cuda --batches 256,4096,16384 --points 512
"""
from __future__ import annotations

import argparse
import platform
import time

import torch


def timed(fn, device: str, min_time: float = 0.3) -> float:
    """Mean seconds per call of ``fn`` over at least ``min_time`` (after one warm-up call)."""
    fn()
    if device == "cuda":
        torch.cuda.synchronize()
    n, t0 = 0, time.perf_counter()
    while True:
        fn()
        n += 1
        if device == "cuda":
            torch.cuda.synchronize()
        dt = time.perf_counter() - t0
        if dt >= min_time:
            return dt / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--batches", default="64,256", help="comma-separated numbers of hands")
    ap.add_argument("--points", type=int, default=512, help="object surface points per hand")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    from touchgrasp.hand import HandModel
    from touchgrasp.hand.solid import HandSolid

    dev = a.device
    card = torch.cuda.get_device_name() if dev == "cuda" else f"{platform.machine()} CPU, {torch.get_num_threads()} threads"
    model = HandModel.shadow(device=dev)
    solid = HandSolid(model)
    g = torch.Generator().manual_seed(a.seed)
    # an object the size of a bottle, where the palms below sit: a share of its points inside
    pts = (torch.randn(a.points, 3, generator=g) * torch.tensor([0.02, 0.02, 0.05]) + torch.tensor([0.0, -0.03, 0.1]))
    print(f"{card}; {a.points} object points per hand, {solid.num_primitives} primitives")
    print("| hands | FK ms | depth ms | depth + backward ms | depth / FK | points inside | max |CUDA - CPU| mm |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for b in [int(x) for x in a.batches.split(",")]:
        q = model.random_q(b, seed=a.seed).to(dev)
        R = torch.eye(3).expand(b, 3, 3).to(dev)
        T = (torch.randn(b, 3, generator=g) * 0.01).to(dev)
        p = pts.to(dev)
        with torch.no_grad():
            t_fk = timed(lambda: model.forward(q, R, T).link_rot, dev)
            t_depth = timed(lambda: solid.depth(model.forward(q, R, T), p), dev) - t_fk
            d = solid.depth(model.forward(q, R, T), p)
        qg = q.clone().requires_grad_(True)

        def step():
            solid.depth(model.forward(qg, R, T), p).sum().backward()

        t_step = timed(step, dev) - t_fk
        diff = float("nan")
        if dev == "cuda":
            # the torch FK on the CPU: a GPU node's slim Warp build has no CPU compiler
            cpu = HandModel.shadow(device="cpu", fk="torch")
            with torch.no_grad():
                ref = HandSolid(cpu).depth(cpu.forward(q.cpu(), R.cpu(), T.cpu()), pts)
            diff = float((d.cpu() - ref).abs().max()) * 1000.0
        print(f"| {b} | {1e3 * t_fk:.2f} | {1e3 * t_depth:.2f} | {1e3 * t_step:.2f} | {t_depth / t_fk:.1f} "
              f"| {int((d > 0).sum())} | {diff:.2g} |", flush=True)
        if dev == "cuda":
            print(f"  peak memory {torch.cuda.max_memory_allocated() / 2**30:.2f} GiB", flush=True)


if __name__ == "__main__":
    main()
