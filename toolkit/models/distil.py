"""Distilling the optimiser into the grasp network, round after round.

Round k (1 … ``rounds``) takes the weights of round k-1 (round 0: ``start``), builds their
``--mode network`` bank in ``OUT/bank<k>`` (their own hypotheses after ``steps`` optimiser steps,
kept where QM > 0, penetration ≤ ``max_penetration_mm`` and code satisfaction ≥ 0.9), then
fine-tunes them towards it into ``OUT/round<k>``: the config's ``train.init`` and
``train.functional_grasps`` are replaced by these two, so the config needs
``loss.regression_stage2`` > 0 (as ``grasp_cpu_distil3``). The targets lie near the network's
own modes, which is why each round rebuilds them (docs/models.md, "Distillation rounds").

    python -m touchgrasp.models.distil runs/rounds --config grasp_cpu_distil3 --start runs/distil4_run \\
        --rounds 3 --data runs/clouds.npz --time-budget 20 --bank-workers 2 --max-penetration-mm 1.0

Stopped anywhere, the same command goes on where it was: a bank skips its finished files, a
round whose checkpoint reached its planned last epoch is kept, an interrupted one is resumed.
Asking for more rounds later adds them after the last one; other flags over the same folder are
refused (a finished round made with another config is not chained onto).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from touchgrasp.errors import TouchgraspError


def round_dirs(out, k: int) -> tuple[Path, Path]:
    """(bank folder, run folder) of round ``k``."""
    return Path(out) / f"bank{k}", Path(out) / f"round{k}"


def round_finished(run: Path, cfg: dict | None = None) -> bool:
    """Whether the run in ``run`` trained every epoch it planned (its last checkpoint says so).
    With ``cfg``, a run made with another config is an error: keeping it would chain the next
    rounds onto weights this command did not ask for."""
    from touchgrasp.models.train import CHECKPOINT, load_checkpoint

    if not (run / CHECKPOINT).is_file():
        return False
    ck = load_checkpoint(run)
    if cfg is not None and ck["config"] != cfg:
        raise TouchgraspError(f"{run}: made with another config than this command's "
                              f"({'; '.join(_differing_keys(ck['config'], cfg))}); give the same "
                              "flags, or another output folder")
    return int(ck["epoch"]) + 1 >= int(ck.get("planned_epochs", ck["config"]["train"]["epochs"]))


def _differing_keys(a: dict, b: dict, prefix: str = "") -> list[str]:
    """``key: value there, value here`` for each dotted key whose values differ between two nested
    configs (the stored one first)."""
    keys = []
    for k in sorted(set(a) | set(b)):
        x, y = a.get(k), b.get(k)
        if isinstance(x, dict) and isinstance(y, dict):
            keys += _differing_keys(x, y, f"{prefix}{k}.")
        elif x != y:
            keys.append(f"{prefix}{k}: {x!r} there, {y!r} here")
    return keys


def distil(out, config: str, start: str, rounds: int, *, data: str, minutes: float | None = None,
           num: int = 8, steps: int = 100, max_penetration_mm: float = 2.0, seed: int = 0,
           device: str = "auto", bank_workers: int = 1, quiet: bool = True, sets=()) -> list[Path]:
    """Run rounds 1 … ``rounds`` into ``out``; the run folder of each round. ``data`` (a cloud
    bundle .npz or a folder of annotations with split.json) is both the training data and, by
    its train split, the banks' tasks. ``sets``: ``SECTION.KEY=VALUE`` config overrides of every
    round (as ``touchgrasp train --set``)."""
    from touchgrasp.io import write_text_atomic
    from touchgrasp.models.train import CHECKPOINT, init_checkpoint, train

    if rounds < 1:
        raise ValueError(f"rounds {rounds}: need at least one")
    if bank_workers < 1:
        raise ValueError(f"bank_workers {bank_workers}: need at least one")
    out = Path(out)
    first = _round_config(config, out, 1, str(start), data, minutes, sets)
    if float(first["loss"].get("regression_stage2", 0.0)) <= 0:
        raise TouchgraspError(f"config {config}: loss.regression_stage2 is 0, so the rounds would not "
                              "distil anything (use a config such as grasp_cpu_distil3)")
    if not round_finished(round_dirs(out, 1)[1]):
        init_checkpoint(first, start)  # the --start network must be this config's, before any bank work
    # the banks' flags are not in the runs' configs: a rerun must repeat them, or its banks would mix
    flags = {"start": str(start), "data": str(data), "num": num, "steps": steps, "seed": seed,
             "max_penetration_mm": float(max_penetration_mm)}
    record = out / "distil.json"
    if record.is_file():
        before = json.loads(record.read_text())
        diff = [f"{k}: {before.get(k)!r} there, {v!r} here" for k, v in flags.items() if before.get(k) != v]
        if diff:
            raise TouchgraspError(f"{record}: these rounds were made with other flags ({'; '.join(diff)}); "
                                  "give the same flags, or another output folder")
    else:
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(record, json.dumps(flags, indent=1) + "\n")
    bank_device = device
    if device == "auto":  # the trainer picks its own; the bank needs a name
        import torch

        bank_device = "cuda" if torch.cuda.is_available() else "cpu"
    runs: list[Path] = []
    prev = str(start)
    for k in range(1, rounds + 1):
        bank, run = round_dirs(out, k)
        cfg = _round_config(config, out, k, prev, data, minutes, sets)
        if not round_finished(run, cfg):
            _build_bank(bank, data, prev, num, steps, seed, bank_device, max_penetration_mm, bank_workers,
                        progress=not quiet)
            resume = (run / CHECKPOINT).is_file()
            if not quiet:
                print(f"round {k}: {'resuming' if resume else 'training'} {run} from {prev}", flush=True)
            train(cfg, run, device=device, resume=resume, quiet=quiet)
        elif not quiet:
            print(f"round {k}: {run} is finished", flush=True)
        runs.append(run)
        prev = str(run)
    return runs


def _round_config(config: str, out: Path, k: int, prev: str, data, minutes, sets=()) -> dict:
    """Round ``k``'s training config: ``config`` from the weights ``prev`` towards bank ``k``."""
    from touchgrasp.models.config import load_config
    from touchgrasp.models.train import config_overrides

    over = config_overrides(time_budget=minutes, data=data, init=prev, functional_grasps=round_dirs(out, k)[0],
                            sets=sets)
    return load_config(config, over)


