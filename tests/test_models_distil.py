"""Distillation rounds: each bank comes from the previous round's weights, each round fine-tunes
from them towards it, and a rerun goes on where the last one stopped."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from touchgrasp.errors import TouchgraspError
from touchgrasp.grasps import GraspSet
from touchgrasp.models import weights
from touchgrasp.models.distil import distil, main, round_dirs
from touchgrasp.models.stable_bank import build_bank
from touchgrasp.models.train import load_checkpoint


@pytest.fixture()
def setup(two_objects, tmp_path):
    src, _ = two_objects
    # the shipped network's model (so that its weights start round 1), trained one short epoch per round
    model = weights.load(weights.shipped("grasp"))["config"]["model"]
    cfg = tmp_path / "tiny_distil.yaml"
    cfg.write_text(yaml.safe_dump({
        "name": "tiny_distil", "model": model,
        "data": {"num_points": 128, "observation": "full", "samples_per_epoch": 2},
        "train": {"epochs": 1, "batch_size": 2, "warmup_epochs": 0, "stage1_epochs": 0},
        "loss": {"regression_stage2": 1.0},
    }))
    return src, cfg


def _same_bank(a: Path, b: Path) -> int:
    files = sorted(p.name for p in a.glob("*.npz"))
    assert files == sorted(p.name for p in b.glob("*.npz")) and files
    kept = 0
    for f in files:
        ga, gb = GraspSet.load(a / f), GraspSet.load(b / f)
        np.testing.assert_allclose(ga.q, gb.q, atol=1e-6)
        np.testing.assert_allclose(ga.T, gb.T, atol=1e-6)
        kept += len(ga)
    return kept


@pytest.mark.slow
def test_rounds_chain_banks_and_weights_and_a_rerun_goes_on(setup, tmp_path):
    src, cfg = setup
    out = tmp_path / "distil"
    shipped = str(weights.shipped("grasp"))
    kw = dict(data=str(src), num=4, steps=20, seed=2, device="cpu", max_penetration_mm=3.0)
    # round 1 (its bank in two shard processes), then a rerun asking for two rounds
    runs1 = distil(out, str(cfg), shipped, 1, bank_workers=2, **kw)
    before = (runs1[0] / "checkpoint.pt").read_bytes()
    runs = distil(out, str(cfg), shipped, 2, **kw)
    assert runs == [round_dirs(out, 1)[1], round_dirs(out, 2)[1]] and runs[0] == runs1[0]
    assert (runs[0] / "checkpoint.pt").read_bytes() == before  # the finished round was kept
    # each bank equals one built independently (one process) from the previous round's weights,
    # and each round started from those weights and trained towards that bank
    prev = shipped
    for k, run in enumerate(runs, start=1):
        bank = round_dirs(out, k)[0]
        ref = tmp_path / f"ref{k}"
        build_bank(ref, str(src), "train", 4, 20, 2, "cpu", 3.0, mode="network", weights=prev)
        kept = _same_bank(bank, ref)
        ck = load_checkpoint(run)
        assert ck["meta"]["init"] == prev and ck["config"]["train"]["functional_grasps"] == str(bank)
        if k == 1:
            assert kept > 0, "the shipped network kept no grasp: the chain would be tested on empty banks"
        if kept:
            assert ck["history"][-1]["loss/regression"] > 0
        prev = str(run)
    # other flags over the same folder: refused, not chained onto the rounds made before
    with pytest.raises(TouchgraspError, match=r"round1: made with another config .*train.time_budget_min"):
        distil(out, str(cfg), shipped, 2, minutes=5, **kw)
    with pytest.raises(TouchgraspError, match=r"distil.json: .*num: 4 there, 2 here"):  # a bank flag
        distil(out, str(cfg), shipped, 2, **{**kw, "num": 2})
    with pytest.raises(TouchgraspError, match=r"loss.score_target: 'total' there, 'attraction' here"):
        distil(out, str(cfg), shipped, 2, sets=["loss.score_target=attraction"], **kw)


def test_a_config_without_the_regression_term_is_refused(setup, tmp_path):
    src, cfg = setup
    plain = tmp_path / "plain.yaml"
    c = yaml.safe_load(cfg.read_text())
    c["loss"] = {"regression_stage2": 0.0}
    plain.write_text(yaml.safe_dump(c))
    with pytest.raises(SystemExit, match="regression_stage2 is 0"):
        main([str(tmp_path / "x"), "--config", str(plain), "--start", "w.safetensors", "--rounds", "1",
              "--data", str(src)])
    with pytest.raises(SystemExit, match="regression_stage2 is 0"):  # --set reaches every round's config
        main([str(tmp_path / "x"), "--config", str(cfg), "--start", "w.safetensors", "--rounds", "1",
              "--data", str(src), "--set", "loss.regression_stage2=0"])
    with pytest.raises(SystemExit, match="rounds 0"):
        main([str(tmp_path / "x"), "--config", str(cfg), "--start", "w.safetensors", "--rounds", "0",
              "--data", str(src)])
    assert not (tmp_path / "x").exists()  # refused before anything is written


@pytest.mark.slow
def test_an_interrupted_round_is_resumed_not_restarted(setup, tmp_path):
    from touchgrasp.models.distil import _round_config
    from touchgrasp.models.train import train

    src, cfg = setup
    c = yaml.safe_load(cfg.read_text())
    c["train"]["epochs"] = 2
    cfg.write_text(yaml.safe_dump(c))
    out, shipped = tmp_path / "distil", str(weights.shipped("grasp"))
    bank, run = round_dirs(out, 1)
    # round 1 as the command would have started it, stopped after its first epoch
    build_bank(bank, str(src), "train", 2, 5, 0, "cpu", 2.0, mode="network", weights=shipped)
    train(_round_config(str(cfg), out, 1, shipped, str(src), None), run, device="cpu", quiet=True, max_epochs=1)
    first = load_checkpoint(run)["history"]
    assert len(first) == 1
    distil(out, str(cfg), shipped, 1, data=str(src), num=2, steps=5, seed=0, device="cpu")
    history = load_checkpoint(run)["history"]
    assert len(history) == 2 and history[0] == first[0]  # the first epoch kept, the second added
