"""`touchgrasp hand`: inspect the Shadow Hand model and write its URDF."""
from __future__ import annotations

from pathlib import Path

import click

from touchgrasp.cli._common import force_option


@click.group("hand")
def command() -> None:
    """The Shadow Hand: joints, links, parts; URDF files."""


@command.command("info")
@click.option("--urdf", "urdf", type=click.Path(dir_okay=False), default=None,
              help="Read this Shadow-Hand-like URDF instead of the shipped description.")  # fmt: skip
@click.option("--wrist", is_flag=True, help="Use the 24-joint vector (wrist included).")
def info(urdf: str | None, wrist: bool) -> None:
    """Print joints (order and limits), links, parts and sample counts."""
    import math

    from touchgrasp.hand import HandModel

    model = HandModel.from_urdf(urdf, wrist=wrist) if urdf else HandModel.shadow(wrist=wrist)
    click.echo(repr(model))
    click.echo(f"joints ({model.num_joints}):")
    for name, lo, hi in zip(model.joint_names, model.lower.tolist(), model.upper.tolist()):
        click.echo(f"  {name:6s} [{math.degrees(lo):7.1f}, {math.degrees(hi):6.1f}] deg")
    click.echo(f"coupled (J1 = J2) order ({len(model.reduced_joint_names)}): {' '.join(model.reduced_joint_names)}")
    click.echo(f"links ({model.num_links}): {' '.join(model.link_names)}")
    click.echo("parts:")
    for k, part in enumerate(model.parts):
        n_s = int((model.surface_part == k).sum())
        n_c = int((model.contact_part == k).sum())
        click.echo(f"  {part:16s} {'+'.join(model.part_links[part]):20s} surface {n_s:4d}  contacts {n_c:3d}")
    click.echo(f"named poses: {', '.join(model.named_pose_names)}")


@command.command("write-urdf")
@click.argument("out", type=click.Path(dir_okay=False), required=False)
@click.option("--wrist", is_flag=True, help="Root at the forearm with WRJ2/WRJ1 movable (24 joints).")
@click.option("--visuals", is_flag=True, help="Repeat the collision primitives as <visual> elements.")
@click.option("--shipped", is_flag=True, help="Regenerate the package's shipped files instead of OUT.")
@force_option
def write_urdf_cmd(out: str | None, wrist: bool, visuals: bool, shipped: bool, force: bool) -> None:
    """Write the hand's URDF (generated from the description table) to OUT."""
    from touchgrasp.errors import TouchgraspError
    from touchgrasp.hand.urdf import write_shipped_urdfs, write_urdf

    if shipped:
        for p in write_shipped_urdfs(overwrite=force):
            click.echo(str(p))
        return
    if out is None:
        raise TouchgraspError("write-urdf: give OUT (a .urdf path) or --shipped")
    click.echo(str(write_urdf(Path(out), wrist=wrist, overwrite=force, visuals=visuals)))
