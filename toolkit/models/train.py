"""Training of the grasp and segmentation networks: the loop, checkpoints, resume and DDP.

``train(cfg, out_dir, ...)`` runs one config to the end and returns a TrainResult. What it owns:

- AdamW, linear warm-up then cosine decay per step, gradient clipping, bf16 autocast on CUDA;
- one checkpoint per epoch, written atomically (``checkpoint.pt``: model, optimiser, schedule,
  epoch, metrics history, config, model meta; loadable with ``torch.load(weights_only=True)``);
- ``resume=True`` continues from it with the same batches and losses as an uninterrupted run
  (data items are functions of (seed, epoch, index); the shuffle is seeded per epoch);
- ``metrics.csv`` (one row per epoch, rewritten from the history so it matches the checkpoint);
- DistributedDataParallel under ``torchrun`` (NCCL on CUDA, gloo on CPU; DistributedSampler;
  ``train.batch_size`` is the global batch, split over the processes);
- a pluggable objective: ``loss_fn(model, batch) -> {term: [B]} with "total"`` (the grasp
  network's default is touchgrasp.models.losses.GraspObjective, the segmentation network's
  touchgrasp.models.losses.SegObjective).

Run directly: ``torchrun --nproc_per_node=2 -m touchgrasp.models.train --config grasp --out runs/x``.
"""
from __future__ import annotations

import csv
import io
import math
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Sampler

from touchgrasp.errors import TouchgraspError
from touchgrasp.io import atomic_path, check_writable, write_text_atomic
from touchgrasp.models.config import ConfigError, model_differences

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.csv"
CHECKPOINT_VERSION = 1


class CheckpointError(TouchgraspError, ValueError):
    """A checkpoint that is missing, unreadable or does not match the config."""


@dataclass
class TrainResult:
    out_dir: Path
    checkpoint: Path
    history: list[dict] = field(default_factory=list)
    samples_per_s: float = 0.0
    peak_memory_mb: float = 0.0


# ---------------------------------------------------------------------------------------------
# distributed helpers


