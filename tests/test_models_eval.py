"""Evaluation, weights, prediction and the CLI of the networks, on small trained-here models."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from click.testing import CliRunner

from test_models_toys import toy_objects
from test_models_train import tiny_cfg
from touchgrasp.cli import cli
from touchgrasp.errors import TouchgraspError
from touchgrasp.grasps import GraspSet
from touchgrasp.models.config import ConfigError, load_config
from touchgrasp.models.train import train


@pytest.fixture(scope="module")
def objects():
    return toy_objects(2)


@pytest.fixture(scope="module")
def run(tmp_path_factory, objects):
    out = tmp_path_factory.mktemp("run")
    train(tiny_cfg(epochs=1), out, annotations=objects, quiet=True, device="cpu")
    return out


@pytest.fixture(scope="module")
def object_file(tmp_path_factory, objects):
    from touchgrasp.dataset import save

    path = tmp_path_factory.mktemp("obj") / "toy_box_0.usda"
    save(objects[0], path)
    return path


def test_diversity_matches_pairwise_loops():
    from touchgrasp.models.evaluate import diversity
    from touchgrasp.models.rotation import rotation_from_6d

    g = torch.Generator().manual_seed(0)
    q, R, T = torch.rand(4, 22, generator=g), rotation_from_6d(torch.randn(4, 6, generator=g)), torch.randn(4, 3, generator=g)
    d = diversity(q, R, T)
    ang, tr, jr = [], [], []
    for i in range(4):
        for j in range(i + 1, 4):
            M = (R[i].T @ R[j]).double().numpy()
            ang.append(math.degrees(math.acos(np.clip((np.trace(M) - 1) / 2, -1, 1))))
            tr.append(float(np.linalg.norm((T[i] - T[j]).numpy())) * 100)
            jr.append(float(np.sqrt(np.mean((q[i] - q[j]).numpy() ** 2))))
    assert d["rot_deg"] == pytest.approx(np.mean(ang), abs=1e-3)
    assert d["trans_cm"] == pytest.approx(np.mean(tr), rel=1e-5)
    assert d["joint_rms"] == pytest.approx(np.mean(jr), rel=1e-5)


def test_doc_and_penetration_against_trimesh(objects):
    """Mean DoC and penetration of hand placements, against trimesh distances on the mesh."""
    from touchgrasp.codes import PARTS
    from touchgrasp.hand.model import HandModel
    from touchgrasp.models.data import CloudDataset
    from touchgrasp.models.evaluate import GraspScorer
    from touchgrasp.models.rotation import rotation_about_z

    ds = CloudDataset(objects[:1], num_points=64, seed=0)
    scorer = GraspScorer(ds)
    q = torch.zeros(3, 22)
    R = rotation_about_z(torch.tensor([0.0, 1.0, 2.0]))
    T = torch.tensor([[0.0, 0.09, 0.0], [0.0, 0.0, 0.02], [0.02, 0.05, 0.06]])
    m = scorer.score(0, q, R, T)
    ann = objects[0]
    task = ann.tasks["hold"]
    hand = HandModel.shadow()
    st = hand.forward(q, R, T)
    mesh = trimesh.Trimesh(ann.vertices, ann.faces, process=False)
    for b in range(3):
        kp = st.keypoints[b].double().numpy()
        ds_ = []
        for j, part in enumerate(PARTS):
            faces = [a.faces for a in task.areas if a.code.touches(part)]
            if faces:
                sub = trimesh.Trimesh(ann.vertices, ann.faces[np.concatenate(faces)], process=False)
                ds_.append(float(trimesh.proximity.closest_point(sub, kp[j][None])[1][0]))
        assert m["doc_cm"][b] == pytest.approx(100 * np.mean(ds_), abs=1e-3)
        sp = st.surface_points[b].double().numpy()
        inside = mesh.contains(sp)
        depth = trimesh.proximity.closest_point(mesh, sp[inside])[1].max() * 1000 if inside.any() else 0.0
        assert m["penetration_mm"][b] == pytest.approx(depth, abs=0.05)


def test_eval_report_markdown_and_json(run, objects, tmp_path):
    from touchgrasp.models.evaluate import evaluate_grasp, write_reports

    rep = evaluate_grasp(run, "all", annotations=objects, quiet=True, grasps_out=tmp_path / "gs")
    m = rep["metrics"]
    files = sorted((tmp_path / "gs").glob("*.npz"))
    assert [f.name for f in files] == sorted(f"{a.name}__hold.npz" for a in objects)
    with np.load(files[0], allow_pickle=False) as z:
        assert z["q"].shape == (3, 22) and z["metric/doc_cm"].shape == (3,)
    assert m["grasps"] == len(objects) * 3
    assert 0 <= m["qm_pos"] <= 1 and m["mean_doc_cm"] > 0 and 0 <= m["code_satisfaction"] <= 1
    # the per-grasp metrics are quality.metrics' (same names, same numbers) and the summary aggregates them
    from touchgrasp.grasps import GraspSet
    from touchgrasp.quality.metrics import METRICS, grasp_metrics

    per = {k: [] for k in METRICS}
    for f in files:
        gs = GraspSet.load(f)
        ann = next(a for a in objects if a.name == gs.object)
        ref = grasp_metrics(gs.q, gs.R, gs.T, ann, gs.task)
        assert sorted(gs.metrics) == sorted(METRICS)
        for k in METRICS:
            np.testing.assert_allclose(gs.metrics[k], ref[k], rtol=1e-6, atol=1e-9, err_msg=k)
            per[k].append(ref[k])
    per = {k: np.concatenate(v) for k, v in per.items()}
    qm = per["qm"]
    assert m["mean_qm"] == pytest.approx(qm.mean(), abs=1e-12)  # −1 counted as is
    assert m["mean_qm_clipped"] == pytest.approx(np.maximum(qm, 0).mean(), abs=1e-12)
    assert m["qm_positive_rate"] == m["qm_pos"] == pytest.approx((qm > 0).mean())
    assert m["mean_doc_cm"] == pytest.approx(per["doc_cm"].mean(), rel=1e-9)
    assert m["mean_code_satisfaction"] == m["code_satisfaction"] == pytest.approx(per["code_satisfaction"].mean())
    assert m["mean_wrong_contact"] == pytest.approx(per["wrong_contact"].mean())
    assert m["wrong_contact_rate"] == pytest.approx((per["wrong_contact"] > 0).mean())
    assert m["penetration_le_1mm_rate"] == pytest.approx((per["penetration_mm"] <= 1.0).mean())
    md, js = write_reports([rep], tmp_path / "report")
    data = json.loads(js.read_text())
    assert data[0]["metrics"]["mean_doc_cm"] == pytest.approx(m["mean_doc_cm"])
    rows = [l for l in md.read_text().splitlines() if l.startswith("| tiny") or l.startswith("| grasp")]
    assert len(rows) == 5 and f"{m['mean_doc_cm']:.3f}" in rows[0] and "own top-1" in rows[1]
    assert "top-1 by cloud attraction" in rows[2] and "top-1 by cloud QM" in rows[3]
    assert "top-1 by cloud closure, then attraction" in rows[4]
    with pytest.raises(TouchgraspError, match="exists"):
        write_reports([rep], tmp_path / "report")
    # existing grasp sets are kept unless overwrite is asked for, and refused before any work
    before = files[0].read_bytes()
    with pytest.raises(TouchgraspError, match=r"__hold\.npz: exists"):
        evaluate_grasp(run, "all", annotations=objects, quiet=True, grasps_out=tmp_path / "gs")
    assert files[0].read_bytes() == before
    evaluate_grasp(run, "all", annotations=objects, quiet=True, grasps_out=tmp_path / "gs", overwrite=True)


def test_eval_qm_of_more_contacts_a_part_is_grasp_metrics_with_them(run, objects, tmp_path):
    """contacts_per_part: the same grasps, their ε of more contacts a part, as grasp_metrics gives
    it; recorded and labelled; refused with the sets, which carry the protocol's metrics."""
    from touchgrasp.errors import TouchgraspError
    from touchgrasp.grasps import GraspSet
    from touchgrasp.models.evaluate import evaluate_grasp, report_markdown
    from touchgrasp.quality.metrics import grasp_metrics

    base = evaluate_grasp(run, "all", annotations=objects, quiet=True, grasps_out=tmp_path / "gs")
    more = evaluate_grasp(run, "all", annotations=objects, quiet=True, contacts_per_part=4)
    assert base["qm_contacts_per_part"] == 1 and more["qm_contacts_per_part"] == 4
    qm1, qm4 = [], []
    for f in sorted((tmp_path / "gs").glob("*.npz")):
        gs = GraspSet.load(f)
        ann = next(a for a in objects if a.name == gs.object)
        qm1.append(gs.metrics["qm"])
        qm4.append(grasp_metrics(gs.q, gs.R, gs.T, ann, gs.task, contacts_per_part=4)["qm"])
    qm1, qm4 = np.concatenate(qm1), np.concatenate(qm4)
    m = more["metrics"]
    assert m["mean_qm"] == pytest.approx(qm4.mean(), abs=1e-12)
    assert m["qm_positive_rate"] == pytest.approx((qm4 > 0).mean())
    assert m["mean_qm_clipped"] == pytest.approx(np.maximum(qm4, 0).mean(), abs=1e-12)
    # a superset of each grasp's contacts: the wrench hull only grows (closure kept, ε not lower),
    # and here it closes a grasp that one contact a part leaves open
    assert np.all(qm4 >= qm1 - 1e-9) and (qm4 > qm1).any()
    # the grasps are the same: only the ε figures (and num_contacts, the contacts kept) move
    for k in ("mean_doc_cm", "mean_code_satisfaction", "mean_penetration_mm"):
        assert m[k] == pytest.approx(base["metrics"][k], rel=1e-9), k
    assert "QM of 4 contacts a part" in report_markdown([more]) and "contacts a part" not in report_markdown([base])
    with pytest.raises(TouchgraspError, match="protocol's"):
        evaluate_grasp(run, "all", annotations=objects, quiet=True, contacts_per_part=2, grasps_out=tmp_path / "x")
    for bad in (0, 1.5, True):
        with pytest.raises(TouchgraspError, match="contacts_per_part"):
            evaluate_grasp(run, "all", annotations=objects, quiet=True, contacts_per_part=bad)
    r = CliRunner().invoke(cli, ["eval-model", str(run), "--contacts-per-part", "0"])
    assert r.exit_code == 2 and "contacts-per-part" in r.output


