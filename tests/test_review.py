"""rerun review recordings, read back with rerun's own .rrd reader (rerun.chunk.RrdReader).

References are independent of the writer: link poses and keypoints from HandModel.forward,
nearest area points by dense sampling of the area's triangles, pass/fail by the thresholds of
the evaluation protocol written out here."""
from __future__ import annotations

import numpy as np
import pytest

rr = pytest.importorskip("rerun")
rc = pytest.importorskip("rerun.chunk")
torch = pytest.importorskip("torch")

from touchgrasp.codes import PARTS, SemanticCode  # noqa: E402
from touchgrasp.dataset.annotation import Area, ObjectAnnotation  # noqa: E402
from touchgrasp.errors import TouchgraspError  # noqa: E402
from touchgrasp.grasps import GraspSet  # noqa: E402
from touchgrasp.hand import JOINT_NAMES, HandModel  # noqa: E402
from touchgrasp.viewers import Contacts, TrainingLog, pose_hand, write_review  # noqa: E402

CODE = SemanticCode.from_parts(["thumb_distal", "index_distal", "middle_distal"], ["press"])


def _annotation():
    import trimesh

    m = trimesh.creation.box((0.06, 0.04, 0.12))
    ann = ObjectAnnotation("test_box", "box", m.vertices, m.faces)
    ann.add_task("press", [Area("button", CODE, [0, 1, 2, 3]), Area("body", 0, np.arange(4, 12))])
    return ann


def _read(path, timeline="grasp"):
    """entity path -> list of (timeline index or None for static, record batch row dict)."""
    out: dict[str, list] = {}
    for chunk in rc.RrdReader(path).stream():
        rb = chunk.to_record_batch()
        cols = [c for c in rb.schema.names if ":" in c or c == timeline]
        data = {c: rb.column(c).to_pylist() for c in cols}
        for r in range(rb.num_rows):
            row = {c: data[c][r] for c in cols}
            out.setdefault(chunk.entity_path, []).append((row.pop(timeline, None), row))
    for rows in out.values():
        rows.sort(key=lambda t: -1 if t[0] is None else t[0])
    return out


@pytest.fixture(scope="module")
def review(tmp_path_factory):
    rng = np.random.default_rng(3)
    model = HandModel.shadow(dtype=torch.float64, wrist=True)
    n = 3
    lo, hi = model.lower.numpy(), model.upper.numpy()
    q = rng.uniform(lo, hi, (n, 24)) * 0.5
    R = np.tile(np.eye(3), (n, 1, 1))
    T = np.array([[0.0, 0.09, 0.0], [0.0, 0.10, 0.01], [0.01, 0.11, -0.01]])
    gs = GraspSet("test_box", "press", CODE, list(JOINT_NAMES), q, R, T, method="test", seed=1,
                  metrics={"qm": np.array([0.05, -1.0, 0.01]),
                           "penetration_mm": np.array([0.2, 3.0, 0.9])})
    contacts = [Contacts(rng.normal(size=(k, 3)) * 0.01, np.tile([0.0, -1.0, 0.0], (k, 1))) for k in (3, 1, 2)]
    extra = {"sim/success": np.array([1.0, 0.0, 1.0])}
    ann = _annotation()
    path = tmp_path_factory.mktemp("review") / "review.rrd"
    posed = pose_hand(gs, model)
    write_review(path, gs, ann, hand=posed, contacts=contacts, metrics=extra, friction_cones=True)
    return dict(gs=gs, ann=ann, model=model, contacts=contacts, path=path, data=_read(path), extra=extra)