def dist_info() -> tuple[int, int, int]:
    """(rank, world size, local rank) from the torchrun environment (0, 1, 0 outside it)."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def pick_device(device: str = "auto", local_rank: int = 0) -> torch.device:
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda":
        if not torch.cuda.is_available():
            raise TouchgraspError("--device cuda: no CUDA device is available")
        return torch.device("cuda", local_rank)
    if device != "cpu" and not device.startswith("cuda:"):
        raise TouchgraspError(f"unknown device {device!r}; use auto, cpu or cuda")
    return torch.device(device)


class EpochSampler(Sampler):
    """Shuffled indices of one epoch for this process: seeded by (seed, epoch), split by rank.

    The same permutation is drawn in every process, cut to a multiple of the world size and
    dealt round-robin (what DistributedSampler does, without its padding).
    """

    def __init__(self, n: int, seed: int, rank: int = 0, world: int = 1, shuffle: bool = True):
        self.n, self.seed, self.rank, self.world, self.shuffle = n, seed, rank, world, shuffle
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _all(self) -> list[int]:
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
            order = torch.randperm(self.n, generator=g).tolist()
        else:
            order = list(range(self.n))
        return order[: (self.n // self.world) * self.world]

    def __iter__(self):
        return iter(self._all()[self.rank :: self.world])

    def __len__(self) -> int:
        return self.n // self.world


# ---------------------------------------------------------------------------------------------
# model building and checkpoints


def build_model(cfg: dict, meta: dict) -> nn.Module:
    """The network a config describes; ``meta`` holds what the data decides (limits, vocabulary)."""
    m = cfg["model"]  # may be a stored config from before a key existed: .get() with its default
    if m["kind"] == "grasp":
        from touchgrasp.models.grasp_net import GraspNet

        return GraspNet(
            torch.tensor(meta["q_lower"]), torch.tensor(meta["q_upper"]), backbone=m["backbone"],
            backbone_args=m["backbone_args"], hypotheses=m["hypotheses"], hidden=m["hidden"],
            use_normals=m["use_normals"], canonical_z=m.get("canonical_z", False),
            score_head=m.get("score_head", False),
        )
    from touchgrasp.models.seg_net import SegNet

    return SegNet(
        num_areas=len(meta["area_vocab"]), num_categories=meta.get("num_categories", 0),
        backbone=m["backbone"], backbone_args=m["backbone_args"], hidden=m["hidden"],
        use_normals=m["use_normals"],
    )


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT
    if path.suffix == ".safetensors":
        from touchgrasp.models import weights

        return _config_defaults(weights.load(path, map_location), path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        ck = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # unpickling refused or corrupt file
        raise CheckpointError(f"{path}: not a readable touchgrasp checkpoint ({e})") from None
    if not isinstance(ck, dict) or ck.get("version") != CHECKPOINT_VERSION or "model" not in ck:
        raise CheckpointError(f"{path}: not a touchgrasp checkpoint of version {CHECKPOINT_VERSION}")
    return _config_defaults(ck, path)


def _config_defaults(ck: dict, path) -> dict:
    """The stored config with the keys it predates at their defaults (each default keeps the
    behaviour from before its key), so that resuming and the config checks compare like with like."""
    from touchgrasp.models.config import ConfigError, with_defaults

    try:
        ck["config"] = with_defaults(ck["config"])
    except ConfigError as e:
        raise CheckpointError(f"{path}: its stored config does not load here ({e})") from None
    return ck


def model_from_checkpoint(path_or_ck, map_location="cpu") -> tuple[nn.Module, dict]:
    """(network in eval mode, checkpoint dict) from a checkpoint, a run folder or weights file."""
    ck = path_or_ck if isinstance(path_or_ck, dict) else load_checkpoint(path_or_ck, map_location)
    model = build_model(ck["config"], ck["meta"])
    model.load_state_dict(ck["model"])
    model.eval()
    return model, ck


def init_checkpoint(cfg: dict, path) -> dict:
    """The checkpoint ``train.init`` names, checked against ``cfg``: the same ``model`` section
    (keys a stored config predates take their defaults, by ``load_checkpoint``), so that its
    weights are the network this config describes, not just tensors of the same shapes."""
    ck = load_checkpoint(path)
    theirs = ck["config"]["model"]
    ours = cfg["model"]
    diff = model_differences(ck["config"], cfg)
    if diff:
        raise ConfigError(
            f"{path}: train.init holds another network than this config's model ("
            + "; ".join(f"model.{k}: {theirs.get(k)!r} there, {ours.get(k)!r} here" for k in diff) + ")"
        )
    return ck


def _save_checkpoint(path: Path, state: dict) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    with atomic_path(path, overwrite=True) as tmp:
        tmp.write_bytes(buf.getvalue())


def _write_csv(path: Path, history: list[dict]) -> None:
    if not history:
        return
    keys: list[str] = []
    for row in history:
        keys.extend(k for k in row if k not in keys)
    s = io.StringIO()
    w = csv.DictWriter(s, fieldnames=keys)
    w.writeheader()
    for row in history:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    write_text_atomic(path, s.getvalue(), overwrite=True)


def lr_factor(step: int, total: int, warmup: int) -> float:
    """Linear warm-up to 1 over ``warmup`` steps, then cosine decay to 0 at ``total``."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    t = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, t)))


# ---------------------------------------------------------------------------------------------
# data and objective


def model_meta(cfg: dict, dataset) -> dict:
    meta = {"kind": cfg["model"]["kind"], "area_vocab": list(dataset.area_vocab)}
    if cfg["model"]["kind"] == "grasp":
        from touchgrasp.models.losses import finger_limits

        lo, hi = finger_limits()
        meta["q_lower"], meta["q_upper"] = lo.tolist(), hi.tolist()
    else:
        from touchgrasp.dataset.categories import CATEGORIES

        meta["num_categories"] = len(CATEGORIES) if cfg["model"]["category_input"] else 0
    return meta


def make_dataset(cfg: dict, split: str, seed: int, annotations=None, area_vocab=None, views=None):
    from touchgrasp.models.data import CloudDataset, load_bundle, load_objects

    d = cfg["data"]
    if annotations is None and str(d["source"]).endswith(".npz"):
        annotations, views = load_bundle(d["source"], split, d["max_objects"])
    elif annotations is None:
        annotations = load_objects(d["source"], split, d["max_objects"])
    elif d["max_objects"]:
        annotations = annotations[: d["max_objects"]]
    return CloudDataset(
        annotations, num_points=d["num_points"], observation=d["observation"],
        partial_views=d["partial_views"], rotate_z=d["rotate_z"], jitter=d["jitter"], seed=seed,
        samples_per_epoch=d["samples_per_epoch"], area_vocab=area_vocab, views=views,
    )


