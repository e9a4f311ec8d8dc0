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
