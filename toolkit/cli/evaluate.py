"""`touchgrasp evaluate`: execute a grasp set in SAPIEN and write the report (JSON + CSV)."""
from __future__ import annotations

import os
from pathlib import Path

import click

from touchgrasp.cli._common import force_option, quiet_option, seed_option


@click.command("evaluate")
@click.argument("grasps", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--objects", "objects_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Folder of objects (annotation USD, mesh, or YCB-style folders) named as the grasp set's object.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Report JSON; a CSV with one row per grasp is written beside it.")
@click.option("--csv", "csv_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Where to write the CSV instead (default: the report's name with .csv).")
@click.option("--workers", type=int, default=None,
              help="Worker processes, one scene each (default: CPU count; 0 runs in this process).")
@click.option("--hand-urdf", type=click.Path(dir_okay=False, path_type=Path),
              help="Shadow Hand URDF (default: the shipped one).")
@click.option("--rest-exit/--full-duration", "rest_exit", default=True, show_default=True,
              help="Stop a held direction once the object is at rest under the load and cannot leave "
                   "the bounds before the end (the default), or run every direction for the full 2 s "
                   "(see docs/evaluation.md).")
@seed_option
@force_option
@quiet_option
def command(grasps, objects_dir, output, csv_path, workers, hand_urdf, rest_exit, seed, force, quiet):
    """Execute every grasp of GRASPS (.npz) in SAPIEN: close, squeeze, six external forces.

    Success: the object stays within 2 cm and 15 degrees of its grasped pose under a force of
    10 x mass along each of +-x, +-y, +-z (docs/evaluation.md states the protocol).
    """
    from touchgrasp.grasps import GraspSet
    from touchgrasp.io import check_writable
    from touchgrasp.sim import SimConfig, evaluate_grasps, find_object, load_sim_object, write_report

    check_writable(output, force)
    check_writable(csv_path or output.with_suffix(".csv"), force)
    gs = GraspSet.load(grasps)
    config = SimConfig(rest_exit=bool(rest_exit))
    path = find_object(gs.object, gs.annotation, objects_dir, base=grasps.parent)
    if not quiet:
        click.echo(f"object {gs.object}: {path}", err=True)
    obj = load_sim_object(path, config, seed=seed)
    if workers is None:
        workers = max(1, min(os.cpu_count() or 1, len(gs)))
    report = evaluate_grasps(gs, obj, config, workers=workers, seed=seed, hand_urdf=hand_urdf,
                             progress=not quiet)
    written = write_report(report, output, csv_path, overwrite=force)
    s = report["summary"]

    def pct(x):
        return "n/a" if x is None else f"{100 * x:.1f}%"

    click.echo(f"{int(s['num_grasps'])} grasps, {int(s['num_errors'])} errors: success {pct(s['success_rate'])}, "
               f"QM>0 (sim) {pct(s['sim_qm_positive_rate'])}, mean QM (sim) {s['mean_sim_qm']}, "
               f"code satisfaction (sim) {s['sim_code_satisfaction']}, "
               f"mean penetration {s['mean_sim_penetration_mm']} mm")
    if "qm_positive_rate" in s:
        click.echo(f"analytic: QM>0 {pct(s['qm_positive_rate'])}, mean QM {s['mean_qm']}")
    for p in written:
        click.echo(f"wrote {p}")