def make_objective(cfg: dict, dataset, device):
    from touchgrasp.models.losses import GraspObjective, SegObjective

    if cfg["model"]["kind"] == "grasp":
        stable = cfg["train"]["stable_grasps"] or None
        functional = cfg["train"].get("functional_grasps") or None  # absent in configs of older runs
        if stage1_epochs(cfg["train"], 1) > 0 and not (stable or functional):
            raise ConfigError("train.stage1_epochs (or stage1_fraction) > 0 needs train.stable_grasps (a folder of <object>.npz stable "
                              "grasp sets) or train.functional_grasps")
        if float(cfg["loss"].get("regression_stage2", 0.0)) > 0 and not (stable or functional):
            raise ConfigError("loss.regression_stage2 > 0 needs train.functional_grasps or train.stable_grasps (the banks "
                              "it anchors to)")
        for key, folder, mode in (("stable_grasps", stable, ""), ("functional_grasps", functional, " --mode functional")):
            if folder and not Path(folder).is_dir():
                raise ConfigError(f"train.{key}: {folder}: no such folder (build the bank with "
                                  f"`python -m touchgrasp.models.stable_bank {folder}{mode}`, or set train.stage1_epochs: 0)")
        return GraspObjective(dataset, cfg["loss"], device, stable_grasps=stable, functional_grasps=functional)
    return SegObjective(cfg["loss"])


REPLAN_WINDOW = 3  # epochs whose mean wall time plans the rest of a time-budgeted run


def stage1_epochs(tcfg: dict, planned_epochs: int) -> int:
    """Epochs of stage 1: ``stage1_fraction`` of the planned epochs when it is set (so a time
    budget that re-plans the run keeps the same split), else ``stage1_epochs``."""
    frac = float(tcfg.get("stage1_fraction", 0.0))
    if not 0.0 <= frac <= 1.0:
        raise ConfigError(f"train.stage1_fraction {frac}: expected a share in [0, 1]")
    if frac > 0:
        return max(1, round(frac * planned_epochs))
    return int(tcfg["stage1_epochs"])


def reduce_hypotheses(terms: dict[str, torch.Tensor], best_weight: float) -> dict[str, torch.Tensor]:
    """[B,K] terms -> [B]: weight ``best_weight`` on the hypothesis with the lowest total, the rest
    shared by the others (all K stay plausible, the best one is free to specialise)."""
    total = terms["total"]
    if total.dim() == 1 or total.shape[1] == 1:
        return {k: v.reshape(v.shape[0], -1)[:, 0] for k, v in terms.items()}
    K = total.shape[1]
    best = total.detach().argmin(1)
    w = torch.full_like(total, (1.0 - best_weight) / (K - 1))
    w.scatter_(1, best[:, None], best_weight)
    return {k: (v * w).sum(1) for k, v in terms.items()}


def step_loss(model, batch: dict, objective, cfg: dict, device) -> tuple[torch.Tensor, dict[str, float]]:
    """The scalar loss of one batch and its detached terms (batch means)."""
    amp = bool(cfg["train"]["amp"]) and device.type == "cuda"
    with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
        out = objective.predict(model, batch)
    with torch.autocast(device_type=device.type, enabled=False):
        terms = objective(out, batch)
        if cfg["model"]["kind"] == "grasp":
            terms = reduce_hypotheses(terms, float(cfg["train"]["best_of_k_weight"]))
        means = {k: v.float().mean() for k, v in terms.items()}
    return means["total"], {k: float(v.detach()) for k, v in means.items()}


