"""The learned pick (touchgrasp.models.ranker, ranker_fit): its trees against scikit-learn's, its
file, its values against brute force, its training data's checks, and its wiring into the
evaluation and predict."""
from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from test_models_eval import object_file, objects, run  # noqa: F401 (module fixtures)
from touchgrasp.cli import cli
from touchgrasp.errors import TouchgraspError
from touchgrasp.grasps import GraspSet
from touchgrasp.models.ranker import FEATURES, LearnedPick, RankerError, TreeEnsemble, hypothesis_features


@pytest.fixture(scope="module")
def headless_run(tmp_path_factory, objects):  # noqa: F811
    """A tiny grasp network without a score head (whose value the learned pick reads)."""
    from test_models_train import tiny_cfg
    from touchgrasp.models.train import train

    cfg = tiny_cfg(epochs=1)
    cfg["model"]["score_head"] = False
    out = tmp_path_factory.mktemp("headless")
    train(cfg, out, annotations=objects, quiet=True, device="cpu")
    return out


@pytest.fixture(scope="module")
def pick_model(tmp_path_factory):
    """A learned pick fitted on made-up sets of 3 hypotheses (the tiny network's K)."""
    from touchgrasp.models.ranker_fit import fit, training_table

    tmp = tmp_path_factory.mktemp("pick")
    return fit(training_table(_fake_pairs(tmp, K=3)), code=True).save(tmp / "pick.safetensors")


@pytest.fixture(scope="module")
def partial_pick_model(tmp_path_factory):
    """The same made-up fit, declared for single views."""
    from touchgrasp.models.ranker_fit import fit, training_table

    tmp = tmp_path_factory.mktemp("pick_partial")
    return fit(training_table(_fake_pairs(tmp, K=3)), code=True, observation="partial").save(tmp / "pick.safetensors")


def _data(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, len(FEATURES)))
    y = (X[:, 1] + X[:, 2] * X[:, 3] + 0.3 * rng.normal(size=n)) > 0
    return X, y


def test_trees_give_scikit_learns_values_with_and_without_missing_values():
    from sklearn.ensemble import HistGradientBoostingClassifier, HistGradientBoostingRegressor

    X, y = _data()
    X[::11, 2] = np.nan  # the fitted trees learn where missing values go
    clf = HistGradientBoostingClassifier(random_state=0, max_iter=40).fit(X, y)
    reg = HistGradientBoostingRegressor(random_state=0, max_iter=40).fit(X, np.nan_to_num(X[:, 0]) ** 2)
    Xt, _ = _data(500, seed=1)
    Xt[::5, 2] = np.nan
    np.testing.assert_allclose(TreeEnsemble.from_sklearn(clf).predict(Xt), clf.predict_proba(Xt)[:, 1], atol=1e-12)
    np.testing.assert_allclose(TreeEnsemble.from_sklearn(reg).predict(Xt), reg.predict(Xt), atol=1e-12)
    with pytest.raises(RankerError, match="features"):
        TreeEnsemble.from_sklearn(clf).raw(Xt[:, :2])


def test_model_file_round_trip_and_refusals(tmp_path):
    from safetensors.numpy import save_file
    from sklearn.ensemble import HistGradientBoostingClassifier, HistGradientBoostingRegressor

    X, y = _data()
    clf = HistGradientBoostingClassifier(random_state=0, max_iter=20).fit(X, y)
    reg = HistGradientBoostingRegressor(random_state=0, max_iter=20).fit(X, np.clip(X[:, 4], 0, 1))
    m = LearnedPick({"success": TreeEnsemble.from_sklearn(clf), "code": TreeEnsemble.from_sklearn(reg)},
                    training={"note": "test"})
    path = m.save(tmp_path / "pick.safetensors")
    back = LearnedPick.load(path)
    assert back.training == {"note": "test"} and sorted(back.models) == ["code", "success"]
    want = clf.predict_proba(X)[:, 1] * np.clip(reg.predict(X), 0, 1)
    np.testing.assert_allclose(back.utility(X), want, atol=1e-12)
    np.testing.assert_allclose(back.utility(X.reshape(40, 50, -1)), want.reshape(40, 50), atol=1e-12)
    with pytest.raises(TouchgraspError, match="exists"):
        m.save(path)  # no silent replacement
    with pytest.raises(RankerError, match="no learned pick model"):
        LearnedPick.load(tmp_path / "none.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x00" * 20)
    with pytest.raises(RankerError, match="not a readable"):
        LearnedPick.load(tmp_path / "junk.safetensors")
    save_file({"a": np.zeros(3)}, str(tmp_path / "other.safetensors"), metadata={"format": "touchgrasp-weights/1"})
    with pytest.raises(RankerError, match="not a learned pick"):
        LearnedPick.load(tmp_path / "other.safetensors")
    with pytest.raises(RankerError, match="features"):
        LearnedPick({"success": TreeEnsemble.from_sklearn(clf)}, features=FEATURES[:-1])
    # the clouds it is for: files without the key are the full-cloud fits; others are refused
    assert back.observations == ("full",)
    with pytest.raises(RankerError, match="observations"):
        LearnedPick({"success": TreeEnsemble.from_sklearn(clf)}, training={"observations": ["depth"]})
    with pytest.raises(RankerError, match="8 needed"):
        back.utility(X[:, :3])


