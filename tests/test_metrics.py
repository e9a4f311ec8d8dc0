"""Grasp metrics and GraspReport against references computed here with trimesh, sklearn, json/csv."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
import trimesh

from touchgrasp.codes import PARTS, SemanticCode
from touchgrasp.dataset.annotation import Area, ObjectAnnotation
from touchgrasp.errors import TouchgraspError
from touchgrasp.hand import HandModel
from touchgrasp.quality import GraspReport, diversity, grasp_metrics, hand_contacts, object_sdf, valid_mask
from touchgrasp.quality.metrics import object_surface_samples

THUMB_INDEX = SemanticCode.from_parts(["thumb_distal", "index_distal"], ["press"])


@pytest.fixture(scope="module")
def model():
    return HandModel.shadow()


@pytest.fixture(scope="module")
def box_object():
    """A 6 x 4 x 3 cm box; its +z faces form the 'top' area (thumb and index distal)."""
    m = trimesh.creation.box(extents=(0.06, 0.04, 0.03))
    top = np.flatnonzero(m.face_normals[:, 2] > 0.9)
    rest = np.setdiff1d(np.arange(len(m.faces)), top)
    ann = ObjectAnnotation("box", "bottle", m.vertices, m.faces)
    ann.add_task("press", [Area("top", THUMB_INDEX, top), Area("rest", 0, rest)])
    return ann, m, top


@pytest.fixture(scope="module")
def poses(model):
    """Hands placed with the thumb keypoint at several heights over the top face."""
    q = model.named_pose("pinch").expand(6, -1).clone()
    st0 = model.forward(q[:1])
    kp = st0.keypoints[0, 0].double()
    R = torch.tensor([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]], dtype=torch.float64)  # palm facing -z
    heights = torch.tensor([0.001, 0.003, 0.006, 0.01, 0.02, -0.004], dtype=torch.float64)
    T = torch.stack([torch.tensor([0.0, 0.0, 0.015 + h]) - R @ kp for h in heights])
    return q.numpy().astype(np.float64), R.expand(6, 3, 3).numpy(), T.numpy()


def _closest_distance(mesh, points):
    return trimesh.proximity.closest_point(mesh, points)[1]


def test_code_metrics_match_trimesh_reference(model, box_object, poses):
    ann, mesh, top = box_object
    q, R, T = poses
    m = grasp_metrics(q, R, T, ann, "press", model=model)
    st = model.forward(torch.tensor(q, dtype=torch.float32), torch.tensor(R, dtype=torch.float32),
                       torch.tensor(T, dtype=torch.float32))
    top_mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[top], process=False)
    kp = st.keypoints.double().numpy()
    cand = st.contact_points.double().numpy()
    cpart = model.contact_part.numpy()
    for b in range(len(q)):
        kd = _closest_distance(top_mesh, kp[b])
        cd = _closest_distance(top_mesh, cand[b])
        # Mean DoC over the code's two parts, in cm
        assert m["doc_cm"][b] == pytest.approx(100 * (kd[0] + kd[3]) / 2, abs=2e-3)
        part_d = [min(kd[j], cd[cpart == j].min()) for j in range(16)]
        sat = np.mean([part_d[0] <= 0.005, part_d[3] <= 0.005])
        wrong = sum(part_d[j] <= 0.005 for j in range(16) if j not in (0, 3))
        assert m["code_satisfaction"][b] == sat
        assert m["wrong_contact"][b] == wrong
    # the thumb reaches the area at 1 mm, not at 2 cm
    assert m["code_satisfaction"][0] >= 0.5 and m["code_satisfaction"][4] < m["code_satisfaction"][0] + 1e-9


def test_penetration_and_limits_match_references(model, box_object, poses):
    ann, mesh, _ = box_object
    q, R, T = poses
    q = q.copy()
    lo, hi = (x.numpy() for x in model.limits(22))
    q[1, 0] = hi[0] + 0.25  # one joint 0.25 rad past its upper limit
    m = grasp_metrics(q, R, T, ann, "press", model=model)
    assert m["joint_violation_rad"][1] == pytest.approx(0.25, abs=1e-6)
    assert m["joint_violation_rad"][0] == 0
    st = model.forward(torch.tensor(q, dtype=torch.float32), torch.tensor(R, dtype=torch.float32),
                       torch.tensor(T, dtype=torch.float32))
    sp = st.surface_points.double().numpy()
    for b in (0, 5):  # touching, and pushed 4 mm into the box
        depth = np.maximum(trimesh.proximity.signed_distance(mesh, sp[b]), 0).max()  # positive inside
        assert m["penetration_mm"][b] == pytest.approx(1000 * depth, abs=0.05)
    assert m["penetration_mm"][5] > 3.0
    assert np.all(np.isfinite(m["qm"])) and np.all((m["qm"] == -1) | (m["qm"] > 0))


def test_contacts_are_candidates_within_5mm(model, box_object, poses):
    ann, mesh, _ = box_object
    q, R, T = poses
    sdf = object_sdf(ann.vertices, ann.faces)
    cts = hand_contacts(model, q, R, T, sdf, max_per_part=None)
    st = model.forward(torch.tensor(q, dtype=torch.float32), torch.tensor(R, dtype=torch.float32),
                       torch.tensor(T, dtype=torch.float32))
    pts = torch.cat([st.contact_points, st.keypoints], 1).double().numpy()
    for b, ct in enumerate(cts):
        closest, dist, tri = trimesh.proximity.closest_point(mesh, pts[b])
        inside = mesh.contains(pts[b])
        near = (dist <= 0.005 - 1e-5) | inside
        assert len(ct) >= near.sum()
        assert len(ct) <= ((dist <= 0.005 + 1e-5) | inside).sum()
        if len(ct):
            # contacts lie on the surface and their normals point into the box
            assert np.all(_closest_distance(mesh, ct.points) < 1e-5)
            c = ct.points - ct.normals * 1e-3  # a step against the inward normal leaves the box
            assert not mesh.contains(c).any()
            assert np.allclose(np.linalg.norm(ct.normals, axis=1), 1)


def test_diversity_matches_sklearn_pca():
    from sklearn.decomposition import PCA

    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 22)) @ rng.normal(size=(22, 22))
    d = diversity(q)
    ref = np.cumsum(PCA().fit(q).explained_variance_ratio_)
    assert d["diversity_pc1"] == pytest.approx(ref[0])
    assert d["diversity_pc3"] == pytest.approx(ref[2])
    assert np.isnan(diversity(q[:1])["diversity_pc1"])


def test_valid_mask():
    per = {"penetration_mm": np.array([0.5, 2.0, 0.1, 0.1]), "code_satisfaction": np.array([1, 1, 0.9, np.nan]),
           "qm": np.array([0.1, 0.1, 0.1, 0.2])}
    assert valid_mask(per).tolist() == [True, False, False, True]


def test_summary_leaves_a_missing_epsilon_out_of_the_force_closure_figures():
    from touchgrasp.models.evaluate import summarise
    from touchgrasp.quality.metrics import summarize

    qm = np.array([0.1, -1.0, np.nan, 0.3])  # NaN: no epsilon; -1: no force closure
    s = summarize({"qm": qm})
    assert s["num_grasps"] == 4 and s["num_qm"] == 3
    assert s["qm_positive_rate"] == pytest.approx(2 / 3) and s["mean_qm"] == pytest.approx(-0.6 / 3)
    e = summarise({"qm": [qm[:2], qm[2:]], "code_satisfaction": [np.ones(2), np.ones(2)]})  # the evaluation agrees
    assert e["mean_qm_clipped"] == pytest.approx(0.4 / 3) and e["qm_pos"] == pytest.approx(2 / 3)
    none = summarize({"qm": np.full(2, np.nan)})
    assert none["num_qm"] == 0 and np.isnan(none["qm_positive_rate"]) and np.isnan(none["mean_qm"])


def test_report_json_csv_roundtrip_and_compare(tmp_path):
    per = {"qm": np.array([0.1, -1.0, 0.3]), "penetration_mm": np.array([0.2, 3.0, np.nan])}
    rep = GraspReport.from_metrics(per, q=np.eye(3), object="box", task="press")
    assert rep.summary["qm_positive_rate"] == pytest.approx(2 / 3)
    assert rep.summary["mean_penetration_mm"] == pytest.approx(1.6)
    j = rep.to_json(tmp_path / "r.json")
    doc = json.loads(j.read_text())
    assert doc["per_grasp"]["qm"] == [0.1, -1.0, 0.3] and doc["per_grasp"]["penetration_mm"][2] is None
    assert doc["meta"] == {"object": "box", "task": "press"}
    back = GraspReport.from_json(j)
    assert np.isnan(back.per_grasp["penetration_mm"][2]) and back.summary == pytest.approx(rep.summary, nan_ok=True)
    c = rep.to_csv(tmp_path / "r.csv")
    rows = list(csv.reader(c.open()))
    assert rows[0] == ["grasp", "qm", "penetration_mm"] and float(rows[2][1]) == -1.0 and len(rows) == 4
    with pytest.raises(TouchgraspError):
        rep.to_json(tmp_path / "r.json")
    rep.to_json(tmp_path / "r.json", overwrite=True)
    other = GraspReport.from_metrics({"qm": np.array([0.5, 0.5, 0.5]), "penetration_mm": np.zeros(3)})
    diff = rep.differences(other)
    assert diff["qm_positive_rate"] == pytest.approx(1 / 3)
    text = rep.compare(other, names=("run1", "run2"))
    assert "qm_positive_rate" in text and "run2" in text
    assert "mean_qm" in str(rep)


def test_parts_order_is_the_code_order():
    # the metrics index parts by touch bit; the hand's keypoints follow the same order
    assert THUMB_INDEX.touch_bits.nonzero()[0].tolist() == [PARTS.index("thumb_distal"), PARTS.index("index_distal")]


def test_object_penetration_sees_a_thin_part_inside_a_finger(model, poses):
    """A 4 x 4 x 0.5 mm plate in the middle of the thumb's distal phalanx lies inside the phalanx with every
    hand sample outside it: penetration_mm (hand in object) reads 0, object_penetration_mm reads
    the plate's depth under the skin: the deepest of the metric's plate samples by trimesh's
    signed distance to the posed phalanx's mesh (within the facets' error), deeper than the
    plate's corners; moved 3 cm off the hand, neither reads anything."""
    q, R, T = (x[:1] for x in poses)
    st = model.forward(torch.tensor(q, dtype=torch.float32), torch.tensor(R, dtype=torch.float32),
                       torch.tensor(T, dtype=torch.float32))
    skin = st.surface_points[0].double().numpy()
    kp = skin[model.surface_part.numpy() == 0].mean(0)  # the middle of the thumb's distal phalanx
    plates = []
    for offset in (np.zeros(3), np.array([0.0, 0.0, 0.03])):
        m = trimesh.creation.box(extents=(0.004, 0.004, 0.0005))
        m.apply_translation(kp + offset)
        plates.append(ObjectAnnotation("plate", "bottle", m.vertices, m.faces))
    inside = grasp_metrics(q, R, T, plates[0], None, model=model)
    off = grasp_metrics(q, R, T, plates[1], None, model=model)
    assert inside["penetration_mm"][0] == 0.0
    from touchgrasp.hand.geometry import primitive_trimesh

    prim = next(p for p in model.collision_geometry() if p.link == "thdistal")
    phalanx = primitive_trimesh(prim, sections=96)
    phalanx.apply_transform(st.link_poses[0, model.link_index("thdistal")].double().numpy())
    corners = trimesh.proximity.signed_distance(phalanx, plates[0].vertices)  # + inside
    samples = object_surface_samples(plates[0].vertices, plates[0].faces).double().numpy()
    deepest = trimesh.proximity.signed_distance(phalanx, samples).max()
    assert corners.min() > 0.004
    assert inside["object_penetration_mm"][0] == pytest.approx(1000 * deepest, abs=0.02)
    assert inside["object_penetration_mm"][0] > 1000 * corners.max()
    assert off["object_penetration_mm"][0] == 0.0 and off["penetration_mm"][0] == 0.0


