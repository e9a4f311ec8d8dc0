"""What several bench/ scripts share: their split options, the annotated items of a split and the
machine line."""
from __future__ import annotations

import argparse
import platform

import torch


def split_parser(description: str) -> argparse.ArgumentParser:
    """A parser with the options of a per-item benchmark over a split: --split, --max-items,
    --threads, --device. Parse with :func:`parse`, which also applies --threads."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--split", default="test", choices=["train", "test"])
    ap.add_argument("--max-items", type=int, default=0, help="0: every item of the split")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    ap.add_argument("--device", default="cpu")
    return ap


def parse(ap: argparse.ArgumentParser) -> argparse.Namespace:
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    return a


def split_items(split: str, max_items: int = 0) -> list:
    """(annotation, task) for every task with a coded area of the bundled ``split`` (the first
    ``max_items`` when > 0)."""
    from touchgrasp.models.data import load_objects

    items = [(ann, t) for ann in load_objects("bundled", split) for t, task in ann.tasks.items()
             if any(not ar.code.is_empty for ar in task.areas)]  # fmt: skip
    return items[:max_items] if max_items else items


def machine(device: str) -> str:
    """The card's name on CUDA, else the CPU and its torch threads."""
    if device.startswith("cuda"):
        return torch.cuda.get_device_name()
    return f"{platform.machine()} CPU, {torch.get_num_threads()} threads"