def test_entities_and_static_object(review):
    data, ann = review["data"], review["ann"]
    for e in ("/", "/object/areas/button", "/object/areas/body", "/legend", "/hand/keypoints",
              "/distances", "/contacts/points", "/contacts/normals", "/contacts/cones",
              "/metrics/qm", "/metrics/penetration_mm", "/metrics/sim/success", "/summary"):
        assert e in data, f"missing entity {e}; found {sorted(data)}"
    (idx, row), = data["/object/areas/button"]
    assert idx is None  # static
    tris = np.array(row["Mesh3D:triangle_indices"])
    np.testing.assert_array_equal(tris, ann.faces[[0, 1, 2, 3]])
    legend = data["/legend"][0][1]["TextDocument:text"][0]
    assert str(CODE) in legend and "button" in legend
    links = [e for e in data if e.startswith("/hand/links/")]
    assert len(links) == len(set(p.link for p in review["model"].collision_geometry()))
    (_, ctx), = data["/"]
    classes = ctx["AnnotationContext:context"][0]
    assert [c["class_id"] for c in classes] == list(range(16))
    assert [c["class_description"]["info"]["label"] for c in classes] == list(PARTS)
    rr_blueprints = rc.RrdReader(review["path"]).blueprints()
    assert len(rr_blueprints) == 1


def test_link_transforms_and_keypoints_follow_the_model(review):
    data, gs, model = review["data"], review["gs"], review["model"]
    st = model.forward(torch.as_tensor(gs.q, dtype=torch.float64), torch.as_tensor(gs.R, dtype=torch.float64),
                       torch.as_tensor(gs.T, dtype=torch.float64))
    poses, kps = st.link_poses.numpy(), st.keypoints.numpy()
    rows = [r for r in data["/hand/links/ffdistal"] if r[0] is not None]
    assert [i for i, _ in rows] == [0, 1, 2]
    for i, row in rows:
        M = poses[i, model.link_index("ffdistal")]
        np.testing.assert_allclose(np.array(row["Transform3D:translation"][0]), M[:3, 3], atol=1e-6)
        # rerun stores mat3x3 column-major.
        mat = np.array(row["Transform3D:mat3x3"][0]).reshape(3, 3).T
        np.testing.assert_allclose(mat, M[:3, :3], atol=1e-6)
    for i, row in data["/hand/keypoints"]:
        np.testing.assert_allclose(np.array(row["Points3D:positions"]), kps[i], atol=1e-6)
        assert row["Points3D:class_ids"] == list(range(len(PARTS)))


def _dense_area_points(ann, faces, k=60):
    tri = ann.vertices[ann.faces[faces]]  # [F,3,3]
    u, v = np.meshgrid(np.linspace(0, 1, k), np.linspace(0, 1, k))
    keep = (u + v) <= 1
    u, v = u[keep], v[keep]
    w = 1 - u - v
    pts = tri[:, 0, None] * w[None, :, None] + tri[:, 1, None] * u[None, :, None] + tri[:, 2, None] * v[None, :, None]
    return pts.reshape(-1, 3)


def test_distance_lines_reach_the_nearest_area_point(review):
    data, ann, model, gs = review["data"], review["ann"], review["model"], review["gs"]
    kps = pose_hand(gs, model).keypoints
    samples = _dense_area_points(ann, [0, 1, 2, 3])
    spacing = np.linalg.norm(ann.vertices.max(0) - ann.vertices.min(0)) / 59
    assigned = [PARTS.index(p) for p in CODE.parts]
    for i, row in data["/distances"]:
        strips = [np.array(s) for s in row["LineStrips3D:strips"]]
        assert row["LineStrips3D:class_ids"] == assigned
        assert len(strips) == len(assigned)
        for k, s in zip(assigned, strips):
            np.testing.assert_allclose(s[0], kps[i, k], atol=1e-6)
            d_line = np.linalg.norm(s[1] - s[0])
            d_brute = np.linalg.norm(samples - kps[i, k], axis=1).min()
            assert d_brute - spacing <= d_line <= d_brute + 1e-6
            assert np.linalg.norm(samples - s[1], axis=1).min() < spacing  # the end lies on the area


