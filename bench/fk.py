"""Benchmark: batched hand kinematics, touchgrasp's HandModel against pytorch-kinematics.

Three rows compute the same thing: touchgrasp's FK as one Warp kernel per pass (`fk="warp"`,
the float32 default), as the torch level sweep (`fk="torch"`, the float64 default), and
pytorch-kinematics. All compute from (q [B,22], R 6D [B,6], T [B,3]): link transforms, then
16 keypoints and 1,024 surface points (the point transforms are touchgrasp's in both rows, so
the comparison isolates the FK itself). Forward, and forward + backward to q, R, T.

    python bench/fk.py --device cpu  --batch-sizes 1,1024
    python bench/fk.py --device cuda                      # B = 1, 1024, 65536

Prints one table: median milliseconds per call (the rows run in turn, so load
changes hit both alike), and pytorch-kinematics over each of touchgrasp's.
"""
from __future__ import annotations

import argparse
import platform
import statistics
import time

import torch

from touchgrasp.hand import HandModel, shadow_urdf_path
from touchgrasp.hand.rotations import rotation_6d_to_matrix


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_all(fns, device, min_time=0.5, min_reps=5, warmup=3):
    """Median ms of each function, run in turn so that load changes hit all alike."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    _sync(device)
    times = [[] for _ in fns]
    start = time.perf_counter()
    while len(times[0]) < min_reps or time.perf_counter() - start < len(fns) * min_time:
        for fn, ts in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            _sync(device)
            ts.append(time.perf_counter() - t0)
        if len(times[0]) >= 200:
            break
    return [1e3 * statistics.median(ts) for ts in times]


class PKHand:
    """The same outputs with the link transforms from pytorch-kinematics."""

    def __init__(self, model: HandModel, device, dtype):
        import pytorch_kinematics as pk

        self.model = model
        self.chain = pk.build_chain_from_urdf(shadow_urdf_path().read_text()).to(device=device, dtype=dtype)
        names = self.chain.get_joint_parameter_names()
        self.cols = torch.as_tensor([model.joint_names.index(n) for n in names], device=device)
        idx = self.chain.get_frame_indices(*model.link_names)
        self.frames = torch.as_tensor(idx, device=device)

    def forward(self, q, R6, T):
        Tl = self.chain.forward_kinematics_tensor(q[:, self.cols])  # [F, B, 4, 4], palm frame
        Tl = Tl[self.frames].transpose(0, 1)  # [B, L, 4, 4]
        R = rotation_6d_to_matrix(R6)
        rot = torch.matmul(R[:, None], Tl[..., :3, :3])
        pos = torch.matmul(R[:, None], Tl[..., :3, 3:])[..., 0] + T[:, None]
        return rot, pos


def run(device: str, batch_sizes, dtype, repeats_time):
    dev = torch.device(device)
    model = HandModel.shadow(device=dev, dtype=dtype, num_surface_points=1024, fk="torch")
    warp_model = HandModel.shadow(device=dev, dtype=dtype, num_surface_points=1024, fk="warp")
    try:
        pkh = PKHand(model, dev, dtype)
    except ImportError:
        pkh = None  # pytorch-kinematics not installed (e.g. a bare GPU node): its column is blank
        print("  pytorch-kinematics is not installed: warp and torch FK only", flush=True)
    rows = []
    for B in batch_sizes:
        g = torch.Generator().manual_seed(B)
        q = model.random_q(B, seed=1)
        R6 = torch.randn(B, 6, generator=g, dtype=dtype).to(dev)
        T = (0.1 * torch.randn(B, 3, generator=g, dtype=dtype)).to(dev)

        def ours(points, backward, model=model):
            def f():
                qq, rr, tt = (x.detach().requires_grad_(backward) for x in (q, R6, T))
                st = model.forward(qq, rr, tt)
                out = (st.keypoints.sum() + st.surface_points.sum()) if points else st.link_rot.sum() + st.link_pos.sum()
                if backward:
                    out.backward()

            return f

        def theirs(points, backward):
            def f():
                qq, rr, tt = (x.detach().requires_grad_(backward) for x in (q, R6, T))
                rot, pos = pkh.forward(qq, rr, tt)
                if points:
                    out = model._keypoints.points(rot, pos).sum() + model._surface.points(rot, pos).sum()
                else:
                    out = rot.sum() + pos.sum()
                if backward:
                    out.backward()

            return f

        if dev.type == "cuda":
            torch.cuda.reset_peak_memory_stats(dev)
        with torch.no_grad():  # all sides must agree before their times mean anything
            ref = model.forward(q, R6, T).surface_points
            gap = float("nan")
            if pkh is not None:
                rot, pos = pkh.forward(q, R6, T)
                gap = (ref - model._surface.points(rot, pos)).abs().max().item()
            gap_w = (ref - warp_model.forward(q, R6, T).surface_points).abs().max().item()
        print(f"  B={B:6d} max |touchgrasp - pytorch-kinematics| over surface points: {gap:.2e} m, "
              f"|warp FK - torch FK| {gap_w:.2e} m", flush=True)
        for points in (False, True):
            for backward in (False, True):
                fns = [ours(points, backward, warp_model), ours(points, backward)]
                if pkh is not None:
                    fns.append(theirs(points, backward))
                w, a, b = (time_all(fns, dev, repeats_time) + [float("nan")])[:3]
                rows.append((B, "FK+16 kp+1024 surf" if points else "FK (link poses)",
                             "fwd+bwd" if backward else "fwd", w, a, b))  # fmt: skip
                print(f"  B={B:6d} {rows[-1][1]:20s} {rows[-1][2]:8s} warp {w:9.3f} ms  torch {a:9.3f} ms  "
                      f"pk {b:9.3f} ms", flush=True)
        if dev.type == "cuda":
            print(f"  B={B:6d} peak GPU memory {torch.cuda.max_memory_allocated(dev) / 2**30:.2f} GiB", flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    ap.add_argument("--batch-sizes", default="1,1024,65536")
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--min-time", type=float, default=0.5, help="seconds of repeats per cell")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    sizes = [int(s) for s in args.batch_sizes.split(",")]
    dtype = getattr(torch, args.dtype)
    dev = torch.device(args.device)
    if dev.type == "cuda":
        machine = torch.cuda.get_device_name(dev)
    else:
        machine = f"{platform.machine()} CPU, {torch.get_num_threads()} threads"
    print(f"bench/fk.py  device={args.device} ({machine})  dtype={args.dtype}  torch {torch.__version__}")
    rows = run(args.device, sizes, dtype, args.min_time)
    print()
    print("| B | outputs | pass | warp FK (ms) | torch FK (ms) | pytorch-kinematics (ms) | pk / warp | pk / torch |")
    print("|---:|---|---|---:|---:|---:|---:|---:|")
    for B, what, mode, w, a, b in rows:
        print(f"| {B:,} | {what} | {mode} | {w:.3f} | {a:.3f} | {b:.3f} | {b / w:.2f}x | {b / a:.2f}x |")


if __name__ == "__main__":
    main()
