"""Training: each loss term goes down in one step, quick training, checkpoints, exact resume."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from test_models_toys import toy_objects
from touchgrasp.models.config import load_config
from touchgrasp.models.data import CloudDataset, collate
from touchgrasp.models.train import build_model, model_meta, step_loss, train

TERMS = ("attraction", "repulsion", "self_collision", "penetration")


def tiny_cfg(**train_over):
    over = {
        "model": {"backbone_args": {"widths": [8, 16, 32], "first_dl": 0.015, "max_neighbors": 8}, "hypotheses": 3, "hidden": 32},
        "data": {"num_points": 128, "samples_per_epoch": 4},
        "train": {"epochs": 2, "batch_size": 2, "lr": 3e-3, **train_over},
    }
    return load_config("grasp_quick", over)


@pytest.fixture(scope="module")
def objects():
    return toy_objects(2)


@pytest.fixture(scope="module")
def setup(objects):
    from touchgrasp.models.losses import GraspObjective

    torch.manual_seed(0)
    cfg = tiny_cfg()
    ds = CloudDataset(objects, num_points=128, seed=0)
    meta = model_meta(cfg, ds)
    obj = GraspObjective(ds, cfg["loss"], "cpu")
    batch = collate([ds[i] for i in range(len(ds))])
    return cfg, ds, meta, obj, batch


def _normalised_step(model, loss):
    """One SGD step down ``loss`` of unit length in parameter space: each term has its own scale."""
    opt = torch.optim.SGD(model.parameters(), lr=1e-3)
    opt.zero_grad()
    loss.backward()
    gnorm = torch.sqrt(sum((p.grad**2).sum() for p in model.parameters() if p.grad is not None))
    for p in model.parameters():
        if p.grad is not None:
            p.grad /= gnorm
    opt.step()


def test_each_loss_term_goes_down_in_one_step(setup):
    cfg, ds, meta, obj, batch = setup
    for term in TERMS:
        torch.manual_seed(1)
        model = build_model(cfg, meta)
        with torch.no_grad():
            # place the hypotheses inside the object so that penetration and repulsion are active
            model.head[-1].bias.view(model.K, -1)[:, -3:] *= 0.2
        before = obj(obj.predict(model, batch), batch)[term].mean()
        assert before > 0, f"{term} is zero on the fixed batch: the step cannot be tested"
        _normalised_step(model, before)
        with torch.no_grad():
            after = obj(obj.predict(model, batch), batch)[term].mean()
        assert after < before, f"{term}: {float(before)} -> {float(after)}"


def test_object_penetration_term_goes_down_in_one_step_and_sums_the_objects_samples(setup):
    """loss.object_penetration: Σ over the object's own surface samples (seed 11) of their depth
    inside the posed hand (HandSolid), weighted into the total; one normalised step lowers it."""
    from touchgrasp.hand.solid import HandSolid
    from touchgrasp.models.losses import GraspObjective, to_mesh_frame
    from touchgrasp.quality.metrics import LOSS_SAMPLE_SEED, object_surface_samples

    cfg, ds, meta, _, batch = setup
    loss = {**cfg["loss"], "object_penetration": 2.0, "object_penetration_samples": 256}
    obj = GraspObjective(ds, loss, "cpu")
    torch.manual_seed(1)
    model = build_model(cfg, meta)
    with torch.no_grad():
        model.head[-1].bias.view(model.K, -1)[:, -3:] *= 0.2
    out = obj.predict(model, batch)
    res = obj(out, batch)
    before = res["object_penetration"].mean()
    assert before > 0, "no object sample inside a hand on the fixed batch: the step cannot be tested"
    plain = GraspObjective(ds, cfg["loss"], "cpu")(out, batch)
    assert "object_penetration" not in plain
    # the score head's term follows the total's best hypothesis, which the new term may move
    bare = lambda r: r["total"] - float(cfg["loss"]["score"]) * r.get("score", torch.zeros_like(r["total"]))  # noqa: E731
    torch.testing.assert_close(bare(res) - bare(plain), 2.0 * res["object_penetration"])
    # the term of item 0, hypothesis 1, from its samples and the hand posed in the mesh frame
    R, T = to_mesh_frame(out["R"], out["T"], batch["rotation_z"], batch["centre"])
    st = obj.hand.model.forward(out["q"][0, 1:2], R[0, 1:2], T[0, 1:2])
    bank = ds.banks[int(batch["object_index"][0])]
    pts = object_surface_samples(bank.annotation.vertices, bank.annotation.faces, 256, seed=LOSS_SAMPLE_SEED)
    torch.testing.assert_close(res["object_penetration"][0, 1], HandSolid(obj.hand.model).depth(st, pts).sum(), rtol=1e-4, atol=1e-7)
    _normalised_step(model, before)
    with torch.no_grad():
        after = obj(obj.predict(model, batch), batch)["object_penetration"].mean()
    assert after < before


def test_joint_angles_stay_within_limits_so_angle_loss_is_zero(setup):
    cfg, ds, meta, obj, batch = setup
    model = build_model(cfg, meta)
    with torch.no_grad():
        model.head[-1].bias.normal_(std=50.0)
        out = obj.predict(model, batch)
        terms = obj(out, batch)
    lo, hi = torch.tensor(meta["q_lower"]), torch.tensor(meta["q_upper"])
    assert torch.all(out["q"] >= lo - 1e-6) and torch.all(out["q"] <= hi + 1e-6)
    assert torch.all(terms["angle"] == 0)


def test_attraction_matches_bruteforce_distance_to_area(setup):
    """The objective maps grasps from the rotated item frame back to the mesh: check the
    attraction term against trimesh distances to the area faces, computed in the mesh frame."""
    from touchgrasp.codes import PARTS
    from touchgrasp.hand.model import HandModel

    cfg, ds, meta, obj, batch = setup
    torch.manual_seed(2)
    model = build_model(cfg, meta)
    with torch.no_grad():
        out = obj.predict(model, batch)
        terms = obj(out, batch)
    hand = HandModel.shadow()
    for b in range(batch["points"].shape[0]):
        bi, task = ds.items[int(batch["item_index"][b])]
        ann = ds.banks[bi].annotation
        Rz = batch["rotation_z"][b].double().numpy()
        c = batch["centre"][b].double().numpy()
        for k in range(out["q"].shape[1]):
            R = Rz.T @ out["R"][b, k].double().numpy()
            T = Rz.T @ out["T"][b, k].double().numpy() + c
            kp = hand.forward(out["q"][b, k][None], torch.tensor(R, dtype=torch.float32)[None],
                              torch.tensor(T, dtype=torch.float32)[None]).keypoints[0].double().numpy()
            total = 0.0
            for j, part in enumerate(PARTS):
                faces = np.concatenate([a.faces for a in ann.tasks[task].areas if a.code.touches(part)] or [np.zeros(0, int)])
                if faces.size == 0:
                    continue
                sub = trimesh.Trimesh(ann.vertices, ann.faces[faces], process=False)
                _, dist, _ = trimesh.proximity.closest_point(sub, kp[j][None])
                total += float(dist[0])
            assert abs(total - float(terms["attraction"][b, k])) < 2e-4


@pytest.mark.parametrize("per_epoch", [3, 4, 11])
def test_epochs_shorter_or_longer_than_the_items_draw_every_item_equally(per_epoch):
    """Counted through the training loop's own sampler: over whole passes every (object, task)
    item is drawn equally often, each sample carries the item it was drawn from, and evaluation's
    one-sample-per-item epoch is the items in order. (Indices modulo the item count drew only the
    first ``samples_per_epoch`` items, ever.)"""
    from touchgrasp.models.train import EpochSampler

    ds = CloudDataset(toy_objects(6), num_points=32, seed=3, samples_per_epoch=per_epoch)
    n = len(ds.items)
    assert n == 6 and per_epoch != n
    epochs = n  # epochs x per_epoch samples = per_epoch whole passes
    sampler = EpochSampler(len(ds), seed=3)
    counts = np.zeros(n, dtype=int)
    for e in range(epochs):
        sampler.set_epoch(e)
        ds.set_epoch(e)
        for i in sampler:
            item = ds[i]
            k = int(item["item_index"])
            counts[k] += 1
            assert ds.items[k][0] == int(item["object_index"])
            assert ds.describe(i) == (ds.banks[ds.items[k][0]].name, ds.items[k][1])
    assert counts.tolist() == [per_epoch] * n
    one_pass = CloudDataset(toy_objects(6), num_points=32, seed=3)
    assert [int(one_pass[i]["item_index"]) for i in range(len(one_pass))] == list(range(n))


def test_quick_training_lowers_loss_and_writes_loadable_checkpoint(tmp_path, objects, setup):
    _, ds, meta, obj, batch = setup
    cfg = tiny_cfg(epochs=3)
    r = train(cfg, tmp_path / "run", annotations=objects, quiet=True, device="cpu", seed=0)
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert ck["epoch"] == 2 and len(ck["history"]) == 3
    csv = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    assert len(csv) == 4 and "loss/total" in csv[0]
    torch.manual_seed(0)
    fresh = build_model(cfg, ck["meta"])
    trained = build_model(cfg, ck["meta"])
    trained.load_state_dict(ck["model"])
    with torch.no_grad():
        l0 = float(step_loss(fresh, batch, obj, cfg, torch.device("cpu"))[0])
        l1 = float(step_loss(trained, batch, obj, cfg, torch.device("cpu"))[0])
    assert l1 < l0, (l0, l1)
    # a run folder is not overwritten without force
    from touchgrasp.errors import TouchgraspError

    with pytest.raises(TouchgraspError, match="exists"):
        train(cfg, tmp_path / "run", annotations=objects, quiet=True, device="cpu")


def test_resume_equals_uninterrupted_run(tmp_path, objects):
    cfg = tiny_cfg(epochs=2)
    full = train(cfg, tmp_path / "a", annotations=objects, quiet=True, device="cpu", seed=3)
    train(cfg, tmp_path / "b", annotations=objects, quiet=True, device="cpu", seed=3, max_epochs=1)
    half = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    assert half["epoch"] == 0
    resumed = train(cfg, tmp_path / "b", annotations=objects, quiet=True, device="cpu", resume=True)
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["model"]
    for k in a:
        assert torch.equal(a[k], b[k]), k
    la = [h["loss/total"] for h in full.history]
    lb = [h["loss/total"] for h in resumed.history]
    assert la == lb


def test_time_budget_cuts_planned_epochs_and_resume_keeps_them(tmp_path, objects):
    cfg = tiny_cfg(epochs=5, time_budget_min=1e-6)
    r = train(cfg, tmp_path / "t", annotations=objects, quiet=True, device="cpu")
    ck = torch.load(tmp_path / "t" / "checkpoint.pt", weights_only=True)
    assert ck["planned_epochs"] == 1 and len(r.history) == 1
    again = train(cfg, tmp_path / "t", annotations=objects, quiet=True, device="cpu", resume=True)
    assert len(again.history) == 1


def test_a_resumed_budget_run_counts_the_wall_time_already_spent(tmp_path, objects):
    """The budget left after a resume is the budget less the run's recorded elapsed_s, which
    holds more than the epochs' step times (checkpoint writes, bookkeeping)."""
    from touchgrasp.io import atomic_path

    cfg = tiny_cfg(epochs=6, time_budget_min=1.0)
    train(cfg, tmp_path / "t", annotations=objects, quiet=True, device="cpu", max_epochs=2)
    path = tmp_path / "t" / "checkpoint.pt"
    ck = torch.load(path, weights_only=True)
    rows = ck["history"]
    assert [r["epoch"] for r in rows] == [1, 2] and rows[1]["elapsed_s"] >= rows[0]["epoch_s"] + rows[1]["epoch_s"]
    # as if the two epochs had taken 59.9 of the 60 s (slow checkpoint writes): one more epoch
    # cannot fit, so the resumed run stops after the epoch it starts
    rows[-1]["elapsed_s"] = 59.9
    with atomic_path(path, overwrite=True) as tmp:
        torch.save(ck, tmp)
    again = train(cfg, tmp_path / "t", annotations=objects, quiet=True, device="cpu", resume=True)
    assert [r["epoch"] for r in again.history] == [1, 2, 3]
    assert torch.load(path, weights_only=True)["planned_epochs"] == 3


