"""`touchgrasp rehearse`: reorder grasp sets by a rehearsal in SAPIEN on the shape rebuilt from a
full cloud of each object (touchgrasp.sim.rehearsal)."""
from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from touchgrasp.cli._common import force_option, quiet_option, seed_option


@click.command("rehearse")
@click.argument("grasps", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="The rehearsed set (.npz); for a folder of sets, a folder receiving them under their names.")
@click.option("--objects", "objects_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Folder of objects named as the sets' objects (default: each set's annotation, then the bundled ones).")
@click.option("-n", "want", type=click.IntRange(min=1), default=1, show_default=True,
              help="Try the grasps in order until this many hold on the rebuilt shape; they come first.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Simulation processes of the one pool: grasps run at a time, in the set's order.")
@click.option("--resume", is_flag=True,
              help="For a folder: keep the sets already rehearsed from the same files with the same -n, --seed, --firm and --clouds "
                   "(and the same objects: not checked); sets that had no shape, or whose every simulation failed, "
                   "are tried again.")
@click.option("--firm", "firm", type=float, default=None, metavar="DEG",
              help="Count a grasp as held only where the rebuilt shape turned by no more than DEG degrees under the "
                   "protocol's forces; looser holds come after the firm ones (docs/models.md, \"Rehearsal before "
                   "execution\"). Default: off.")
@click.option("--clouds", "clouds", type=click.IntRange(min=1), default=1, show_default=True, metavar="N",
              help="Count a grasp as held only where it also holds on the shapes rebuilt from N - 1 other full clouds of "
                   "the object (cloud seeds --seed + 1 ...). 1: the rehearsal's shape alone.")
@seed_option
@force_option
@quiet_option
def command(grasps, output, objects_dir, want, workers, resume, firm, clouds, seed, force, quiet):
    """Try each set's grasps, best first, in simulation on a shape rebuilt from a full cloud of the
    object (2,048 surface points with normals; Poisson, CoACD, the simulation protocol) and put
    the first N that hold there first (with --firm, the first N that hold firmly, then the
    looser holds), the others after them in their order. With --clouds N, a grasp counts as
    held only where it also holds on the shapes of N - 1 other clouds of the object. Sets
    planned from single views are refused.

    The cloud stands for a full scan: the true mesh is not simulated. Execute the result with
    `touchgrasp evaluate OUT --first 1`.
    """
    from touchgrasp.io import check_writable
    from touchgrasp.sim.rehearsal import failed_checks, rehearse_file, rehearse_folder
    from touchgrasp.sim.scene import SimulationError
    from touchgrasp.usd.inputs import bundled_objects_dir

    def say(name, gs):
        if quiet:
            return
        h = gs.metrics["rehearsal_holds"]
        if not np.isfinite(h).any():
            click.echo(f"{name}: no shape could be rebuilt; the order is kept", err=True)
        else:
            firmly = f" ({int((gs.metrics['rehearsal_firm'] == 1).sum())} within {firm:g} degrees)" if firm is not None else ""
            failed = failed_checks(gs)
            checked = f" ({failed} more held there but not on every other cloud's shape)" if failed else ""
            click.echo(f"{name}: {int((h == 1).sum())} of {int(np.isfinite(h).sum())} tried hold on the rebuilt shape"
                       + firmly + checked, err=True)

    if grasps.is_dir():
        total = len(list(grasps.glob("*.npz")))
        written = rehearse_folder(grasps, output, objects_dir, want, None, workers, seed, resume, force,
                                  bundled_objects_dir(), say, firm, clouds)
        click.echo(f"wrote {len(written)} rehearsed sets to {output}" +
                   (f" ({total - len(written)} already there kept)" if total > len(written) else ""))
        return
    if resume:
        raise SimulationError("--resume is for a folder of grasp sets; one set is rerun with --force")
    if output.exists() and output.resolve() == grasps.resolve():
        raise SimulationError(f"{output}: the rehearsed set would replace the set it is made from; choose another file")
    if output.suffix != ".npz":
        raise SimulationError(f"{output}: a grasp set is written as .npz")
    check_writable(output, force)
    gs = rehearse_file(grasps, objects_dir, want, None, workers, seed, bundled_objects_dir(), firm_rotation_deg=firm, clouds=clouds)
    say(grasps.stem, gs)
    gs.save(output, overwrite=force)
    click.echo(f"wrote {output}")