def test_both_commands_hand_contacts_per_part_on_and_refuse_it_with_sets_before_any_row(run, monkeypatch, tmp_path):
    from touchgrasp.models import evaluate as ev

    seen = []

    class Stop(Exception):
        pass

    def fake(checkpoint, split, **kw):
        seen.append(kw.get("contacts_per_part"))
        raise Stop

    monkeypatch.setattr(ev, "evaluate_grasp", fake)
    with pytest.raises(Stop):
        CliRunner().invoke(cli, ["eval-model", str(run), "--contacts-per-part", "3"], catch_exceptions=False)
    with pytest.raises(Stop):
        ev.main(["--grasp", str(run), "--contacts-per-part", "2", "-o", str(tmp_path / "r")])
    assert seen == [3, 2]
    # python -m touchgrasp.models.evaluate: refused before the first (train) row, not at the test
    # row that writes the sets
    with pytest.raises(SystemExit) as e:
        ev.main(["--grasp", str(run), "--contacts-per-part", "2", "--grasps-out", str(tmp_path / "gs"), "-o", str(tmp_path / "r")])
    assert e.value.code == 2 and seen == [3, 2]


def test_weights_roundtrip_read_by_plain_safetensors(run, tmp_path):
    from safetensors.numpy import load_file

    from touchgrasp.models import weights
    from touchgrasp.models.train import load_checkpoint, model_from_checkpoint

    ck = load_checkpoint(run)
    path = weights.export(ck, tmp_path / "grasp.safetensors", metrics={"mean_doc_cm": 1.0})
    # the permissions a plain open() gives (safetensors replaces the temporary file it writes)
    import os

    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    raw = load_file(str(path))
    for k, v in ck["model"].items():
        np.testing.assert_array_equal(raw[k], v.float().numpy())
    m1, _ = model_from_checkpoint(run)
    m2, ck2 = model_from_checkpoint(path)
    assert ck2["metrics"] == {"mean_doc_cm": 1.0} and ck2["config"] == ck["config"]
    x = torch.rand(1, 128, 3) * 0.05
    n = torch.nn.functional.normalize(torch.randn(1, 128, 3), dim=-1)
    t = torch.zeros(1, 128, 16)
    t[:, :20, 0] = 1
    with torch.no_grad():
        a, b = m1(x, n, t), m2(x, n, t)
    assert torch.equal(a["q"], b["q"]) and torch.equal(a["T"], b["T"])
    (tmp_path / "bad.safetensors").write_bytes(b"not a file")
    with pytest.raises(weights.WeightsError):
        weights.load(tmp_path / "bad.safetensors")


def test_predict_cli_writes_a_ranked_grasp_set(run, object_file, tmp_path):
    out = tmp_path / "g.npz"
    r = CliRunner().invoke(cli, ["predict", str(object_file), "--task", "hold", "-n", "5", "-o", str(out),
                                 "--checkpoint", str(run), "--device", "cpu"])
    assert r.exit_code == 0, r.output
    with np.load(out, allow_pickle=False) as z:
        assert z["q"].shape == (5, 22) and z["R"].shape == (5, 3, 3) and z["T"].shape == (5, 3)
        R = z["R"].astype(np.float64)
        np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-5)
        loss = z["metric/loss_total"]
        assert np.all(np.diff(loss) >= 0)
        assert str(z["object"]) == "toy_box_0" and str(z["task"]) == "hold"
    r = CliRunner().invoke(cli, ["predict", str(object_file), "-n", "5", "-o", str(out), "--checkpoint", str(run)])
    assert r.exit_code == 2 and "exists" in r.output


def test_predict_and_eval_model_sets_carry_the_planners_squeeze(run, object_file, objects, tmp_path):
    """The network planner's pre-grasp and squeeze: q moved along the simulation protocol's closing
    direction, by PLANNER_SQUEEZE (or --squeeze) closed and 0.2 open, inside the URDF's limits;
    --protocol-squeeze writes neither, a negative squeeze is refused."""
    from test_sim_closing import urdf_limits

    from touchgrasp.sim.closing import PLANNER_SQUEEZE
    from touchgrasp.models.evaluate import evaluate_grasp
    from touchgrasp.sim.closing import closing_directions

    base = ["predict", str(object_file), "--task", "hold", "-n", "3", "--checkpoint", str(run), "--device", "cpu"]
    for extra, s in (([], PLANNER_SQUEEZE), (["--squeeze", "0.3"], 0.3)):
        out = tmp_path / f"g{s}.npz"
        r = CliRunner().invoke(cli, base + ["-o", str(out)] + extra)
        assert r.exit_code == 0, r.output
        gs = GraspSet.load(out)
        lo, hi = urdf_limits(gs.joint_names)
        d = closing_directions(gs.joint_names, gs.q)
        np.testing.assert_allclose(gs.q_squeeze, np.clip(gs.q + s * d, lo, hi), atol=1e-6)
        np.testing.assert_allclose(gs.q_pregrasp, np.clip(gs.q - 0.2 * d, lo, hi), atol=1e-6)
    r = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "p.npz"), "--protocol-squeeze"])
    assert r.exit_code == 0, r.output
    gs = GraspSet.load(tmp_path / "p.npz")
    assert gs.q_squeeze is None and gs.q_pregrasp is None
    r = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "n.npz"), "--squeeze", "-0.1"])
    assert r.exit_code != 0 and "--squeeze" in r.output and not (tmp_path / "n.npz").exists()
    for cmd in (base, ["eval-model", str(run), "--device", "cpu", "--grasps-out", str(tmp_path / "never")]):
        r = CliRunner().invoke(cli, cmd + ["-o", str(tmp_path / "b.npz"), "--squeeze", "0.3", "--protocol-squeeze"])
        assert r.exit_code == 2 and "exclude each other" in r.output, r.output
    r = CliRunner().invoke(cli, ["eval-model", str(run), "--device", "cpu", "--squeeze", "0.3"])
    assert r.exit_code == 2 and "--grasps-out" in r.output, r.output
    # eval-model's --grasps-out sets: the same targets, for touchgrasp evaluate to execute
    evaluate_grasp(run, "all", annotations=objects[:1], quiet=True, grasps_out=tmp_path / "gs", squeeze=0.4)
    (f,) = sorted((tmp_path / "gs").glob("*.npz"))
    gs = GraspSet.load(f)
    lo, hi = urdf_limits(gs.joint_names)
    np.testing.assert_allclose(gs.q_squeeze, np.clip(gs.q + 0.4 * closing_directions(gs.joint_names, gs.q), lo, hi),
                               atol=1e-6)


