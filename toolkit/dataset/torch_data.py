"""A ``torch.utils.data.Dataset`` of surface point clouds with per-point touch codes.

One item per (object, task). ``item = dataset[i]`` is a dict:

- ``points``   float32 [n,3]  surface points, metres, object frame (Z up)
- ``normals``  float32 [n,3]  unit outward normals of the sampled faces
- ``touch``    float32 [n,16] touch bits of each point's area, PARTS order (touchgrasp.codes)
- ``intention`` float32 [n,4] intention bits of each point's area, INTENTIONS order
- ``area``     int64 [n]      index of each point's area in the task's area list
- ``code``     int64 [n]      20-bit code of each point's area
- ``task_code`` int64 []      the task's grasp code: OR of its areas' codes
- ``index``    int64 []       item index (object × task)
- ``object``, ``category``, ``task``: str

Points are resampled per item from a seed made of (seed, index, epoch): the same seed and epoch
give the same tensors; call ``set_epoch(e)`` each epoch for fresh points. The default collate
stacks tensors and lists strings.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np
import torch

from touchgrasp.codes import touch_bits_matrix
from touchgrasp.dataset.annotation import ObjectAnnotation
from touchgrasp.dataset.sampling import _Surface
from touchgrasp.dataset.store import find_annotations, load


class AnnotationDataset(torch.utils.data.Dataset):
    """Point clouds over a folder, a list of files or a list of ObjectAnnotations.

    task: a task name every object must have; None → each object's first task; "all" → one
    item per task of each object. ``names``: keep only these objects (e.g. a split's train).
    """

    def __init__(
        self,
        source: str | os.PathLike | Iterable[str | os.PathLike | ObjectAnnotation],
        n: int = 2048,
        task: str | None = None,
        seed: int = 0,
        names: Iterable[str] | None = None,
    ):
        if isinstance(source, (str, os.PathLike)):
            items: list = list(find_annotations(source))
        else:
            items = list(source)
        anns = [x if isinstance(x, ObjectAnnotation) else load(Path(x)) for x in items]
        if names is not None:
            keep = set(names)
            anns = [a for a in anns if a.name in keep]
        self.n = int(n)
        self.seed = int(seed)
        self.epoch = 0
        self._surfaces = [_Surface(a) for a in anns]
        self.items: list[tuple[int, str]] = []
        for k, a in enumerate(anns):
            tasks = a.task_names if task == "all" else [a.task(task).name]
            self.items += [(k, t) for t in tasks]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict:
        k, task = self.items[index]
        surf = self._surfaces[k]
        rng = np.random.default_rng([self.seed, int(index), self.epoch])
        s = surf.sample(task, self.n, rng)
        t = surf.ann.task(task)
        bits = touch_bits_matrix(s.area_codes)  # [K,16] per area, then gathered per point
        intent = ((s.area_codes[:, None] >> np.arange(3, -1, -1)) & 1).astype(np.float32)
        task_code = 0
        for c in s.area_codes:
            task_code |= int(c)
        return {
            "points": torch.from_numpy(s.points),
            "normals": torch.from_numpy(s.normals),
            "touch": torch.from_numpy(bits[s.area].astype(np.float32)),
            "intention": torch.from_numpy(intent[s.area]),
            "area": torch.from_numpy(s.area),
            "code": torch.from_numpy(s.code),
            "task_code": torch.tensor(task_code, dtype=torch.int64),
            "index": torch.tensor(index, dtype=torch.int64),
            "object": surf.ann.name,
            "category": surf.ann.category,
            "task": t.name,
        }