def test_each_shipped_model_declares_its_observation_and_reads_the_shipped_network():
    from touchgrasp.models.ranker import OBSERVATIONS, SHIPPED_FILES, load_pick, network_fingerprint, shipped_path
    from touchgrasp.models.train import model_from_checkpoint
    from touchgrasp.models.weights import shipped

    network, _ = model_from_checkpoint(shipped("grasp"))
    for obs in OBSERVATIONS:
        if obs in SHIPPED_FILES:
            assert obs in LearnedPick.load(shipped_path(obs)).observations
            model = load_pick(None, obs)
            assert obs in model.observations
            # fitted on the shipped network's hypotheses, which it reads
            assert model.training["network_sha256"] == network_fingerprint(network)
            model.check_network(network)
        else:
            with pytest.raises(RankerError, match=f"no learned pick is shipped for '{obs}'"):
                load_pick(None, obs)


def test_features_against_brute_force():
    """Palm distance, flexion and cloud attraction by loops here; a cloud far from the hand has
    no depth in it and no closure (QM value +1)."""
    from touchgrasp.hand.model import HandModel

    hand = HandModel.shadow()
    g = torch.Generator().manual_seed(0)
    B, K, N = 2, 3, 64
    q = torch.rand(B, K, 22, generator=g) * 0.5
    R = torch.eye(3).expand(B, K, 3, 3).contiguous()
    T = torch.randn(B, K, 3, generator=g) * 0.01
    points = torch.randn(B, N, 3, generator=g) * 0.02 + torch.tensor([0.5, 0.0, 0.0])  # half a metre away
    normals = torch.nn.functional.normalize(points - points.mean(1, keepdim=True), dim=-1)
    touch = (torch.rand(B, N, 16, generator=g) > 0.7).float()
    score = torch.rand(B, K, generator=g)
    X = hypothesis_features(q, R, T, score, points, normals, touch, hand)
    col = {f: X[..., i] for i, f in enumerate(FEATURES)}
    np.testing.assert_allclose(col["score"], score.numpy(), rtol=1e-6)
    np.testing.assert_allclose(col["flexion"], q.mean(-1).numpy(), rtol=1e-6)
    for b in range(B):
        c = points[b].numpy().mean(0)
        for k in range(K):
            assert col["palm_distance"][b, k] == pytest.approx(1000 * np.linalg.norm(T[b, k].numpy() - c), rel=1e-5)
            kp = hand.forward(q[b, k][None], R[b, k][None], T[b, k][None]).keypoints[0].numpy()
            want = 0.0
            for j in range(16):
                named = points[b].numpy()[touch[b, :, j].numpy() > 0.5]
                if len(named):
                    want += min(np.linalg.norm(kp[j] - p) for p in named)
            assert col["attraction"][b, k] == pytest.approx(want, rel=1e-5)
    for f in ("penetration", "inside_hand", "inside_solid"):
        assert np.all(col[f] == 0), f
    assert np.all(col["qm"] == 1.0)