def test_predict_rank_by_attraction_orders_by_the_areas_distance(run, object_file, objects, tmp_path):
    """--rank-by attraction: the grasps come in the order of the seed's attraction on the
    annotation, here by trimesh (each asked part's keypoint to the nearest point of its areas)."""
    from touchgrasp.codes import touch_bits_matrix
    from touchgrasp.hand.model import HandModel

    out = tmp_path / "g.npz"
    r = CliRunner().invoke(cli, ["predict", str(object_file), "--task", "hold", "-n", "6", "-o", str(out),
                                 "--checkpoint", str(run), "--device", "cpu", "--rank-by", "attraction"])
    assert r.exit_code == 0, r.output
    gs = GraspSet.load(out)
    ann = objects[0]
    t = ann.tasks["hold"]
    bits = np.asarray(touch_bits_matrix(t.codes), dtype=bool)  # [areas, 16]
    kp = HandModel.shadow().forward(torch.as_tensor(gs.q), torch.as_tensor(gs.R), torch.as_tensor(gs.T)).keypoints
    kp = kp.double().numpy()
    ref = np.zeros(len(gs))
    for j in np.flatnonzero(bits.any(0)):
        d = np.full(len(gs), np.inf)
        for a, area in enumerate(t.areas):
            if bits[a, j]:
                sub = trimesh.Trimesh(ann.vertices, ann.faces[area.faces], process=False)
                d = np.minimum(d, trimesh.proximity.closest_point(sub, kp[:, j])[1])
        ref += d
    np.testing.assert_allclose(gs.metrics["loss_attraction"], ref, rtol=1e-4, atol=1e-6)
    assert np.all(np.diff(ref) >= -1e-6)
    r = CliRunner().invoke(cli, ["predict", str(object_file), "-n", "2", "-o", str(tmp_path / "h.npz"),
                                 "--checkpoint", str(run), "--rank-by", "best"])
    assert r.exit_code == 2 and "'best' is not one of" in r.output


def test_predict_rank_by_qm_puts_the_highest_epsilon_first(run, object_file, objects, tmp_path):
    """--rank-by qm: the set carries the shared metrics (quality.metrics, recomputed here) and comes
    closing grasps first by ε, highest first, then the others by the total loss."""
    from touchgrasp.quality.metrics import METRICS, grasp_metrics

    out = tmp_path / "g.npz"
    r = CliRunner().invoke(cli, ["predict", str(object_file), "--task", "hold", "-n", "6", "-o", str(out),
                                 "--checkpoint", str(run), "--device", "cpu", "--rank-by", "qm"])
    assert r.exit_code == 0, r.output
    gs = GraspSet.load(out)
    ref = grasp_metrics(gs.q, gs.R, gs.T, objects[0], "hold")
    for k in METRICS:
        # float32 hand: object_penetration_mm moves by ~2e-6 relative with the batch it is computed in
        np.testing.assert_allclose(gs.metrics[k], ref[k], rtol=1e-5, atol=1e-9, err_msg=k)
    eps, total = ref["qm"], gs.metrics["loss_total"]
    closing = eps > 0
    n = int(closing.sum())
    assert closing[:n].all() and not closing[n:].any()
    assert np.all(np.diff(eps[:n]) <= 0) and np.all(np.diff(total[n:]) >= -1e-12)
    # the order itself, on values where both parts are there
    from touchgrasp.models.predict import qm_order

    got = qm_order(np.array([-1.0, 0.2, np.nan, 0.05, -1.0]), np.array([0.3, 0.9, 0.1, 0.5, 0.2]))
    assert got.tolist() == [1, 3, 2, 4, 0]


def test_predict_max_object_depth_puts_the_deep_grasps_last(run, object_file, objects, tmp_path):
    """--max-object-depth MM: grasps whose object samples lie deeper than MM inside the hand
    (object_penetration_mm, stored and equal to the shared metric's) come after the others,
    each part in the --rank-by order; a negative depth is refused."""
    from touchgrasp.quality.metrics import grasp_metrics

    base = ["predict", str(object_file), "--task", "hold", "-n", "6", "--checkpoint", str(run), "--device", "cpu"]
    plain, out = tmp_path / "plain.npz", tmp_path / "g.npz"
    assert CliRunner().invoke(cli, [*base, "-o", str(plain)]).exit_code == 0
    depth = grasp_metrics(GraspSet.load(plain).q, GraspSet.load(plain).R, GraspSet.load(plain).T, objects[0],
                          "hold")["object_penetration_mm"]
    # a limit between the set's depths, so that both parts are there
    limit = float(np.median(depth)) if np.ptp(depth) > 0 else float(depth[0])
    r = CliRunner().invoke(cli, [*base, "-o", str(out), "--max-object-depth", str(limit)])
    assert r.exit_code == 0, r.output
    gs = GraspSet.load(out)
    ref = grasp_metrics(gs.q, gs.R, gs.T, objects[0], "hold")["object_penetration_mm"]
    np.testing.assert_allclose(gs.metrics["object_penetration_mm"], ref, rtol=1e-5, atol=1e-6)
    deep = ref > limit
    n = int((~deep).sum())
    assert 0 < n < len(gs), f"depths {ref}: one part is empty, the order cannot be tested"
    assert not deep[:n].any() and deep[n:].all()
    total = gs.metrics["loss_total"]
    assert np.all(np.diff(total[:n]) >= -1e-12) and np.all(np.diff(total[n:]) >= -1e-12)
    r = CliRunner().invoke(cli, [*base, "-o", str(tmp_path / "h.npz"), "--max-object-depth", "-1"])
    assert r.exit_code != 0 and "max-object-depth" in r.output


def test_predict_optimise_runs_the_optimiser_from_the_network(run, object_file, tmp_path):
    """--optimise N: the network's grasps refined by the synthesis optimiser, a planner of its
    own (method network+optimiseN) whose set carries the shared metrics and is no worse than
    the raw network's grasps on the distance of the asked parts to their areas."""
    from touchgrasp.dataset import load
    from touchgrasp.quality.metrics import grasp_metrics

    raw_out, opt_out = tmp_path / "raw.npz", tmp_path / "opt.npz"
    base = ["predict", str(object_file), "--task", "hold", "-n", "4", "--checkpoint", str(run), "--device", "cpu"]
    assert CliRunner().invoke(cli, base + ["-o", str(raw_out)]).exit_code == 0
    r = CliRunner().invoke(cli, base + ["-o", str(opt_out), "--optimise", "30"])
    assert r.exit_code == 0, r.output
    raw, opt = GraspSet.load(raw_out), GraspSet.load(opt_out)
    assert opt.method == "network+optimise30" and len(opt) == 4
    assert {"doc_cm", "code_satisfaction", "penetration_mm", "qm"} <= set(opt.metrics)
    m_raw = grasp_metrics(raw.q, raw.R, raw.T, load(object_file), "hold")
    assert np.nanmean(opt.metrics["doc_cm"]) < np.nanmean(m_raw["doc_cm"])
    # the optimised grasps carry the planner's targets of their own q
    from test_sim_closing import urdf_limits

    from touchgrasp.sim.closing import PLANNER_SQUEEZE, closing_directions

    lo, hi = urdf_limits(opt.joint_names)
    d = closing_directions(opt.joint_names, opt.q)
    np.testing.assert_allclose(opt.q_squeeze, np.clip(opt.q + PLANNER_SQUEEZE * d, lo, hi), atol=1e-5)


