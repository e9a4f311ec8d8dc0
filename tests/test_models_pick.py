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


def _toy_network(num_points: int, model_points: int):
    """(cfg, dataset, batch, out): an untrained tiny grasp network on the two toy objects' full
    clouds of ``num_points``, fed their first ``model_points``."""
    from touchgrasp.models.data import CloudDataset, collate
    from touchgrasp.models.train import build_model, model_meta

    cfg = tiny_cfg()
    ds = CloudDataset(toy_objects(2), num_points=num_points, seed=0, jitter=0.0)
    batch = collate([ds[i] for i in range(len(ds))])
    torch.manual_seed(0)
    model = build_model(cfg, model_meta(cfg, ds))
    n = model_points
    with torch.no_grad():
        out = model(batch["points"][:, :n], batch["normals"][:, :n], batch["touch"][:, :n])
    return cfg, ds, batch, out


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
    from touchgrasp.models.losses import GraspObjective
    from touchgrasp.models.pick import HypothesisPicker

    cfg, ds, batch, out = _toy_network(20000, 2048)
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
    assert rep["pick"] == "attraction" and sorted(rep["top1_by"]) == ["attraction", "closing", "qm", "score"]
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


def _sphere_cloud(n: int, r: float) -> tuple[np.ndarray, np.ndarray]:
    """n Fibonacci points on a sphere of radius r about the origin, with their outward normals."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = i * np.pi * (3 - np.sqrt(5))
    nrm = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    return nrm * r, nrm


def test_cloud_qm_on_a_sphere_is_the_epsilon_of_the_true_contacts():
    """A sphere cloud: candidates just outside (or just inside) the surface along a point's normal
    give the ε of those points (the cloud's centroid and radius as the object's); beyond 5 mm
    they are no contacts; of two candidates of one part the deeper one counts."""
    from touchgrasp.models.pick import cloud_qm
    from touchgrasp.quality.epsilon import epsilon, object_center_and_radius

    r = 0.05
    # six directions near ±x, ±y, ±z, off the symmetric grasp (whose ε moves by 2 % with a 1e-7 m
    # shift of the centre), and a seventh, slanted one
    dirs = np.array([[1, 0.2, 0.1], [-1, 0.1, -0.2], [0.1, 1, 0.3], [-0.2, -1, 0.1], [0.3, -0.1, 1], [0.1, 0.2, -1],
                     [-1, 0.6, 0.2]], float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pts, nrm = _sphere_cloud(4000, r)
    pts, nrm = np.concatenate([pts, dirs * r]), np.concatenate([nrm, dirs])  # the points under the candidates
    centre, radius = object_center_and_radius(pts)
    parts = [0, 1, 2, 3, 4, 5, 0, 6]  # column 6 is a second candidate of part 0
    far = np.array([0.2, 0.2, 0.2])
    cand = np.zeros((1, 3, 8, 3))
    cand[0, 0, :6] = dirs[:6] * (r + 0.002)  # six contacts, 2 mm off the surface
    cand[0, 0, 6:] = far
    cand[0, 1, :6] = dirs[:6] * (r + 0.008)  # beyond the 5 mm contact distance
    cand[0, 1, 6:] = far
    cand[0, 2, :6] = dirs[:6] * (r + 0.003)
    cand[0, 2, 1] = far  # part 1 touches nothing
    cand[0, 2, 6] = dirs[6] * (r - 0.001)  # part 0's deeper candidate: 1 mm inside
    cand[0, 2, 7] = far
    got = cloud_qm(torch.from_numpy(cand), parts, torch.from_numpy(pts[None]), torch.from_numpy(nrm[None]))
    assert got.shape == (1, 3)

    def eps(i):
        return epsilon(dirs[i] * r, -dirs[i], mu=0.5, num_edges=8, torque_scale=radius, center=centre)

    assert eps([0, 1, 2, 3, 4, 5]) > 0.1
    assert got[0, 0] == pytest.approx(eps([0, 1, 2, 3, 4, 5]), rel=1e-6)
    assert got[0, 1] == -1.0
    want = eps([6, 2, 3, 4, 5])
    assert want > 0 and abs(want - eps([0, 2, 3, 4, 5])) > 0.01  # the shallower candidate would differ
    assert got[0, 2] == pytest.approx(want, rel=1e-6)


def test_qm_pick_puts_closing_hypotheses_first_then_the_score_order():
    from touchgrasp.models.pick import HypothesisPicker

    eps = torch.tensor([[0.1, -1.0, 0.3, -1.0]])
    score = torch.tensor([[0.5, 0.2, 0.9, 0.1]])  # the score rule's values: lower first
    assert HypothesisPicker("qm").order(-eps, score).tolist() == [[2, 0, 3, 1]]
    assert HypothesisPicker("score").order(score, score).tolist() == [[3, 1, 0, 2]]
    with pytest.raises(TouchgraspError, match="needs the input cloud's normals"):
        HypothesisPicker("qm").values({"q": torch.zeros(1, 1, 22), "R": torch.eye(3).expand(1, 1, 3, 3),
                                       "T": torch.zeros(1, 1, 3)}, torch.zeros(1, 4, 3), torch.zeros(1, 4, 16))


def test_closing_pick_takes_closing_hypotheses_by_attraction_then_the_score_order():
    from touchgrasp.models.pick import HypothesisPicker

    qm = torch.tensor([[-0.1, 1.0, -0.3, 1.0, -0.05]])  # the qm rule's values, −ε (1.0: no closure)
    att = torch.tensor([[0.5, 0.01, 0.7, 0.02, 0.2]])  # the non-closing ones are the closest
    score = torch.tensor([[0.5, 0.2, 0.9, 0.1, 0.3]])
    picker = HypothesisPicker("closing")
    v = picker.values({}, None, None, None, known={"qm": qm, "attraction": att})
    assert picker.order(v, score).tolist() == [[4, 0, 2, 3, 1]]


def test_closing_pick_computes_what_it_is_not_given():
    """Without known values the rule computes both of its parts itself, and agrees with them."""
    from touchgrasp.models.pick import HypothesisPicker

    _, _, batch, out = _toy_network(512, 512)
    args = (out, batch["points"], batch["touch"], batch["normals"])
    known = {r: HypothesisPicker(r).values(*args) for r in ("attraction", "qm")}
    picker = HypothesisPicker("closing")
    poses = []
    forward = picker.hand.forward
    picker.hand.forward = lambda *a, **k: poses.append(1) or forward(*a, **k)
    got = picker.values(*args)
    assert len(poses) == 1  # one FK pass serves both parts
    want = torch.where(known["qm"] < 0, known["attraction"], torch.full_like(got, float("inf")))
    assert torch.isfinite(want).any() and torch.isinf(want).any()  # both kinds of hypothesis occur
    assert torch.equal(got, want)
    assert torch.equal(HypothesisPicker("closing").values(*args, known=known), want)


def test_cloud_penetration_on_a_sphere_is_the_depth_below_the_surface():
    """A sphere cloud: a hand sample 3 mm inside along a point's normal is 3 mm deep (to a
    tangent plane, within a point spacing of the sphere's depth); samples outside, deeper than
    CLOUD_INSIDE behind the plane, or off the cloud sideways count as none; the deepest sample
    of a hypothesis is its value."""
    from touchgrasp.models.pick import CLOUD_INSIDE, cloud_penetration

    r = 0.05
    pts, nrm = _sphere_cloud(4000, r)
    d = np.array([0.3, -0.5, 0.8])
    d /= np.linalg.norm(d)
    pts, nrm = np.concatenate([pts, d[None] * r]), np.concatenate([nrm, d[None]])  # a point under the samples
    far = np.array([0.3, 0.3, 0.3])
    surf = np.tile(far, (1, 4, 3, 1))
    surf[0, 0, 0] = d * (r - 0.003)  # 3 mm inside
    surf[0, 0, 1] = d * (r - 0.001)  # 1 mm inside: the shallower one
    surf[0, 1, 0] = d * (r + 0.004)  # outside
    surf[0, 2, 0] = d * (r - CLOUD_INSIDE - 0.005)  # deeper than a view's points say anything about
    got = cloud_penetration(torch.from_numpy(surf).float(), torch.from_numpy(pts[None]).float(),
                            torch.from_numpy(nrm[None]).float())
    assert got.shape == (1, 4)
    assert float(got[0, 0]) == pytest.approx(0.003, abs=2e-5)
    assert float(got[0, 1]) == 0.0 and float(got[0, 3]) == 0.0
    assert float(got[0, 2]) == 0.0

