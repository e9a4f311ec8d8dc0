"""The bundled annotated dataset: procedural objects of the 18 seed categories and YCB recipes.

Layout of this folder (package ``touchgrasp.annotations``)::

    manifest.json    the committed generation parameters: category, seed (and any dimension
                     overrides) of every bundled object, the file format and the split's seed
    objects/*.usdc   the objects, as written by ``touchgrasp dataset build`` from the manifest
    split.json       the object-level split (104 train / 25 test, stratified by category)
    recipes/ycb/     annotation recipes for the YCB scans (referenced, not bundled)

``touchgrasp dataset build --check`` regenerates every object and the split and compares them
byte for byte with the files here.
"""
from __future__ import annotations

from pathlib import Path

from touchgrasp.errors import TouchgraspError

_HERE = Path(__file__).resolve().parent


def bundled_dir() -> Path:
    """This folder: the root of the bundled dataset."""
    return _HERE


def objects_dir() -> Path:
    """The folder of the bundled object files."""
    return _HERE / "objects"


def manifest_path() -> Path:
    return _HERE / "manifest.json"


def split_path() -> Path:
    return _HERE / "split.json"


def read_manifest(path: str | Path | None = None):
    """The manifest (``touchgrasp.objects.bundle.Manifest``), read and version-checked by the one
    reader the build uses, so a stale manifest is an error here too."""
    from touchgrasp.objects.bundle import read_manifest as _read

    return _read(path if path is not None else manifest_path())


def object_names() -> list[str]:
    """Names of the bundled objects, in manifest order."""
    return [e.name for e in read_manifest().entries]


def object_paths(split: str | None = None) -> list[Path]:
    """Paths of the bundled object files (all, or those of split ``train`` / ``test``)."""
    manifest = read_manifest()
    suffix = "." + manifest.format
    names = [e.name for e in manifest.entries]
    if split is not None:
        if split not in ("train", "test"):
            raise TouchgraspError(f"split must be 'train' or 'test', not {split!r}")
        keep = set(getattr(load_split(), split))
        names = [n for n in names if n in keep]
    return [objects_dir() / f"{n}{suffix}" for n in names]


def load_split():
    """The committed split as a ``touchgrasp.dataset.split.Split``."""
    from touchgrasp.dataset.split import load_split as _load

    return _load(split_path())


def load(name: str):
    """One bundled object by name, as an ObjectAnnotation."""
    from touchgrasp.dataset import load as _load

    manifest = read_manifest()
    if name not in {e.name for e in manifest.entries}:
        raise TouchgraspError(f"no bundled object {name!r} (see touchgrasp.annotations.object_names())")
    return _load(objects_dir() / f"{name}.{manifest.format}")