def _fake_pairs(tmp_path, n_items=24, K=4, seed=0, provenance=None):
    """Two (sets, simulation) folders whose success follows ``attraction`` < 0: the score head's
    pick (the lowest ``score`` value) is a coin flip, so a fitted pick can only win by reading it.
    ``provenance``: what the sets record of their making (none by default, as sets written before
    they recorded it)."""
    rng = np.random.default_rng(seed)
    pairs = []
    for p in range(2):
        gd, sd = tmp_path / f"g{p}", tmp_path / f"s{p}"
        gd.mkdir()
        sd.mkdir()
        for i in range(n_items):
            X = rng.normal(size=(K, len(FEATURES)))
            ok = X[:, 1] < 0
            metrics = {f"pick_{f}": X[:, j] for j, f in enumerate(FEATURES)}
            metrics.update(code_satisfaction=rng.uniform(size=K), qm=rng.normal(size=K))
            gs = GraspSet(object=f"toy_{i}", task="hold", code=0, joint_names=[f"J{j}" for j in range(22)],
                          q=np.zeros((K, 22)), R=np.tile(np.eye(3), (K, 1, 1)), T=np.zeros((K, 3)), metrics=metrics,
                          method="network+clear1mm", provenance=provenance or {})
            f = gd / f"toy_{i}__hold.npz"
            gs.save(f)
            rep = {"grasps_sha256": hashlib.sha256(f.read_bytes()).hexdigest(),
                   "grasps": [{"index": k, "success": bool(ok[k])} for k in range(K)]}
            (sd / f"toy_{i}__hold.json").write_text(json.dumps(rep))
        pairs.append((str(gd), str(sd)))
    return pairs


def test_training_table_checks_and_cross_validation(tmp_path, run):  # noqa: F811
    from touchgrasp.models.ranker_fit import cross_validate, fit, main, training_table

    pairs = _fake_pairs(tmp_path)
    table = training_table(pairs)
    assert table["X"].shape == (2 * 24 * 4, len(FEATURES)) and len(set(table["item"].tolist())) == 48
    r = cross_validate(table)
    # the learned pick finds the successes the own pick misses (it was fitted on other folders)
    assert r["wins"] > r["losses"] + 10 and r["learned"] > r["own"], r
    assert r["ceiling"] >= r["learned"]
    # the baseline is the score head's pick, by loops here, whatever the sets' order
    own = 0
    for item in sorted(set(table["item"].tolist())):
        rows = np.nonzero(table["item"] == item)[0]
        own += bool(table["success"][rows[np.argmin(table["X"][rows, 0])]])
    assert r["own"] == own
    shuffled = dict(table)
    perm = np.random.default_rng(3).permutation(len(table["X"]))
    shuffled = {k: (v[perm] if getattr(v, "ndim", 0) else v) for k, v in table.items()}
    assert cross_validate(shuffled)["own"] == own
    model = fit(table, code=True)
    assert sorted(model.models) == ["code", "success"] and model.training["hypotheses"] == len(table["X"])
    out = tmp_path / "pick.safetensors"
    with pytest.raises(SystemExit, match="--network"):  # which network's hypotheses they are
        main(["fit", *(f"{g}:{s}" for g, s in pairs), "-o", str(out)])
    with pytest.raises(SystemExit, match="3 hypotheses per input, the sets hold 4"):  # not that network's
        main(["fit", *(f"{g}:{s}" for g, s in pairs), "-o", str(out), "--network", str(run)])
    with pytest.raises(SystemExit, match="no such grasp network"):
        main(["fit", *(f"{g}:{s}" for g, s in pairs), "-o", str(out), "--network", str(tmp_path / "none")])
    (tmp_path / "k3").mkdir()
    k3 = _fake_pairs(tmp_path / "k3", K=3)
    main(["fit", *(f"{g}:{s}" for g, s in k3), "-o", str(out), "--note", "toys", "--network", str(run)])
    from touchgrasp.models.ranker import network_fingerprint
    from touchgrasp.models.train import model_from_checkpoint

    stored = LearnedPick.load(out).training
    assert stored["data"] == "toys" and stored["network_sha256"] == network_fingerprint(model_from_checkpoint(run)[0])
    # a simulation of another file, a first-only simulation and sets without the values are refused
    g0, s0 = pairs[0]
    rep = json.loads((tmp_path / "s0" / "toy_0__hold.json").read_text())
    (tmp_path / "s0" / "toy_0__hold.json").write_text(json.dumps(dict(rep, grasps_sha256="0" * 64)))
    with pytest.raises(RankerError, match="another file"):
        training_table(pairs)
    sha = hashlib.sha256((tmp_path / "g0" / "toy_0__hold.npz").read_bytes()).hexdigest()
    (tmp_path / "s0" / "toy_0__hold.json").write_text(json.dumps(dict(rep, grasps_sha256=sha, grasps=rep["grasps"][:1])))
    with pytest.raises(RankerError, match="every grasp"):
        training_table(pairs)
    gs = GraspSet.load(tmp_path / "g1" / "toy_0__hold.npz")
    gs.metrics.pop("pick_qm")
    gs.save(tmp_path / "g1" / "toy_0__hold.npz", overwrite=True)
    with pytest.raises(RankerError, match="pick_qm"):
        training_table(pairs[1:])
    with pytest.raises(SystemExit, match="GRASPS:SIMULATION"):
        main(["cv", g0])
    with pytest.raises(SystemExit, match="exists"):  # before the data are read
        main(["fit", f"{tmp_path / 'none'}:{tmp_path / 'none'}", "-o", str(out), "--network", str(run)])
    with pytest.raises(SystemExit, match="for fit"):
        main(["cv", f"{g0}:{s0}", "-o", str(tmp_path / "x.safetensors")])
    for flag, value in (("--observation", "partial"), ("--network", str(run))):
        with pytest.raises(SystemExit, match="for fit"):
            main(["cv", f"{g0}:{s0}", flag, value])
    assert model.training["observations"] == ["full"]
    assert fit(table, observation="partial").observations == ("partial",)
    with pytest.raises(RankerError, match="observation 'depth'"):
        fit(table, observation="depth")