def test_eval_model_optimise_reports_the_network_plus_optimiser_planner(run, objects, tmp_path):
    """evaluate_grasp(optimise_steps=N): Table 1 of the network's grasps after N optimiser steps,
    labelled as such; the sets it writes carry the planner's name, and their metrics recomputed
    from the files give the report's figures; the asked parts end nearer their areas."""
    from touchgrasp.models.evaluate import evaluate_grasp
    from touchgrasp.quality.metrics import grasp_metrics

    raw = evaluate_grasp(run, "all", annotations=objects, quiet=True)
    opt = evaluate_grasp(run, "all", annotations=objects, quiet=True, optimise_steps=20, grasps_out=tmp_path / "gs")
    assert opt["codes"] == "ground truth +optimise 20" and opt["items"] == raw["items"]
    files = sorted((tmp_path / "gs").glob("*.npz"))
    assert len(files) == opt["items"]
    docs = []
    for f in files:
        gs = GraspSet.load(f)
        assert gs.method == "network+optimise20" and len(gs) == raw["hypotheses"]
        ann = next(a for a in objects if a.name == gs.object)
        docs.append(grasp_metrics(gs.q, gs.R, gs.T, ann, gs.task)["doc_cm"])
    assert opt["metrics"]["mean_doc_cm"] == pytest.approx(np.nanmean(np.concatenate(docs)), rel=1e-6)
    assert opt["metrics"]["mean_doc_cm"] < raw["metrics"]["mean_doc_cm"]


def test_cli_errors_are_one_line_exit_2(tmp_path, object_file):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    r = CliRunner().invoke(cli, ["eval-model", str(bad)])
    assert r.exit_code == 2 and "not a readable touchgrasp checkpoint" in r.output
    r = CliRunner().invoke(cli, ["train", "--config", "no_such_config"])
    assert r.exit_code == 2 and "no such config" in r.output
    r = CliRunner().invoke(cli, ["predict", str(object_file), "--task", "nope", "-o", str(tmp_path / "x.npz"), "--checkpoint", str(bad)])
    assert r.exit_code == 2 and "nope" in r.output


def test_config_by_name_and_by_path_and_unknown_keys(tmp_path):
    a = load_config("grasp")
    b = load_config("configs/grasp.yaml")
    assert a == b and a["model"]["backbone"] == "kpconv"
    p = tmp_path / "c.yaml"
    p.write_text("name: x\nmodel: {hypotheses: 2, widthz: 3}\n")
    with pytest.raises(ConfigError, match="widthz"):
        load_config(p)


def test_seg_quick_training_and_metrics(tmp_path, objects):
    from touchgrasp.models.evaluate import evaluate_seg

    cfg = load_config("seg_quick", {"model": {"backbone_args": {"widths": [8, 16, 32], "first_dl": 0.015, "max_neighbors": 8}},
                                    "data": {"num_points": 128, "samples_per_epoch": 4}, "train": {"epochs": 2, "batch_size": 2}})
    r = train(cfg, tmp_path / "seg", annotations=objects, quiet=True, device="cpu")
    assert r.history[-1]["loss/total"] < r.history[0]["loss/total"] * 1.5
    rep = evaluate_seg(tmp_path / "seg", "all", annotations=objects)
    m = rep["metrics"]
    assert 0 <= m["point_accuracy"] <= 1 and 0 <= m["area_miou"] <= 1 and 0 <= m["code_bit_accuracy"] <= 1


def test_cloud_bundle_roundtrip(tmp_path, objects):
    from touchgrasp.dataset import save
    from touchgrasp.models.data import CloudDataset, export_bundle, load_bundle

    folder = tmp_path / "objs"
    for a in objects:
        save(a, folder / f"{a.name}.usda")
    path = export_bundle(tmp_path / "b.npz", str(folder), splits=("all",), partial_views=2, view_points=300)
    with np.load(path, allow_pickle=False) as z:  # plain numpy reads it
        assert z["obj/toy_box_0/view1/points"].shape[0] <= 300
    anns, views = load_bundle(path, "all")
    assert [a.name for a in anns] == sorted(a.name for a in objects)
    for a in anns:
        ref = next(o for o in objects if o.name == a.name)
        np.testing.assert_array_equal(a.faces, ref.faces)
        np.testing.assert_array_equal(a.face_codes("hold"), ref.face_codes("hold"))
        assert len(views[a.name]) == 2
        pts, nrm, face = views[a.name][0]
        # every rendered point lies on the face it names (float16 storage: ~0.1 mm)
        tri = ref.vertices[ref.faces[face]]
        mesh = trimesh.Trimesh(ref.vertices, ref.faces, process=False)
        d = trimesh.proximity.closest_point(mesh, pts)[1]
        assert d.max() < 2e-4
        np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-6)
        # the camera-oriented estimated normals agree with the faces' normals (up to noise)
        fn = mesh.face_normals[face]
        assert np.median(np.abs((fn * nrm).sum(1))) > 0.9
        assert tri.shape == (len(pts), 3, 3)
    ds = CloudDataset(anns, num_points=64, observation="partial", partial_views=2, views=views)
    assert ds[0]["points"].shape == (64, 3)


def test_refinement_lowers_the_loss_it_optimises(run, objects):
    from touchgrasp.models.data import CloudDataset, collate
    from touchgrasp.models.losses import GraspObjective
    from touchgrasp.models.refine import refine_grasps
    from touchgrasp.models.train import load_checkpoint, model_from_checkpoint

    model, ck = model_from_checkpoint(run)
    ds = CloudDataset(objects, num_points=128, seed=0, area_vocab=ck["meta"]["area_vocab"])
    obj = GraspObjective(ds, ck["config"]["loss"], "cpu")
    batch = collate([ds[i] for i in range(len(ds))])
    with torch.no_grad():
        out = model(batch["points"], batch["normals"], batch["touch"])
        before = obj(out, batch)["total"]
    ref = refine_grasps(obj, batch, out, steps=15)
    with torch.no_grad():
        after = obj(ref, batch)["total"]
    assert float(after.mean()) < float(before.mean())
    lo, hi = torch.tensor(ck["meta"]["q_lower"]), torch.tensor(ck["meta"]["q_upper"])
    assert torch.all(ref["q"] >= lo - 1e-6) and torch.all(ref["q"] <= hi + 1e-6)


