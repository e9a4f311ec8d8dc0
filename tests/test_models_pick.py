"""The pick rules of the grasp network's hypotheses (touchgrasp.models.pick)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from test_models_toys import toy_objects
from test_models_train import tiny_cfg
from touchgrasp.errors import TouchgraspError


def _brute_cloud_attraction(kp: np.ndarray, pts: np.ndarray, touch: np.ndarray) -> float:
    """One hypothesis: kp [16,3], pts [N,3], touch [N,16], by loops."""
    total = 0.0
    for j in range(16):
        best = None
        for n in range(len(pts)):
            if touch[n, j] > 0.5:
                d = float(np.sqrt(((kp[j] - pts[n]) ** 2).sum()))
                best = d if best is None else min(best, d)
        if best is not None:
            total += best
    return total


def test_cloud_attraction_matches_loops():
    from touchgrasp.models.pick import cloud_attraction

    rng = np.random.default_rng(0)
    kp = rng.normal(size=(2, 3, 16, 3)).astype(np.float32)
    pts = rng.normal(size=(2, 40, 3)).astype(np.float32)
    touch = (rng.random((2, 40, 16)) < 0.05).astype(np.float32)
    touch[1] = 0.0
    touch[1, :5, 3] = 1.0  # the second item names one part only
    got = cloud_attraction(torch.from_numpy(kp), torch.from_numpy(pts), torch.from_numpy(touch)).numpy()
    assert got.shape == (2, 3)
    assert not touch[0].any(0).all()  # some parts are named by no point: they add nothing
    for b in range(2):
        for k in range(3):
            assert got[b, k] == pytest.approx(_brute_cloud_attraction(kp[b, k], pts[b], touch[b]), rel=1e-5)


def test_cloud_attraction_bounds_the_mesh_attraction_from_above():
    """On a dense full cloud the input-cloud attraction is the seed's attraction on the areas: never
    below it (the points lie on the areas) and within the sampling spacing above it."""
    from touchgrasp.models.data import CloudDataset, collate
    from touchgrasp.models.losses import GraspObjective
    from touchgrasp.models.pick import HypothesisPicker
    from touchgrasp.models.train import build_model, model_meta

    objects = toy_objects(2)
    cfg = tiny_cfg()
    ds = CloudDataset(objects, num_points=20000, seed=0, jitter=0.0)
    batch = collate([ds[i] for i in range(len(ds))])
    torch.manual_seed(0)
    model = build_model(cfg, model_meta(cfg, ds))
    with torch.no_grad():
        out = model(batch["points"][:, :2048], batch["normals"][:, :2048], batch["touch"][:, :2048])
    mesh = GraspObjective(ds, cfg["loss"], "cpu")(out, batch)["attraction"]
    cloud = HypothesisPicker("attraction").values(out, batch["points"], batch["touch"])
    parts = (batch["touch"] > 0.5).any(1).sum(-1, keepdim=True).float()  # [B,1] parts asked
    assert (cloud >= mesh - 1e-5).all()
    assert (cloud <= mesh + parts * 0.003).all(), (cloud - mesh).max()


def test_picker_orders_by_the_rule_and_refuses_an_unknown_one():
    from touchgrasp.models.pick import HypothesisPicker

    g = torch.Generator().manual_seed(1)
    out = {"q": torch.rand(2, 4, 22, generator=g), "T": torch.rand(2, 4, 3, generator=g),
           "score": torch.randn(2, 4, generator=g)}
    ranked = HypothesisPicker("score")(out, None, None)
    for b in range(2):
        order = sorted(range(4), key=lambda k: -float(out["score"][b, k]))
        assert torch.equal(ranked["q"][b], out["q"][b, order])
    with pytest.raises(TouchgraspError, match="pick rule 'best'.*score, attraction"):
        HypothesisPicker("best")


def test_eval_attraction_pick_puts_the_lowest_cloud_attraction_first(tmp_path):
    """``evaluate_grasp(pick="attraction")``: each written grasp set starts with the hypothesis of
    lowest attraction on the evaluation's own input cloud (by loops, in the mesh frame), and the
    report has the top-1 of both rules."""
    from touchgrasp.grasps import GraspSet
    from touchgrasp.hand.model import HandModel
    from touchgrasp.models.evaluate import _eval_dataset, evaluate_grasp, report_markdown
    from touchgrasp.models.train import load_checkpoint, train
    from touchgrasp.quality.metrics import grasp_metrics

    objects = toy_objects(2)
    run = tmp_path / "run"
    train(tiny_cfg(epochs=1), run, annotations=objects, quiet=True, device="cpu")
    rep = evaluate_grasp(run, "all", annotations=objects, quiet=True, grasps_out=tmp_path / "gs", pick="attraction")
    assert rep["pick"] == "attraction" and sorted(rep["top1_by"]) == ["attraction", "score"]
    assert rep["top1"] is rep["top1_by"]["attraction"]
    ds, _ = _eval_dataset(load_checkpoint(run), "all", None, 0, objects, 0)
    hand = HandModel.shadow()
    docs = []
    for i in range(len(ds)):
        item = ds[i]
        bi, task = ds.items[i]
        ann = ds.banks[bi].annotation
        gs = GraspSet.load(tmp_path / "gs" / f"{ann.name}__{task}.npz")
        # the item's cloud back in the mesh frame: p = Rz^T p_item + centre
        pts = item["points"].double().numpy() @ item["rotation_z"].double().numpy() + item["centre"].double().numpy()
        kp = hand.forward(torch.as_tensor(gs.q), torch.as_tensor(gs.R), torch.as_tensor(gs.T)).keypoints.double().numpy()
        values = [_brute_cloud_attraction(kp[k], pts, item["touch"].numpy()) for k in range(len(gs))]
        assert values[0] == pytest.approx(min(values), abs=1e-6)
        docs.append(grasp_metrics(gs.q[:1], gs.R[:1], gs.T[:1], ann, gs.task)["doc_cm"][0])
    assert rep["top1"]["mean_doc_cm"] == pytest.approx(np.mean(docs), rel=1e-6)
    rows = report_markdown([rep]).splitlines()
    assert sum("own top-1" in r for r in rows) == 1 and sum("top-1 by cloud attraction" in r for r in rows) == 1