def test_depth_inside_hand_is_the_depth_of_points_within_a_spherical_finger():
    """A 'finger' of hand samples on a 1 cm sphere (outward normals): a cloud point 3 mm from its
    centre lies 7 mm inside, one outside or off to the side of the samples counts as none, and the
    deepest point of the cloud is the hypothesis's value."""
    from touchgrasp.quality.contacts import depth_inside_hand

    r = 0.01
    ball = trimesh.creation.icosphere(subdivisions=4, radius=r)  # 2,562 samples, ~0.4 mm apart
    skin = np.asarray(ball.vertices)
    nrm = skin / r
    surf = torch.from_numpy(np.stack([skin, skin + 1.0]))[None].float()  # hypothesis 1 is far away
    normals = torch.from_numpy(np.stack([nrm, nrm]))[None].float()
    pts = torch.tensor([[[0.003, 0.0, 0.0], [0.0, 0.0, 0.008], [0.0, 0.02, 0.0]]])
    got = depth_inside_hand(surf, normals, pts)
    assert got.shape == (1, 2)
    assert float(got[0, 0]) == pytest.approx(0.007, abs=2e-4)
    assert float(got[0, 1]) == 0.0
    alone = depth_inside_hand(surf[:, :1], normals[:, :1], pts[:, 2:])  # only the point outside
    assert float(alone[0, 0]) == 0.0
