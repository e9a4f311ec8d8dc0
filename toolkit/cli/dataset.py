"""`touchgrasp dataset`: list, validate, summarise, split and sample a folder of annotations."""
from __future__ import annotations

import importlib
import json
import sys
from functools import partial
from pathlib import Path

import click

from touchgrasp.cli._common import force_option, quiet_option, seed_option


def _progress(quiet: bool, desc: str):
    from tqdm import tqdm

    return partial(tqdm, desc=desc, unit="file", disable=quiet, leave=False)


def _load_all(target: Path, quiet: bool):
    from touchgrasp.dataset.catalog import annotation_files, validate_files
    from touchgrasp.errors import AnnotationError

    reports = validate_files(annotation_files(target), _progress(quiet, "reading"))
    bad = [r for r in reports if not r.ok]
    if bad:
        raise AnnotationError(
            f"{len(bad)} invalid file(s), first {bad[0].path}: {'; '.join(bad[0].problems)} "
            f"(run `touchgrasp dataset validate {target}`)"
        )
    return [r.annotation for r in reports]


@click.group("dataset")
def command() -> None:
    """Manage a folder of annotated objects (.usda/.usdc)."""


@command.command("list")
@click.argument("target", type=click.Path(path_type=Path))
def list_cmd(target: Path) -> None:
    """One line per annotation file in TARGET: name, category, faces, tasks."""
    from touchgrasp.dataset.catalog import annotation_files
    from touchgrasp.dataset.store import _read

    for p in annotation_files(target):
        ann, problems = _read(p)
        if problems or ann is None:
            click.echo(f"{p}\tINVALID\t{problems[0]}")
            continue
        tasks = ",".join(f"{t}({len(ann.tasks[t].areas)})" for t in ann.tasks)
        click.echo(f"{p}\t{ann.name}\t{ann.category}\t{ann.num_faces} faces\t{tasks}")


@command.command("validate")
@click.argument("target", type=click.Path(path_type=Path))
@quiet_option
def validate_cmd(target: Path, quiet: bool) -> None:
    """Check every file in TARGET; print a report per file; exit 1 if any fails."""
    from touchgrasp.dataset.catalog import annotation_files, validate_files

    reports = validate_files(annotation_files(target), _progress(quiet, "validating"))
    for r in reports:
        if r.ok:
            a = r.annotation
            click.echo(f"ok    {r.path}  ({a.name}, {a.category}, {a.num_faces} faces, "
                       f"{len(a.tasks)} task(s))")
        else:
            click.echo(f"FAIL  {r.path}")
            for p in r.problems:
                click.echo(f"      - {p}")
    failed = sum(not r.ok for r in reports)
    click.echo(f"{len(reports)} file(s), {len(reports) - failed} ok, {failed} failed")
    if failed:
        sys.exit(1)


@command.command("stats")
@click.argument("target", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the statistics as JSON.")
@quiet_option
def stats_cmd(target: Path, as_json: bool, quiet: bool) -> None:
    """Objects per category, tasks, areas, code histogram and faces of TARGET."""
    from touchgrasp.codes import SemanticCode
    from touchgrasp.dataset.catalog import stats

    s = stats(_load_all(target, quiet))
    if as_json:
        click.echo(json.dumps(s, indent=1))
        return
    click.echo(f"objects: {s['objects']}")
    click.echo("per category:")
    for c, k in s["categories"].items():
        click.echo(f"  {c:<16} {k}")
    click.echo("tasks: " + ", ".join(f"{t} ({k})" for t, k in s["tasks"].items()))
    a = s["areas_per_task"]
    click.echo(f"areas: {s['areas']} (per task min {a['min']}, mean {a['mean']:.1f}, max {a['max']})")
    click.echo("codes (areas per code):")
    for code, k in s["codes"].items():
        c = SemanticCode.parse(code)
        words = ", ".join(c.parts + c.intentions) or "non-functional"
        click.echo(f"  {code}  {k:>5}  {words}")
    f = s["faces"]
    click.echo(f"faces: total {f['total']}, per object min {f['min']}, mean {f['mean']:.0f}, "
               f"max {f['max']}")


@command.command("split")
@click.argument("target", type=click.Path(path_type=Path))
@seed_option
@click.option("--test-fraction", type=float, default=0.2, show_default=True)
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False),
              default=Path("split.json"), show_default=True, help="Split file to write.")
@force_option
@quiet_option
def split_cmd(target: Path, seed: int, test_fraction: float, output: Path, force: bool,
              quiet: bool) -> None:
    """Split TARGET's objects into train/test, stratified by category; write a split file."""
    from touchgrasp.dataset.split import split

    anns = _load_all(target, quiet)
    s = split(anns, seed=seed, test_fraction=test_fraction)
    s.save(output, overwrite=force)
    click.echo(f"wrote {output}: {len(s.train)} train, {len(s.test)} test (seed {seed})")


@command.command("sample")
@click.argument("target", type=click.Path(path_type=Path))
@click.option("-n", "--num-points", "n", type=click.IntRange(min=1), default=2048, show_default=True)
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="Samples file (.npz) to write.")
@click.option("--task", default=None, help="Task to sample (default: each object's first task).")
@click.option("--all-tasks", is_flag=True, help="One row per task of every object.")
@click.option("--per-area", type=click.IntRange(min=0), default=256, show_default=True,
              help="Points per area in area_points (0: none).")
@seed_option
@force_option
@quiet_option
def sample_cmd(target: Path, n: int, output: Path, task: str | None, all_tasks: bool,
               per_area: int, seed: int, force: bool, quiet: bool) -> None:
    """Sample surface points with normals, area index and 20-bit code for TARGET's objects."""
    from touchgrasp.dataset.sampling import sample_dataset, save_samples
    from touchgrasp.io import check_writable

    if task and all_tasks:
        raise click.UsageError("--task and --all-tasks exclude each other")
    check_writable(output, force)  # fail before the work, not after
    anns = _load_all(target, quiet)
    arrays = sample_dataset(anns, n=n, seed=seed, task=task, all_tasks=all_tasks,
                            per_area=per_area, progress=_progress(quiet, "sampling"))
    save_samples(arrays, output, overwrite=force)
    click.echo(f"wrote {output}: {len(arrays['object'])} row(s) x {n} points")


# `dataset build` is written beside this group; only its absence is tolerated.
try:
    _build = importlib.import_module("touchgrasp.cli.dataset_build")
except ModuleNotFoundError as _e:
    if _e.name != "touchgrasp.cli.dataset_build":
        raise
else:
    command.add_command(_build.build)
    command.add_command(_build.extend)
