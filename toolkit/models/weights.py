"""Shipped weights: a network's tensors in safetensors with its config, meta and metrics.

A weights file holds the state dict (float32 tensors) and, in the safetensors metadata, JSON
strings: ``config`` (the training config), ``meta`` (joint limits, area vocabulary, data
version), ``metrics`` (its evaluation) and ``format`` = ``touchgrasp-weights/1``. The bundled
files are ``toolkit/models/weights/grasp.safetensors`` (and ``seg.safetensors`` when shipped).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from touchgrasp.errors import TouchgraspError
from touchgrasp.io import atomic_path

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
FORMAT = "touchgrasp-weights/1"


class WeightsError(TouchgraspError, ValueError):
    """A weights file that is missing or not in touchgrasp's format."""


def shipped(name: str = "grasp") -> Path:
    path = WEIGHTS_DIR / f"{name}.safetensors"
    if not path.is_file():
        raise WeightsError(
            f"{path}: no shipped {name} weights in this installation; train them with "
            f"`touchgrasp train --config {name}` and pass --checkpoint"
        )
    return path


def export(checkpoint: dict, path: str | os.PathLike, metrics: dict | None = None, overwrite: bool = False) -> Path:
    """Write a training checkpoint's model as a weights file (float32, no optimiser state)."""
    from safetensors.torch import save_file

    tensors = {k: v.detach().to(torch.float32).contiguous().clone() for k, v in checkpoint["model"].items()}
    meta = {
        "format": FORMAT,
        "config": json.dumps(checkpoint["config"]),
        "meta": json.dumps(checkpoint["meta"]),
        "metrics": json.dumps(metrics or {}),
        "epochs": str(int(checkpoint.get("epoch", -1)) + 1),
        "history_last": json.dumps(checkpoint.get("history", [{}])[-1] if checkpoint.get("history") else {}),
    }
    path = Path(path)
    with atomic_path(path, overwrite=overwrite) as tmp:
        save_file(tensors, str(tmp), metadata=meta)
    return path


def load(path: str | os.PathLike, map_location="cpu") -> dict:
    """A checkpoint-like dict {config, meta, model, metrics} from a weights file."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: no such weights file")
    try:
        with safe_open(str(path), framework="pt") as f:
            md = f.metadata() or {}
        tensors = load_file(str(path), device=str(map_location))
    except Exception as e:  # header errors of a foreign or truncated file
        raise WeightsError(f"{path}: not a readable safetensors file ({e})") from None
    if md.get("format") != FORMAT:
        raise WeightsError(f"{path}: not a touchgrasp weights file (format {md.get('format')!r}, expected {FORMAT})")
    return {
        "config": json.loads(md["config"]), "meta": json.loads(md["meta"]), "model": tensors,
        "metrics": json.loads(md.get("metrics", "{}")), "epoch": int(md.get("epochs", 0)) - 1,
    }


def average(checkpoints: list[dict], sources: list[str]) -> dict:
    """The key-by-key mean of networks of one architecture (a weight average, "model soup").

    Meant for fine-tunes of one start (e.g. a distillation round and the weights it started
    from), which lie in one basin of the loss; networks trained apart average to nonsense.
    Float tensors are averaged in float64 and cast back; integer tensors (counters) must agree.
    Returns the first checkpoint's config and meta, ``meta.init`` naming ``sources``."""
    if len(checkpoints) < 2 or len(checkpoints) != len(sources):
        raise WeightsError(f"averaging needs two or more networks with their sources, found {len(checkpoints)}")
    from touchgrasp.models.config import model_differences

    first, name0 = checkpoints[0], sources[0]
    for ck, name in zip(checkpoints[1:], sources[1:]):
        diff = model_differences(ck["config"], first["config"])
        if diff:
            raise WeightsError(f"{name}: another network than {name0} (model keys differ: {', '.join(diff)})")
        # one model section gives one set of shapes; the keys guard against a foreign state dict
        if ck["model"].keys() != first["model"].keys():
            raise WeightsError(f"{name}: other tensors than {name0}")
        for k, v in ck["model"].items():
            if not v.is_floating_point() and not torch.equal(v, first["model"][k]):
                raise WeightsError(f"{name}: integer tensor {k} differs from {name0}'s, which a mean cannot keep")
    model = {}
    for k, v in first["model"].items():
        if v.is_floating_point():
            total = sum(ck["model"][k].detach().to("cpu", torch.float64) for ck in checkpoints)
            model[k] = (total / len(checkpoints)).to(v.dtype)
        else:
            model[k] = v.detach().clone()
    meta = dict(first["meta"], init="mean of " + ", ".join(str(s) for s in sources))
    return {"config": first["config"], "meta": meta, "model": model, "history": [], "epoch": -1}


def main(argv: list[str] | None = None) -> None:
    """``python -m touchgrasp.models.weights CHECKPOINT [CHECKPOINT ...] OUT.safetensors [--metrics REPORT.json]``:
    one checkpoint is exported as it is; several, as their weight average (:func:`average`)."""
    import argparse

    from touchgrasp.models.train import load_checkpoint

    ap = argparse.ArgumentParser(description="Export a training checkpoint (or the weight average of several "
                                             "fine-tunes of one start) as a shipped weights file.")
    ap.add_argument("checkpoint", nargs="+", help="checkpoint, run folder or weights file; several: their mean")
    ap.add_argument("out")
    ap.add_argument("--metrics", default=None, help="evaluation JSON (touchgrasp eval-model -o) to store with it")
    ap.add_argument("--force", action="store_true")
    a = ap.parse_args(argv)
    try:
        cks = [load_checkpoint(c) for c in a.checkpoint]
        ck = cks[0] if len(cks) == 1 else average(cks, a.checkpoint)
        metrics = json.loads(Path(a.metrics).read_text()) if a.metrics else {}
        path = export(ck, a.out, metrics, overwrite=a.force)
    except TouchgraspError as e:
        raise SystemExit(f"error: {e}") from None
    print(f"{path}: {path.stat().st_size / 2**20:.2f} MiB")


if __name__ == "__main__":
    main()
