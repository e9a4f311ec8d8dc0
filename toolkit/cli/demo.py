"""`touchgrasp demo`: the whole pipeline on the bundled data, in one command (`make demo`).

Stages (each a call into the library; the output folder gets one file per stage):

1. object    the bundled annotation of ``--object`` (a name, or a category: its first bundled
             object, else a procedural one), validated; OUT/object.usda
2. grasps    the shipped network when its weights reach the seed's test row (their stored metrics),
             else the optimiser
             (``--planner`` chooses); OUT/grasps.npz
3. evaluate  SAPIEN execution under the protocol of docs/evaluation.md; OUT/report.json
4. export    OUT/scene.usda (every grasp a variant, approach → close)
5. review    OUT/review.rrd (rerun)
6. picture   OUT/best_grasp.png (matplotlib, offscreen)

then two tables: one line per grasp (the simulation's verdict beside the grasp file's own
metrics) and one per stage (seconds, result). Defaults: the bundled electric drill
``electric_drill_000``, task ``use`` (index finger on the trigger, the other fingers and the
palm around the handle), 8 grasps, seed 0. The stages are plain functions of this module,
each a few calls into the library, so a script can run any of them on its own.
"""
from __future__ import annotations

import time
from pathlib import Path

import click
import numpy as np

from touchgrasp.cli._common import force_option, quiet_option, seed_option

DEFAULT_OBJECT = "electric_drill_000"
DEFAULT_TASK = "use"
DEFAULT_NUM = 8
OUTPUTS = ("object.usda", "grasps.npz", "report.json", "report.csv", "scene.usda", "review.rrd", "best_grasp.png")