def test_fit_takes_the_network_and_observation_the_sets_record(run, objects, object_file, tmp_path):  # noqa: F811
    """The network planner's sets record their clouds and network (read back with numpy); fit takes
    both from them with no flags, refuses flags that disagree and sets of two networks; the
    fingerprint is the same through wrappers and another precision, not for rounded weights."""
    import copy

    from touchgrasp.dataset import load
    from touchgrasp.models.evaluate import evaluate_grasp
    from touchgrasp.models.predict import predict_grasps
    from touchgrasp.models.ranker import network_fingerprint
    from touchgrasp.models.ranker_fit import fit, main, training_table
    from touchgrasp.models.train import load_checkpoint, model_from_checkpoint
    from touchgrasp.models.weights import export

    net = model_from_checkpoint(run)[0]
    sha = network_fingerprint(net)
    evaluate_grasp(run, "all", annotations=objects[:1], quiet=True, clear_mm=1.0, observation="partial",
                   jitter_mm=0.0, pick="score", grasps_out=tmp_path / "ev")
    from touchgrasp.shapes import shape_signature

    with np.load(next((tmp_path / "ev").glob("*.npz")), allow_pickle=False) as z:
        assert {k[len("provenance/"):]: str(z[k]) for k in z.files if k.startswith("provenance/")} == {
            "observation": "partial", "network": str(run), "network_sha256": sha, "input_jitter_mm": "0",
            "codes": "annotation", "object_shape": shape_signature(objects[0].vertices, objects[0].faces)}
    gs = predict_grasps(load(object_file), "hold", 2, checkpoint=run, device="cpu")
    assert gs.provenance["network_sha256"] == sha and gs.provenance["observation"] == "full"
    assert gs.provenance["object_shape"] == shape_signature(load(object_file).vertices, load(object_file).faces)
    # a checkpoint passed as read (stable_bank's network mode) is named by its config, not dumped
    from touchgrasp.models.evaluate import network_provenance

    named = network_provenance(net, load_checkpoint(run), "full", 0.0, False)["network"]
    assert named.startswith("a checkpoint of config") and len(named) < 80

    prov = {"observation": "partial", "network": str(run), "network_sha256": sha, "input_jitter_mm": "0",
            "codes": "annotation"}
    (tmp_path / "rec").mkdir()
    pairs = [f"{g}:{s}" for g, s in _fake_pairs(tmp_path / "rec", K=3, provenance=prov)]
    out = tmp_path / "pick.safetensors"
    main(["fit", *pairs, "-o", str(out)])  # neither --network nor --observation
    t = LearnedPick.load(out).training
    assert (t["network_sha256"], t["network"], t["observations"]) == (sha, str(run), ["partial"])
    assert (t["input_jitter_mm"], t["codes"]) == (["0"], ["annotation"])
    main(["fit", *pairs, "-o", str(out), "--force", "--network", str(run), "--observation", "partial"])  # agreeing
    with pytest.raises(SystemExit, match="hypotheses of partial clouds, not full"):
        main(["fit", *pairs, "-o", str(out), "--force", "--observation", "full"])
    ck = load_checkpoint(run)
    name = next(k for k, v in ck["model"].items() if v.is_floating_point())
    ck["model"][name] = ck["model"][name] + 1e-3
    other = export(ck, tmp_path / "other.safetensors")
    with pytest.raises(SystemExit, match="not the network of the sets' hypotheses"):
        main(["fit", *pairs, "-o", str(out), "--force", "--network", str(other)])
    (tmp_path / "two").mkdir()
    two = _fake_pairs(tmp_path / "two", K=3, provenance=dict(prov, network_sha256="0" * 64))
    with pytest.raises(RankerError, match="two network_sha256 values"):
        fit(training_table([tuple(pairs[0].split(":", 1)), two[0]]))
    # the same network under two names, with two input noises: one model, both recorded
    (tmp_path / "renamed").mkdir()
    renamed = _fake_pairs(tmp_path / "renamed", K=3, provenance=dict(prov, network="shipped", input_jitter_mm="2"))
    t = fit(training_table([tuple(pairs[0].split(":", 1)), renamed[0]])).training
    assert t["network_sha256"] == sha and t["network"] == ", ".join(sorted(["shipped", str(run)])) and t["input_jitter_mm"] == ["0", "2"]
    # sets without a record beside recorded ones: only with the flags that speak for them
    (tmp_path / "old").mkdir()
    old = _fake_pairs(tmp_path / "old", K=3)
    mix = training_table([tuple(pairs[0].split(":", 1)), old[0]])
    with pytest.raises(RankerError, match="does not record its observation.*give --observation"):
        fit(mix)
    with pytest.raises(RankerError, match="does not record its network_sha256.*give --network"):
        fit(mix, observation="partial")
    assert fit(mix, observation="partial", network=run).training["network_sha256"] == sha
    (tmp_path / "mixed").mkdir()
    mixed = _fake_pairs(tmp_path / "mixed", K=3, provenance=dict(prov, observation="mixed"))
    with pytest.raises(RankerError, match="'mixed' clouds"):
        fit(training_table(mixed))
    # the same values wrapped or in double precision are the same network; rounded to half, another
    assert network_fingerprint(torch.nn.DataParallel(net)) == sha
    assert network_fingerprint(copy.deepcopy(net).double()) == sha
    assert network_fingerprint(copy.deepcopy(net).half()) != sha