def test_train_cli_on_a_folder_then_resume(tmp_path, objects):
    from touchgrasp.dataset import save

    folder = tmp_path / "objs"
    for a in objects:
        save(a, folder / f"{a.name}.usda")
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(
        "name: tiny\nmodel: {backbone_args: {widths: [8, 16], first_dl: 0.015, max_neighbors: 8}, hypotheses: 2, hidden: 16}\n"
        "data: {num_points: 96, samples_per_epoch: 2}\ntrain: {epochs: 2, batch_size: 2, warmup_epochs: 0}\n"
    )
    out = tmp_path / "run"
    args = ["train", "--config", str(cfg), "--data", str(folder), "--out", str(out), "--device", "cpu", "--quiet"]
    r = CliRunner().invoke(cli, args + ["--epochs", "1"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, args + ["--epochs", "1"])
    assert r.exit_code == 2 and "--resume" in r.output
    # the run was made with epochs=1: resuming with another config is refused, with the same one is a no-op
    r = CliRunner().invoke(cli, args + ["--resume"])
    assert r.exit_code == 2 and "another config" in r.output
    r = CliRunner().invoke(cli, args + ["--epochs", "1", "--resume"])
    assert r.exit_code == 0, r.output
    assert len((out / "metrics.csv").read_text().splitlines()) == 2


def test_weight_average_is_the_mean_of_each_tensor_and_refuses_other_networks(run, tmp_path):
    import copy

    from safetensors.numpy import load_file

    from touchgrasp.models import weights
    from touchgrasp.models.train import load_checkpoint, model_from_checkpoint

    a = load_checkpoint(run)
    b = copy.deepcopy(a)
    g = torch.Generator().manual_seed(3)
    b["model"] = {k: v + torch.randn(v.shape, generator=g).to(v.dtype) if v.is_floating_point() else v.clone()
                  for k, v in a["model"].items()}
    weights.export(b, tmp_path / "b.safetensors")
    out = tmp_path / "mean.safetensors"
    weights.main([str(run), str(tmp_path / "b.safetensors"), str(out)])
    raw = load_file(str(out))
    for k, v in a["model"].items():  # the reference: numpy's mean of the two float32 tensors
        want = (v.double().numpy() + b["model"][k].float().double().numpy()) / 2
        np.testing.assert_allclose(raw[k], want, rtol=1e-6, atol=1e-7)
    m, ck = model_from_checkpoint(out)
    assert ck["meta"]["init"] == f"mean of {run}, {tmp_path / 'b.safetensors'}" and ck["config"] == a["config"]
    with torch.no_grad():
        y = m(torch.rand(1, 64, 3) * 0.05, torch.nn.functional.normalize(torch.randn(1, 64, 3), dim=-1), torch.zeros(1, 64, 16))
    assert torch.isfinite(y["q"]).all()
    # another architecture, other tensors, a differing counter, a single network: refused by name
    other = copy.deepcopy(a)
    other["config"]["model"]["hidden"] = int(other["config"]["model"]["hidden"]) + 1
    with pytest.raises(weights.WeightsError, match=r"^other: another network than a \(model keys differ: hidden\)"):
        weights.average([a, other], ["a", "other"])
    fewer = copy.deepcopy(a)
    fewer["model"].pop(next(iter(fewer["model"])))
    with pytest.raises(weights.WeightsError, match=r"^fewer: other tensors than a"):
        weights.average([a, fewer], ["a", "fewer"])
    c1, c2 = copy.deepcopy(a), copy.deepcopy(a)
    c1["model"]["counter"], c2["model"]["counter"] = torch.tensor(1), torch.tensor(2)
    with pytest.raises(weights.WeightsError, match=r"^c2: integer tensor counter differs"):
        weights.average([c1, c2], ["c1", "c2"])
    with pytest.raises(weights.WeightsError, match="two or more"):
        weights.average([a], ["a"])


def test_shipped_grasp_weights_load_into_a_working_network():
    """The committed weights file: touchgrasp's format (read with plain safetensors), every
    tensor of the network it describes, and a forward pass whose rotations are rotations."""
    from safetensors import safe_open
    from safetensors.numpy import load_file

    from touchgrasp.hand.description import FINGER_JOINT_NAMES
    from touchgrasp.models import weights
    from touchgrasp.models.train import model_from_checkpoint

    path = weights.shipped("grasp")
    with safe_open(str(path), framework="np") as f:
        md = f.metadata()
    assert md["format"] == weights.FORMAT
    assert json.loads(md["config"])["model"]["kind"] == "grasp"
    raw = load_file(str(path))
    model, _ = model_from_checkpoint(path)
    state = model.state_dict()
    assert sorted(raw) == sorted(state)
    for k, v in raw.items():
        np.testing.assert_array_equal(v, state[k].float().numpy(), err_msg=k)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 512, 3, generator=g) * 0.05
    n = torch.nn.functional.normalize(torch.randn(1, 512, 3, generator=g), dim=-1)
    t = torch.zeros(1, 512, 16)
    t[:, :64, 3] = 1
    with torch.no_grad():
        out = model(x, n, t)
    R = out["R"].reshape(-1, 3, 3).double()
    assert out["q"].shape[-1] == len(FINGER_JOINT_NAMES) and torch.isfinite(out["q"]).all()
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand_as(R), atol=1e-5, rtol=0)
    assert torch.allclose(torch.linalg.det(R), torch.ones(len(R), dtype=torch.float64), atol=1e-5)


def test_network_planner_through_the_registry(run, objects, tmp_path):
    """planners.make("network") gives the same ranked set as the predict CLI on the same input."""
    from touchgrasp import planners
    from touchgrasp.dataset import save
    from touchgrasp.grasps import GraspSet
    from touchgrasp.models import predict  # noqa: F401  (registers "network")

    assert "network" in planners.names()
    ann = objects[0]
    gs = planners.make("network", checkpoint=run, device="cpu").plan(planners.Observation(annotation=ann, task="hold"), 4, seed=2)
    assert len(gs) == 4 and gs.object == ann.name and gs.task == "hold"
    usd = save(ann, tmp_path / f"{ann.name}.usda")
    out = tmp_path / "cli.npz"
    r = CliRunner().invoke(cli, ["predict", str(usd), "--task", "hold", "-n", "4", "-o", str(out),
                                 "--checkpoint", str(run), "--device", "cpu", "--seed", "2"])
    assert r.exit_code == 0, r.output
    cli_gs = GraspSet.load(out)
    np.testing.assert_allclose(gs.q, cli_gs.q, atol=1e-6)
    np.testing.assert_allclose(gs.T, cli_gs.T, atol=1e-6)
    with pytest.raises(TouchgraspError, match="unknown planner 'nope'"):
        planners.make("nope")
    with pytest.raises(TouchgraspError, match="needs an annotated object"):
        planners.make("network", checkpoint=run).plan(planners.Observation(task="hold"), 2)


def test_rank_hypotheses_puts_the_highest_score_first():
    from touchgrasp.models.grasp_net import rank_hypotheses

    g = torch.Generator().manual_seed(3)
    out = {"q": torch.rand(2, 4, 22, generator=g), "R": torch.rand(2, 4, 3, 3, generator=g),
           "T": torch.rand(2, 4, 3, generator=g), "score": torch.randn(2, 4, generator=g)}
    ranked = rank_hypotheses(out)
    for b in range(2):
        order = sorted(range(4), key=lambda k: -float(out["score"][b, k]))
        for key in out:
            assert torch.equal(ranked[key][b], out[key][b, order]), key
    no_score = {k: v for k, v in out.items() if k != "score"}
    assert rank_hypotheses(no_score) is no_score


def _untrained_forward(objects, cfg, seed):
    """(dataset, model, batch of every item, the model's output): a freshly built grasp net."""
    from touchgrasp.models.data import CloudDataset, collate
    from touchgrasp.models.train import build_model, model_meta

    ds = CloudDataset(objects, num_points=128, seed=0)
    torch.manual_seed(seed)
    model = build_model(cfg, model_meta(cfg, ds))
    batch = collate([ds[i] for i in range(len(ds))])
    return ds, model, batch, model(batch["points"], batch["normals"], batch["touch"])


