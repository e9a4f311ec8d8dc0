"""Batch evaluation (touchgrasp.sim.batch) and `touchgrasp evaluate`: crash tolerance, determinism,
report files read back with json/csv."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

pytest.importorskip("sapien")
pytest.importorskip("coacd")

from test_sim import JOINTS, bottle_annotation, hand_made_grasp  # noqa: E402

from touchgrasp.grasps import GraspSet  # noqa: E402

FAST_DIRECTIONS = ["+x", "-z"]  # two of the six keep the pool tests short; the CLI runs all six


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TOUCHGRASP_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def ann(cache):
    return bottle_annotation()


@pytest.fixture(scope="module")
def bottle(ann):
    from touchgrasp.sim import sim_object

    return sim_object(ann.name, ann.vertices, ann.faces, annotation=ann)


def grasp_set(ann) -> GraspSet:
    """good, 5 cm away, good again moved 1 mm along the bottle, deep inside."""
    away = 0.05 * np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)
    offsets = [(0, 0, 0), away, (0.001, 0, 0), (0, -0.03, 0)]
    rows = [hand_made_grasp(o) for o in offsets]
    return GraspSet(
        object=ann.name, task="hold", code=ann.task("hold").area("body").code, joint_names=JOINTS,
        q=np.stack([r[1] for r in rows]), R=np.stack([r[2] for r in rows]),
        T=np.stack([r[3] for r in rows]), method="hand-made", seed=0,
        metrics={"qm": np.array([0.1, -1.0, 0.1, -1.0])},
    )


@pytest.fixture(scope="module")
def inline(ann, bottle):
    """The report computed in this process (workers=0)."""
    from touchgrasp.sim import evaluate_grasps

    return evaluate_grasps(grasp_set(ann), bottle, workers=0, seed=3, directions=FAST_DIRECTIONS)


@pytest.fixture(scope="module")
def pooled(ann, bottle):
    """The same through a pool of two workers, one of which segfaults while running grasp 1."""
    from touchgrasp.sim import evaluate_grasps

    return evaluate_grasps(
        grasp_set(ann), bottle, workers=2, seed=3, directions=FAST_DIRECTIONS, _crash_indices=[1]
    )


def test_report_matches_physics(inline):
    g = inline["grasps"]
    assert [x["index"] for x in g] == [0, 1, 2, 3]
    assert [x["error"] for x in g] == [None] * 4
    assert [x["success"] for x in g] == [True, False, True, False]
    assert g[1]["num_contacts"] == 0
    assert not g[3]["penetration_ok"]
    s = inline["summary"]
    assert s["num_grasps"] == 4 and s["num_errors"] == 0
    assert s["success_rate"] == 0.5 and s["success_rate_+x"] == 0.5
    assert s["qm_positive_rate"] == 0.5 and s["mean_qm"] == pytest.approx(-0.45)
    assert s["sim_penetration_le_1mm_rate"] == pytest.approx(np.mean([x["penetration_mm"] <= 1.0 for x in g]))
    assert s["sim_qm_positive_rate"] == pytest.approx(np.mean([x["epsilon_sim"] > 0 for x in g]))
    assert inline["per_grasp"]["success"] == [1.0, 0.0, 1.0, 0.0]
    assert inline["seed"] == 3 and inline["directions"] == FAST_DIRECTIONS
    assert inline["protocol"]["force_per_kg"] == 10.0 and inline["protocol"]["max_drift"] == 0.02
    assert inline["object"]["mass_source"] == "density"


def test_a_grasp_without_the_planners_qm_is_left_out_of_the_summary(ann, bottle, tmp_path):
    """A set combined from planners (predict's rehearsal fallback) has NaN where a grasp's planner
    computed no ε: the summary's QM figures are of the others, and the report is still written."""
    import dataclasses

    from touchgrasp.sim import evaluate_grasps, write_report

    gs = grasp_set(ann).subset([0, 2])
    qm = np.array([0.25, np.nan])
    gs = dataclasses.replace(gs, metrics=dict(gs.metrics, qm=qm))
    rep = evaluate_grasps(gs, bottle, workers=0, seed=3, directions=FAST_DIRECTIONS)
    assert rep["summary"]["mean_qm"] == pytest.approx(0.25) and rep["summary"]["qm_positive_rate"] == 1.0
    assert rep["summary"]["num_qm"] == 1 and rep["summary"]["num_grasps"] == 2
    write_report(rep, tmp_path / "r.json")
    assert json.loads((tmp_path / "r.json").read_text())["summary"]["mean_qm"] == pytest.approx(0.25)
    none = dataclasses.replace(gs, metrics=dict(gs.metrics, qm=np.full(2, np.nan)))
    assert evaluate_grasps(none, bottle, workers=0, seed=3, directions=FAST_DIRECTIONS)["summary"]["mean_qm"] is None


def test_same_seed_same_report(ann, bottle, inline):
    from touchgrasp.sim import evaluate_grasps

    again = evaluate_grasps(grasp_set(ann), bottle, workers=0, seed=3, directions=FAST_DIRECTIONS)
    assert json.dumps(again, sort_keys=True) == json.dumps(inline, sort_keys=True)


def test_killed_worker_costs_one_grasp(pooled, inline):
    g = pooled["grasps"]
    assert "SIGSEGV" in g[1]["error"] and not g[1]["success"]
    assert pooled["summary"]["num_errors"] == 1 and pooled["summary"]["num_evaluated"] == 3
    assert pooled["per_grasp"]["error"] == [0.0, 1.0, 0.0, 0.0]
    assert pooled["per_grasp"]["sim_qm"][1] is None
    # The other grasps, run by two workers (one of them a replacement), are exactly what the
    # undisturbed single-process run gives: the pool carries on and results do not depend on
    # which worker ran what.
    for i in (0, 2, 3):
        assert json.dumps(g[i], sort_keys=True) == json.dumps(inline["grasps"][i], sort_keys=True)


def test_write_report_json_and_csv_read_back(inline, tmp_path):
    from touchgrasp.errors import TouchgraspError
    from touchgrasp.sim import write_report

    pooled = inline
    out = tmp_path / "r.json"
    write_report(pooled, out)
    assert json.loads(out.read_text()) == json.loads(json.dumps(pooled))
    with open(tmp_path / "r.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["success"] for r in rows] == ["True", "False", "True", "False"]
    assert rows[1]["parts_in_contact"] == ""
    assert rows[0]["success_+x"] == "True" and rows[0]["success_+y"] == ""
    assert float(rows[0]["drift_m_-z"]) == pooled["grasps"][0]["directions"]["-z"]["drift_m"]
    with pytest.raises(TouchgraspError, match="exists"):
        write_report(pooled, out)
    # the quality package's report type reads it (meta / summary / per_grasp)
    from touchgrasp.quality.report import GraspReport

    gr = GraspReport.from_json(out)
    assert len(gr) == 4 and list(gr.per_grasp["success"]) == [1.0, 0.0, 1.0, 0.0]
    assert gr.summary["success_rate"] == 0.5 and gr.meta["stage"] == "simulation"
    assert json.loads(gr.meta["protocol"])["force_time"] == 2.0


def test_cli_evaluate(ann, tmp_path):
    from click.testing import CliRunner

    from touchgrasp.cli import cli
    from touchgrasp.dataset import store

    objects_dir = tmp_path / "objects"
    objects_dir.mkdir()
    store.save(ann, objects_dir / f"{ann.name}.usda")
    grasps = tmp_path / "g.npz"
    grasp_set(ann).subset([0, 1]).save(grasps)
    out = tmp_path / "report.json"
    args = ["evaluate", str(grasps), "--objects", str(objects_dir), "-o", str(out), "--workers", "0", "--quiet"]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    report = json.loads(out.read_text())
    assert [g["success"] for g in report["grasps"]] == [True, False]
    import hashlib

    assert report["grasps_sha256"] == hashlib.sha256(grasps.read_bytes()).hexdigest()  # of the file it ran
    assert set(report["grasps"][0]["directions"]) == {"+x", "-x", "+y", "-y", "+z", "-z"}
    with open(tmp_path / "report.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == 2
    # the annotation read back from USD carries the areas: code satisfaction is area-aware
    assert report["grasps"][0]["code_satisfaction"] > 0
    again = CliRunner().invoke(cli, args)
    assert again.exit_code == 2 and "exists" in again.output
    missing = CliRunner().invoke(cli, args[:3] + [str(tmp_path)] + args[4:] + ["--force"])
    assert missing.exit_code == 2 and ann.name in missing.output and "not found" in missing.output


def test_cli_full_duration_runs_every_direction_for_2s(ann, tmp_path):
    """--full-duration switches the early stop off: no direction records rest_exit_s and the
    report's protocol says so; by default the held directions stop early, same outcomes."""
    from click.testing import CliRunner

    from touchgrasp.cli import cli
    from touchgrasp.dataset import store

    objects_dir = tmp_path / "objects"
    objects_dir.mkdir()
    store.save(ann, objects_dir / f"{ann.name}.usda")
    grasps = tmp_path / "g.npz"
    grasp_set(ann).subset([0]).save(grasps)
    reports = {}
    for flag in ("--full-duration", "--rest-exit"):
        out = tmp_path / f"report{flag}.json"
        res = CliRunner().invoke(cli, ["evaluate", str(grasps), "--objects", str(objects_dir), "-o", str(out),
                                       "--workers", "0", "--quiet", flag])
        assert res.exit_code == 0, res.output
        reports[flag] = json.loads(out.read_text())
    full, early = reports["--full-duration"], reports["--rest-exit"]
    assert full["protocol"]["rest_exit"] is False and early["protocol"]["rest_exit"] is True
    assert all("rest_exit_s" not in d for d in full["grasps"][0]["directions"].values())
    assert all(0.25 <= d["rest_exit_s"] < 2.0 for d in early["grasps"][0]["directions"].values())
    assert full["grasps"][0]["success"] and early["grasps"][0]["success"]
    for name, d in full["grasps"][0]["directions"].items():
        assert d["held_s"] == pytest.approx(2.0) and early["grasps"][0]["directions"][name]["held_s"] == pytest.approx(2.0)
        assert early["grasps"][0]["directions"][name]["drift_m"] <= d["drift_m"] + 1e-9


def _folder_fixture(ann, tmp_path):
    """objects/ with the bottle; grasps/ with two sets of the bottle: a = (good, away),
    b = (away, good), so their top-1 rows are a success and a failure (test_cli_evaluate)."""
    from touchgrasp.dataset import store

    objects_dir = tmp_path / "objects"
    objects_dir.mkdir()
    store.save(ann, objects_dir / f"{ann.name}.usda")
    grasps_dir = tmp_path / "grasps"
    grasps_dir.mkdir()
    grasp_set(ann).subset([0, 1]).save(grasps_dir / "a.npz")
    grasp_set(ann).subset([1, 0]).save(grasps_dir / "b.npz")
    return objects_dir, grasps_dir


def test_cli_evaluate_folder_top1_summary_and_resume(ann, tmp_path):
    from click.testing import CliRunner

    from touchgrasp.cli import cli

    objects_dir, grasps_dir = _folder_fixture(ann, tmp_path)
    out = tmp_path / "sim"
    args = ["evaluate", str(grasps_dir), "--objects", str(objects_dir), "-o", str(out), "--first", "1",
            "--workers", "0", "--quiet"]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    # each set's report holds its first grasp only, read back with json and csv
    a, b = (json.loads((out / f"{n}.json").read_text()) for n in "ab")
    assert [g["success"] for g in a["grasps"]] == [True] and [g["success"] for g in b["grasps"]] == [False]
    for n in "ab":
        with open(out / f"{n}.csv", newline="") as f:
            assert len(list(csv.DictReader(f))) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["schema"] == "touchgrasp.sim.folder/1" and summary["first"] == 1
    assert summary["summary"] == {"num_sets": 2, "num_failed_sets": 0, "num_grasps": 2, "num_success": 1,
                                  "success_rate": 0.5, "top1_success": 1, "top1_success_rate": 0.5}
    assert [(s["name"], s["top1_success"]) for s in summary["sets"]] == [("a", True), ("b", False)]
    assert "1 of 2 (50.0%)" in res.output
    # one file with --first 1 gives the same record as the folder run
    single = tmp_path / "single.json"
    one = CliRunner().invoke(cli, ["evaluate", str(grasps_dir / "a.npz"), "--objects", str(objects_dir), "-o",
                                   str(single), "--first", "1", "--workers", "0", "--quiet"])
    assert one.exit_code == 0, one.output
    assert json.loads(single.read_text())["grasps"] == a["grasps"]
    # an existing report is refused unless resumed or forced
    again = CliRunner().invoke(cli, args)
    assert again.exit_code == 2 and "exists" in again.output
    # interrupted after set a: resume keeps a's report as it is and runs b again
    a_bytes, a_mtime = (out / "a.json").read_bytes(), (out / "a.json").stat().st_mtime_ns
    (out / "b.json").unlink()
    (out / "b.csv").unlink()
    resumed = CliRunner().invoke(cli, args + ["--resume"])
    assert resumed.exit_code == 0, resumed.output
    assert (out / "a.json").read_bytes() == a_bytes and (out / "a.json").stat().st_mtime_ns == a_mtime
    assert json.loads((out / "b.json").read_text())["grasps"][0]["success"] is False
    assert json.loads((out / "summary.json").read_text())["summary"] == summary["summary"]
    # a report of an older version of its grasp set is not taken for it either
    grasp_set(ann).subset([0, 1, 2]).subset([2, 1]).save(grasps_dir / "b.npz", overwrite=True)
    stale = CliRunner().invoke(cli, args + ["--resume"])
    assert stale.exit_code == 2 and "b.json" in stale.output and "another version" in stale.output
    grasp_set(ann).subset([1, 0]).save(grasps_dir / "b.npz", overwrite=True)
    # a report made with another selection is not taken for this one
    other = CliRunner().invoke(cli, args[:7] + ["2"] + args[8:] + ["--resume"])
    assert other.exit_code == 2 and "a.json" in other.output and "--first" in other.output


def test_cli_evaluate_folder_refuses_bad_input_before_work_and_records_a_crash(ann, tmp_path, monkeypatch):
    from click.testing import CliRunner

    import touchgrasp.sim.object as sim_object_module
    from touchgrasp.cli import cli
    from touchgrasp.dataset import store
    from touchgrasp.dataset.annotation import ObjectAnnotation

    objects_dir, grasps_dir = _folder_fixture(ann, tmp_path)
    # a set whose object is nowhere: refused up front, nothing written
    lost = grasp_set(ann).subset([0])
    lost.object = "no_such_object"
    lost.save(grasps_dir / "c.npz")
    out = tmp_path / "sim"
    args = ["evaluate", str(grasps_dir), "--objects", str(objects_dir), "-o", str(out), "--workers", "0", "--quiet"]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2 and "no_such_object" in res.output and "not found" in res.output
    assert "c.npz" in res.output  # which of the folder's sets
    assert not out.exists()
    # a set whose decomposition crashes at run time: recorded, counted as failures, the others run
    big = ObjectAnnotation("big_bottle", ann.category, ann.vertices * 1.1, ann.faces, ann.tasks, ann.source, ann.license)
    store.save(big, objects_dir / "big_bottle.usda")
    crashing = grasp_set(ann).subset([0, 1])
    crashing.object = "big_bottle"
    crashing.annotation = ""
    crashing.save(grasps_dir / "c.npz", overwrite=True)
    monkeypatch.setattr(sim_object_module, "_COACD_CHILD", "import os; os.abort()")
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 1 and "could not be run (counted as failures): c" in res.output
    summary = json.loads((out / "summary.json").read_text())
    c = summary["sets"][2]
    assert c["name"] == "c" and "CoACD failed" in c["error"] and c["num_grasps"] == 2 and c["num_success"] == 0
    assert summary["summary"]["num_failed_sets"] == 1 and summary["summary"]["num_grasps"] == 6
    assert summary["summary"]["num_success"] == 2 and not (out / "c.json").exists()


def test_run_in_order_stops_once_enough_and_keeps_each_record(ann, bottle, inline):
    """run_in_order until the first grasp's record is in: with one worker (or none) that is all
    that runs; with two, the second grasp starts beside it and is abandoned or finished. Every
    record it returns is the one the full single-process run gives."""
    from touchgrasp.sim.batch import run_in_order

    gs = grasp_set(ann)
    for workers in (0, 1, 2):
        records = run_in_order(gs, bottle, lambda r: 0 in r, workers=workers, directions=FAST_DIRECTIONS)
        assert 0 in records and (workers == 2 or sorted(records) == [0])
        for i, rec in records.items():
            assert json.dumps(rec, sort_keys=True) == json.dumps(inline["grasps"][i], sort_keys=True)
    assert run_in_order(gs, bottle, lambda r: True) == {}  # nothing needed, nothing run
    everything = run_in_order(gs, bottle, lambda r: False, workers=2, directions=FAST_DIRECTIONS)
    assert [everything[i]["success"] for i in range(4)] == [True, False, True, False]


def test_grasp_sets_through_one_pool_give_each_sets_own_report(ann, bottle):
    """evaluate_grasp_sets (one pool, workers switching objects between tasks) against
    evaluate_grasps run set by set in this process: the same reports, key for key."""
    from touchgrasp.sim import evaluate_grasps, sim_object
    from touchgrasp.sim.batch import evaluate_grasp_sets

    big = sim_object("big_bottle", ann.vertices * 1.1, ann.faces, annotation=ann)
    gs = grasp_set(ann)
    jobs = [(gs.subset([0, 1]), bottle), (gs.subset([2]), big), (gs.subset([3, 0]), bottle)]
    seen = []
    pooled = evaluate_grasp_sets(jobs, workers=2, seed=3, directions=FAST_DIRECTIONS,
                                 on_report=lambda j, r: seen.append(j))
    alone = [evaluate_grasps(g, o, workers=0, seed=3, directions=FAST_DIRECTIONS) for g, o in jobs]
    assert sorted(seen) == [0, 1, 2]
    for p, a in zip(pooled, alone):
        assert p == a
    assert pooled[1]["object"]["name"] == "big_bottle" and pooled[0]["object"]["name"] == ann.name


def test_folder_objects_load_in_parallel_like_one_at_a_time(ann, tmp_path, monkeypatch):
    """load_objects with two threads: each distinct path loaded once, the same convex parts and
    mass as one at a time (each in a fresh cache, so every decomposition runs), and a bad
    object's error kept for its sets."""
    import touchgrasp.sim.folder as folder_module
    from touchgrasp.dataset import store
    from touchgrasp.dataset.annotation import ObjectAnnotation
    from touchgrasp.sim import SimConfig, SimulationError

    big = ObjectAnnotation("big_bottle", ann.category, ann.vertices * 1.1, ann.faces, ann.tasks, ann.source, ann.license)
    paths = [tmp_path / "bottle.usda", tmp_path / "big_bottle.usda", tmp_path / "flat.obj"]
    store.save(ann, paths[0])
    store.save(big, paths[1])
    paths[2].write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    monkeypatch.setenv("TOUCHGRASP_CACHE", str(tmp_path / "cache_serial"))
    serial = folder_module.load_objects(paths, SimConfig(), 0, threads=1)
    monkeypatch.setenv("TOUCHGRASP_CACHE", str(tmp_path / "cache_parallel"))
    calls = []
    real = folder_module.load_sim_object
    monkeypatch.setattr(folder_module, "load_sim_object", lambda p, *a, **k: calls.append(p) or real(p, *a, **k))
    loaded = folder_module.load_objects(paths + [paths[0], paths[1]], SimConfig(), 0, threads=2)
    assert sorted(calls) == sorted(paths) and list(loaded) == paths
    assert len(list((tmp_path / "cache_parallel").rglob("*.npz"))) == 2
    for p in paths[:2]:
        got, ref = loaded[p], serial[p]
        assert got.mass == ref.mass and got.name == ref.name
        assert len(got.hulls) == len(ref.hulls) > 1
        for h, r in zip(got.hulls, ref.hulls):
            np.testing.assert_array_equal(h, r)
    assert isinstance(loaded[paths[2]], SimulationError) and "flat" in str(loaded[paths[2]])
    assert isinstance(serial[paths[2]], SimulationError)


def test_find_object_tries_each_place_once_and_the_default_folder_without_objects(tmp_path):
    from touchgrasp.sim.object import find_object
    from touchgrasp.sim.scene import SimulationError

    (tmp_path / "bundled").mkdir()
    (tmp_path / "bundled" / "mug_001.usda").write_text("#usda 1.0\n")
    # a stale annotation path: the default folder (the CLI's bundled objects) finds it by name
    assert find_object("mug_001", "gone/mug_001.usda", None, base=tmp_path, default_dir=tmp_path / "bundled") == \
        tmp_path / "bundled" / "mug_001.usda"
    with pytest.raises(SimulationError) as e:
        find_object("cup_002", "cup_002.usda", tmp_path, base=tmp_path)  # base and objects_dir are one folder
    tried = str(e.value).split("tried ", 1)[1].split(", ")
    assert len(tried) == len(set(tried)) and str(tmp_path / "cup_002.usda") in tried
