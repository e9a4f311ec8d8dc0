"""`touchgrasp eval-model`: the seed's Table 1 and the functional metrics of a checkpoint."""
from __future__ import annotations

from pathlib import Path

import click

from touchgrasp.cli._common import force_option, quiet_option, seed_option, squeeze_options, squeeze_value


@click.command("eval-model")
@click.argument("checkpoint", type=click.Path(exists=True))
@click.option("--split", default="test", show_default=True, type=click.Choice(["train", "test", "all"]))
@click.option("--observation", type=click.Choice(["full", "partial"]), default=None, help="Observation mode (default: the one trained on).")
@click.option("--seg", "seg", type=click.Path(exists=True), default=None, help="Segmentation checkpoint: feed the grasp network predicted codes (end to end).")
@click.option("--data", "data", type=click.Path(exists=True), default=None, help="Folder of annotation USD files, or a cloud bundle .npz, instead of the bundled dataset.")
@click.option("--max-objects", type=click.IntRange(min=0), default=0, help="Evaluate the first N objects only (0 = all).")
@click.option("--refine", type=click.IntRange(min=0), default=0, show_default=True, help="Refine the network's grasps for N steps on the losses first (reported as such).")
@click.option("--optimise", type=click.IntRange(min=0), default=0, show_default=True, help="Hand the network's grasps to the synthesis optimiser for N steps (planner network+optimise, reported as such).")
# the rules of touchgrasp.models.pick.PICK_RULES, spelled out: importing it loads torch at start-up
@click.option("--pick", type=click.Choice(["score", "attraction", "qm", "closing", "learned"]), default=None,
              help="How each item's K grasps are ordered (and --grasps-out written): the network's score head, the lowest attraction on the input cloud, the highest force-closure QM on it, the hypotheses closing on it first by attraction, or learned, the learned pick of the cleared hypotheses (needs --clear and one input). Default: learned with --clear 1 and --jitter 0 with the annotation's codes and no --refine, on clouds of an observation with a shipped model (one input, a network the model can read: where it was confirmed, as the network planner picks), else score. Every rule's top-1 row is reported.")
@click.option("--pick-model", "pick_model", type=click.Path(exists=True, dir_okay=False), default=None,
              help="The learned pick's model file (python -m touchgrasp.models.ranker_fit fit), fitted on the clouds of --observation. Default: the shipped one of that observation.")
@click.option("--draws", type=click.IntRange(min=1), default=1, show_default=True,
              help="Separate inputs per item (a fresh rotation about gravity and point sample each), each picked from on its own: top-1 rates on items x draws grasps.")
@click.option("--inputs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Test-time augmentation: each draw of an item is N inputs (other rotations and samples) whose hypotheses are pooled before the pick.")
@click.option("--grasps-out", type=click.Path(file_okay=False), default=None, help="Write each item's grasps as <object>__<task>.npz here (for `touchgrasp evaluate`: SAPIEN success).")
@squeeze_options
@click.option("--clear", "clear_mm", type=click.FloatRange(min=0), default=None,
              help="Move every grasp out of its input cloud to within MM first (the network planner's clearing, which touchgrasp predict does by default; reported as such, +clear). Default: off, the network's grasps as predicted.")
@click.option("--jitter", "jitter_mm", type=click.FloatRange(min=0), default=None,
              help="Std of the noise added to each input point, mm. Default: the training config's data.jitter (2 mm for the shipped network), as every reported table; 0 gives the clean clouds touchgrasp predict feeds. The metrics are always on the mesh.")
@click.option("--contacts-per-part", "contacts_per_part", type=click.IntRange(min=1), default=1, show_default=True,
              help="Contacts of each hand part kept for QM, the nearest first. 1 is the protocol's, as every reported table and target; more model a link lying on the surface as several contact points, not one (ε only grows). Not with --grasps-out, whose sets carry the protocol's metrics.")
@click.option("--device", default="auto", show_default=True)
@click.option("--out", "-o", type=click.Path(dir_okay=False), default=None, help="Write OUT.md and OUT.json.")
@seed_option
@force_option
@quiet_option
def command(checkpoint, split, observation, seg, data, max_objects, refine, optimise, pick, pick_model, draws, inputs, grasps_out, squeeze,
            protocol_squeeze, clear_mm, jitter_mm, contacts_per_part, device, out, seed, force, quiet):
    """Evaluate CHECKPOINT (a checkpoint.pt, its run folder, or shipped weights) on a split."""
    from touchgrasp.models import evaluate as ev
    from touchgrasp.models.train import load_checkpoint

    if (squeeze is not None or protocol_squeeze) and grasps_out is None:
        raise click.UsageError("--squeeze and --protocol-squeeze set the targets of the --grasps-out sets; pass --grasps-out")
    squeeze = squeeze_value(squeeze, protocol_squeeze)
    if out:
        ev.report_paths(out, force)  # refused before the evaluation, not after it
    ck = load_checkpoint(checkpoint)
    # the bundled dataset unless --data names another: the path a run was trained from (often
    # a cloud bundle of that machine) need not exist where its weights are evaluated
    source = str(data) if data is not None else "bundled"
    kind = ck["config"]["model"]["kind"]
    if kind == "grasp":
        rep = ev.evaluate_grasp(ck_path(checkpoint), split, observation=observation, seg_checkpoint=seg, device=device,
                                seed=seed, source=source, max_objects=max_objects, quiet=quiet,
                                refine_steps=refine, optimise_steps=optimise, grasps_out=grasps_out, overwrite=force,
                                pick=pick, draws=draws, inputs=inputs, squeeze=squeeze, clear_mm=clear_mm,
                                jitter_mm=jitter_mm, pick_model=pick_model, contacts_per_part=contacts_per_part)
    else:
        if clear_mm is not None:
            raise click.UsageError(f"--clear moves grasps: {checkpoint} is a {kind} network")
        if pick is not None or pick_model is not None:
            raise click.UsageError(f"--pick and --pick-model order grasps: {checkpoint} is a {kind} network")
        if contacts_per_part != 1:
            raise click.UsageError(f"--contacts-per-part sets the QM of grasps: {checkpoint} is a {kind} network")
        rep = ev.evaluate_seg(ck_path(checkpoint), split, observation=observation, device=device, seed=seed,
                              source=source, max_objects=max_objects, quiet=quiet, jitter_mm=jitter_mm)
    click.echo(ev.report_markdown([rep]), nl=False)
    if out:
        md, js = ev.write_reports([rep], out, overwrite=force)
        click.echo(f"wrote {md} and {js}")


def ck_path(p: str) -> Path:
    return Path(p)
