"""More procedural objects beside the bundled dataset: a larger training set, or a held-out one.

``extend(out, seeds)`` writes the objects of every seed category (or of ``categories``) for the
given generator seeds into ``out``, with the bundled objects copied beside them and a
``split.json`` that keeps the bundled split as it is and puts every new object in ``role``:

- ``role="train"``: the bundled test objects stay the only test objects, so a network trained
  on the folder is still measured on the 25 objects every other figure uses;
- ``role="test"`` with ``with_bundled=False``: a folder of objects no bundled model was trained
  on, e.g. a validation set for choosing a recipe or a pick rule before the test split is read
  (evaluate its ``test`` split).

The objects come from the same generators as the bundled ones (other seeds: other dimensions
drawn from the same documented ranges), so they are new instances of the same categories. A
``manifest.json`` in ``out`` records every object of the folder (category, seed, overrides):
``touchgrasp dataset build --manifest OUT/manifest.json -o DIR`` regenerates them byte for byte
elsewhere (with the build's own hash split, not this ``split.json``).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable, Iterable

from touchgrasp.dataset.categories import SEED_CATEGORIES
from touchgrasp.dataset.split import Split, load_split
from touchgrasp.io import write_bytes_atomic
from touchgrasp.objects.bundle import BuildReport, BundleError, Entry, Manifest, object_bytes
from touchgrasp.objects import spec

ROLES = ("train", "test")


def parse_seeds(text: str) -> list[int]:
    """``"100-115"`` (inclusive), ``"100,104,120-121"`` → the seeds, in order, no repeats."""
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part[1:]:
                lo, hi = part.split("-", 1) if not part.startswith("-") else (None, None)
                a, b = int(lo), int(hi)
                if b < a:
                    raise ValueError
                seeds += range(a, b + 1)
            else:
                seeds.append(int(part))
        except (TypeError, ValueError):
            raise BundleError(f"seeds {text!r}: expected seeds or inclusive ranges such as 100-115,120") from None
    if any(s < 0 for s in seeds):
        raise BundleError(f"seeds {text!r}: seeds must be >= 0")
    if len(set(seeds)) != len(seeds):
        raise BundleError(f"seeds {text!r}: a seed appears twice")
    return seeds


def extend(
    out_dir: str | os.PathLike,
    seeds: Iterable[int],
    categories: Iterable[str] | None = None,
    role: str = "train",
    with_bundled: bool = True,
    overwrite: bool = False,
    progress: Callable | None = None,
) -> BuildReport:
    """Write ``categories`` x ``seeds`` objects (names ``<category>_<seed:03d>``), the bundled
    objects when ``with_bundled``, ``manifest.json`` and ``split.json`` into ``out_dir``.
    A name the bundled dataset already has is refused (its seed is taken there); an existing
    file with other bytes is replaced only with ``overwrite``."""
    import touchgrasp.annotations as bundled

    if role not in ROLES:
        raise BundleError(f"role {role!r}: expected one of {', '.join(ROLES)}")
    cats = list(SEED_CATEGORIES if categories is None else categories)
    for c in cats:
        spec(c)  # an unknown category: ObjectError naming it
    if len(set(cats)) != len(cats):
        raise BundleError(f"extend: a category is named twice ({', '.join(cats)})")
    seeds = list(seeds)
    if not seeds or not cats:
        raise BundleError("extend: no objects asked for (give seeds and at least one category)")
    base = bundled.read_manifest()
    taken = {e.name for e in base.entries}
    new = [Entry(f"{c}_{s:03d}", c, int(s)) for c in cats for s in seeds]
    clash = sorted(e.name for e in new if e.name in taken)
    if clash:
        raise BundleError(f"extend: {', '.join(clash[:4])}{' ...' if len(clash) > 4 else ''} already bundled "
                          "(its seeds 0-6, 0-7 for three categories, are taken); choose other seeds")
    out = Path(out_dir)
    # every file's bytes first, then one check of them all, then the writes: a refused call
    # leaves the folder as it was
    files: list[tuple[Path, bytes]] = []
    jobs = [(out / f"{e.name}.{base.format}", e) for e in new]
    for path, e in (progress(jobs) if progress else jobs):
        files.append((path, object_bytes(e, base.format)))
    train: list[str] = []
    test: list[str] = []
    entries = list(new)
    if with_bundled:
        src = bundled.objects_dir()
        files += [(out / f"{e.name}.{base.format}", (src / f"{e.name}.{base.format}").read_bytes()) for e in base.entries]
        bs = load_split(bundled.split_path())
        train, test = list(bs.train), list(bs.test)
        entries = list(base.entries) + entries
    (train if role == "train" else test).extend(e.name for e in new)
    split = Split(tuple(sorted(train)), tuple(sorted(test)), seed=base.split_seed,
                  test_fraction=len(test) / (len(train) + len(test)))
    manifest = Manifest(tuple(entries), base.format, base.split_seed, base.test_fraction, base.generator_version)
    files += [(out / "manifest.json", manifest.to_json().encode()), (out / "split.json", (json.dumps(split.to_dict(), indent=1) + "\n").encode())]
    report = BuildReport()
    blocked = []
    for path, data in files:
        old = path.read_bytes() if path.exists() else None
        if old == data:
            report.unchanged.append(path)
        elif old is not None and not overwrite:
            blocked.append(path)
        else:
            report.written.append(path)
    if blocked:
        raise BundleError(f"{len(blocked)} file(s) in {out} differ from what extend writes, first {blocked[0].name}; "
                          "nothing was written; pass overwrite=True (CLI: --force) to replace them")
    out.mkdir(parents=True, exist_ok=True)
    for path, data in files:
        if path in report.written:
            write_bytes_atomic(path, data, overwrite=True)
    return report
