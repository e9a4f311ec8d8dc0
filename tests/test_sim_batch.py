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