def _stage1_terms(obj, cfg, meta, batch):
    """A fresh network's grasps on ``batch``, their stage-1 terms and their mesh-frame R, T."""
    from touchgrasp.models.losses import to_mesh_frame

    obj.stage = 1
    torch.manual_seed(0)
    model = build_model(cfg, meta)
    with torch.no_grad():
        out = obj.predict(model, batch)
        terms = obj(out, batch)
        Rm, Tm = to_mesh_frame(out["R"], out["T"], batch["rotation_z"], batch["centre"])
    return out, terms, Rm, Tm


def test_stage1_regression_is_distance_to_nearest_stable_grasp(tmp_path, objects, setup):
    from touchgrasp.grasps import GraspSet
    from touchgrasp.hand.description import JOINT_NAMES
    from touchgrasp.models.losses import GraspObjective
    from touchgrasp.models.rotation import rotation_about_z

    cfg, ds, meta, _, batch = setup
    rng = np.random.default_rng(0)
    stable = {}
    for a in objects:
        S = 3
        q = rng.uniform(0, 0.5, (S, 24)).astype(np.float32)
        R = rotation_about_z(torch.tensor(rng.uniform(0, 6, S))).numpy()
        T = rng.normal(scale=0.05, size=(S, 3))
        GraspSet(a.name, "hold", 0, list(JOINT_NAMES), q, R, T).save(tmp_path / f"{a.name}.npz")
        stable[a.name] = (q[:, 2:], R, T)
    obj = GraspObjective(ds, cfg["loss"], "cpu", stable_grasps=str(tmp_path))
    out, terms, Rm, Tm = _stage1_terms(obj, cfg, meta, batch)
    for b in range(batch["points"].shape[0]):
        qs, Rs, Ts = stable[ds.banks[int(batch["object_index"][b])].name]
        for k in range(out["q"].shape[1]):
            d = [np.mean((out["q"][b, k].numpy() - qs[s]) ** 2) + 10 * np.linalg.norm(Tm[b, k].numpy() - Ts[s])
                 + np.sum((Rm[b, k].numpy() - Rs[s]) ** 2) for s in range(len(qs))]
            assert float(terms["regression"][b, k]) == pytest.approx(min(d), rel=1e-4)
    # a stage-1 run logs the term, stage 2 drops it
    cfg1 = tiny_cfg(epochs=2, stage1_epochs=1, stable_grasps=str(tmp_path))
    r = train(cfg1, tmp_path / "run", annotations=objects, quiet=True, device="cpu")
    assert r.history[0]["stage"] == 1 and "loss/regression" in r.history[0]
    assert r.history[1]["stage"] == 2 and "loss/regression" not in r.history[1]
    # loss.regression_stage2 keeps the same distance in stage 2, at its own weight
    anchored = GraspObjective(ds, {**cfg["loss"], "regression_stage2": 0.25}, "cpu", stable_grasps=str(tmp_path))
    plain = GraspObjective(ds, cfg["loss"], "cpu", stable_grasps=str(tmp_path))
    with torch.no_grad():
        a, p = anchored(out, batch), plain(out, batch)
    assert "regression" not in p
    assert torch.allclose(a["regression"], terms["regression"])
    assert torch.allclose(a["total"] - p["total"], 0.25 * terms["regression"], atol=1e-5)
    r = train(tiny_cfg(epochs=1, stable_grasps=str(tmp_path)) | {"loss": {**cfg["loss"], "regression_stage2": 0.25}},
              tmp_path / "run2", annotations=objects, quiet=True, device="cpu")
    assert r.history[0]["stage"] == 2 and "loss/regression" in r.history[0]


