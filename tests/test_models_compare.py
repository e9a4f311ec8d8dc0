"""touchgrasp.models.compare: two networks on fresh objects, item by item (sign tests against
scipy, the paired counts recomputed from the files the run leaves)."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("sapien")
pytest.importorskip("coacd")


def test_sign_test_matches_scipy():
    from scipy.stats import binomtest

    from touchgrasp.models.compare import sign_test

    for w, n_lost in [(12, 4), (7, 4), (27, 4), (0, 3), (5, 0), (3, 3)]:
        want = binomtest(w, w + n_lost, 0.5, alternative="greater").pvalue
        assert sign_test(w, n_lost) == pytest.approx(want, rel=1e-12)
    assert sign_test(0, 0) == 1.0


def test_compare_pairs_the_items_of_a_fresh_set(tmp_path, monkeypatch):
    import torch

    from touchgrasp.errors import TouchgraspError
    from touchgrasp.grasps import GraspSet
    from touchgrasp.models import weights
    from touchgrasp.models.compare import compare

    monkeypatch.setenv("TOUCHGRASP_CACHE", str(tmp_path / "cache"))
    shipped = weights.shipped("grasp")
    # B: the shipped network with every float tensor perturbed, so that some items split
    ck = weights.load(shipped)
    g = torch.Generator().manual_seed(0)
    ck["model"] = {k: v + 0.3 * v.std().nan_to_num() * torch.randn(v.shape, generator=g) if v.is_floating_point() and v.numel() > 1 else v
                   for k, v in ck["model"].items()}
    noisy = weights.export(ck, tmp_path / "noisy.safetensors")
    out = tmp_path / "cmp"
    r = compare(shipped, noisy, out, seeds=[900, 901], categories=["bottle", "spray_can"])
    names = sorted(p.stem for p in (out / "grasps_a").glob("*.npz"))
    assert r["items"] == len(names) == 8  # 2 categories x 2 seeds x (hold, open / hold, spray)
    # the counts recomputed from the run's files: each set's first grasp, its QM and its report
    for key in ("qm_positive", "sapien_success"):
        per = {}
        for side in "ab":
            vals = []
            for n in names:
                if key == "qm_positive":
                    vals.append(bool(GraspSet.load(out / f"grasps_{side}" / f"{n}.npz").metrics["qm"][0] > 0))
                else:
                    vals.append(bool(json.loads((out / f"sim_{side}" / f"{n}.json").read_text())["grasps"][0]["success"]))
            per[side] = np.array(vals)
        assert r[key]["a"] == per["a"].sum() and r[key]["b"] == per["b"].sum()
        assert r[key]["b_won"] == (per["b"] & ~per["a"]).sum() and r[key]["b_lost"] == (per["a"] & ~per["b"]).sum()
    assert (out / "compare.md").read_text().count("|") > 10
    # a run folder is not reused silently; --resume continues it and recomputes nothing
    with pytest.raises(TouchgraspError, match="--resume"):
        compare(shipped, noisy, out, seeds=[900, 901], categories=["bottle", "spray_can"])
    stamp = (out / "sim_b" / f"{names[0]}.json").stat().st_mtime_ns
    again = compare(shipped, noisy, out, seeds=[900, 901], categories=["bottle", "spray_can"], resume=True)
    assert again["sapien_success"] == r["sapien_success"] and again["qm_positive"] == r["qm_positive"]
    assert (out / "sim_b" / f"{names[0]}.json").stat().st_mtime_ns == stamp
    with pytest.raises(TouchgraspError, match="seeds"):
        compare(shipped, noisy, out, seeds=[900, 902], categories=["bottle", "spray_can"], resume=True)
    # both networks' sets carry the planner's squeeze, and a resumed run must use the same one
    for side in "ab":
        assert GraspSet.load(out / f"grasps_{side}" / f"{names[0]}.npz").q_squeeze is not None
    with pytest.raises(TouchgraspError, match="squeeze"):
        compare(shipped, noisy, out, seeds=[900, 901], categories=["bottle", "spray_can"], resume=True, squeeze=None)
    # and are cleared as the planner clears them; a resumed run must clear the same way
    from touchgrasp.models.clearance import PLANNER_CLEAR_MM

    cleared = f"+clear{PLANNER_CLEAR_MM:g}mm" if PLANNER_CLEAR_MM is not None else ""
    assert GraspSet.load(out / "grasps_a" / f"{names[0]}.npz").method == "network" + cleared
    with pytest.raises(TouchgraspError, match="clear_mm"):
        compare(shipped, noisy, out, seeds=[900, 901], categories=["bottle", "spray_can"], resume=True, clear_mm=3.0)