def test_contacts_metrics_and_verdicts(review):
    data, contacts, gs = review["data"], review["contacts"], review["gs"]
    for i, row in data["/contacts/points"]:
        np.testing.assert_allclose(np.array(row["Points3D:positions"]), contacts[i].points, atol=1e-6)
    for i, row in data["/contacts/normals"]:
        np.testing.assert_allclose(np.array(row["Arrows3D:origins"]), contacts[i].points, atol=1e-6)
        vec = np.array(row["Arrows3D:vectors"])
        # Arrows point out of the surface, against the inward normals.
        assert np.all(np.einsum("ij,ij->i", vec, contacts[i].normals) < 0)
    for i, row in data["/contacts/cones"]:
        # 8 edges + the rim per contact.
        assert len(row["LineStrips3D:strips"]) == 9 * len(contacts[i].points)
    values = [row["Scalars:scalars"][0] for _, row in data["/metrics/qm"]]
    np.testing.assert_allclose(values, gs.metrics["qm"])
    texts = [row["TextDocument:text"][0] for _, row in data["/summary"]]
    # grasp 0: ε>0, 0.2 mm, held -> all pass; grasp 1: all three fail; grasp 2: pass.
    expect = {0: (3, 0), 1: (0, 3), 2: (3, 0)}
    for i, text in enumerate(texts):
        assert CODE.explain() in text
        assert (text.count("PASS"), text.count("FAIL")) == expect[i], text


def test_refuses_overwrite_and_wrong_suffix(review, tmp_path):
    gs, ann = review["gs"], review["ann"]
    out = tmp_path / "r.rrd"
    out.write_bytes(b"keep")
    with pytest.raises(TouchgraspError, match="exists"):
        write_review(out, gs, ann)
    assert out.read_bytes() == b"keep"
    with pytest.raises(TouchgraspError, match=".rrd"):
        write_review(tmp_path / "r.txt", gs, ann)
    with pytest.raises(TouchgraspError, match="contact sets"):
        write_review(tmp_path / "x.rrd", gs, ann, contacts=review["contacts"][:1])
    assert not (tmp_path / "x.rrd").exists()


def test_training_log_curves(tmp_path):
    path = tmp_path / "curves.rrd"
    with TrainingLog(path, run="t") as log:
        for step in range(5):
            log.scalars(step, {"loss/total": 1.0 / (step + 1), "lr": 0.1})
        log.text(4, "done")
    data = _read(path, timeline="step")
    rows = data["/train/loss/total"]
    assert [i for i, _ in rows] == [0, 1, 2, 3, 4]
    np.testing.assert_allclose([r["Scalars:scalars"][0] for _, r in rows], [1.0 / (s + 1) for s in range(5)], rtol=1e-6)
    assert len(data["/train/lr"]) == 5
    assert data["/train/log"][0][0] == 4 and data["/train/log"][0][1]["TextLog:text"] == ["done"]
    assert not list(tmp_path.glob(".*tmp*"))


def test_cli_review(review, tmp_path):
    import json

    from click.testing import CliRunner

    from touchgrasp.cli import cli
    from touchgrasp.dataset import save

    gs, ann = review["gs"], review["ann"]
    save(ann, tmp_path / "objs" / "test_box.usda")
    gs.save(tmp_path / "g.npz")
    report = {"grasps": [{"success": i != 1, "contacts": {"points": [[0.0, 0.02, 0.0]], "normals": [[0.0, -1.0, 0.0]],
                                                              "links": ["ffdistal"]}} for i in range(len(gs))]}
    (tmp_path / "report.json").write_text(json.dumps(report))
    out = tmp_path / "review.rrd"
    r = CliRunner().invoke(cli, ["review", str(tmp_path / "g.npz"), "--objects", str(tmp_path / "objs"),
                                 "--report", str(tmp_path / "report.json"), "-o", str(out), "--quiet",
                                 "--analytic-contacts"])
    assert r.exit_code == 0, r.output
    data = _read(out)
    assert [row["Scalars:scalars"][0] for _, row in data["/metrics/sim/success"]] == [1.0, 0.0, 1.0]
    texts = [row["TextDocument:text"][0] for _, row in data["/summary"]]
    assert "simulation: held" in texts[1] and "FAIL" in texts[1]
    assert len(data["/contacts/points"]) == 3
    assert [i for i, _ in data["/analytic_contacts"]] == [0, 1, 2]
    r = CliRunner().invoke(cli, ["review", str(tmp_path / "g.npz"), "--objects", str(tmp_path / "objs")])
    assert r.exit_code == 2 and "--spawn" in r.output
    assert CliRunner().invoke(cli, ["review", "--help"]).exit_code == 0


