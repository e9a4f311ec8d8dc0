"""`touchgrasp review`: a grasp set in rerun (object areas, hand, distances, contacts, metrics)."""
from __future__ import annotations

import click

from touchgrasp.cli._common import force_option, quiet_option


@click.command("review")
@click.argument("grasps", type=click.Path(dir_okay=False))
@click.option("--report", type=click.Path(dir_okay=False), default=None,
              help="report.json of `touchgrasp evaluate`: simulated contacts and results.")
@click.option("--objects", "objects_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of annotated objects (default: the grasp file's annotation, then the bundled objects).")
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None, help="Recording to write (.rrd).")
@click.option("--spawn", is_flag=True, help="Show the review in a live rerun viewer.")
@click.option("--friction-cones", is_flag=True, help="Draw the friction cone of every contact.")
@click.option("--analytic-contacts", is_flag=True,
              help="Also draw the quality check's contacts (hand within 5 mm of the surface), by part.")
@click.option("--hand-meshes", type=click.Path(), default=None,
              help="A Shadow Hand URDF (or its folder) whose meshes replace the shipped primitives.")
@click.option("--mu", type=float, default=0.5, show_default=True, help="Friction coefficient of the cones.")
@force_option
@quiet_option
def command(grasps, report, objects_dir, output, spawn, friction_cones, analytic_contacts, hand_meshes, mu, force,
            quiet) -> None:
    """Review GRASPS (.npz) in rerun: write -o review.rrd (open it with `rerun review.rrd`)
    or --spawn a viewer."""
    from touchgrasp.errors import TouchgraspError
    from touchgrasp.grasps import GraspSet
    from touchgrasp.usd.inputs import load_annotation, read_report
    from touchgrasp.viewers import pose_hand, write_review
    from touchgrasp.viewers.review import analytic_contacts as quality_contacts

    if output is None and not spawn:
        raise TouchgraspError("review: give -o review.rrd or --spawn")
    if output is not None:
        from touchgrasp.io import check_writable

        check_writable(output, force)  # before the work, not after it
    gs = GraspSet.load(grasps)
    ann = load_annotation(gs, grasps, objects_dir)
    contacts, metrics, notes = (None, None, None)
    if report:
        contacts, metrics, notes = read_report(report, gs, grasps_path=grasps)
    analytic = quality_contacts(gs, ann) if analytic_contacts else None
    out = write_review(output, gs, ann, hand=pose_hand(gs, meshes=hand_meshes), contacts=contacts,
                       metrics=metrics, notes=notes, analytic=analytic, friction_cones=friction_cones,
                       mu=mu, spawn=spawn, overwrite=force, progress=not quiet)
    if out is not None:
        click.echo(f"wrote {out}: {len(gs)} grasps of {gs.object!r} ({gs.task}); open it with: rerun {out}")