def test_evaluation_stores_the_values_and_picks_with_the_learned_rule(run, headless_run, objects, pick_model,  # noqa: F811
                                                                     partial_pick_model, tmp_path, monkeypatch):
    """With clearing, the sets carry each hypothesis's values (its flexion is its own q's); the learned pick
    (the default there) puts first the hypothesis of highest utility; it is refused without clearing, with two
    inputs, with a network without a score head, with a model of another K and on clouds of another
    observation than the model's."""
    from touchgrasp.models.evaluate import evaluate_grasp

    kw = dict(annotations=objects[:1], quiet=True, clear_mm=1.0, pick_model=pick_model, observation="full", jitter_mm=0.0)
    rep = evaluate_grasp(run, "all", grasps_out=tmp_path / "own", pick="score", **kw)
    assert "learned" in rep["top1_by"] and rep["pick"] == "score"
    # the default pick of cleared hypotheses is the learned one, where it applies
    learned = evaluate_grasp(run, "all", grasps_out=tmp_path / "learned", **kw)
    assert learned["pick"] == "learned" and learned["top1"] == rep["top1_by"]["learned"]
    # not where it was confirmed: not cleared, or the config's jittered clouds
    assert evaluate_grasp(run, "all", annotations=objects[:1], quiet=True)["pick"] == "score"
    assert evaluate_grasp(run, "all", **dict(kw, jitter_mm=2.0))["pick"] == "score"
    # a model is used on the observation it was fitted on only, and is the default there
    with pytest.raises(RankerError, match="fitted on full clouds, given 'partial'"):
        evaluate_grasp(run, "all", **dict(kw, observation="partial"))
    partial = evaluate_grasp(run, "all", **dict(kw, observation="partial", pick_model=partial_pick_model))
    assert partial["pick"] == "learned" and partial["observation"] == "partial"
    with pytest.raises(RankerError, match="fitted on partial clouds, given 'full'"):
        evaluate_grasp(run, "all", **dict(kw, pick_model=partial_pick_model))
    with pytest.raises(RankerError, match="given 'full'"):  # no observation given: the run's config's
        evaluate_grasp(run, "all", **{k: v for k, v in dict(kw, pick_model=partial_pick_model).items() if k != "observation"})
    # the shipped single-view model (here one that reads this network) is the default there, and
    # the full one is not used on single views; one that cannot read the network leaves the score head
    from touchgrasp.models import ranker

    assert evaluate_grasp(run, "all", **dict(kw, observation="partial", pick_model=None))["pick"] == "score"
    monkeypatch.setitem(ranker._SHIPPED, "partial", LearnedPick.load(partial_pick_model))
    monkeypatch.setitem(ranker._SHIPPED, "full", LearnedPick.load(pick_model))
    assert evaluate_grasp(run, "all", **dict(kw, observation="partial", pick_model=None))["pick"] == "learned"
    assert evaluate_grasp(run, "all", **dict(kw, pick_model=None))["pick"] == "learned"
    assert evaluate_grasp(run, "all", **dict(kw, pick_model=None, refine_steps=1))["pick"] == "score"
    assert evaluate_grasp(run, "all", **dict(kw, pick_model=None, clear_mm=2.0))["pick"] == "score"  # another margin
    monkeypatch.undo()
    model = LearnedPick.load(pick_model)
    for f in sorted((tmp_path / "own").glob("*.npz")):
        own, by = GraspSet.load(f), GraspSet.load(tmp_path / "learned" / f.name)
        for gs in (own, by):  # each value belongs to its own grasp, in either order
            np.testing.assert_allclose(gs.metrics["pick_flexion"], gs.q.mean(1), rtol=1e-5)
        u = model.utility(np.stack([own.metrics[f"pick_{k}"] for k in FEATURES], 1))
        np.testing.assert_allclose(by.q[0], own.q[int(np.argmax(u))], atol=1e-6)  # the same cleared hypothesis
        np.testing.assert_allclose(np.sort(by.q[:, 0]), np.sort(own.q[:, 0]), atol=1e-6)  # all of them, reordered
        np.testing.assert_allclose(np.sort(by.metrics["pick_score"]), np.sort(own.metrics["pick_score"]), rtol=1e-6)
    for refused, words in ((dict(clear_mm=None), "no clearing"), (dict(inputs=2), "inputs 2")):
        with pytest.raises(TouchgraspError, match=words):
            evaluate_grasp(run, "all", pick="learned", **dict(kw, **refused))
        with pytest.raises(TouchgraspError, match=words):  # a model named where it cannot apply
            evaluate_grasp(run, "all", **dict(kw, **refused))
    with pytest.raises(RankerError, match="score head"):
        evaluate_grasp(headless_run, "all", pick="learned", **kw)
    from touchgrasp.models.pick import HypothesisPicker

    with pytest.raises(TouchgraspError, match="cleared hypotheses"):  # never on the raw hypotheses
        HypothesisPicker("learned")
    with pytest.raises(RankerError, match="8 hypotheses per input, the grasp network gives 3"):
        # the shipped model was fitted on the shipped network's K
        evaluate_grasp(run, "all", pick="learned", **dict(kw, pick_model=None))
    with pytest.raises(RankerError, match="score head"):  # a model named for a network it cannot read
        evaluate_grasp(headless_run, "all", **kw)
    # a model that records its network is refused for another one (here: the same weights perturbed)
    from touchgrasp.models.ranker import network_fingerprint
    from touchgrasp.models.train import load_checkpoint, model_from_checkpoint
    from touchgrasp.models.weights import export

    mine = LearnedPick.load(pick_model)
    mine.training["network_sha256"] = network_fingerprint(model_from_checkpoint(run)[0])
    mine_path = mine.save(tmp_path / "mine.safetensors")
    assert evaluate_grasp(run, "all", **dict(kw, pick_model=mine_path))["pick"] == "learned"
    ck = load_checkpoint(run)
    # the same tensors through a weights file read the same; one changed weight does not
    assert network_fingerprint(model_from_checkpoint(export(ck, tmp_path / "same.safetensors"))[0]) == \
        mine.training["network_sha256"]
    name = next(k for k, v in ck["model"].items() if v.is_floating_point())
    ck["model"][name] = ck["model"][name] + 1e-3
    other = export(ck, tmp_path / "other.safetensors")
    with pytest.raises(RankerError, match="another grasp network"):
        evaluate_grasp(other, "all", **dict(kw, pick_model=mine_path))
    # with the shipped model, such a network keeps its values and loses only the learned row
    plain = evaluate_grasp(headless_run, "all", grasps_out=tmp_path / "noscore", **dict(kw, pick_model=None))
    assert "learned" not in plain["top1_by"]
    assert "pick_score" in GraspSet.load(next((tmp_path / "noscore").glob("*.npz"))).metrics