def _build_bank(bank: Path, data, weights: str, num: int, steps: int, seed: int, device: str,
                max_penetration_mm: float, workers: int, progress: bool = False) -> None:
    from touchgrasp.models.stable_bank import build_bank

    if workers == 1:
        build_bank(bank, str(data), "train", num, steps, seed, device, max_penetration_mm, mode="network",
                   weights=weights, progress=progress)
        return
    # shards in processes of one thread each: the per-task optimiser runs are small, so processes
    # scale on CPU where threads do not (the sharding does not change what is produced)
    bank.mkdir(parents=True, exist_ok=True)
    procs = []
    for i in range(workers):
        log = bank.parent / f"{bank.name}.{i}.log"
        cmd = [sys.executable, "-m", "touchgrasp.models.stable_bank", str(bank), "--mode", "network",
               "--weights", str(weights), "--source", str(data), "--num", str(num), "--steps", str(steps),
               "--seed", str(seed), "--device", device, "--max-penetration-mm", str(max_penetration_mm),
               "--shard", f"{i}/{workers}", "--threads", "1"]
        with open(log, "w") as fh:
            procs.append((subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT), log))
    try:
        failed = [str(log) for p, log in procs if p.wait() != 0]
    finally:  # stopped or failed here: no shard may go on writing into the bank behind a rerun
        for p, _ in procs:
            if p.poll() is None:
                p.terminate()
    if failed:
        raise TouchgraspError(f"{bank}: the bank's shard processes failed; see {', '.join(failed)}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m touchgrasp.models.distil", description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="folder of the rounds: bank<k>/ and round<k>/ for k = 1 … rounds")
    p.add_argument("--config", required=True, help="the fine-tune config (with loss.regression_stage2 > 0)")
    p.add_argument("--start", required=True, help="round 0: grasp checkpoint, run folder or weights file")
    p.add_argument("--rounds", type=int, required=True)
    p.add_argument("--data", required=True, help="cloud bundle .npz or folder of annotations with split.json")
    p.add_argument("--time-budget", type=float, default=None, metavar="MIN",
                   help="override train.time_budget_min: minutes of each round's training")
    p.add_argument("--num", type=int, default=8, help="network hypotheses per task in each bank")
    p.add_argument("--steps", type=int, default=100, help="optimiser steps from them")
    p.add_argument("--max-penetration-mm", type=float, default=2.0)
    p.add_argument("--seed", type=int, default=0, help="seed of the banks")
    p.add_argument("--device", default="auto")
    p.add_argument("--bank-workers", type=int, default=1, help="processes per bank (its --shard)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one key of every round's config (value as YAML), as touchgrasp train --set")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    try:
        runs = distil(a.out, a.config, a.start, a.rounds, data=a.data, minutes=a.time_budget, num=a.num,
                      steps=a.steps, max_penetration_mm=a.max_penetration_mm, seed=a.seed, device=a.device,
                      bank_workers=a.bank_workers, quiet=a.quiet, sets=a.sets)
    except (TouchgraspError, ValueError) as e:
        raise SystemExit(f"error: {e}") from None
    print(f"last round: {runs[-1]} (export: python -m touchgrasp.models.weights {runs[-1]}/checkpoint.pt OUT.safetensors)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
