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


def clear_options(f):
    """``--clear MM`` / ``--no-clear``: the network planner's clearing of its grasps before they
    are executed (touchgrasp.models.clearance); read them with :func:`clear_value`."""
    from touchgrasp.models.clearance import PLANNER_CLEAR_MM

    f = click.option("--no-clear", "no_clear", is_flag=True,
                     help="Keep the network's grasps where it placed them, however deep in the object.")(f)
    return click.option("--clear", "clear", type=float, default=None,
                        help="Move each grasp out of the object's cloud to within this depth (mm) before it is "
                             f"ranked and written. Default: {PLANNER_CLEAR_MM} mm (the network planner's).")(f)


def clear_value(clear, no_clear, optimise: int = 0):
    """The ``clear_mm`` argument of predict_grasps / evaluate_grasp from the two options; the
    optimiser (``optimise`` steps) repairs its own grasps, so none is cleared with it."""
    from touchgrasp.models.clearance import PLANNER_CLEAR_MM

    if no_clear and clear is not None:
        raise click.UsageError("--clear and --no-clear exclude each other")
    if optimise and clear is not None:
        raise click.UsageError("--clear is a step of the network planner; --optimise repairs its own grasps")
    if no_clear or optimise:
        return None
    return PLANNER_CLEAR_MM if clear is None else clear
