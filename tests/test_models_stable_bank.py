"""The stable grasp bank of stage-1 pre-training: filtered, resumable, shardable."""
from __future__ import annotations

import numpy as np
import pytest

from touchgrasp.grasps import GraspSet
from touchgrasp.models.stable_bank import build_bank, main


@pytest.mark.slow
def test_bank_keeps_only_stable_grasps_and_resumes(two_objects, tmp_path):
    src, names = two_objects
    out = tmp_path / "bank"
    kept = build_bank(out, source=str(src), split="train", num=8, steps=40, seed=3)
    assert sorted(kept) == names
    for n in names:
        gs = GraspSet.load(out / f"{n}.npz")
        assert len(gs) == kept[n] <= 8 and gs.object == n
        # every kept grasp is stable by the stored metrics (the filter is the bank's contract)
        assert np.all(gs.metrics["qm"] > 0) and np.all(gs.metrics["penetration_mm"] <= 2.0)
    assert sum(kept.values()) > 0
    before = {n: (out / f"{n}.npz").stat().st_mtime_ns for n in names}
    assert build_bank(out, source=str(src), split="train", num=8, steps=40, seed=3) == {}  # all there
    assert {n: (out / f"{n}.npz").stat().st_mtime_ns for n in names} == before


@pytest.mark.slow
def test_shards_split_the_objects_and_reproduce_the_unsharded_run(two_objects, tmp_path):
    src, names = two_objects
    whole = build_bank(tmp_path / "a", source=str(src), num=4, steps=10, seed=1)
    part0 = build_bank(tmp_path / "b", source=str(src), num=4, steps=10, seed=1, shard=(0, 2))
    part1 = build_bank(tmp_path / "b", source=str(src), num=4, steps=10, seed=1, shard=(1, 2))
    assert set(part0).isdisjoint(part1) and {**part0, **part1} == whole
    for n in names:
        a, b = GraspSet.load(tmp_path / "a" / f"{n}.npz"), GraspSet.load(tmp_path / "b" / f"{n}.npz")
        np.testing.assert_array_equal(a.q, b.q)
    with pytest.raises(ValueError, match="shard"):
        build_bank(tmp_path / "c", source=str(src), shard=(2, 2))
    with pytest.raises(SystemExit):
        main([str(tmp_path / "c"), "--shard", "x"])


def test_firmest_keeps_the_highest_epsilon_in_planner_order():
    from touchgrasp.errors import TouchgraspError
    from touchgrasp.models.stable_bank import firmest

    qm = np.array([0.02, 0.09, np.nan, 0.05, 0.09, -1.0, 0.07])
    # by hand: 0.09 (1), 0.09 (4: a tie, after 1 in planner order), 0.07 (6), 0.05 (3), ...
    assert firmest(qm, np.arange(7), 3).tolist() == [1, 4, 6]  # in planner order, not by ε
    assert firmest(qm, np.arange(7), 1).tolist() == [1]  # the tie goes to the planner's first
    assert firmest(qm, [0, 2, 5], 2).tolist() == [0, 5]  # a NaN ε ranks below every other, -1 included
    assert firmest(qm, [3, 6], 5).tolist() == [3, 6] and firmest(qm, [], 2).tolist() == []
    for bad in (0, -1, 1.5, True):
        with pytest.raises(TouchgraspError, match="whole number"):
            firmest(qm, np.arange(7), bad)


@pytest.mark.slow
def test_top_qm_keeps_the_firmest_passing_grasps_of_the_same_run_and_a_rerun_keeps_its_cut(two_objects, tmp_path):
    from touchgrasp.errors import TouchgraspError

    src, names = two_objects
    whole = build_bank(tmp_path / "all", source=str(src), num=8, steps=40, seed=3, max_penetration_mm=10.0)
    top = build_bank(tmp_path / "top", source=str(src), num=8, steps=40, seed=3, max_penetration_mm=10.0,
                     top_qm=1)
    assert sorted(top) == names and max(whole.values()) > 1  # something was left out
    for n in names:
        a, b = GraspSet.load(tmp_path / "all" / f"{n}.npz"), GraspSet.load(tmp_path / "top" / f"{n}.npz")
        # the reference: rank the unfiltered bank's grasps by hand
        want = sorted(sorted(range(len(a)), key=lambda i: -float(a.metrics["qm"][i]))[:1])
        assert top[n] == len(b) == min(1, whole[n])
        np.testing.assert_array_equal(b.q, a.q[want])
        np.testing.assert_array_equal(b.metrics["qm"], a.metrics["qm"][want])
        assert a.provenance["bank_top_qm"] == "all" and b.provenance["bank_top_qm"] == "1"
    # a rerun skips what is there, but not into a folder of another cut
    assert build_bank(tmp_path / "top", source=str(src), num=8, steps=40, seed=3, top_qm=1) == {}
    for folder, cut in (("top", None), ("top", 2), ("all", 1)):
        with pytest.raises(ValueError, match="--top-qm"):
            build_bank(tmp_path / folder, source=str(src), num=8, steps=40, seed=3, top_qm=cut)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(TouchgraspError, match="top_qm"):
            build_bank(tmp_path / "x", source=str(src), top_qm=bad)
    assert not (tmp_path / "x").exists()  # refused before anything was written
    with pytest.raises(SystemExit):
        main([str(tmp_path / "x"), "--top-qm", "0"])