def _has(module: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


class _Stages:
    """Runs the stages, timing each, and keeps the rows of the final table."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.rows: list[tuple[str, str, float]] = []

    def run(self, name: str, fn, *args, **kwargs):
        if not self.quiet:
            click.echo(f"[{len(self.rows) + 1}] {name} ...", err=True)
        t0 = time.perf_counter()
        result, note = fn(*args, **kwargs)
        self.rows.append((name, note, time.perf_counter() - t0))
        return result

    def skip(self, name: str, why: str) -> None:
        self.rows.append((name, f"skipped: {why}", 0.0))


# ------------------------------------------------------------------------------------- stages
def stage_object(out: Path, name: str, task: str | None, seed: int, force: bool):
    """The annotated object: a bundled one by name (or the first of a category), else a
    procedural one of that category."""
    from touchgrasp import annotations, objects
    from touchgrasp.dataset import save
    from touchgrasp.errors import AnnotationError

    names = annotations.object_names()
    if name not in names:
        of_category = [n for n in names if n.rsplit("_", 1)[0] == name]
        if of_category:
            name = of_category[0]
    if name in names:
        ann, source = annotations.load(name), "the bundled dataset"
    elif name in objects.list_categories():
        ann, source = objects.generate(name, seed=seed), f"a procedural {name} (seed {seed})"
    else:
        raise AnnotationError(
            f"no bundled object {name!r} and no category of that name; bundled objects: "
            f"{', '.join(names[:6])}, ... (touchgrasp dataset --help); categories: "
            + ", ".join(objects.list_categories())
        )
    problems = ann.problems()
    if problems:
        raise AnnotationError(f"object {ann.name!r}: " + "; ".join(problems))
    t = ann.task(task)
    path = save(ann, out / "object.usda", overwrite=force)
    note = f"{ann.name} from {source}: {ann.num_faces} faces, task {t.name!r}, {len(t.areas)} areas"
    return (ann, t.name, path), note


def area_table(ann, task: str) -> list[str]:
    areas = np.array([0.0] * len(ann.task(task).areas))
    tri = ann.vertices[ann.faces]
    face_area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    lines = [f"  {'area':<14} {'faces':>6} {'share':>6}  code"]
    total = face_area.sum()
    for i, a in enumerate(ann.task(task).areas):
        areas[i] = face_area[a.faces].sum()
        lines.append(f"  {a.name:<14} {a.faces.size:>6} {100 * areas[i] / total:>5.1f}%  {a.code}  "
                     f"{a.code.explain().split(': ', 1)[1]}")
    return lines


def stage_grasps(out: Path, ann, task: str, num: int, seed: int, steps: int | None, planner: str,
                 force: bool, quiet: bool):
    """Grasps from the shipped network (the ``network`` planner) when its fully trained weights
    are present, else from the optimiser (``planner`` auto), or from the one named."""
    from touchgrasp.errors import TouchgraspError

    if planner == "network" and not _network_available():
        raise TouchgraspError("--planner network: no shipped grasp-network weights in this installation")
    if planner == "network" or (planner == "auto" and _network_trained()):
        from touchgrasp import planners

        grasps = planners.make("network").plan(planners.Observation(annotation=ann, task=task), num=num, seed=seed)
    else:
        # Called directly rather than through the "optimise" planner: the demo shows its progress.
        from touchgrasp.synthesis import synthesize

        grasps = synthesize(ann, task, num=num, seed=seed, steps=steps, progress=not quiet)
    grasps.annotation = "object.usda"
    path = grasps.save(out / "grasps.npz", overwrite=force)
    return grasps, f"{len(grasps)} grasps by {grasps.method} -> {path.name}"


def _network_available() -> bool:
    try:
        from touchgrasp.models import weights

        weights.shipped("grasp")
        import touchgrasp.models.predict  # noqa: F401  (registers the "network" planner)
    except Exception:  # no weights shipped (or the models package absent): the optimiser runs
        return False
    return True


# The seed's test row with pre-training (Table 1): the network must reach it, in the test-split
# metrics stored with its weights, before the demo shows its grasps instead of the optimiser's.
SEED_TEST_ROW = {"mean_doc_cm": 1.06, "qm_positive_rate": 0.80}


def _network_trained() -> bool:
    """True when the shipped weights' own test-split figures (raw network, full clouds,
    ground-truth codes, stored in their metadata by `touchgrasp.models.weights --metrics`)
    reach the seed's test row. Weights that do not (the interim CPU model; a GPU run short of
    the targets) still serve `touchgrasp predict`, but `--planner auto` takes the optimiser."""
    if not _network_available():
        return False
    import json

    from safetensors import safe_open

    from touchgrasp.models import weights

    with safe_open(str(weights.shipped("grasp")), "pt") as f:
        rows = json.loads((f.metadata() or {}).get("metrics", "[]") or "[]")
    for row in rows if isinstance(rows, list) else []:
        # the protocol's QM only (a row of more contacts a part reads higher: eval-model --contacts-per-part)
        if (row.get("split"), row.get("observation"), row.get("codes"), row.get("qm_contacts_per_part", 1)) == \
                ("test", "full", "ground truth", 1):
            m = row.get("metrics", {})
            return (m.get("mean_doc_cm", float("inf")) <= SEED_TEST_ROW["mean_doc_cm"]
                    and m.get("qm_positive_rate", 0.0) >= SEED_TEST_ROW["qm_positive_rate"])  # fmt: skip
    return False


def _planner_available() -> bool:
    return _network_available() or _has("touchgrasp.synthesis")


def stage_evaluate(out: Path, object_path: Path, grasps, seed: int, force: bool, quiet: bool):
    import os

    from touchgrasp.sim import SimConfig, evaluate_grasps, load_sim_object, write_report

    config = SimConfig()
    obj = load_sim_object(object_path, config, seed=seed)
    workers = max(1, min(os.cpu_count() or 1, len(grasps), 2))
    report = evaluate_grasps(grasps, obj, config, workers=workers, seed=seed, progress=not quiet)
    write_report(report, out / "report.json", overwrite=force)
    s = report["summary"]
    rate = "n/a" if s["success_rate"] is None else f"{100 * s['success_rate']:.0f}%"
    return report, f"success {rate} of {int(s['num_grasps'])}, {int(s['num_errors'])} errors -> report.json"


def stage_export(out: Path, grasps, ann, force: bool, quiet: bool):
    from touchgrasp.usd import export_scene
    from touchgrasp.usd.inputs import as_grasp_contacts, read_report
    from touchgrasp.viewers.review import analytic_contacts

    contacts = None
    gs = grasps
    if (out / "report.json").is_file():
        contacts, metrics, _ = read_report(out / "report.json", grasps)
        gs = grasps.subset(np.arange(len(grasps)))
        gs.metrics.update(metrics)
    source = "simulation"
    if contacts is None:
        contacts, source = as_grasp_contacts(analytic_contacts(grasps, ann)), "analytic"
    path = export_scene(out / "scene.usda", gs, ann, contacts=contacts, contact_source=source, physics=True,
                        overwrite=force, progress=not quiet)
    return path, f"{len(grasps)} variants, physics -> {path.name}"


def stage_review(out: Path, grasps, ann, force: bool, quiet: bool):
    from touchgrasp.usd.inputs import read_report
    from touchgrasp.viewers import pose_hand, write_review
    from touchgrasp.viewers.review import analytic_contacts

    contacts = metrics = notes = None
    if (out / "report.json").is_file():
        contacts, metrics, notes = read_report(out / "report.json", grasps)
    analytic = analytic_contacts(grasps, ann)
    path = write_review(out / "review.rrd", grasps, ann, hand=pose_hand(grasps), contacts=contacts,
                        metrics=metrics, notes=notes, analytic=analytic, overwrite=force, progress=not quiet)
    # The picture marks the simulated contacts, or the quality check's when the report has none.
    return (path, contacts if contacts is not None else analytic), f"{len(grasps)} grasps -> {path.name}"


def grasp_table(grasps, report, best: int) -> list[str]:
    """One line per grasp: the simulation's verdict next to the grasp file's own metrics."""
    def fmt(v, spec=".3f"):
        if v is None or (isinstance(v, float) and not np.isfinite(v)):
            return "-"
        if isinstance(v, bool):
            return "yes" if v else "no"
        return format(float(v), spec)

    own = [k for k in ("doc_cm", "qm", "penetration_mm", "code_satisfaction", "loss_total", "pick_utility")
           if k in grasps.metrics]
    head = f"{'grasp':>5} {'success':>7} {'eps_sim':>8} {'pen_mm':>7} {'code_sat':>8}"
    head += "".join(f" {k:>12}" for k in own)
    lines = [head]
    entries = report["grasps"] if report is not None else [{} for _ in range(len(grasps))]
    for i, g in enumerate(entries):
        row = (f"{i:>5} {fmt(g.get('success')) if 'success' in g else '-':>7} {fmt(g.get('epsilon_sim')):>8} "
               f"{fmt(g.get('penetration_mm'), '.1f'):>7} {fmt(g.get('code_satisfaction'), '.2f'):>8}")
        row += "".join(f" {fmt(grasps.metrics[k][i]):>12}" for k in own)
        lines.append(row + ("   <- picture" if i == best else ""))
    return lines


def best_index(grasps, report) -> int:
    """The first (best-ranked) grasp that succeeded in simulation, else the first."""
    if report is not None:
        for g in report["grasps"]:
            if g.get("success"):
                return int(g["index"])
    return 0


def stage_picture(out: Path, ann, task: str, grasps, index: int, contacts, force: bool):
    from touchgrasp.viewers.picture import profile_views, render_grasp

    hand_mesh = None
    views = ((20, -60), (15, 30))
    title = f"{ann.name} / {task}"
    if grasps is not None:
        from touchgrasp.viewers.review import pose_hand

        posed = pose_hand(grasps.subset([index]))
        Vs, Fs, off = [], [], 0
        for j, link in enumerate(posed.link_names):
            # The forearm would fill the frame; the picture is about the hand on the object.
            if link not in posed.link_meshes or link == "forearm":
                continue
            V, F = posed.link_meshes[link]
            M = posed.link_poses[0, j]
            Vs.append(V @ M[:3, :3].T + M[:3, 3])
            Fs.append(F + off)
            off += len(V)
        hand_mesh = (np.concatenate(Vs), np.concatenate(Fs))
        views = profile_views(posed.link_poses[0, posed.link_names.index("palm")])
        title += f" — grasp {index}: {grasps.code}"
    path = render_grasp(out / "best_grasp.png", ann, task, hand_mesh,
                        None if contacts is None else contacts.points, title, views=views, overwrite=force)
    return path, str(path.name)


# ---------------------------------------------------------------------------------------- cli
@click.command("demo")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--object", "object_name", default=DEFAULT_OBJECT, show_default=True,
              help="A bundled object's name, or a category (its first bundled object, else a procedural one).")
@click.option("--task", default=DEFAULT_TASK, show_default=True,
              help="Task of the object (its code drives the grasps).")
@click.option("--num", default=DEFAULT_NUM, show_default=True, type=click.IntRange(1, 256), help="Grasps to make.")
@click.option("--planner", type=click.Choice(["auto", "network", "optimise"]), default="auto", show_default=True,
              help="auto: the shipped network when its stored test metrics reach the seed's row, else the optimiser.")
@click.option("--steps", type=click.IntRange(1, None), default=None,
              help="Optimiser steps (default: the optimiser's own; fewer is faster and rougher).")
@seed_option
@force_option
@quiet_option
def command(out_dir, object_name, task, num, planner, steps, seed, force, quiet) -> None:
    """Run the pipeline on one bundled object: annotate/load, synthesise, evaluate in SAPIEN,
    export USD, review in rerun, draw the best grasp; print a summary table."""
    from touchgrasp.errors import TouchgraspError

    out = Path(out_dir)
    existing = [name for name in OUTPUTS if (out / name).exists()]
    if existing and not force:
        # Checked before any work: a run of minutes must not fail at its last stage.
        raise TouchgraspError(f"{out}: holds {', '.join(existing)} from an earlier run; pass --force "
                              "to replace them, or choose another --out")
    stages = _Stages(quiet)
    # the object and its task are resolved before anything is written: a refused name or task
    # leaves no folder behind (the object's file is the first write, and makes the folder)
    ann, task, _ = stages.run("object", stage_object, out, object_name, task, seed, force)
    out.mkdir(parents=True, exist_ok=True)
    for line in area_table(ann, task):
        click.echo(line) if not quiet else None
    grasps = report = contacts = None
    best = 0
    if not _planner_available():
        stages.skip("grasps", "no planner installed")
    else:
        grasps = stages.run("grasps", stage_grasps, out, ann, task, num, seed, steps, planner, force, quiet)
    if grasps is not None:
        if _has("touchgrasp.sim.batch") and _has("sapien"):
            report = stages.run("evaluate", stage_evaluate, out, out / "object.usda", grasps, seed, force, quiet)
        else:
            stages.skip("evaluate", "SAPIEN not installed")
        stages.run("export", stage_export, out, grasps, ann, force, quiet)
        _, contacts = stages.run("review", stage_review, out, grasps, ann, force, quiet)
        best = best_index(grasps, report)
    else:
        for name in ("evaluate", "export", "review"):
            stages.skip(name, "no grasps")
    stages.run("picture", stage_picture, out, ann, task, grasps, best,
               None if contacts is None else contacts[best], force)

    if grasps is not None:
        click.echo("")
        for line in grasp_table(grasps, report, best):
            click.echo(line)
    click.echo("")
    click.echo(f"{'stage':<10} {'seconds':>8}  result")
    for name, note, secs in stages.rows:
        click.echo(f"{name:<10} {secs:>8.1f}  {note}")
    click.echo(f"outputs in {out}/")
