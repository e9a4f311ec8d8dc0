"""`touchgrasp predict`: grasps for an annotated object from the trained network (no training)."""
from __future__ import annotations

import click

from touchgrasp.cli._common import (clear_options, clear_value, force_option, quiet_option, seed_option, squeeze_options,
                                    squeeze_value)
from touchgrasp.models.config import RANK_TERMS


@click.command("predict")
@click.argument("object_path", metavar="OBJECT.usda", type=click.Path(exists=True, dir_okay=False))
@click.option("--task", default=None, help="Task of the annotation (default: its first task).")
@click.option("-n", "num", type=int, default=8, show_default=True, help="Number of grasps.")
@click.option("-o", "--out", "out", type=click.Path(dir_okay=False), required=True, help="Grasp set (.npz).")
@click.option("--checkpoint", type=click.Path(exists=True), default=None, help="Grasp network (default: the shipped weights).")
@click.option("--seg", "seg", type=click.Path(exists=True), default=None, help="Segmentation network: predict the codes from the bare cloud instead of reading the annotation's.")
@click.option("--observation", type=click.Choice(["full", "partial"]), default="full", show_default=True)
@click.option("--refine", type=click.IntRange(min=0), default=0, show_default=True, help="Refine the network's grasps for N steps on the semantic losses.")
@click.option("--optimise", "optimise", type=click.IntRange(min=0), default=0, show_default=True,
              help="Then run the synthesis optimiser's late schedule (contact settling, repair) for N steps from them.")
@click.option("--rank-by", "rank_by", type=click.Choice((*RANK_TERMS, "learned")), default=None,
              help="What orders the grasps, best first: a semantic loss term on the annotation (lowest first), qm, the force-closure ε on its mesh (highest first; grasps without closure after, by the total loss), or learned, the learned pick of the cleared grasps from the cloud alone (docs/models.md). Default: learned for unrefined grasps cleared at the default 1 mm of full clouds with the annotation's codes (where it was confirmed), else total.")
@click.option("--pick-model", "pick_model", type=click.Path(exists=True, dir_okay=False), default=None,
              help="The model file of --rank-by learned (python -m touchgrasp.models.ranker_fit fit), fitted on the clouds of --observation. Default: the shipped one of that observation. On single views learned is not the default ranking: give --rank-by learned too.")
@click.option("--max-object-depth", "max_object_depth", type=float, default=None,
              help="Put grasps whose object surface lies deeper than this many mm inside the hand's collision primitives "
                   "(object_penetration_mm) after the others: such grasps fail in simulation at placement; 5 is the "
                   "tested value (docs/models.md). Default: off.")
@click.option("--rehearse", is_flag=True,
              help="Then try the ranked grasps, best first, in SAPIEN on a shape rebuilt from a full cloud of the object "
                   "(Poisson, CoACD, the simulation protocol) until N hold there (with --rehearse-fallback, on the "
                   "shapes of two other clouds too: --rehearse-clouds), and put those first (full clouds only; "
                   "seconds to a minute an item; with --optimise, among the N optimised grasps; docs/models.md, "
                   "\"Rehearsal before execution\").")
@click.option("--rehearse-fallback", is_flag=True,
              help="With --rehearse: where fewer than N of the network's candidates hold on the rebuilt shapes, rehearse "
                   "the synthesis optimiser's grasps (8, 200 steps), then the network's after 100 optimiser steps, then "
                   "--rehearse-fallback-rounds more optimiser rounds, and put those that held next, the network's others "
                   "after them (the metric rehearsal_source: 0 network, 1 optimiser, 2 network+optimise, 3 … the "
                   "rounds). Confirmed for -n 1; not with --seg, --optimise, --refine or --max-object-depth.")
@click.option("--rehearse-firm", "rehearse_firm", type=float, default=None, metavar="DEG",
              help="With --rehearse: count a grasp as held (for N and for the fallback) only where the rebuilt shape "
                   "turned by no more than DEG degrees under the protocol's forces; looser holds come next. Default: off.")
@click.option("--rehearse-clouds", "rehearse_clouds", type=click.IntRange(min=1), default=None,
              metavar="N", help="With --rehearse: count a grasp as held only where it also holds on the shapes rebuilt "
                   "from N - 1 other full clouds of the object (N - 1 more shapes and up to N - 1 simulations for each hold; docs/models.md, "
                   "\"Rehearsal before execution\"). Default: 3 with --rehearse-fallback (confirmed with its rounds), "
                   "else 1: the rehearsal's shape alone.")
@click.option("--rehearse-fallback-rounds", "rehearse_fallback_rounds", type=click.IntRange(min=0), default=None,
              metavar="K",
              help="With --rehearse-fallback: where its two steps still leave fewer than N holds, rehearse K more rounds "
                   "of 16 optimiser grasps (seeds --seed + 1 … --seed + K; rehearsal_source 3 …) on the same shape, in "
                   "turn (docs/models.md, \"Rehearsal before execution\"). Default: 2; 0: the two steps alone.")
@squeeze_options
@clear_options
@click.option("--device", default="auto", show_default=True)
@seed_option
@force_option
@quiet_option
def command(object_path, task, num, out, checkpoint, seg, observation, refine, optimise, rank_by, pick_model, max_object_depth, rehearse, rehearse_fallback,
            rehearse_firm, rehearse_clouds, rehearse_fallback_rounds, squeeze, protocol_squeeze, clear, no_clear, device, seed, force, quiet):
    """Predict N grasps for OBJECT.usda and TASK; write them as a grasp set."""
    from touchgrasp.dataset import load
    from touchgrasp.io import check_writable
    from touchgrasp.models.predict import predict_grasps

    # refuse before the network runs, not after
    check_writable(out, overwrite=force)
    squeeze = squeeze_value(squeeze, protocol_squeeze)
    clear_mm = clear_value(clear, no_clear, optimise)
    ann = load(object_path)
    gs = predict_grasps(ann, task, num, checkpoint=checkpoint, seg_checkpoint=seg, observation=observation,
                        device=device, seed=seed, annotation_path=str(object_path), refine_steps=refine,
                        optimise_steps=optimise, rank_by=rank_by, max_object_depth_mm=max_object_depth,
                        squeeze=squeeze, clear_mm=clear_mm, pick_model=pick_model,
                        rehearse=rehearse, rehearse_fallback=rehearse_fallback,
                        rehearse_firm_deg=rehearse_firm, rehearse_clouds=rehearse_clouds,
                        rehearse_fallback_rounds=rehearse_fallback_rounds)  # fmt: skip
    gs.save(out, overwrite=force)
    if not quiet:
        click.echo(f"{out}: {len(gs)} grasps of {gs.object} / {gs.task} ({gs.method})")