def test_predict_rank_by_learned_breaks_ties_in_the_score_heads_order(run, object_file, pick_model, tmp_path,  # noqa: F811
                                                                      monkeypatch):
    """Equal utilities (trees give alike hypotheses one value) keep the score head's order: with
    every utility equal, the set is in ascending pick_score, not in the hypotheses' own order."""
    from touchgrasp.models.ranker import LearnedPick

    monkeypatch.setattr(LearnedPick, "utility", lambda self, X: np.zeros(np.asarray(X).shape[:-1]))
    out = tmp_path / "ties.npz"
    r = CliRunner().invoke(cli, ["predict", str(object_file), "--task", "hold", "-n", "6", "--checkpoint", str(run),
                                 "--device", "cpu", "--rank-by", "learned", "--pick-model", str(pick_model),
                                 "-o", str(out)])
    assert r.exit_code == 0, r.output
    m = GraspSet.load(out).metrics
    assert np.all(m["pick_utility"] == 0)  # every pair tied: the check below is the whole order
    s = m["pick_score"]
    assert np.ptp(s) > 0 and np.all(np.diff(s) >= 0)


def test_predict_rank_by_learned(run, object_file, pick_model, partial_pick_model, tmp_path, monkeypatch):  # noqa: F811
    """--rank-by learned: the set is in descending utility, which is the model's on the stored
    values; with --no-clear it is refused before anything is written; it is the default where it
    applies; the CLI's choices are the API's."""
    from touchgrasp.cli import predict as predict_cli
    from touchgrasp.models.predict import PREDICT_RANKS

    out = tmp_path / "g.npz"
    base = ["predict", str(object_file), "--task", "hold", "-n", "6", "--checkpoint", str(run), "--device", "cpu",
            "--rank-by", "learned", "--pick-model", str(pick_model)]
    r = CliRunner().invoke(cli, base + ["-o", str(out)])
    assert r.exit_code == 0, r.output
    gs = GraspSet.load(out)
    u = gs.metrics["pick_utility"]
    assert len(gs) == 6 and np.all(np.diff(u) <= 0)
    tie = np.diff(u) == 0  # ties in the score head's order (its lower value first), as the evaluation's
    assert np.all(np.diff(gs.metrics["pick_score"])[tie] >= 0)
    X = np.stack([gs.metrics[f"pick_{k}"] for k in FEATURES], 1)
    np.testing.assert_allclose(LearnedPick.load(pick_model).utility(X), u, atol=1e-12)
    np.testing.assert_allclose(gs.metrics["pick_flexion"], gs.q.mean(1), rtol=1e-5)
    assert np.all(gs.metrics["pick_score"] >= 0)  # a negated log-softmax
    assert "loss_total" not in gs.metrics  # mesh-free: no annotation loss was computed
    r = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "bad.npz"), "--no-clear"])
    assert r.exit_code != 0 and "cleared" in r.output and not (tmp_path / "bad.npz").exists()
    # the default: learned for cleared full clouds of a network the model reads, else the total loss
    plain = [a for a in base if a not in ("--rank-by", "learned")]
    r = CliRunner().invoke(cli, plain + ["-o", str(tmp_path / "d.npz")])
    assert r.exit_code == 0, r.output
    m = GraspSet.load(tmp_path / "d.npz").metrics
    assert "pick_utility" in m and "loss_total" not in m
    shipped = plain[:-2]  # without --pick-model: elsewhere the default is the total loss
    for extra in (["--no-clear"], ["--observation", "partial"]):
        name = tmp_path / f"default{len(extra)}.npz"
        r = CliRunner().invoke(cli, shipped + ["-o", str(name)] + extra)
        assert r.exit_code == 0, r.output
        m = GraspSet.load(name).metrics
        assert "pick_utility" not in m and "loss_total" in m, extra
        r = CliRunner().invoke(cli, plain + ["-o", str(tmp_path / "bad.npz")] + extra)
        assert r.exit_code != 0 and "--pick-model" in r.output, r.output  # named where it cannot apply
    from touchgrasp.models.predict import predict_grasps
    from touchgrasp.dataset import load

    ann = load(object_file)
    m = predict_grasps(ann, "hold", 2, checkpoint=run, device="cpu").metrics  # the shipped model reads K = 8 only
    assert "loss_total" in m and "pick_utility" not in m
    rank = next(p for p in predict_cli.command.params if p.name == "rank_by")
    assert tuple(rank.type.choices) == PREDICT_RANKS
    # a single view is ranked by a model of single views only
    r = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "bad.npz"), "--observation", "partial"])
    assert r.exit_code != 0 and "fitted on full clouds" in r.output, r.output
    r = CliRunner().invoke(cli, base[:-1] + [str(partial_pick_model), "-o", str(tmp_path / "p.npz"), "--observation", "partial"])
    assert r.exit_code == 0, r.output
    assert "pick_utility" in GraspSet.load(tmp_path / "p.npz").metrics
    # with shipped models that read this network, the default is learned on full clouds only
    from touchgrasp.models import ranker

    monkeypatch.setitem(ranker._SHIPPED, "partial", LearnedPick.load(partial_pick_model))
    monkeypatch.setitem(ranker._SHIPPED, "full", LearnedPick.load(pick_model))
    for extra, learned in ((["--observation", "full"], True), (["--observation", "partial"], False),
                           (["--clear", "2"], False)):
        name = tmp_path / f"shipped_{'_'.join(extra)}.npz"
        r = CliRunner().invoke(cli, shipped + ["-o", str(name)] + extra)
        assert r.exit_code == 0, r.output
        assert ("pick_utility" in GraspSet.load(name).metrics) == learned, extra


