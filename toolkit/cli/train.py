"""`touchgrasp train`: train the grasp or segmentation network from a config."""
from __future__ import annotations

from pathlib import Path

import click

from touchgrasp.cli._common import force_option, quiet_option


@click.command("train")
@click.option("--config", "config", default=None, help="Config YAML path or bundled name (grasp, grasp_partial, grasp_pointnet2, seg, seg_category, ...).")
@click.option("--quick", is_flag=True, help="The quick variant (tiny model, few objects, CPU < 2 min): grasp_quick, or <config>_quick.")
@click.option("--out", "-o", type=click.Path(file_okay=False), default=None, help="Run folder (checkpoint.pt, metrics.csv). Default: runs/<config name>.")
@click.option("--data", "data", type=click.Path(exists=True), default=None, help="Folder of annotation USD files (with split.json), or a cloud bundle .npz (python -m touchgrasp.models.data), instead of the bundled dataset.")
@click.option("--seed", type=int, default=None, help="Random seed (default: the config's, 0).")
@click.option("--device", default="auto", show_default=True, help="auto, cpu or cuda.")
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="Override train.epochs.")
@click.option("--time-budget", "time_budget", type=float, default=None,
              help="Override train.time_budget_min (minutes of training; 0 = run the planned epochs).")
@click.option("--init", "init", type=click.Path(exists=True), default=None,
              help="Start from this checkpoint, run folder or weights file (the same model config) with a fresh optimiser and schedule: fine-tuning. Overrides train.init.")
@click.option("--functional-grasps", "functional_grasps", type=click.Path(exists=True, file_okay=False), default=None,
              help="Bank of stage 2's regression (loss.regression_stage2), e.g. a `stable_bank --mode network` of the --init weights: one distillation round. Overrides train.functional_grasps.")
@click.option("--set", "sets", multiple=True, metavar="SECTION.KEY=VALUE",
              help="Override one config key (the value read as YAML), e.g. --set loss.score_target=attraction; repeatable, applied after the flags above.")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last checkpoint.")
@click.option("--rerun", "rerun", type=click.Path(dir_okay=False), default=None, help="Also log the curves to this rerun recording (.rrd).")
@force_option
@quiet_option
def command(config, quick, out, data, seed, device, epochs, time_budget, init, functional_grasps, sets, resume, rerun, force,
            quiet):
    """Train a network; checkpoints every epoch, metrics per epoch to CSV.

    Under torchrun (DDP) the same command trains on every process:
    torchrun --nproc_per_node=2 -m touchgrasp.models.train --config grasp --out runs/grasp
    """
    from touchgrasp.models.config import ConfigError, bundled_names, load_config
    from touchgrasp.models.train import config_overrides, train

    if quick:
        name = "grasp" if config is None else Path(config).stem
        config = name if name.endswith("_quick") else f"{name}_quick"
        if config not in bundled_names():
            raise ConfigError(f"--quick: no bundled config {config!r}; bundled: {', '.join(bundled_names())}")
    if config is None:
        raise click.UsageError("give --config (a YAML path or a bundled name) or --quick")
    over = config_overrides(epochs=epochs, time_budget=time_budget, data=data, init=init,
                            functional_grasps=functional_grasps, sets=sets)
    cfg = load_config(config, over or None)
    out = out or str(Path("runs") / cfg["name"])
    r = train(cfg, out, seed=seed, device=device, resume=resume, force=force, quiet=quiet, rerun=rerun)
    last = r.history[-1] if r.history else {}
    click.echo(
        f"{r.checkpoint}: epoch {last.get('epoch', 0)}, total loss {last.get('loss/total', float('nan')):.4g}, "
        f"{r.samples_per_s:.1f} samples/s" + (f", peak GPU memory {r.peak_memory_mb:.0f} MiB" if r.peak_memory_mb else "")
    )
