"""Train/test splits by object, stratified by category, and the split file.

Each object's place depends only on (seed, its name) and on how many objects its category has:
objects are ranked inside their category by a seeded hash of the name, and the first ones go to
test. The number of test objects per category is ``test_fraction`` of it, rounded by largest
remainder so that the total is ``round(test_fraction * N)``. A category never gives all of its
objects to test while it has more than one.

Split file (JSON)::

    {"version": 1, "seed": 0, "test_fraction": 0.2, "train": [names...], "test": [names...]}
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping

from touchgrasp.dataset.annotation import ObjectAnnotation
from touchgrasp.errors import TouchgraspError
from touchgrasp.io import write_text_atomic

SPLIT_VERSION = 1


@dataclass(frozen=True)
class Split:
    train: tuple[str, ...]
    test: tuple[str, ...]
    seed: int = 0
    test_fraction: float = 0.2
    categories: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)

    def of(self, name: str) -> str:
        if name in self.test:
            return "test"
        if name in self.train:
            return "train"
        raise KeyError(name)

    def to_dict(self) -> dict:
        return {
            "version": SPLIT_VERSION,
            "seed": self.seed,
            "test_fraction": self.test_fraction,
            "train": list(self.train),
            "test": list(self.test),
        }

    def save(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        write_text_atomic(path, json.dumps(self.to_dict(), indent=1) + "\n", overwrite=overwrite)
        return Path(path)


def _rank_key(seed: int, name: str) -> str:
    return hashlib.sha256(f"{seed}\0{name}".encode()).hexdigest()


def _as_mapping(items) -> dict[str, str]:
    if isinstance(items, Mapping):
        return {str(k): str(v) for k, v in items.items()}
    out: dict[str, str] = {}
    for it in items:
        if isinstance(it, ObjectAnnotation):
            name, cat = it.name, it.category
        elif isinstance(it, str):
            name, cat = it, ""
        else:
            name, cat = it
        if name in out:
            raise TouchgraspError(f"split: object name {name!r} appears twice")
        out[str(name)] = str(cat)
    return out


def split(
    names_or_categories: Mapping[str, str] | Iterable,
    seed: int = 0,
    test_fraction: float = 0.2,
) -> Split:
    """Split objects into train and test.

    ``names_or_categories``: a mapping name → category, an iterable of (name, category) pairs,
    of ObjectAnnotations, or of plain names (one stratum).
    """
    if not 0.0 <= test_fraction <= 1.0:
        raise TouchgraspError(f"split: test_fraction must be in [0, 1], found {test_fraction}")
    cats = _as_mapping(names_or_categories)
    strata: dict[str, list[str]] = {}
    for name, cat in cats.items():
        strata.setdefault(cat, []).append(name)
    total = round(test_fraction * len(cats))
    quota = {c: test_fraction * len(v) for c, v in strata.items()}
    count = {c: math.floor(q) for c, q in quota.items()}
    left = total - sum(count.values())
    # Largest remainder; ties broken by the seeded hash so no category is favoured by its name.
    order = sorted(strata, key=lambda c: (-(quota[c] - count[c]), _rank_key(seed, "cat:" + c)))
    for c in order:
        if left <= 0:
            break
        if count[c] < len(strata[c]):
            count[c] += 1
            left -= 1
    test: list[str] = []
    train: list[str] = []
    for c, names in strata.items():
        k = count[c]
        if len(names) > 1:
            k = min(k, len(names) - 1)
        ranked = sorted(names, key=lambda n: _rank_key(seed, n))
        test += ranked[:k]
        train += ranked[k:]
    return Split(tuple(sorted(train)), tuple(sorted(test)), seed, test_fraction, cats)


def load_split(path: str | os.PathLike) -> Split:
    """Read a split file; TouchgraspError naming the file if it is malformed."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise TouchgraspError(f"{path}: no such split file") from None
    except json.JSONDecodeError as e:
        raise TouchgraspError(f"{path}: not JSON ({e})") from None
    if not isinstance(data, dict) or data.get("version") != SPLIT_VERSION:
        raise TouchgraspError(f"{path}: not a split file of version {SPLIT_VERSION}")
    try:
        train, test = tuple(map(str, data["train"])), tuple(map(str, data["test"]))
    except (KeyError, TypeError):
        raise TouchgraspError(f"{path}: a split file needs 'train' and 'test' name lists") from None
    both = set(train) & set(test)
    if both:
        raise TouchgraspError(f"{path}: objects in both train and test: {sorted(both)[:5]}")
    return Split(train, test, int(data.get("seed", 0)), float(data.get("test_fraction", 0.0)))