def test_official_meshes_in_review(review, tmp_path, shadow_urdf_reference):
    import trimesh

    from touchgrasp.hand.urdf import read_urdf

    gs, ann, model = review["gs"], review["ann"], review["model"]
    posed = pose_hand(gs.subset([0]), model, meshes=shadow_urdf_reference)
    _, visuals = read_urdf(shadow_urdf_reference)
    vis = [v for v in visuals if v["link"] == "thdistal"]
    expected = sum(len(trimesh.load(v["filename"], force="mesh", process=False).faces) for v in vis)
    assert len(posed.link_meshes["thdistal"][1]) == expected
    out = write_review(tmp_path / "m.rrd", gs.subset([0]), ann, hand=posed)
    (_, row), = [r for r in _read(out)["/hand/links/thdistal"] if r[0] is None]
    assert len(row["Mesh3D:triangle_indices"]) == expected


def test_grasp_without_contacts_clears_the_previous(review, tmp_path):
    gs, ann, contacts = review["gs"], review["ann"], review["contacts"]
    empty = Contacts(np.zeros((0, 3)), np.zeros((0, 3)))
    out = write_review(tmp_path / "c.rrd", gs, ann, contacts=[contacts[0], empty, None], friction_cones=True)
    data = _read(out)
    assert [i for i, _ in data["/contacts/points"]] == [0]
    clears = data["/contacts"]
    assert [i for i, _ in clears] == [1, 2]
    assert all(row["Clear:is_recursive"] == [True] for _, row in clears)


def test_analytic_contacts_lie_on_the_surface(review, tmp_path):
    import trimesh

    from touchgrasp.viewers.review import analytic_contacts

    gs, ann, model = review["gs"], review["ann"], review["model"]
    # Move every hand so that its palm keypoint sits 2 mm off the box's +y face (y = 0.02).
    st = model.forward(torch.as_tensor(gs.q[:1], dtype=torch.float64), torch.as_tensor(gs.R[:1], dtype=torch.float64),
                       torch.as_tensor(gs.T[:1], dtype=torch.float64))
    palm_kp = st.keypoints[0, PARTS.index("palm")].numpy()
    T = gs.T.astype(np.float64).copy()
    T[:, 1] += (0.02 + 0.002) - palm_kp[1]
    moved = GraspSet(gs.object, gs.task, gs.code, gs.joint_names, gs.q, gs.R, T)
    found = analytic_contacts(moved, ann, model)
    assert len(found) == 3 and len(found[0].points) > 0
    mesh = trimesh.Trimesh(ann.vertices, ann.faces, process=False)
    _, dist, _ = trimesh.proximity.closest_point(mesh, found[0].points)
    assert dist.max() < 1e-4
    out = write_review(tmp_path / "a.rrd", moved, ann, hand=pose_hand(moved, model), analytic=found)
    (i, row), *_ = _read(out)["/analytic_contacts"]
    assert i == 0
    np.testing.assert_allclose(np.array(row["Points3D:positions"]), found[0].points, atol=1e-6)
    assert row["Points3D:class_ids"] == [int(p) for p in found[0].parts]
    assert PARTS.index("palm") in row["Points3D:class_ids"]
