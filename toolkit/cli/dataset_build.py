"""`touchgrasp dataset build`: regenerate the bundled objects and split from the manifest."""
from __future__ import annotations

import sys
from functools import partial
from pathlib import Path

import click

from touchgrasp.cli._common import force_option, quiet_option


@click.command("build")
@click.option("--check", is_flag=True, help="Write nothing; exit 1 if any file differs from what the manifest builds.")
@click.option("--manifest", type=click.Path(dir_okay=False, path_type=Path), default=None, help="Manifest (default: the bundled annotations/manifest.json).")
@click.option("--out", "-o", "out", type=click.Path(file_okay=False, path_type=Path), default=None, help="Objects folder (default: the bundled annotations/objects).")
@click.option("--split", "split_file", type=click.Path(dir_okay=False, path_type=Path), default=None, help="Split file (default: annotations/split.json beside the manifest).")
@click.option("--only", multiple=True, help="Build only these object names (repeatable); the split is skipped.")
@force_option
@quiet_option
def build(check: bool, manifest: Path | None, out: Path | None, split_file: Path | None, only: tuple[str, ...], force: bool, quiet: bool) -> None:
    """Generate every object of the manifest (byte for byte reproducible) and the split."""
    from tqdm import tqdm

    import touchgrasp.annotations as bundled
    from touchgrasp.objects.bundle import build as run_build

    manifest = manifest or bundled.manifest_path()
    out = out or manifest.parent / "objects"
    split_file = split_file or manifest.parent / "split.json"
    report = run_build(
        manifest,
        out,
        split_path=split_file,
        check=check,
        overwrite=force,
        names=list(only) or None,
        progress=partial(tqdm, desc="building", unit="file", disable=quiet, leave=False),
    )
    for p in report.differing:
        click.echo(f"differs  {p}")
    for p in report.extra:
        click.echo(f"extra    {p}  (no manifest entry makes it)")
    click.echo(f"{len(report.written)} written, {len(report.unchanged)} unchanged, {len(report.differing)} differing, {len(report.extra)} extra")
    if not report.ok:
        sys.exit(1)


@click.command("extend")
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--seeds", required=True, help="Generator seeds, e.g. 100-115 or 100,104,120-121 (names the bundled dataset has are refused).")
@click.option("--category", "categories", multiple=True, help="Only this category (repeatable; default: all 18).")
@click.option("--as", "role", type=click.Choice(["train", "test"]), default="train", show_default=True,
              help="The split the new objects join.")
@click.option("--bundled/--no-bundled", default=True, show_default=True,
              help="Copy the bundled objects beside them and keep their split.")
@force_option
@quiet_option
def extend(out: Path, seeds: str, categories: tuple[str, ...], role: str, bundled: bool, force: bool, quiet: bool) -> None:
    """More procedural objects of the bundled categories in OUT, with a split.json.

    `--as train` (with the bundled objects) makes a larger training set whose test split is still
    the bundled 25; `--as test --no-bundled` a held-out set no bundled model saw (a validation
    set: evaluate its test split)."""
    from tqdm import tqdm

    from touchgrasp.objects.extend import extend as run_extend
    from touchgrasp.objects.extend import parse_seeds

    report = run_extend(out, parse_seeds(seeds), categories=list(categories) or None, role=role, with_bundled=bundled,
                        overwrite=force, progress=partial(tqdm, desc="generating", unit="object", disable=quiet, leave=False))
    import json

    split = json.loads((out / "split.json").read_text())
    click.echo(f"{out}: {len(report.written)} written, {len(report.unchanged)} unchanged; "
               f"split {len(split['train'])} train / {len(split['test'])} test")
