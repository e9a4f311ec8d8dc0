"""The bundled default dataset: its manifest and the deterministic build of its files.

Manifest (``annotations/manifest.json``)::

    {"version": 1,
     "generator_version": "1",          # touchgrasp.objects GENERATOR_VERSION that built it
     "format": "usdc",
     "split": {"seed": 0, "test_fraction": 0.1938},
     "objects": [{"name": "bottle_000", "category": "bottle", "seed": 0,
                  "overrides": {"height": 0.2}},          # overrides optional
                 ...]}

``build`` turns every entry into an object through its generator and the USD store, and the
names and categories into the split (touchgrasp.dataset.split); the same manifest gives the
same bytes, so ``check`` regenerates everything in memory and compares file for file.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from touchgrasp.dataset.categories import SEED_CATEGORIES
from touchgrasp.dataset.split import split as make_split
from touchgrasp.errors import TouchgraspError
from touchgrasp.io import write_bytes_atomic
from touchgrasp.objects import generate, spec
from touchgrasp.objects.spec import GENERATOR_VERSION

MANIFEST_VERSION = 1
# The seed dataset's size: 129 objects, 104 train / 25 test.
DEFAULT_TOTAL = 129
DEFAULT_TEST = 25
# Categories that get an eighth object so the total is 129 (15 x 7 + 3 x 8).
EIGHT_PER_CATEGORY = ("electric_drill", "bottle", "spray_bottle")


class BundleError(TouchgraspError, ValueError):
    """A malformed manifest, or bundled files that differ from what the manifest builds."""


@dataclass(frozen=True)
class Entry:
    name: str
    category: str
    seed: int
    overrides: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Manifest:
    entries: tuple[Entry, ...]
    format: str = "usdc"
    split_seed: int = 0
    test_fraction: float = DEFAULT_TEST / DEFAULT_TOTAL
    generator_version: str = GENERATOR_VERSION

    def to_json(self) -> str:
        data = {
            "version": MANIFEST_VERSION,
            "generator_version": self.generator_version,
            "format": self.format,
            "split": {"seed": self.split_seed, "test_fraction": self.test_fraction},
            "objects": [
                {"name": e.name, "category": e.category, "seed": e.seed, **({"overrides": e.overrides} if e.overrides else {})}
                for e in self.entries
            ],
        }
        return json.dumps(data, indent=1) + "\n"


def default_manifest() -> Manifest:
    """The committed manifest: seeds 0..6 (0..7 for three categories) of every seed category."""
    entries = []
    for c in SEED_CATEGORIES:
        n = 8 if c in EIGHT_PER_CATEGORY else 7
        entries += [Entry(f"{c}_{s:03d}", c, s) for s in range(n)]
    return Manifest(tuple(entries))


def read_manifest(path: str | os.PathLike) -> Manifest:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise BundleError(f"{path}: no such manifest") from None
    except json.JSONDecodeError as e:
        raise BundleError(f"{path}: manifest is not valid JSON ({e})") from None
    if not isinstance(data, dict) or data.get("version") != MANIFEST_VERSION:
        raise BundleError(f"{path}: not a manifest of version {MANIFEST_VERSION}")
    if data.get("generator_version") != GENERATOR_VERSION:
        raise BundleError(
            f"{path}: written for generator version {data.get('generator_version')!r}, this touchgrasp "
            f"has {GENERATOR_VERSION!r}; rebuild with `touchgrasp dataset build --force` and commit"
        )
    fmt = data.get("format", "usdc")
    if fmt not in ("usdc", "usda"):
        raise BundleError(f"{path}: format must be 'usdc' or 'usda', not {fmt!r}")
    entries, seen = [], set()
    for i, o in enumerate(data.get("objects", [])):
        try:
            e = Entry(str(o["name"]), str(o["category"]), int(o["seed"]), dict(o.get("overrides", {})))
        except (KeyError, TypeError, ValueError):
            raise BundleError(f"{path}: object #{i} needs 'name', 'category' and an integer 'seed'") from None
        if e.name in seen:
            raise BundleError(f"{path}: object name {e.name!r} appears twice")
        spec(e.category)  # unknown category -> ObjectError naming it
        seen.add(e.name)
        entries.append(e)
    if not entries:
        raise BundleError(f"{path}: the manifest lists no objects")
    sp = data.get("split", {})
    return Manifest(tuple(entries), fmt, int(sp.get("seed", 0)), float(sp.get("test_fraction", DEFAULT_TEST / DEFAULT_TOTAL)), GENERATOR_VERSION)


def split_text(manifest: Manifest) -> str:
    s = make_split({e.name: e.category for e in manifest.entries}, seed=manifest.split_seed, test_fraction=manifest.test_fraction)
    return json.dumps(s.to_dict(), indent=1) + "\n"


def object_bytes(entry: Entry, fmt: str = "usdc", workdir: str | os.PathLike | None = None) -> bytes:
    """The exact file content of one manifest entry (written through the store, then read back)."""
    from touchgrasp.dataset import save

    ann = generate(entry.category, entry.seed, name=entry.name, **entry.overrides)
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        path = Path(tmp) / f"{entry.name}.{fmt}"
        save(ann, path)
        return path.read_bytes()


@dataclass
class BuildReport:
    written: list[Path] = field(default_factory=list)
    unchanged: list[Path] = field(default_factory=list)
    differing: list[Path] = field(default_factory=list)  # (check mode) content differs or missing
    extra: list[Path] = field(default_factory=list)  # object files no manifest entry makes

    @property
    def ok(self) -> bool:
        return not self.differing and not self.extra


def build(
    manifest_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    split_path: str | os.PathLike | None = None,
    check: bool = False,
    overwrite: bool = False,
    names: Iterable[str] | None = None,
    progress: Callable | None = None,
) -> BuildReport:
    """Build (or with ``check``, verify) the objects of a manifest in ``out_dir``, and its split.

    Files whose bytes already match are left alone; a differing file is replaced only with
    ``overwrite``. ``names`` restricts the build to some entries (the split is then skipped).
    """
    manifest = read_manifest(manifest_path)
    out_dir = Path(out_dir)
    entries = list(manifest.entries)
    if names is not None:
        wanted = set(names)
        unknown = wanted - {e.name for e in entries}
        if unknown:
            raise BundleError(f"{manifest_path}: no entries named {sorted(unknown)}")
        entries = [e for e in entries if e.name in wanted]
    report = BuildReport()
    jobs: list[tuple[Path, Callable[[], bytes]]] = [
        (out_dir / f"{e.name}.{manifest.format}", (lambda e=e: object_bytes(e, manifest.format))) for e in entries
    ]
    if split_path is not None and names is None:
        jobs.append((Path(split_path), lambda: split_text(manifest).encode()))
    blocked: list[Path] = []
    todo = progress(jobs) if progress else jobs
    for path, make in todo:
        data = make()
        old = path.read_bytes() if path.exists() else None
        if old == data:
            report.unchanged.append(path)
        elif check:
            report.differing.append(path)
        elif old is not None and not overwrite:
            blocked.append(path)
        else:
            write_bytes_atomic(path, data, overwrite=True)
            report.written.append(path)
    if names is None and out_dir.is_dir():
        made = {p for p, _ in jobs}
        report.extra = sorted(p for p in out_dir.glob("*.usd*") if p not in made)
    if blocked:
        raise BundleError(
            f"{len(blocked)} file(s) differ from what the manifest builds, first {blocked[0]}; "
            "pass overwrite=True (CLI: --force) to replace them"
        )
    return report
