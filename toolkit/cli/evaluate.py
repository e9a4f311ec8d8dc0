"""`touchgrasp evaluate`: execute a grasp set (or a folder of them) in SAPIEN and write the report
(JSON + CSV; for a folder, one report per set and summary.json)."""
from __future__ import annotations

import os
from pathlib import Path

import click

from touchgrasp.cli._common import force_option, quiet_option, seed_option


@click.command("evaluate")
@click.argument("grasps", type=click.Path(path_type=Path))
@click.option("--objects", "objects_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Folder of objects (annotation USD, mesh, or YCB-style folders) named as the grasp set's object.")
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="Report JSON; a CSV with one row per grasp is written beside it. For a folder of "
                   "grasp sets: a folder, receiving <set>.json/.csv per set and summary.json.")
@click.option("--csv", "csv_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Where to write the CSV instead (default: the report's name with .csv).")
@click.option("--workers", type=click.IntRange(min=0), default=None,
              help="Worker processes, one scene each (default: CPU count; 0 runs in this process).")
@click.option("--hand-urdf", type=click.Path(dir_okay=False, path_type=Path),
              help="Shadow Hand URDF (default: the shipped one).")
@click.option("--rest-exit/--full-duration", "rest_exit", default=True, show_default=True,
              help="Stop a held direction once the object is at rest under the load and cannot leave "
                   "the bounds before the end (the default), or run every direction for the full 2 s "
                   "(see docs/evaluation.md).")
@click.option("--first", type=click.IntRange(min=1), default=None,
              help="Evaluate only the first N grasps of each set (a set is ordered best first: "
                   "--first 1 gives the top-1's success).")
@click.option("--resume", is_flag=True,
              help="For a folder: keep the reports already in the output folder (same protocol, "
                   "seed, --first and grasp file) and run the other sets.")
@seed_option
@force_option
@quiet_option
def command(grasps, objects_dir, output, csv_path, workers, hand_urdf, rest_exit, first, resume, seed, force, quiet):
    """Execute every grasp of GRASPS (.npz, or a folder of them) in SAPIEN: close, squeeze, six
    external forces.

    Success: the object stays within 2 cm and 15 degrees of its grasped pose under a force of
    10 x mass along each of +-x, +-y, +-z (docs/evaluation.md states the protocol).
    """
    from touchgrasp.grasps import GraspSet
    from touchgrasp.io import check_writable, file_sha256
    from touchgrasp.sim import SimConfig, SimulationError, evaluate_grasps, find_object, load_sim_object, write_report
    from touchgrasp.shapes import PROVENANCE_KEY as SHAPE_KEY, ShapeMismatchError
    from touchgrasp.usd.inputs import bundled_objects_dir  # by name, as export-usd and review look them up

    config = SimConfig(rest_exit=bool(rest_exit))
    if grasps.is_dir():
        if csv_path is not None:
            raise SimulationError("--csv names one file: for a folder of grasp sets each CSV is written beside its report")
        _folder(grasps, objects_dir, output, workers, hand_urdf, config, first, resume, seed, force, quiet)
        return
    if resume:
        raise SimulationError("--resume is for a folder of grasp sets; one set is rerun with --force")
    check_writable(output, force)
    check_writable(csv_path or output.with_suffix(".csv"), force)
    gs = GraspSet.load(grasps)
    grasps_sha256 = file_sha256(grasps)  # before the run: a file rewritten meanwhile is not the one run
    if first is not None and first < len(gs):
        gs = gs.subset(list(range(first)))
    try:  # the file of the shape the set was planned on, not only of its name
        path = find_object(gs.object, gs.annotation, objects_dir, base=grasps.parent, default_dir=bundled_objects_dir(),
                           shape=gs.provenance.get(SHAPE_KEY))
    except ShapeMismatchError as e:
        raise ShapeMismatchError(f"{grasps}: {e}") from None
    if not quiet:
        click.echo(f"object {gs.object}: {path}", err=True)
    obj = load_sim_object(path, config, seed=seed)
    if workers is None:
        workers = max(1, min(os.cpu_count() or 1, len(gs)))
    report = evaluate_grasps(gs, obj, config, workers=workers, seed=seed, hand_urdf=hand_urdf,
                             progress=not quiet)
    report["grasps_sha256"] = grasps_sha256  # which grasp file it is of (as a folder's reports say)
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


def _folder(grasps_dir, objects_dir, out_dir, workers, hand_urdf, config, first, resume, seed, force, quiet):
    from touchgrasp.sim.folder import evaluate_folder
    from touchgrasp.usd.inputs import bundled_objects_dir

    def on_set(name, entry):
        if entry["error"]:
            click.echo(f"{name}: FAILED ({entry['error']})", err=True)
        elif not quiet:
            click.echo(f"{name}: {entry['num_success']} of {entry['num_grasps']} succeed, "
                       f"top-1 {'succeeds' if entry['top1_success'] else 'fails'}", err=True)

    result = evaluate_folder(grasps_dir, out_dir, objects_dir, config, workers=workers, seed=seed, hand_urdf=hand_urdf,
                             first=first, resume=resume, overwrite=force, on_set=on_set,
                             default_objects_dir=bundled_objects_dir())
    s = result["summary"]
    rate = "n/a" if s["success_rate"] is None else f"{100 * s['success_rate']:.1f}%"
    click.echo(f"{s['num_sets']} sets, {s['num_grasps']} grasps: success {s['num_success']} ({rate}), "
               f"top-1 {s['top1_success']} of {s['num_sets']} ({100 * s['top1_success_rate']:.1f}%)")
    click.echo(f"wrote {out_dir / 'summary.json'}")
    if s["num_failed_sets"]:
        failed = [x["name"] for x in result["sets"] if x["error"]]
        raise click.ClickException(f"{len(failed)} set(s) could not be run (counted as failures): {', '.join(failed)}")