def test_stored_models_with_bad_trees_or_links_are_refused(tmp_path):
    from sklearn.ensemble import HistGradientBoostingClassifier, HistGradientBoostingRegressor

    X, y = _data(500)
    t = TreeEnsemble.from_sklearn(HistGradientBoostingClassifier(random_state=0, max_iter=3).fit(X, y))
    with pytest.raises(RankerError, match="link"):
        LearnedPick({"success": t, "code": t})  # a probability where a share is expected
    with pytest.raises(RankerError, match="loss"):
        TreeEnsemble.from_sklearn(HistGradientBoostingRegressor(loss="poisson", max_iter=3).fit(X, np.abs(X[:, 0])))
    arrays = [t.feature.copy(), t.threshold, t.left.copy(), t.right, t.leaf, t.missing_left, t.value, t.tree_start]
    inner = int(np.nonzero(~t.leaf)[0][0])
    cyc = [a.copy() for a in arrays]
    cyc[2][inner] = inner  # the root's left child is itself
    cyc[3][inner] = inner
    with pytest.raises(RankerError, match="cycle"):
        TreeEnsemble(*cyc, t.baseline).raw(X)
    neg = [a.copy() for a in arrays]
    neg[0][inner] = -1
    with pytest.raises(RankerError, match="negative"):
        TreeEnsemble(*neg, t.baseline)