def test_functional_bank_targets_its_task_and_falls_back_to_stable(tmp_path):
    """Per item (object, task): the functional bank's <object>__<task>.npz when it holds grasps,
    else the object's stable grasps; an item with neither has regression 0."""
    from touchgrasp.grasps import GraspSet
    from touchgrasp.hand.description import JOINT_NAMES
    from touchgrasp.models.losses import GraspObjective
    from touchgrasp.models.rotation import rotation_about_z

    objs = toy_objects(3)
    cfg = tiny_cfg()
    ds = CloudDataset(objs, num_points=128, seed=0)
    meta = model_meta(cfg, ds)
    batch = collate([ds[i] for i in range(len(ds))])
    items = [(ds.banks[bi].name, task) for bi, task in ds.items]
    assert len({n for n, _ in items}) == len(items) == 3
    rng = np.random.default_rng(1)

    def grasps(name, task, S):
        q = rng.uniform(0, 0.5, (S, 24)).astype(np.float32)
        R = rotation_about_z(torch.tensor(rng.uniform(0, 6, S))).numpy()
        T = rng.normal(scale=0.05, size=(S, 3))
        return GraspSet(name, task, 0, list(JOINT_NAMES), q, R, T), (q[:, 2:], R, T)

    stable_dir, func_dir = tmp_path / "stable", tmp_path / "functional"
    stable_dir.mkdir()
    func_dir.mkdir()
    expected = {}
    # item 0: its functional grasps win over its object's stable ones
    gs, expected[0] = grasps(*items[0], 4)
    gs.save(func_dir / f"{items[0][0]}__{items[0][1]}.npz")
    grasps(items[0][0], "", 2)[0].save(stable_dir / f"{items[0][0]}.npz")
    # item 1: an empty functional file -> the stable grasps of its object
    grasps(*items[1], 3)[0].subset(np.zeros(0, dtype=np.int64)).save(func_dir / f"{items[1][0]}__{items[1][1]}.npz")
    gs, expected[1] = grasps(items[1][0], "", 2)
    gs.save(stable_dir / f"{items[1][0]}.npz")
    # item 2: nothing in either bank -> no target
    obj = GraspObjective(ds, cfg["loss"], "cpu", stable_grasps=str(stable_dir), functional_grasps=str(func_dir))
    assert obj.bank.sources == {"functional": 1, "stable": 1, "none": 1}
    out, terms, Rm, Tm = _stage1_terms(obj, cfg, meta, batch)
    for b in range(batch["points"].shape[0]):
        item = int(batch["item_index"][b])
        for k in range(out["q"].shape[1]):
            got = float(terms["regression"][b, k])
            if item not in expected:
                assert got == 0.0
                continue
            qs, Rs, Ts = expected[item]
            d = [np.mean((out["q"][b, k].numpy() - qs[s]) ** 2) + 10 * np.linalg.norm(Tm[b, k].numpy() - Ts[s])
                 + np.sum((Rm[b, k].numpy() - Rs[s]) ** 2) for s in range(len(qs))]
            assert got == pytest.approx(min(d), rel=1e-4)
    assert sorted(int(i) for i in batch["item_index"]) == [0, 1, 2]
    # a bank set that records another shape than its training object (a bank of other data with
    # the same names) is refused, naming the file; one recording this object's shape is read
    from touchgrasp.shapes import PROVENANCE_KEY, ShapeMismatchError, shape_signature

    ann = ds.banks[ds.items[0][0]].annotation
    gs = GraspSet.load(func_dir / f"{items[0][0]}__{items[0][1]}.npz")
    gs.provenance[PROVENANCE_KEY] = shape_signature(ann.vertices, ann.faces)
    gs.save(func_dir / f"{items[0][0]}__{items[0][1]}.npz", overwrite=True)
    assert GraspObjective(ds, cfg["loss"], "cpu", functional_grasps=str(func_dir)).bank.sources["functional"] == 1
    gs.provenance[PROVENANCE_KEY] = shape_signature(ann.vertices * 1.2, ann.faces)
    gs.save(func_dir / f"{items[0][0]}__{items[0][1]}.npz", overwrite=True)
    with pytest.raises(ShapeMismatchError, match=rf"{items[0][0]}__{items[0][1]}\.npz: a bank set of another shape"):
        GraspObjective(ds, cfg["loss"], "cpu", functional_grasps=str(func_dir))