def to_device(batch: dict, device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


# ---------------------------------------------------------------------------------------------
# the loop


def train(
    cfg: dict,
    out_dir: str | os.PathLike,
    *,
    seed: int | None = None,
    device: str = "auto",
    resume: bool = False,
    force: bool = False,
    annotations=None,
    quiet: bool = False,
    max_epochs: int | None = None,
    rerun: str | None = None,
) -> TrainResult:
    """Train ``cfg`` into ``out_dir``. ``max_epochs`` stops early (as an interruption would)."""
    from tqdm import tqdm

    from touchgrasp.models.data import collate

    if float(cfg["train"]["time_budget_min"]) < 0:
        raise ConfigError(f"train.time_budget_min {cfg['train']['time_budget_min']}: minutes must be >= 0")
    out = Path(out_dir)
    ck_path = out / CHECKPOINT
    if ck_path.exists() and not resume and not force:
        raise TouchgraspError(f"{ck_path}: a run exists here; pass --resume to continue it or --force to restart")
    if resume and not ck_path.exists():
        raise CheckpointError(f"{ck_path}: nothing to resume")
    if rerun:
        # rerun's recording sink truncates its file: an existing recording needs --force
        check_writable(rerun, overwrite=force)
    rank, world, local_rank = dist_info()
    dev = pick_device(device, local_rank)
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if dev.type == "cuda" else "gloo"
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        torch.distributed.init_process_group(backend)
    seed = int(cfg["train"].get("seed", 0) if seed is None else seed)
    tcfg = cfg["train"]

    start_epoch, history, ck = 0, [], None
    planned = int(tcfg["epochs"])
    if resume:
        ck = load_checkpoint(ck_path)
        if ck["config"] != cfg:
            raise CheckpointError(f"{ck_path}: the run was made with another config; resume with the same config")
        seed = int(ck["seed"])
        start_epoch, history = int(ck["epoch"]) + 1, list(ck["history"])
        planned = int(ck.get("planned_epochs", planned))

    init = None
    if ck is None and str(tcfg.get("init", "")):
        init = init_checkpoint(cfg, tcfg["init"])
    torch.manual_seed(seed)
    np.random.seed(seed % (2**32))
    # a resumed or fine-tuned run keeps the meta (area vocabulary, limits) its network was built on
    base = ck or init
    dataset = make_dataset(cfg, "train", seed, annotations, area_vocab=base["meta"]["area_vocab"] if base else None)
    meta = dict(base["meta"]) if base else model_meta(cfg, dataset)
    meta["data_version"] = data_version(cfg)
    model = build_model(cfg, meta).to(dev)
    if init is not None:
        model.load_state_dict(init["model"])
        meta["init"] = str(tcfg["init"])
    objective = make_objective(cfg, dataset, dev)
    if rank == 0 and not quiet:
        n, per = len(dataset.items), len(dataset)
        rate = f"every {n / per:.3g} epochs" if per < n else f"{per / n:.3g} times an epoch"
        print(f"data: {n} (object, task) items, {per} samples an epoch: each item drawn {rate}", flush=True)
    bank = getattr(objective, "bank", None)
    if bank is not None and rank == 0 and not quiet:
        # the stage-1 targets per item: worth seeing before minutes of training on them
        print("stage-1 targets: " + ", ".join(f"{n} {k}" for k, n in bank.sources.items()) + " items", flush=True)
    epochs = planned
    per_rank = max(1, int(tcfg["batch_size"]) // world)
    sampler = EpochSampler(len(dataset), seed, rank, world)
    loader = DataLoader(
        dataset, batch_size=per_rank, sampler=sampler, collate_fn=collate, drop_last=True,
        num_workers=int(cfg["data"]["workers"]), persistent_workers=False,
    )
    steps_per_epoch = max(1, len(loader))
    if len(loader) == 0:
        raise ConfigError(f"train.batch_size {tcfg['batch_size']} is larger than the {len(dataset)} training items")
    opt = torch.optim.AdamW(model.parameters(), lr=float(tcfg["lr"]), weight_decay=float(tcfg["weight_decay"]))
    plan = {"total": epochs * steps_per_epoch, "warm": int(tcfg["warmup_epochs"]) * steps_per_epoch}
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, plan["total"], plan["warm"]))
    if ck is not None:
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
    net = model
    if world > 1:
        net = nn.parallel.DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda" else None)
    logger = _RerunLog(rerun) if (rerun and rank == 0) else None

    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    sps = 0.0
    budget_s = float(tcfg["time_budget_min"]) * 60.0
    # a time-budgeted run re-plans its epochs after every epoch (a shared machine's speed drifts);
    # its stage-1 share is fixed by the first plan, so that a later re-plan never reopens stage 1
    s1_fixed = int(ck["stage1_epochs"]) if ck is not None and ck.get("stage1_epochs") is not None else None
    # a resumed run's earlier wall time: the last row's elapsed_s (checkpoint writes and epoch
    # bookkeeping included); rows of runs that predate it hold only each epoch's steps (epoch_s)
    spent_before = (float(history[-1]["elapsed_s"]) if history and "elapsed_s" in history[-1]
                    else sum(float(r.get("epoch_s", 0.0)) for r in history))
    t_run = time.perf_counter()
    marks = [t_run]  # when each epoch of this process was done with
    epoch = start_epoch
    while epoch < (epochs if max_epochs is None else min(epochs, start_epoch + int(max_epochs))):
        sampler.set_epoch(epoch)
        dataset.set_epoch(epoch)
        # stage 1: pre-training on the grasp banks (regression + losses), then stage 2: losses only
        objective.stage = 1 if epoch < (s1_fixed if s1_fixed is not None else stage1_epochs(tcfg, epochs)) else 2
        model.train()
        sums: dict[str, float] = {}
        t0, n_seen = time.perf_counter(), 0
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{epochs}", disable=quiet or rank != 0, leave=False)
        t_warm = None
        for si, batch in enumerate(bar):
            if si == 2:
                if dev.type == "cuda":
                    torch.cuda.synchronize(dev)
                t_warm = time.perf_counter()
            batch = to_device(batch, dev)
            loss, terms = step_loss(net, batch, objective, cfg, dev)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if float(tcfg["grad_clip"]) > 0:
                nn.utils.clip_grad_norm_(model.parameters(), float(tcfg["grad_clip"]))
            opt.step()
            sched.step()
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            n_seen += batch["points"].shape[0] * world
            bar.set_postfix({k: f"{v:.3g}" for k, v in terms.items()})
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)
        dt = time.perf_counter() - t0
        sps = n_seen / max(dt, 1e-9)
        if budget_s > 0:
            marks.append(time.perf_counter())
            if len(marks) == 2:  # epoch 1 of this process: its steady-state steps (no kernel compilation)
                per_epoch = (marks[1] - t_warm) / max(1, steps_per_epoch - 2) * steps_per_epoch if t_warm else dt
            else:  # the recent epochs' wall time, checkpoint writes included
                w = min(REPLAN_WINDOW, len(marks) - 2)
                per_epoch = (marks[-1] - marks[-1 - w]) / w
            spent = spent_before + marks[-1] - t_run
            epochs = replan_epochs(epoch + 1, int(tcfg["epochs"]), budget_s - spent, per_epoch, world, dev)
            plan["total"] = epochs * steps_per_epoch
            if s1_fixed is None:
                s1_fixed = stage1_epochs(tcfg, epochs)
        row = {"epoch": epoch + 1, "stage": objective.stage, "lr": float(sched.get_last_lr()[0])}
        row.update({f"loss/{k}": v / steps_per_epoch for k, v in sums.items()})
        if world > 1:
            row = _all_reduce_mean(row, dev)
        row["samples_per_s"] = sps
        row["epoch_s"] = dt
        row["elapsed_s"] = spent_before + time.perf_counter() - t_run  # of the run, over its resumes
        if dev.type == "cuda":
            row["peak_memory_mb"] = torch.cuda.max_memory_allocated(dev) / 2**20
        history.append(row)
        if rank == 0:
            state = {
                "version": CHECKPOINT_VERSION, "config": cfg, "meta": meta, "seed": seed, "epoch": epoch,
                "model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                "history": history, "world_size": world, "planned_epochs": epochs, "stage1_epochs": s1_fixed,
            }
            _save_checkpoint(ck_path, state)
            _write_csv(out / METRICS, history)
            if logger:
                logger.log(row)
            if not quiet:
                terms = "  ".join(f"{k[5:]}={v:.4g}" for k, v in row.items() if k.startswith("loss/"))
                print(f"epoch {epoch + 1}/{epochs}  {terms}  {sps:.1f} samples/s", flush=True)
        epoch += 1
    peak = torch.cuda.max_memory_allocated(dev) / 2**20 if dev.type == "cuda" else 0.0
    if world > 1:
        torch.distributed.barrier()
    return TrainResult(out, ck_path, history, sps, peak)