def test_score_head_learns_the_lowest_loss_pick_and_eval_reports_it(tmp_path, objects):
    import csv

    from touchgrasp.grasps import GraspSet
    from touchgrasp.models.evaluate import evaluate_grasp, report_markdown
    from touchgrasp.models.losses import GraspObjective
    from touchgrasp.quality.metrics import grasp_metrics

    cfg = tiny_cfg(epochs=1)
    cfg["model"]["score_head"] = True
    # the term: cross-entropy of the score against the hypothesis of lowest loss (without it)
    ds, model, batch, out = _untrained_forward(objects, cfg, seed=0)
    obj = GraspObjective(ds, cfg["loss"], "cpu")
    terms = obj(out, batch)
    w = cfg["loss"]["score"]
    before = terms["total"] - w * terms["score"]
    for b in range(before.shape[0]):
        best = int(before[b].argmin())
        want = -torch.log_softmax(out["score"][b].detach(), 0)[best]
        assert torch.allclose(terms["score"][b], want.expand(3), atol=1e-6)
    # loss.score_target names another loss to take the lowest of
    cfg_att = tiny_cfg(epochs=1)
    cfg_att["model"]["score_head"] = True
    cfg_att["loss"]["score_target"] = "attraction"
    terms_att = GraspObjective(ds, cfg_att["loss"], "cpu")(out, batch)
    assert any(int(terms["attraction"][b].argmin()) != int(before[b].argmin()) for b in range(before.shape[0]))
    for b in range(before.shape[0]):
        want = -torch.log_softmax(out["score"][b].detach(), 0)[int(terms["attraction"][b].argmin())]
        assert torch.allclose(terms_att["score"][b], want.expand(3), atol=1e-6)
    with pytest.raises(TouchgraspError, match="loss.score_target must be one of total, attraction"):
        load_config("grasp_quick", {"loss": {"score_target": "qm"}})
    # trained, evaluated: one extra row, the network's first pick per item, read back from the files
    run = tmp_path / "run"
    train(cfg, run, annotations=objects, quiet=True, device="cpu")
    with open(run / "metrics.csv") as f:
        assert "loss/score" in next(csv.reader(f))
    rep = evaluate_grasp(run, "all", annotations=objects, quiet=True, grasps_out=tmp_path / "gs")
    top = rep["top1"]
    assert top["grasps"] == rep["items"] == len(objects)
    docs = []
    for f in sorted((tmp_path / "gs").glob("*.npz")):
        gs = GraspSet.load(f)
        ann = next(a for a in objects if a.name == gs.object)
        docs.append(grasp_metrics(gs.q[:1], gs.R[:1], gs.T[:1], ann, gs.task)["doc_cm"][0])
    assert top["mean_doc_cm"] == pytest.approx(np.mean(docs), rel=1e-6)
    rows = [line for line in report_markdown([rep]).splitlines() if "own top-1" in line]
    assert len(rows) == 1 and f"{top['mean_doc_cm']:.3f}" in rows[0]


def _contact_reference(ds, batch, out):
    """Per (item b, hypothesis k) of a forward pass: the object's annotation and trimesh mesh,
    the parts its task asks for, the hand's contact candidates [C,3] (float64, mesh frame, the
    hand model run again here) and each candidate's part, for the contact-term references."""
    from touchgrasp.codes import touch_bits_matrix
    from touchgrasp.hand.model import HandModel
    from touchgrasp.models.losses import to_mesh_frame

    hand = HandModel.shadow(num_surface_points=512)
    part = hand.contact_part.numpy()
    B, K = out["q"].shape[:2]
    Rm, Tm = to_mesh_frame(out["R"].detach(), out["T"].detach(), batch["rotation_z"], batch["centre"])
    for b in range(B):
        bi, task = ds.items[int(batch["item_index"][b])]
        ann = ds.banks[bi].annotation
        mesh = trimesh.Trimesh(ann.vertices, ann.faces, process=False)
        asked = touch_bits_matrix(ann.tasks[task].codes).astype(bool).any(0)
        st = hand.forward(out["q"][b].detach(), Rm[b], Tm[b])
        for k in range(K):
            yield b, k, ann, mesh, asked, st.contact_points[k].numpy().astype(np.float64), part


def test_contact_term_matches_trimesh_distances_of_the_asked_parts(objects):
    from touchgrasp.models.losses import GraspObjective

    cfg = tiny_cfg(epochs=1)
    cfg["loss"]["contact"] = 0.5
    # no score head: its target (the lowest-total hypothesis) would change with the term
    cfg["model"]["score_head"] = False
    ds, model, batch, out = _untrained_forward(objects, cfg, seed=1)
    obj = GraspObjective(ds, cfg["loss"], "cpu")
    terms = obj(out, batch)
    # the term enters the total with its weight, and has a gradient
    assert "contact" in terms and terms["contact"].shape == out["q"].shape[:2]
    without = GraspObjective(ds, {**cfg["loss"], "contact": 0.0}, "cpu")(out, batch)
    assert "contact" not in without
    assert torch.allclose(terms["total"], without["total"] + 0.5 * terms["contact"], atol=1e-6)
    terms["contact"].sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())
    got = terms["contact"].detach()
    # reference: the hand model again, trimesh's closest points, loops over parts
    for b, k, _, mesh, asked, cp, part in _contact_reference(ds, batch, out):
        d = trimesh.proximity.closest_point(mesh, cp)[1]
        want = sum(d[part == j].min() for j in range(16) if asked[j])
        assert float(got[b, k]) == pytest.approx(want, rel=1e-4, abs=2e-5)


def test_force_closure_term_matches_a_numpy_wrench_sum(objects):
    """The training's force-closure term against the wrench sum written out here: each asked
    part's nearest contact candidate (trimesh's closest points), pushing towards its closest point
    (away from it when trimesh's signed distance says inside), torques about the object's
    centroid over its maximum radius."""
    from touchgrasp.models.losses import GraspObjective
    from touchgrasp.quality.epsilon import object_center_and_radius

    cfg = tiny_cfg(epochs=1)
    cfg["loss"]["force_closure"] = 0.25
    cfg["model"]["score_head"] = False
    ds, model, batch, out = _untrained_forward(objects, cfg, seed=2)
    terms = GraspObjective(ds, cfg["loss"], "cpu")(out, batch)
    without = GraspObjective(ds, {**cfg["loss"], "force_closure": 0.0}, "cpu")(out, batch)
    assert "force_closure" not in without and "contact" not in terms
    assert torch.allclose(terms["total"], without["total"] + 0.25 * terms["force_closure"], atol=1e-6)
    terms["force_closure"].sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())
    got = terms["force_closure"].detach()
    for b, k, ann, mesh, asked, cp, part in _contact_reference(ds, batch, out):
        c, radius = object_center_and_radius(ann.vertices, ann.faces)
        foot, d, _ = trimesh.proximity.closest_point(mesh, cp)
        inside = trimesh.proximity.signed_distance(mesh, cp) > 0
        force, torque = np.zeros(3), np.zeros(3)
        for j in range(16):
            if not asked[j] or not (part == j).any():
                continue
            i = np.flatnonzero(part == j)[np.argmin(d[part == j])]
            n = (foot[i] - cp[i]) / np.linalg.norm(foot[i] - cp[i]) * (-1.0 if inside[i] else 1.0)
            force += n
            torque += np.cross(cp[i] - c, n) / radius
        want = np.sqrt(force @ force + torque @ torque)
        assert float(got[b, k]) == pytest.approx(want, rel=1e-4, abs=1e-5)


def test_penetration_approximate_beyond_reaches_the_kernels(objects):
    """loss.penetration_approximate_beyond: 0 keeps every depth exact, > 0 reaches the kernels'
    LossConfig (the kernel side is tested in test_kernels.py), negative is a config error."""
    from touchgrasp.models.losses import GraspObjective

    cfg = tiny_cfg(epochs=1)
    cfg["model"]["score_head"] = False
    ds, model, batch, out = _untrained_forward(objects, cfg, seed=3)
    assert GraspObjective(ds, cfg["loss"], "cpu").loss_config.penetration_approximate_beyond is None
    obj = GraspObjective(ds, {**cfg["loss"], "penetration_approximate_beyond": 0.004}, "cpu")
    assert obj.loss_config.penetration_approximate_beyond == 0.004
    with pytest.raises(ConfigError, match="penetration_approximate_beyond"):
        load_config("grasp_quick", {"loss": {"penetration_approximate_beyond": -0.001}})


