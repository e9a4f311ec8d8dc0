"""Options shared by subcommands."""
from __future__ import annotations

import click

quiet_option = click.option("--quiet", "-q", is_flag=True, help="No progress bars.")
force_option = click.option("--force", is_flag=True, help="Overwrite existing output files.")
seed_option = click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")


def squeeze_options(f):
    """``--squeeze RAD`` / ``--protocol-squeeze``: the network planner's q_squeeze in the sets it
    writes (touchgrasp.sim.closing.squeeze_targets); read them with :func:`squeeze_value`."""
    from touchgrasp.sim.closing import PLANNER_SQUEEZE

    f = click.option("--protocol-squeeze", is_flag=True,
                     help="Write no q_pregrasp / q_squeeze: the simulation protocol's defaults apply.")(f)
    return click.option("--squeeze", type=float, default=None,
                        help="How far the fingers are commanded past each grasp along their closing direction, in rad of "
                             "each finger's most-moving joint (the set's q_squeeze; pre-grasp 0.2 open). Default: "
                             f"{PLANNER_SQUEEZE} (the simulation protocol's own, for sets without one, is 0.15).")(f)


def squeeze_value(squeeze, protocol_squeeze):
    """The ``squeeze`` argument of predict_grasps / evaluate_grasp from the two options."""
    from touchgrasp.sim.closing import PLANNER_SQUEEZE

    if protocol_squeeze and squeeze is not None:
        raise click.UsageError("--squeeze and --protocol-squeeze exclude each other")
    return None if protocol_squeeze else (PLANNER_SQUEEZE if squeeze is None else squeeze)