def test_features_do_not_depend_on_the_frame():
    """Moving the cloud and the grasps together (a rotation about gravity and a shift) leaves every
    value as it was, with the cloud touching the hand (non-zero depths and attraction)."""
    from touchgrasp.hand.model import HandModel
    from touchgrasp.models.rotation import rotation_from_6d

    hand = HandModel.shadow()
    g = torch.Generator().manual_seed(1)
    B, K = 1, 3
    q = torch.rand(B, K, 22, generator=g) * 0.6
    R = rotation_from_6d(torch.randn(B, K, 6, generator=g))
    T = torch.zeros(B, K, 3)
    st = hand.forward(q[0], R[0], T[0])
    # the cloud: the first hand's surface pushed 3 mm inwards, plus a blob at the palm
    pts = (st.surface_points[0] - 0.003 * st.surface_normals[0])[::4]
    points = torch.cat([pts, torch.randn(64, 3, generator=g) * 0.01])[None]
    normals = torch.nn.functional.normalize(points - points.mean(1, keepdim=True), dim=-1)
    touch = (torch.rand(B, points.shape[1], 16, generator=g) > 0.8).float()
    score = torch.rand(B, K, generator=g)
    X = hypothesis_features(q, R, T, score, points, normals, touch, hand)
    assert X[0, 0, FEATURES.index("inside_hand")] > 1.0 and X[0, 0, FEATURES.index("inside_solid")] > 0
    c, s_ = np.cos(0.7), np.sin(0.7)
    Rz = torch.tensor([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float32)
    shift = torch.tensor([0.3, -0.2, 0.1])
    Y = hypothesis_features(q, Rz @ R, T @ Rz.T + shift, score, points @ Rz.T + shift, normals @ Rz.T, touch, hand)
    np.testing.assert_allclose(Y, X, rtol=1e-4, atol=1e-4)
