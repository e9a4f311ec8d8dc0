"""`touchgrasp objects`: list the procedural categories and generate annotated objects."""
from __future__ import annotations

from pathlib import Path

import click

from touchgrasp.cli._common import force_option, quiet_option


@click.group("objects")
def command() -> None:
    """Procedural objects of the 18 seed categories, with exact functional areas."""


@command.command("list")
def list_cmd() -> None:
    """One line per category: its tasks and their functional areas."""
    from touchgrasp import objects

    for name in objects.list_categories():
        spec = objects.spec(name)
        tasks = "; ".join(f"{t.name}: {', '.join(a.name for a in t.areas)}" for t in spec.tasks)
        click.echo(f"{name:15s} {tasks}")


@command.command("info")
@click.argument("category")
def info_cmd(category: str) -> None:
    """Dimension ranges, parts, tasks and codes of CATEGORY."""
    from touchgrasp import objects

    spec = objects.spec(category)
    click.echo(f"{spec.name}: {spec.summary}")
    click.echo(f"pose: {spec.pose}")
    click.echo(f"ranges from: {spec.sources}")
    for d in spec.dimensions:
        unit = "(fraction)" if d.unit == "1" else d.unit
        rng = f"{d.low:g} .. {d.high:g} {unit}"
        click.echo(f"  {d.name:20s} {rng:24s} {d.doc}")
    click.echo(f"parts: {', '.join(spec.parts)}")
    for t in spec.tasks:
        click.echo(f"task {t.name}: {t.doc}")
        for a in t.areas:
            click.echo(f"  {a.name:14s} {a.code}  {a.code.explain().split(': ', 1)[1]}")
        click.echo(f"  {objects.REST:14s} {'000,000,000,000,000,0|0000'}  the other parts")


@command.command("generate")
@click.argument("category")
@click.option("--count", "-n", type=click.IntRange(min=1), default=1, show_default=True, help="Number of objects.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the first object; the others take the next seeds.")
@click.option("--out", "-o", "out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Output folder.")
@click.option("--format", "fmt", type=click.Choice(["usdc", "usda"]), default="usdc", show_default=True)
@click.option("--set", "overrides", multiple=True, metavar="DIM=VALUE", help="Fix a dimension (see `objects info`), e.g. --set height=0.2; repeatable.")
@force_option
@quiet_option
def generate_cmd(category: str, count: int, seed: int, out: Path, fmt: str, overrides: tuple[str, ...], force: bool, quiet: bool) -> None:
    """Write COUNT objects of CATEGORY to OUT as CATEGORY_SEED.usdc (seeds SEED, SEED+1, ...)."""
    from tqdm import tqdm

    from touchgrasp import objects
    from touchgrasp.dataset import save
    from touchgrasp.io import check_writable

    objects.spec(category)  # unknown category: fail before creating anything
    fixed: dict[str, str] = {}
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise click.BadParameter(f"expected DIM=VALUE, got {item!r}", param_hint="--set")
        fixed[key.strip()] = value.strip()
    objects.generate(category, seed, **fixed)  # bad overrides: fail before writing anything
    paths = [out / f"{category}_{s:03d}.{fmt}" for s in range(seed, seed + count)]
    for p in paths:
        check_writable(p, force)
    for s, p in tqdm(list(zip(range(seed, seed + count), paths)), desc=category, unit="object", disable=quiet, leave=False):
        save(objects.generate(category, s, **fixed), p, overwrite=force)
    click.echo(f"wrote {count} {category} object(s) to {out}")


@command.command("render")
@click.argument("category")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--out", "-o", "out", type=click.Path(dir_okay=False, path_type=Path), required=True, help="PNG file.")
@click.option("--task", "tasks", multiple=True, help="Task(s) to draw (default: all).")
@force_option
def render_cmd(category: str, seed: int, out: Path, tasks: tuple[str, ...], force: bool) -> None:
    """Draw one object of CATEGORY with its areas coloured, one panel per task (needs matplotlib)."""
    from touchgrasp import objects
    from touchgrasp.objects.render import render_png

    ann = objects.generate(category, seed)
    for t in tasks:
        ann.task(t)  # unknown task: an error naming the object's tasks
    render_png(ann, out, list(tasks) or None, overwrite=force)
    click.echo(f"wrote {out}")