def replan_epochs(done: int, cap: int, remaining_s: float, per_epoch_s: float, world: int = 1, dev=None) -> int:
    """Epochs of a time-budgeted run after ``done`` of them: as many more as ``remaining_s`` holds
    at ``per_epoch_s`` each, at most ``cap`` (the config's epochs) and never fewer than ``done``
    (the run then stops). Every process must agree: rank 0 decides."""
    more = int(max(0.0, remaining_s) / max(per_epoch_s, 1e-9))
    n = max(done, min(cap, done + more))
    if world > 1:
        t = torch.tensor([n], device=dev)
        torch.distributed.broadcast(t, 0)
        n = int(t.item())
    return n


def data_version(cfg: dict) -> str:
    """The dataset the run read: the bundled annotations' version, or the folder given."""
    src = cfg["data"]["source"]
    if str(src).endswith(".npz"):
        return f"bundle:{Path(src).name}"
    if src != "bundled":
        return f"folder:{Path(src).name}"
    try:
        import json

        from touchgrasp import annotations as pkg

        man = json.loads((Path(pkg.__file__).resolve().parent / "manifest.json").read_text())
        return f"bundled/manifest-{man.get('version', '?')}/generator-{man.get('generator_version', '?')}"
    except (ImportError, OSError, ValueError):
        return "bundled"