def test_training_config_names_a_missing_functional_bank(tmp_path, monkeypatch):
    from touchgrasp.models.config import ConfigError
    from touchgrasp.models.train import make_objective

    monkeypatch.chdir(tmp_path)
    cfg = load_config("grasp_quick", {"train": {"stage1_epochs": 1, "functional_grasps": "runs/functional"}})
    with pytest.raises(ConfigError, match="--mode functional"):
        make_objective(cfg, None, "cpu")


def test_stage2_regression_needs_a_bank(tmp_path, monkeypatch):
    from touchgrasp.models.config import ConfigError
    from touchgrasp.models.train import make_objective

    monkeypatch.chdir(tmp_path)
    cfg = load_config("grasp_quick", {"train": {"stage1_epochs": 0}, "loss": {"regression_stage2": 0.2}})
    with pytest.raises(ConfigError, match="regression_stage2"):
        make_objective(cfg, None, "cpu")


def test_an_existing_rerun_recording_is_not_overwritten_without_force(tmp_path, objects):
    from touchgrasp.errors import TouchgraspError

    rrd = tmp_path / "curves.rrd"
    rrd.write_bytes(b"earlier recording")
    with pytest.raises(TouchgraspError, match="curves.rrd: exists"):
        train(tiny_cfg(epochs=1), tmp_path / "run", annotations=objects, quiet=True, rerun=str(rrd))
    assert rrd.read_bytes() == b"earlier recording"
    assert not (tmp_path / "run").exists()


