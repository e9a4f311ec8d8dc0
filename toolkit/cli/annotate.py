"""`touchgrasp annotate`: turn a recipe (TOML or YAML) into an annotation USD file."""
from __future__ import annotations

from pathlib import Path

import click

from touchgrasp.cli._common import force_option


@click.command("annotate")
@click.argument("recipe", type=click.Path(path_type=Path, dir_okay=False))
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False),
              help="Output .usda or .usdc file (not needed with --check).")
@click.option("--check", is_flag=True,
              help="Print each area's face count and surface share; write nothing.")
@click.option("--ycb-root", type=click.Path(path_type=Path, file_okay=False),
              help="Folder of YCB objects for ycb:NAME meshes (default: TOUCHGRASP_YCB_ROOT "
                   "or ../shared/assets/ycb).")
@force_option
def command(recipe: Path, output: Path | None, check: bool, ycb_root: Path | None,
            force: bool) -> None:
    """Annotate the mesh of RECIPE with functional areas and codes (see docs/annotation.md)."""
    from touchgrasp.dataset.recipes import annotate, area_table
    from touchgrasp.dataset.store import save

    if not check and output is None:
        raise click.UsageError("give -o/--output OUT.usda, or --check")
    ann = annotate(recipe, ycb_root=ycb_root)
    if check:
        click.echo(f"{ann.name} ({ann.category}): {len(ann.vertices)} vertices, {ann.num_faces} faces")
        click.echo(f"{'task':<12} {'area':<18} {'faces':>6} {'share':>7}  code")
        for row in area_table(ann):
            click.echo(f"{row['task']:<12} {row['area']:<18} {row['faces']:>6} "
                       f"{100 * row['share']:>6.1f}%  {row['code']}")
        return
    save(ann, output, overwrite=force)
    click.echo(f"wrote {output}: {ann.num_faces} faces, "
               f"{sum(len(t.areas) for t in ann.tasks.values())} areas in {len(ann.tasks)} task(s)")