def test_annotation_file_of_a_source(tmp_path):
    """Grasp sets written by the evaluation name the object's file: found in the bundled
    dataset, in a folder, and through a cloud bundle's recorded source; "" otherwise."""
    from touchgrasp import dataset
    from touchgrasp.models.data import annotation_file

    path = Path(annotation_file("bundled", "bottle_000"))
    assert path.is_file() and dataset.load(path).name == "bottle_000"
    assert path.is_absolute()
    assert annotation_file(path.parent.parent, "bottle_000") == str(path)
    np.savez(tmp_path / "clouds.npz", format=np.asarray("x"), source=np.asarray("bundled"))
    assert annotation_file(tmp_path / "clouds.npz", "bottle_000") == str(path)
    assert annotation_file("bundled", "no_such_object") == ""
    assert annotation_file(tmp_path / "missing.npz", "bottle_000") == ""
    assert annotation_file(tmp_path, "bottle_000") == ""


def test_cli_eval_model_of_shipped_weights_reads_the_bundled_dataset(tmp_path, monkeypatch):
    """The shipped weights name the cloud bundle they were trained from (a path of that
    machine); `touchgrasp eval-model` evaluates them on the bundled dataset unless --data
    says otherwise, and its grasp sets name the object's annotation file."""
    from touchgrasp.grasps import GraspSet
    from touchgrasp.models import weights

    shipped = weights.shipped("grasp")
    monkeypatch.chdir(tmp_path)  # where no runs/ folder exists
    r = CliRunner().invoke(cli, ["eval-model", str(shipped), "--split", "test", "--observation", "full",
                                 "--max-objects", "1", "--device", "cpu", "--grasps-out", "gs", "-q"])
    assert r.exit_code == 0, r.output
    files = sorted((tmp_path / "gs").glob("*.npz"))
    assert files
    gs = GraspSet.load(files[0])
    assert Path(gs.annotation).is_file() and Path(gs.annotation).stem == gs.object
    # --pick orders the written sets by the rule; both top-1 rows are reported either way
    r = CliRunner().invoke(cli, ["eval-model", str(shipped), "--split", "test", "--observation", "full",
                                 "--max-objects", "1", "--device", "cpu", "--pick", "attraction", "--inputs", "2", "-q"])
    assert r.exit_code == 0, r.output
    assert "own top-1" in r.output and "top-1 by cloud attraction" in r.output and "top-1 by cloud QM" in r.output
    assert "full, 2 inputs pooled" in r.output
    from touchgrasp.cli.eval_model import command
    from touchgrasp.models.pick import PICK_RULES

    pick = next(o for o in command.params if o.name == "pick")
    assert tuple(pick.type.choices) == PICK_RULES  # the CLI's spelled-out list follows the rules
    r = CliRunner().invoke(cli, ["eval-model", str(shipped), "--pick", "best"])
    assert r.exit_code != 0 and "'best' is not one of 'score', 'attraction'" in r.output


def test_eval_draws_pool_fresh_inputs_of_each_item(run, objects):
    """draws=2: draw 0 is the single-draw evaluation, draw 1 the dataset's epoch 1 (a new rotation
    and sample), scored here with quality.metrics; the report pools both."""
    from touchgrasp.models.evaluate import _eval_dataset, evaluate_grasp, predict_batch
    from touchgrasp.models.data import collate
    from touchgrasp.models.train import model_from_checkpoint
    from touchgrasp.quality.metrics import grasp_metrics

    one = evaluate_grasp(run, "all", annotations=objects, quiet=True)
    two = evaluate_grasp(run, "all", annotations=objects, quiet=True, draws=2)
    assert two["draws"] == 2 and two["items"] == one["items"] == len(objects)
    assert two["top1"]["grasps"] == 2 * one["top1"]["grasps"]
    model, ck = model_from_checkpoint(run)
    ds, _ = _eval_dataset(ck, "all", None, 0, objects, 0)
    ds.set_epoch(1)
    batch = collate([ds[i] for i in range(len(ds))])
    q, R, T = predict_batch(model, batch)
    first, allk = [], []
    for b in range(len(ds)):
        bi, task = ds.items[int(batch["item_index"][b])]
        m = grasp_metrics(q[b].numpy(), R[b].numpy(), T[b].numpy(), ds.banks[bi].annotation, task)
        first.append(m["doc_cm"][0])
        allk.append(m["doc_cm"])
    assert not np.isclose(np.mean(first), one["top1"]["mean_doc_cm"])  # a different input
    assert two["top1"]["mean_doc_cm"] == pytest.approx((np.mean(first) + one["top1"]["mean_doc_cm"]) / 2, rel=1e-5)
    assert two["metrics"]["mean_doc_cm"] == pytest.approx(
        (np.concatenate(allk).mean() + one["metrics"]["mean_doc_cm"]) / 2, rel=1e-5)
    with pytest.raises(TouchgraspError, match="draws and inputs must be at least 1"):
        evaluate_grasp(run, "all", annotations=objects, quiet=True, draws=0)


def test_eval_inputs_pool_the_hypotheses_of_several_inputs(run, objects):
    """inputs=2: each item's 2 x K hypotheses are those of its inputs at epochs 0 and 1, pooled;
    the score rule's first is the highest log-softmax score over both, the report's top-1 its
    metrics (quality.metrics)."""
    from touchgrasp.models.data import collate
    from touchgrasp.models.evaluate import _eval_dataset, evaluate_grasp, predict_batch
    from touchgrasp.models.train import model_from_checkpoint
    from touchgrasp.quality.metrics import grasp_metrics

    rep = evaluate_grasp(run, "all", annotations=objects, quiet=True, inputs=2)
    model, ck = model_from_checkpoint(run)
    ds, _ = _eval_dataset(ck, "all", None, 0, objects, 0)
    batches = []
    for epoch in (0, 1):
        ds.set_epoch(epoch)
        batches.append(collate([ds[i] for i in range(len(ds))]))
    K = model.K
    assert rep["inputs"] == 2 and rep["metrics"]["grasps"] == len(ds) * 2 * K
    assert rep["top1"]["grasps"] == len(ds)
    q, R, T = predict_batch(model, batches)
    assert q.shape[1] == 2 * K
    with torch.no_grad():
        logp = torch.cat([torch.log_softmax(model(b["points"], b["normals"], b["touch"])["score"], 1) for b in batches], 1)
    parts = [predict_batch(model, b, pick="score")[0] for b in batches]
    docs = []
    for b in range(len(ds)):
        # the same 2K grasps, the best-scored one first
        got = sorted(map(tuple, q[b].numpy().round(5).tolist()))
        want = sorted(map(tuple, torch.cat([p[b] for p in parts]).numpy().round(5).tolist()))
        assert got == want
        j = int(logp[b].argmax())  # input j // K; its own best-scored hypothesis comes first there
        assert torch.allclose(q[b, 0], parts[j // K][b][0], atol=1e-6)
        bi, task = ds.items[int(batches[0]["item_index"][b])]
        docs.append(grasp_metrics(q[b, :1].numpy(), R[b, :1].numpy(), T[b, :1].numpy(), ds.banks[bi].annotation,
                                  task)["doc_cm"][0])
    assert rep["top1"]["mean_doc_cm"] == pytest.approx(np.mean(docs), rel=1e-5)
    with pytest.raises(TouchgraspError, match="draws and inputs must be at least 1"):
        evaluate_grasp(run, "all", annotations=objects, quiet=True, inputs=0)


def test_predict_clear_moves_the_grasps_out_of_the_object(run, object_file, objects, tmp_path):
    """--clear MM: the predictions leave the object (the mesh's own metrics, not the cloud the step
    saw), the set is ranked and measured as cleared (--rank-by qm: its metrics are those of the
    stored grasps), its method says so; --no-clear keeps them; bad combinations are refused."""
    from touchgrasp.quality.metrics import grasp_metrics

    base = ["predict", str(object_file), "--task", "hold", "-n", "6", "--checkpoint", str(run), "--device", "cpu",
            "--rank-by", "qm"]
    sets = {}
    for name, extra in (("raw", ["--no-clear"]), ("clear", ["--clear", "1"])):
        r = CliRunner().invoke(cli, base + ["-o", str(tmp_path / f"{name}.npz")] + extra)
        assert r.exit_code == 0, r.output
        sets[name] = GraspSet.load(tmp_path / f"{name}.npz")
    assert sets["clear"].method.endswith("+clear1mm") and "clear" not in sets["raw"].method
    ref = {k: grasp_metrics(g.q, g.R, g.T, objects[0], "hold") for k, g in sets.items()}
    np.testing.assert_allclose(sets["clear"].metrics["qm"], ref["clear"]["qm"], rtol=1e-6, atol=1e-9)
    deepest = {k: np.maximum(m["penetration_mm"], m["object_penetration_mm"]) for k, m in ref.items()}
    assert deepest["raw"].max() > 5.0, deepest["raw"]  # the tiny network sinks into the box
    assert deepest["clear"].max() < deepest["raw"].max() and deepest["clear"].mean() < 0.5 * deepest["raw"].mean()
    for extra, words in ((["--clear", "1", "--no-clear"], "exclude each other"), (["--clear", "1", "--optimise", "5"], "--optimise"),
                         (["--clear", "-1"], "--clear")):
        r = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "bad.npz")] + extra)
        assert r.exit_code != 0 and words in r.output, r.output
        assert not (tmp_path / "bad.npz").exists()