def test_replan_epochs_fits_the_remaining_time():
    from touchgrasp.models.train import replan_epochs

    assert replan_epochs(1, 100, 60.0, 10.0) == 7  # 6 more epochs of 10 s fit in 60 s
    assert replan_epochs(4, 100, 25.0, 10.0) == 6  # a part of an epoch does not count
    assert replan_epochs(3, 5, 1e6, 1.0) == 5  # the config's epochs bound it
    assert replan_epochs(3, 100, -5.0, 1.0) == 3  # over budget: stop after the epoch done
    assert replan_epochs(2, 100, 10.0, 0.0) == 100  # a zero estimate cannot divide by zero


def test_time_budget_replans_after_every_epoch(tmp_path, objects, monkeypatch):
    import touchgrasp.models.train as tr

    calls = []
    real = tr.replan_epochs

    def spy(done, cap, remaining_s, per_epoch_s, world=1, dev=None):
        calls.append((done, cap, remaining_s, per_epoch_s))
        return real(done, cap, remaining_s, per_epoch_s, world, dev)

    monkeypatch.setattr(tr, "replan_epochs", spy)
    cfg = tiny_cfg(epochs=3, time_budget_min=1e3)  # a budget that holds all 3
    r = train(cfg, tmp_path / "t", annotations=objects, quiet=True, device="cpu")
    assert len(r.history) == 3 and [c[0] for c in calls] == [1, 2, 3]
    assert all(c[1] == 3 and c[3] > 0 for c in calls)
    assert calls[0][2] > calls[1][2] > calls[2][2]  # the remaining time only falls
    ck = torch.load(tmp_path / "t" / "checkpoint.pt", weights_only=True)
    assert ck["planned_epochs"] == 3 and ck["stage1_epochs"] == 0


