"""`touchgrasp synthesize`: optimise grasps for an annotated object and write a grasp set."""
from __future__ import annotations

from pathlib import Path

import click

from touchgrasp.cli._common import force_option, quiet_option


@click.command("synthesize")
@click.argument("object_path", metavar="OBJECT.usda", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--task", default=None, help="Task of the annotation (default: its first task).")
@click.option("--num", "-n", type=click.IntRange(min=1), default=64, show_default=True, help="Number of grasps.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Grasp set to write (.npz, docs/formats.md).")
@click.option("--mode", type=click.Choice(["functional", "stable"]), default="functional", show_default=True,
              help="functional: follow the task's codes; stable: force closure, no code.")
@click.option("--device", default="cpu", show_default=True, help="torch device: cpu, cuda, cuda:1, ...")
@click.option("--steps", type=click.IntRange(min=1), default=None, help="Optimisation steps (default: 200).")
@click.option("--targets", type=click.Choice(["closing", "contact"]), default="closing", show_default=True,
              help="The set's pre-grasp and squeeze: the planners' targets along the closing direction, or the "
                   "earlier contact targets (half way open, contacts 4 mm inward; docs/synthesis.md).")
@quiet_option
@force_option
def command(object_path, task, num, seed, output, mode, device, steps, targets, quiet, force):
    """Synthesise NUM grasps of the hand on OBJECT.usda and save them, best first, with metrics."""
    from touchgrasp.dataset import load
    from touchgrasp.io import check_writable
    from touchgrasp.quality import GraspReport
    from touchgrasp.synthesis import SynthesisConfig, synthesize

    check_writable(output, force)
    ann = load(object_path)
    gs = synthesize(ann, task, num=num, seed=seed, mode=mode, device=device, steps=steps,
                    progress=not quiet, annotation_path=str(object_path),
                    config=SynthesisConfig(targets=targets))  # fmt: skip
    gs.save(output, overwrite=force)
    if not quiet:
        report = GraspReport.from_metrics(gs.metrics, gs.q, object=gs.object, task=gs.task, method=gs.method)
        click.echo(report.table())
    click.echo(f"wrote {len(gs)} grasps to {output}")