def test_eval_model_clear_reports_and_writes_the_cleared_grasps(run, objects, tmp_path):
    """evaluate_grasp(clear_mm=): the report is of the cleared grasps (label +clear, their metrics
    recomputed here on the mesh), the --grasps-out sets hold them with the squeeze from the
    cleared q, in the network's own order; with the optimiser it is refused."""
    from touchgrasp.models.evaluate import evaluate_grasp
    from touchgrasp.quality.metrics import grasp_metrics
    from touchgrasp.sim.closing import PLANNER_SQUEEZE, squeeze_targets

    raw = evaluate_grasp(run, "all", annotations=objects[:1], quiet=True, grasps_out=tmp_path / "raw")
    rep = evaluate_grasp(run, "all", annotations=objects[:1], quiet=True, grasps_out=tmp_path / "clear", clear_mm=1.0)
    assert rep["codes"] == "ground truth +clear 1 mm" and raw["codes"] == "ground truth"
    (f,) = sorted((tmp_path / "clear").glob("*.npz"))
    gs, gr = GraspSet.load(f), GraspSet.load(tmp_path / "raw" / f.name)
    assert gs.method == "network+clear1mm"
    np.testing.assert_array_equal(gs.R, gr.R)  # the rotation is kept, the order too
    assert not np.array_equal(gs.T, gr.T)  # the tiny network sinks into the box: its grasps moved
    ref = grasp_metrics(gs.q, gs.R, gs.T, objects[0], gs.task)
    np.testing.assert_allclose(gs.metrics["penetration_mm"], ref["penetration_mm"], rtol=1e-5, atol=1e-6)
    assert rep["metrics"]["mean_object_penetration_mm"] < raw["metrics"]["mean_object_penetration_mm"]
    q_pre, q_sq = squeeze_targets(gs.joint_names, gs.q, PLANNER_SQUEEZE)
    np.testing.assert_allclose(gs.q_squeeze, q_sq, atol=1e-6)
    with pytest.raises(TouchgraspError, match="--optimise"):
        evaluate_grasp(run, "all", annotations=objects[:1], quiet=True, clear_mm=1.0, optimise_steps=5)


def test_eval_input_jitter_is_the_noise_on_the_network_input_only(run, objects, tmp_path):
    """jitter_mm=0 feeds points that lie on the mesh (trimesh's closest point); a set jitter adds
    noise of that std to the very same points; the report records it; bad values are refused;
    eval-model --jitter reaches it."""
    from touchgrasp.models.evaluate import _eval_dataset, evaluate_grasp, report_markdown
    from touchgrasp.models.train import load_checkpoint

    ck = load_checkpoint(run)
    clean, _ = _eval_dataset(ck, "all", None, 0, objects, 0, jitter_mm=0)
    noisy, _ = _eval_dataset(ck, "all", None, 0, objects, 0, jitter_mm=3.0)
    default, _ = _eval_dataset(ck, "all", None, 0, objects, 0)
    assert default.jitter == ck["config"]["data"]["jitter"] > 0  # None keeps the training config's
    res, on_mesh = [], []
    for i in range(len(clean)):
        a, b = clean[i], noisy[i]
        ann = clean.banks[int(a["object_index"])].annotation
        mesh = trimesh.Trimesh(ann.vertices, ann.faces, process=False)
        back = a["points"].double().numpy() @ a["rotation_z"].double().numpy() + a["centre"].double().numpy()
        on_mesh.append(np.abs(trimesh.proximity.closest_point(mesh, back)[1]).max())
        res.append((b["points"] - a["points"]).double().numpy())
    assert max(on_mesh) < 1e-5
    assert np.concatenate(res).std() == pytest.approx(0.003, rel=0.1)
    rep0 = evaluate_grasp(run, "all", annotations=objects, quiet=True, jitter_mm=0)
    rep = evaluate_grasp(run, "all", annotations=objects, quiet=True)
    assert rep0["input_jitter_mm"] == 0 and rep["input_jitter_mm"] == pytest.approx(1000 * default.jitter)
    assert "jitter 0 mm" in report_markdown([rep0]) and rep0["metrics"]["grasps"] == rep["metrics"]["grasps"]
    for bad in (-1.0, float("nan"), "two"):
        with pytest.raises(TouchgraspError, match=r"input jitter \(--jitter, jitter_mm\) must be"):
            evaluate_grasp(run, "all", annotations=objects, quiet=True, jitter_mm=bad)
    from touchgrasp.dataset import save

    folder = tmp_path / "objs"
    folder.mkdir()
    for a in objects:
        save(a, folder / f"{a.name}.usda")
    res = CliRunner().invoke(cli, ["eval-model", str(run), "--split", "all", "--data", str(folder), "--jitter", "0",
                                   "-o", str(tmp_path / "rep"), "--quiet"])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "rep.json").read_text())[0]["input_jitter_mm"] == 0


def test_models_evaluate_main_writes_every_row_with_the_shared_arguments(run, objects, tmp_path):
    """``python -m touchgrasp.models.evaluate``: the raw, refined and cleared rows of one split and
    observation, each with the same data, draws and input jitter; bad input is one error line."""
    from touchgrasp.dataset import save
    from touchgrasp.models.evaluate import main

    folder = tmp_path / "objs"
    folder.mkdir()
    for a in objects:
        save(a, folder / f"{a.name}.usda")
    out = tmp_path / "rep"
    main(["--grasp", str(run), "--splits", "all", "--observations", "full", "--data", str(folder), "--draws", "2",
          "--inputs", "2", "--pick", "attraction", "--jitter", "0", "--refine", "2", "--clear", "1",
          "--grasps-out", str(tmp_path / "g"), "-o", str(out)])
    reps = json.loads(out.with_suffix(".json").read_text())
    assert [r["codes"] for r in reps] == ["ground truth", "ground truth +refine 2", "ground truth +clear 1 mm"]
    assert all(r["input_jitter_mm"] == 0 and r["draws"] == 2 and r["inputs"] == 2 and r["pick"] == "attraction"
               and r["items"] == len(objects) for r in reps)
    assert len(list((tmp_path / "g").glob("*.npz"))) == len(objects)
    assert len(list((tmp_path / "g" / "clear1mm").glob("*.npz"))) == len(objects)
    with pytest.raises(SystemExit, match=r"input jitter \(--jitter, jitter_mm\) must be"):
        main(["--grasp", str(run), "--splits", "all", "--observations", "full", "--data", str(folder),
              "--jitter", "-1", "-o", str(tmp_path / "bad")])