def test_stage1_fraction_follows_the_planned_epochs():
    from touchgrasp.models.config import ConfigError
    from touchgrasp.models.train import stage1_epochs

    assert stage1_epochs({"stage1_epochs": 5, "stage1_fraction": 0.0}, 60) == 5
    assert stage1_epochs({"stage1_epochs": 5, "stage1_fraction": 0.5}, 60) == 30
    assert stage1_epochs({"stage1_epochs": 0, "stage1_fraction": 0.5}, 37) == 18  # round half to even
    assert stage1_epochs({"stage1_epochs": 0, "stage1_fraction": 0.01}, 10) == 1  # never zero when asked
    with pytest.raises(ConfigError, match="stage1_fraction"):
        stage1_epochs({"stage1_epochs": 0, "stage1_fraction": 1.5}, 10)


def test_time_budget_flag_overrides_the_config(tmp_path):
    from touchgrasp.models.train import main

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(
        "name: tiny\nmodel: {kind: grasp, backbone: kpconv, backbone_args: {widths: [8, 16], first_dl: 0.02, "
        "max_neighbors: 6}, hypotheses: 2, hidden: 16}\n"
        "data: {max_objects: 1, num_points: 96, observation: full, samples_per_epoch: 2}\n"
        "train: {epochs: 4, batch_size: 2, warmup_epochs: 0}\n"
    )
    # a budget of ~0 leaves only the first epoch (the one that measures the step time)
    main(["--config", str(cfg), "--out", str(tmp_path / "run"), "--device", "cpu", "--quiet", "--time-budget", "1e-6"])
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert ck["planned_epochs"] == 1 and ck["config"]["train"]["time_budget_min"] == 1e-6
    with pytest.raises(SystemExit, match="time_budget_min"):  # checked by train(), for every entry point
        main(["--config", str(cfg), "--out", str(tmp_path / "x"), "--time-budget", "-1"])