@pytest.mark.slow
def test_functional_bank_keeps_on_target_grasps_per_task_and_reads_a_cloud_bundle(two_objects, tmp_path):
    from touchgrasp.dataset import load
    from touchgrasp.models.data import export_bundle

    src, names = two_objects
    tasks = {n: sorted(load(src / f"{n}.usdc").tasks) for n in names}
    out = tmp_path / "functional"
    kept = build_bank(out, source=str(src), num=6, steps=40, seed=2, mode="functional")
    stems = sorted(f"{n}__{t}" for n in names for t in tasks[n])
    assert sorted(kept) == stems
    for stem in stems:
        gs = GraspSet.load(out / f"{stem}.npz")
        n, t = stem.split("__")
        assert gs.object == n and gs.task == t and len(gs) == kept[stem] <= 6
        # the bank's contract: on target (code), stable (QM > 0), shallow
        assert np.all(gs.metrics["code_satisfaction"] >= 0.9 - 1e-9)
        assert np.all(gs.metrics["qm"] > 0) and np.all(gs.metrics["penetration_mm"] <= 2.0)
    assert sum(kept.values()) > 0
    # the same objects from a cloud bundle (no USD reader needed) give the same grasps
    bundle = export_bundle(tmp_path / "clouds.npz", source=str(src), splits=("train",), partial_views=0)
    again = build_bank(tmp_path / "from_bundle", source=str(bundle), num=6, steps=40, seed=2, mode="functional")
    assert again == kept
    first = stems[0]
    np.testing.assert_allclose(GraspSet.load(tmp_path / "from_bundle" / f"{first}.npz").q,
                               GraspSet.load(out / f"{first}.npz").q, atol=1e-5)
    with pytest.raises(ValueError, match="mode"):
        build_bank(tmp_path / "x", source=str(src), mode="grasp")


def test_training_config_names_the_missing_bank(tmp_path, monkeypatch):
    from touchgrasp.models.config import ConfigError, load_config
    from touchgrasp.models.train import make_objective

    monkeypatch.chdir(tmp_path)  # runs/stable does not exist here
    cfg = load_config("grasp_quick", {"train": {"stage1_epochs": 1, "stable_grasps": "runs/stable"}})
    with pytest.raises(ConfigError, match="stable_bank"):
        make_objective(cfg, None, "cpu")


@pytest.mark.slow
def test_network_bank_starts_from_the_networks_grasps_and_keeps_what_the_metrics_pass(two_objects, tmp_path):
    from touchgrasp.dataset import load
    from touchgrasp.models.predict import predict_grasps
    from touchgrasp.quality.metrics import grasp_metrics

    src, names = two_objects
    out = tmp_path / "network"
    kept = build_bank(out, source=str(src), num=4, steps=20, seed=5, mode="network", max_penetration_mm=3.0)
    anns = {n: load(src / f"{n}.usdc") for n in names}
    jobs = [(n, t) for n in names for t in sorted(anns[n].tasks)]
    assert sorted(kept) == sorted(f"{n}__{t}" for n, t in jobs)
    for i, (n, t) in enumerate(jobs):
        gs = GraspSet.load(out / f"{n}__{t}.npz")
        assert gs.object == n and gs.task == t and len(gs) == kept[f"{n}__{t}"] <= 4
        assert "optimise20" in gs.method
        # the unfiltered planner run with the job's seed, rescored independently of the stored
        # metrics: the bank holds exactly its grasps that pass the filter
        full = predict_grasps(anns[n], t, 4, device="cpu", seed=5 + i, optimise_steps=20)
        m = grasp_metrics(full.q, full.R, full.T, anns[n], t, device="cpu")
        good = (m["qm"] > 0) & (m["penetration_mm"] <= 3.0) & (m["code_satisfaction"] >= 0.9 - 1e-9)
        np.testing.assert_allclose(gs.q, full.q[good], atol=1e-6)
        np.testing.assert_allclose(gs.T, full.T[good], atol=1e-6)
    with pytest.raises(ValueError, match="only the network mode"):
        build_bank(tmp_path / "x", source=str(src), mode="functional", weights="some.safetensors")
