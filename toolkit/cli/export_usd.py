"""`touchgrasp export-usd`: a grasp set as one USD scene (object, hand, a variant per grasp)."""
from __future__ import annotations

import click

from touchgrasp.cli._common import force_option, quiet_option


@click.command("export-usd")
@click.argument("grasps", type=click.Path(dir_okay=False))
@click.option("--objects", "objects_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of annotated objects (default: the grasp file's annotation, then the bundled objects).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Scene file to write (.usda text or .usdc binary).")
@click.option("--report", type=click.Path(dir_okay=False), default=None,
              help="report.json of `touchgrasp evaluate`: adds the simulated contacts and results.")
@click.option("--analytic-contacts", is_flag=True,
              help="Without simulated contacts, store the quality check's (hand within 5 mm of the surface).")
@click.option("--physics", is_flag=True, help="Add UsdPhysics schemas (articulation, joints, drives, rigid bodies).")
@click.option("--hand-meshes", type=click.Path(), default=None,
              help="A Shadow Hand URDF (or its folder) whose meshes replace the shipped primitives.")
@click.option("--fps", type=float, default=24.0, show_default=True, help="timeCodesPerSecond of the animation.")
@force_option
@quiet_option
def command(grasps, objects_dir, output, report, analytic_contacts, physics, hand_meshes, fps, force, quiet) -> None:
    """Write GRASPS (.npz) as a USD scene: each grasp a variant of the `grasp` VariantSet,
    animated approach -> close; open it with usdview, Omniverse or Isaac Sim."""
    from touchgrasp.grasps import GraspSet
    from touchgrasp.usd import export_scene
    from touchgrasp.usd.inputs import load_annotation, read_report

    from touchgrasp.io import check_writable

    check_writable(output, force)  # before the work, not after it
    gs = GraspSet.load(grasps)
    ann = load_annotation(gs, grasps, objects_dir)
    contacts = None
    if report:
        contacts, metrics, _ = read_report(report, gs, grasps_path=grasps)
        gs.metrics.update(metrics)
    source = "simulation"
    if contacts is None and analytic_contacts:
        from touchgrasp.usd.inputs import as_grasp_contacts
        from touchgrasp.viewers.review import analytic_contacts as quality_contacts

        contacts, source = as_grasp_contacts(quality_contacts(gs, ann)), "analytic"
    out = export_scene(output, gs, ann, hand_meshes=hand_meshes, contacts=contacts, contact_source=source,
                       physics=physics, fps=fps, overwrite=force, progress=not quiet)
    click.echo(f"wrote {out}: {len(gs)} grasps of {gs.object!r} ({gs.task}) as variants of 'grasp'"
               + (", with physics" if physics else ""))