def test_functional_grasps_and_init_flags_override_the_config(tmp_path, monkeypatch):
    """Both entry points (python -m touchgrasp.models.train and touchgrasp train) map the flags."""
    from types import SimpleNamespace

    from click.testing import CliRunner

    import touchgrasp.models.train as train_module
    from touchgrasp.cli import cli

    seen = {}

    def record(cfg, out, **kw):  # the flags' mapping is under test here, not the training
        seen.update(cfg)
        return SimpleNamespace(checkpoint=out, samples_per_s=0.0, peak_memory_mb=0.0, history=[])

    monkeypatch.setattr(train_module, "train", record)
    init, bank = tmp_path / "round3", tmp_path / "bank4"
    init.mkdir()
    bank.mkdir()
    flags = ["--init", str(init), "--functional-grasps", str(bank)]
    for run in (lambda a: train_module.main(a),
                lambda a: CliRunner().invoke(cli, ["train", *a], catch_exceptions=False)):
        seen.clear()
        run(["--config", "grasp_cpu_distil3", "--out", str(tmp_path / "run"), *flags])
        assert seen["train"]["functional_grasps"] == str(bank) and seen["train"]["init"] == str(init)
        assert seen["loss"]["regression_stage2"] == 1.0  # the rest of the config is kept
        seen.clear()
        run(["--config", "grasp_cpu_distil3", "--out", str(tmp_path / "run")])
        assert seen["train"]["functional_grasps"] == "runs/distil3"  # no flag: the config's own folder
        # --set: any key, the value read as YAML, after the named flags
        seen.clear()
        run(["--config", "grasp_cpu_distil3", "--out", str(tmp_path / "run"), "--time-budget", "5",
             "--set", "loss.score_target=attraction", "--set", "train.time_budget_min=7.5",
             "--set", "model.backbone_args={widths: [8, 16], first_dl: 0.02}"])
        assert seen["loss"]["score_target"] == "attraction" and seen["train"]["time_budget_min"] == 7.5
        assert seen["model"]["backbone_args"] == {"widths": [8, 16], "first_dl": 0.02}
        assert seen["loss"]["contact"] == 1.0 and seen["model"]["hypotheses"] == 8


def test_set_overrides_refuse_what_is_not_a_config_key():
    from touchgrasp.models.config import ConfigError, load_config
    from touchgrasp.models.train import config_overrides

    assert config_overrides(sets=["train.lr=3e-4", "data.observation=partial", "train.amp=false"]) == {
        "train": {"lr": 3e-4, "amp": False}, "data": {"observation": "partial"}}
    for bad, match in (("lr=1", "expected SECTION.KEY=VALUE"), ("train.lr", "expected SECTION.KEY=VALUE"),
                       ("train..lr=1", "expected SECTION.KEY=VALUE"), ("train.lr=[1", "not valid YAML")):
        with pytest.raises(ConfigError, match=match):
            config_overrides(sets=[bad])
    with pytest.raises(ConfigError, match="unknown key 'learning_rate'"):
        load_config("grasp_quick", config_overrides(sets=["train.learning_rate=1"]))
    with pytest.raises(ConfigError, match="'lr' is a value, not a section"):
        load_config("grasp_quick", config_overrides(sets=["train.lr.x=1"]))


def test_init_starts_from_a_run_or_weights_file_and_refuses_another_network(tmp_path, objects):
    from touchgrasp.models import weights
    from touchgrasp.models.config import ConfigError

    train(tiny_cfg(epochs=1), tmp_path / "a", annotations=objects, quiet=True, device="cpu", seed=1)
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)
    weights.export(a, tmp_path / "a.safetensors")
    for src in (tmp_path / "a", tmp_path / "a.safetensors"):
        # lr 0: AdamW leaves every tensor as it was loaded, so the result is the init network itself,
        # not a freshly seeded one (a different seed would start elsewhere)
        out = tmp_path / f"b_{src.suffix or 'run'}"
        train(tiny_cfg(epochs=1, lr=0.0, init=str(src)), out, annotations=objects, quiet=True, device="cpu", seed=2)
        b = torch.load(out / "checkpoint.pt", weights_only=True)
        assert b["epoch"] == 0 and b["meta"]["init"] == str(src)
        for k in a["model"]:
            assert torch.equal(a["model"][k], b["model"][k]), (src, k)
    fresh = build_model(tiny_cfg(), a["meta"]).state_dict()
    assert any(not torch.equal(fresh[k], a["model"][k]) for k in fresh)
    other = load_config("grasp_quick", {"model": {"backbone_args": {"widths": [8, 16, 32], "first_dl": 0.015, "max_neighbors": 8},
                                                   "hypotheses": 3, "hidden": 48},
                                         "data": {"num_points": 128, "samples_per_epoch": 4},
                                         "train": {"epochs": 1, "batch_size": 2, "init": str(tmp_path / "a")}})
    with pytest.raises(ConfigError, match=r"a: train.init holds another network .*model.hidden: 32 there, 48 here"):
        train(other, tmp_path / "c", annotations=objects, quiet=True, device="cpu")
    assert not (tmp_path / "c" / "checkpoint.pt").exists()
