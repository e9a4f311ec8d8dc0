"""What several bench/ scripts share: the annotated items of a split and the machine line."""
from __future__ import annotations

import platform

import torch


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