def _all_reduce_mean(row: dict, dev) -> dict:
    keys = [k for k in row if k.startswith("loss/")]
    t = torch.tensor([row[k] for k in keys], dtype=torch.float64, device=dev)
    torch.distributed.all_reduce(t)
    t /= torch.distributed.get_world_size()
    out = dict(row)
    out.update({k: float(v) for k, v in zip(keys, t.tolist())})
    return out


class _RerunLog:
    """Per-epoch curves into a rerun recording (.rrd), for the review viewer."""

    def __init__(self, path: str):
        import rerun as rr

        self.rr = rr
        rr.init("touchgrasp_train", spawn=False)
        rr.save(path)

    def log(self, row: dict) -> None:
        self.rr.set_time("epoch", sequence=int(row["epoch"]))
        for k, v in row.items():
            if k != "epoch" and isinstance(v, (int, float)):
                self.rr.log(f"train/{k}", self.rr.Scalars(float(v)))


def config_overrides(*, epochs=None, time_budget=None, data=None, init=None, functional_grasps=None,
                     sets=()) -> dict:
    """The config overrides of the training flags (None: not given), shared by
    every entry point that trains: this module's CLI, ``touchgrasp train`` and the distillation
    rounds. ``sets``: ``--set SECTION.KEY=VALUE`` items (the value read as YAML), applied after
    the named flags."""
    import yaml

    from touchgrasp.models.config import ConfigError

    over: dict = {}
    train_over = {}
    if epochs is not None:
        train_over["epochs"] = int(epochs)
    if time_budget is not None:
        train_over["time_budget_min"] = float(time_budget)
    if init is not None:
        train_over["init"] = str(init)
    if functional_grasps is not None:
        train_over["functional_grasps"] = str(functional_grasps)
    if train_over:
        over["train"] = train_over
    if data is not None:
        over["data"] = {"source": str(data)}
    for item in sets:
        key, eq, text = str(item).partition("=")
        path = key.strip().split(".")
        if not eq or len(path) < 2 or not all(path):
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. loss.score_target=attraction")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise ConfigError(f"--set {item!r}: the value is not valid YAML ({e})") from None
        if isinstance(value, str) and re.fullmatch(r"[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+", value.strip()):
            value = float(value)  # YAML 1.1 reads 3e-4 (no dot) as text; on a command line it is a number
        node = over
        for p in path[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {item!r}: {p!r} is set to a value above")
        node[path[-1]] = value
    return over


def main(argv: list[str] | None = None) -> None:
    """Entry point for ``python -m`` / ``torchrun -m touchgrasp.models.train``."""
    import argparse

    from touchgrasp.models.config import load_config

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--time-budget", type=float, default=None, help="override train.time_budget_min (minutes)")
    ap.add_argument("--init", default=None, help="override train.init: start from this network (fine-tuning)")
    ap.add_argument("--functional-grasps", default=None, metavar="FOLDER",
                    help="override train.functional_grasps: the bank of stage 2's regression (a distillation round)")
    ap.add_argument("--rerun", default=None)
    ap.add_argument("--data", default=None, help="folder of annotations or a cloud bundle .npz")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override one config key (value as YAML), e.g. loss.score_target=attraction; repeatable")
    a = ap.parse_args(argv)
    try:
        over = config_overrides(epochs=a.epochs, time_budget=a.time_budget, data=a.data, init=a.init,
                                functional_grasps=a.functional_grasps, sets=a.sets)
        cfg = load_config(a.config, over or None)
        r = train(cfg, a.out, seed=a.seed, device=a.device, resume=a.resume, force=a.force, quiet=a.quiet, rerun=a.rerun)
    except TouchgraspError as e:
        raise SystemExit(f"error: {e}") from None
    rank = dist_info()[0]
    if rank == 0:
        print(f"checkpoint: {r.checkpoint}  samples/s (all processes): {r.samples_per_s:.1f}  peak GPU memory: {r.peak_memory_mb:.0f} MiB")
    if torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


if __name__ == "__main__":
    main()
