"""USD scene export: read back with plain pxr, transforms checked against forward kinematics
written here from the hand description (and against HandModel.forward), physics parsed by
UsdPhysics' own parser, and the validators usdchecker runs."""
from __future__ import annotations

import math
import shutil
import subprocess
import warnings

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics  # noqa: E402

from touchgrasp.codes import SemanticCode  # noqa: E402
from touchgrasp.dataset.annotation import Area, ObjectAnnotation  # noqa: E402
from touchgrasp.errors import TouchgraspError  # noqa: E402
from touchgrasp.grasps import GraspSet  # noqa: E402
from touchgrasp.hand.description import BASE_LINK, JOINT_NAMES, SHADOW_HAND  # noqa: E402
from touchgrasp.usd.hand_tree import hand_tree  # noqa: E402
from touchgrasp.usd.scene import GraspContacts, build_stage, export_scene  # noqa: E402

CODE = SemanticCode.from_parts(["thumb_distal", "index_distal"], ["press"])
FPS = 24.0


# ---------------------------------------------------------------- independent references
def _rot(axis, th):
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _origin(xyz, rpy):
    # URDF rpy as three elementary rotations applied in turn (x, then y, then z about fixed axes).
    M = np.eye(4)
    M[:3, :3] = _rot([0, 0, 1], rpy[2]) @ _rot([0, 1, 0], rpy[1]) @ _rot([1, 0, 0], rpy[0])
    M[:3, 3] = xyz
    return M


def _chain_poses(value):
    poses = {"forearm": np.eye(4)}
    pending = list(SHADOW_HAND.joints)
    while pending:
        for j in list(pending):
            if j.parent in poses:
                M = poses[j.parent] @ _origin(j.xyz, j.rpy)
                if j.axis is not None:
                    Rj = np.eye(4)
                    Rj[:3, :3] = _rot(j.axis, value.get(j.name, 0.0))
                    M = M @ Rj
                poses[j.child] = M
                pending.remove(j)
    return poses


def reference_fk(q, R, T, joint_names):
    """Brute-force FK over the description: link name -> [N,4,4]. (R, T) place the palm as it
    is with the wrist joints at zero (HandModel's convention), so the forearm does not move
    with the wrist."""
    out: dict[str, list] = {}
    palm_at_zero = _chain_poses({})[BASE_LINK]
    for n in range(q.shape[0]):
        poses = _chain_poses(dict(zip(joint_names, q[n])))
        base = np.eye(4)
        base[:3, :3] = R[n]
        base[:3, 3] = T[n]
        shift = base @ np.linalg.inv(palm_at_zero)
        for k, v in poses.items():
            out.setdefault(k, []).append(shift @ v)
    return {k: np.stack(v) for k, v in out.items()}


def _random_rotations(n, rng):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)  # fmt: skip


def _box_annotation():
    import trimesh

    m = trimesh.creation.box((0.08, 0.05, 0.16))
    ann = ObjectAnnotation("test_box", "box", m.vertices, m.faces, source="test", license="CC0")
    ann.add_task("press", [Area("button", CODE, np.arange(0, 4)), Area("body", 0, np.arange(4, 12))])
    return ann


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(7)
    tree = hand_tree()
    lo, hi = tree.limits(JOINT_NAMES)
    n = 3
    q = rng.uniform(lo, hi, (n, 24))
    q_pre = np.clip(q * 0.2, lo, hi)
    R = _random_rotations(n, rng)
    T = rng.normal(size=(n, 3)) * 0.05 + np.array([0, 0, 0.15])
    gs = GraspSet("test_box", "press", CODE, list(JOINT_NAMES), q, R, T, method="test", seed=3,
                  q_pregrasp=q_pre, metrics={"epsilon": np.array([0.1, -1.0, 0.02]),
                                             "penetration_mm": np.array([0.5, 2.0, 0.0])})
    contacts = [GraspContacts(rng.normal(size=(k, 3)) * 0.01, np.tile([0, 0, -1.0], (k, 1)),
                              ["ffdistal"] * k) for k in (4, 0, 2)]

    def poses(qq, RR, TT):
        d = reference_fk(np.asarray(qq, float), np.asarray(RR, float), np.asarray(TT, float), JOINT_NAMES)
        return np.stack([d[link.name] for link in tree.links], axis=1)

    ann = _box_annotation()
    stage = build_stage(gs, ann, tree, poses, contacts=contacts, physics=True, fps=FPS)
    return gs, ann, tree, contacts, stage


def _reopen(stage, tmp_path, name="scene.usda"):
    path = tmp_path / name
    assert stage.GetRootLayer().Export(str(path))
    return Usd.Stage.Open(str(path)), path


def _link_world(stage, frame):
    cache = UsdGeom.XformCache(Usd.TimeCode(frame))
    out = {}
    for prim in stage.Traverse():
        a = prim.GetAttribute("touchgrasp:link")
        if a and a.Get():
            out[a.Get()] = np.array(cache.GetLocalToWorldTransform(prim)).T  # Gf is row-vector
    return out


def test_stage_metadata_and_object(case, tmp_path):
    gs, ann, _, _, stage = case
    st, _ = _reopen(stage, tmp_path)
    assert UsdGeom.GetStageMetersPerUnit(st) == 1.0
    assert UsdGeom.GetStageUpAxis(st) == UsdGeom.Tokens.z
    assert st.GetTimeCodesPerSecond() == FPS
    assert st.GetDefaultPrim().GetPath() == Sdf.Path("/World")
    mesh = UsdGeom.Mesh(st.GetPrimAtPath("/World/Object/Mesh"))
    pts = np.array(mesh.GetPointsAttr().Get())
    np.testing.assert_allclose(pts, ann.vertices, atol=1e-6)
    subsets = UsdGeom.Subset.GetGeomSubsets(mesh, UsdGeom.Tokens.face, "touchgrasp:area:press")
    got = {s.GetPrim().GetAttribute("touchgrasp:areaName").Get(): s for s in subsets}
    assert set(got) == {"button", "body"}
    assert got["button"].GetPrim().GetAttribute("touchgrasp:code").Get() == int(CODE)
    assert list(got["button"].GetIndicesAttr().Get()) == [0, 1, 2, 3]
    labels = got["button"].GetPrim().GetAttribute("semantics:labels:part").Get()
    assert list(labels) == ["button"]
    assert st.GetPrimAtPath("/World/Object").GetAttribute("semantics:labels:class").Get() == ["box"]
    ok, why = UsdGeom.Subset.ValidateFamily(mesh, UsdGeom.Tokens.face, "touchgrasp:area:press")
    assert ok, why


def test_every_variant_matches_forward_kinematics(case, tmp_path):
    gs, _, tree, _, stage = case
    st, _ = _reopen(stage, tmp_path)
    vset = st.GetDefaultPrim().GetVariantSets().GetVariantSet("grasp")
    assert vset.GetVariantNames() == ["g000", "g001", "g002"]
    assert vset.GetVariantSelection() == "g000"
    grasp_frame = 2.0 * FPS  # approach 1 s + close 1 s
    for i in range(len(gs)):
        vset.SetVariantSelection(f"g{i:03d}")
        ref = reference_fk(gs.q[i:i + 1].astype(float), gs.R[i:i + 1].astype(float),
                           gs.T[i:i + 1].astype(float), JOINT_NAMES)
        got = _link_world(st, grasp_frame)
        assert set(got) == {l.name for l in tree.links}
        for name, M in got.items():
            np.testing.assert_allclose(M, ref[name][0], atol=2e-6, err_msg=f"grasp {i} link {name}")
        # Halfway through closing, the joints are halfway between pregrasp and grasp.
        q_mid = 0.5 * (gs.q[i] + gs.q_pregrasp[i])
        ref_mid = reference_fk(q_mid[None].astype(float), gs.R[i:i + 1].astype(float),
                               gs.T[i:i + 1].astype(float), JOINT_NAMES)
        mid = _link_world(st, 1.5 * FPS)
        for name in ("ffdistal", "thdistal", "lfdistal"):
            np.testing.assert_allclose(mid[name], ref_mid[name][0], atol=1e-5)
        # At the start the whole hand is backed off 10 cm along the centre -> palm line.
        start = _link_world(st, 0.0)["forearm"][:3, 3]
        at = ref["forearm"][0][:3, 3]
        away = gs.T[i] - case[1].vertices.mean(axis=0)
        np.testing.assert_allclose(start - at, 0.10 * away / np.linalg.norm(away), atol=1e-5)


def test_per_grasp_attributes_and_contacts(case, tmp_path):
    gs, _, _, contacts, stage = case
    st, _ = _reopen(stage, tmp_path)
    vset = st.GetDefaultPrim().GetVariantSets().GetVariantSet("grasp")
    for i in range(len(gs)):
        vset.SetVariantSelection(f"g{i:03d}")
        hand = st.GetPrimAtPath("/World/Hand")
        assert hand.GetAttribute("touchgrasp:graspIndex").Get() == i
        assert hand.GetAttribute("touchgrasp:codeText").Get() == str(CODE)
        assert hand.GetAttribute("touchgrasp:metric:epsilon").Get() == pytest.approx(gs.metrics["epsilon"][i])
        pts = UsdGeom.Points(st.GetPrimAtPath("/World/Contacts"))
        P = np.array(pts.GetPointsAttr().Get()).reshape(-1, 3)
        N = np.array(pts.GetNormalsAttr().Get()).reshape(-1, 3)
        np.testing.assert_allclose(P, contacts[i].points, atol=1e-6)
        np.testing.assert_allclose(N, contacts[i].normals, atol=1e-6)
        assert list(pts.GetPrim().GetAttribute("touchgrasp:links").Get()) == contacts[i].links


def test_physics_schemas_parse(case, tmp_path):
    gs, _, tree, _, stage = case
    st, _ = _reopen(stage, tmp_path)
    parse = getattr(UsdPhysics, "UsdPhysicsLoadStageFromPrimRange", None)
    with warnings.catch_warnings():
        # Older pxr only has the deprecated name, with the same arguments.
        warnings.simplefilter("ignore", DeprecationWarning)
        res = (parse or UsdPhysics.LoadUsdPhysicsFromRange)(st, ["/World"])
    kinds = {str(k).split(".")[-1]: v for k, v in res.items()}
    assert [str(p) for p in kinds["Articulation"][0]] == ["/World/Hand"]
    bodies = {str(p) for p in kinds["RigidBody"][0]}
    assert "/World/Object" in bodies and len(bodies) == len(tree.links) + 1
    revolute = dict(zip([str(p) for p in kinds["RevoluteJoint"][0]], kinds["RevoluteJoint"][1]))
    assert len(revolute) == 24
    # Limits in degrees, as the description states them in radians.
    j = revolute["/World/Hand/Joints/FFJ3"]
    desc = SHADOW_HAND.joint("FFJ3")
    assert j.limit.lower == pytest.approx(math.degrees(desc.lower), abs=1e-3)
    assert j.limit.upper == pytest.approx(math.degrees(desc.upper), abs=1e-3)
    assert j.drive.stiffness > 0
    assert "/World/Object" in bodies
    mass = UsdPhysics.MassAPI(st.GetPrimAtPath("/World/Object")).GetMassAttr().Get()
    assert mass == pytest.approx(500.0 * 0.08 * 0.05 * 0.16, rel=1e-6)
    assert st.GetPrimAtPath("/World/Object/Mesh").HasAPI(UsdPhysics.CollisionAPI)
    # The joint frames agree: at each grasp, body0·frame0 and body1·frame1 differ by a turn
    # about X of exactly the grasp's joint angle (in the drive target too).
    vset = st.GetDefaultPrim().GetVariantSets().GetVariantSet("grasp")
    for i in range(len(gs)):
        vset.SetVariantSelection(f"g{i:03d}")
        world = _link_world(st, 2.0 * FPS)
        for name in ("FFJ3", "THJ5", "LFJ5", "WRJ2"):
            prim = UsdPhysics.RevoluteJoint(st.GetPrimAtPath(f"/World/Hand/Joints/{name}"))
            b0 = str(prim.GetBody0Rel().GetTargets()[0]).rsplit("/", 1)[-1]
            b1 = str(prim.GetBody1Rel().GetTargets()[0]).rsplit("/", 1)[-1]
            F0 = _frame(prim.GetLocalPos0Attr().Get(), prim.GetLocalRot0Attr().Get())
            F1 = _frame(prim.GetLocalPos1Attr().Get(), prim.GetLocalRot1Attr().Get())
            rel = np.linalg.inv(world[b0] @ F0) @ (world[b1] @ F1)
            angle = gs.q[i, JOINT_NAMES.index(name)]
            expected = np.eye(4)
            expected[:3, :3] = _rot([1, 0, 0], angle)
            np.testing.assert_allclose(rel, expected, atol=1e-5, err_msg=name)
            drive = UsdPhysics.DriveAPI(prim.GetPrim(), "angular")
            assert drive.GetTargetPositionAttr().Get() == pytest.approx(math.degrees(angle), abs=1e-3)


def _frame(pos, rot):
    M = np.eye(4)
    M[:3, :3] = np.array(Gf.Matrix3d(Gf.Rotation(Gf.Quatd(rot)))).T
    M[:3, 3] = np.array(pos)
    return M


def test_usd_validators_pass(case, tmp_path):
    """usdchecker when installed, else the same validators through pxr.UsdValidation."""
    _, _, _, _, stage = case
    _, path = _reopen(stage, tmp_path)
    exe = shutil.which("usdchecker")
    if exe:
        r = subprocess.run([exe, str(path)], capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
        return
    UsdValidation = pytest.importorskip("pxr.UsdValidation")
    reg = UsdValidation.ValidationRegistry()
    ctx = UsdValidation.ValidationContext(reg.GetOrLoadAllValidators())
    errors = [e for e in ctx.Validate(Usd.Stage.Open(str(path)))
              if e.GetType() == UsdValidation.ValidationErrorType.Error]
    assert not errors, [f"{e.GetName()}: {e.GetMessage()}" for e in errors[:5]]


def test_export_refuses_overwrite_and_bad_input(case, tmp_path):
    gs, ann, tree, _, _ = case
    out = tmp_path / "s.usda"
    out.write_text("keep me")
    with pytest.raises(TouchgraspError, match="exists"):
        export_scene(out, gs, ann)
    assert out.read_text() == "keep me"
    with pytest.raises(TouchgraspError, match="usda"):
        export_scene(tmp_path / "s.txt", gs, ann)
    bad = GraspSet("test_box", "press", CODE, ["NOPE"], np.zeros((1, 1)), np.eye(3)[None], np.zeros((1, 3)))
    with pytest.raises(TouchgraspError, match="NOPE"):
        build_stage(bad, ann, tree, lambda q, R, T: None)


def _hand_model():
    try:
        from touchgrasp.hand import HandModel
    except ImportError as e:  # pragma: no cover - the hand package is always shipped
        pytest.fail(f"touchgrasp.hand.HandModel is not importable: {e}")
    import torch

    return HandModel.shadow(dtype=torch.float64, wrist=True)


def test_export_scene_matches_hand_model(case, tmp_path):
    import torch

    gs, ann, _, contacts, _ = case
    model = _hand_model()
    out = export_scene(tmp_path / "scene.usdc", gs, ann, hand=model, contacts=contacts)
    st = Usd.Stage.Open(str(out))
    vset = st.GetDefaultPrim().GetVariantSets().GetVariantSet("grasp")
    q = torch.as_tensor(gs.q, dtype=torch.float64)
    expected = model.forward(q, torch.as_tensor(gs.R, dtype=torch.float64),
                             torch.as_tensor(gs.T, dtype=torch.float64)).link_poses.numpy()
    for i in range(len(gs)):
        vset.SetVariantSelection(f"g{i:03d}")
        got = _link_world(st, 2.0 * FPS)
        assert set(got) == set(model.link_names)
        for name, M in got.items():
            np.testing.assert_allclose(M, expected[i, model.link_index(name)], atol=2e-6, err_msg=name)
    # The code's hand parts are labelled on their links.
    from touchgrasp.codes import PARTS

    parts = {}
    for prim in st.Traverse():
        labels = prim.GetAttribute("semantics:labels:part")
        if prim.GetAttribute("touchgrasp:link") and labels and labels.Get():
            parts[prim.GetName()] = list(labels.Get())[0]
    assert set(parts.values()) == set(PARTS)
    assert parts["ffdistal"] == "index_distal" and parts["thproximal"] == "thumb_proximal"
    # Geometry: one prim per collision primitive of the model, on the right link.
    prims = model.collision_geometry()
    geoms = [p for p in st.Traverse() if p.GetName().startswith("geom_")]
    assert len(geoms) == len(prims)
    assert sorted(g.GetParent().GetName() for g in geoms) == sorted(p.link for p in prims)


def test_official_meshes_replace_primitives(case, tmp_path, shadow_urdf_reference):
    gs, ann, _, _, _ = case
    out = export_scene(tmp_path / "scene.usda", gs.subset([0]), ann, hand=_hand_model(),
                       hand_meshes=shadow_urdf_reference)
    st = Usd.Stage.Open(str(out))
    meshes = [p for p in st.Traverse() if p.GetName().startswith("geom_") and p.IsA(UsdGeom.Mesh)]
    parents = {m.GetParent().GetName() for m in meshes}
    assert {"palm", "ffdistal", "thdistal"} <= parents
    # The first mesh of the distal phalanx is the URDF's file, read back with trimesh.
    import trimesh
    import xml.etree.ElementTree as ET

    root = ET.parse(shadow_urdf_reference).getroot()
    link = next(l for l in root.findall("link") if l.get("name") == "ffdistal")
    mesh_el = link.find("visual/geometry/mesh")
    fname = mesh_el.get("filename").replace("package://", "")
    scale = np.array([float(v) for v in mesh_el.get("scale", "1 1 1").split()])
    ref = trimesh.load(shadow_urdf_reference.parent / fname, force="mesh", process=False)
    prim = st.GetPrimAtPath(next(str(m.GetPath()) for m in meshes if m.GetParent().GetName() == "ffdistal"))
    pts = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get())
    np.testing.assert_allclose(pts, np.asarray(ref.vertices) * scale, atol=1e-6)


def test_cli_export_usd(case, tmp_path):
    import json

    from click.testing import CliRunner

    from touchgrasp.cli import cli
    from touchgrasp.dataset import save

    gs, ann, _, _, _ = case
    save(ann, tmp_path / "objects" / "test_box.usda")
    gs.save(tmp_path / "g.npz")
    report = {"grasps": [{"success": bool(i % 2 == 0), "penetration_mm": 0.1 * i,
                          "contacts": [{"point": [0.0, 0.0, 0.08], "normal": [0.0, 0.0, -1.0], "link": "thdistal"}] * i}
                         for i in range(len(gs))]}
    (tmp_path / "report.json").write_text(json.dumps(report))
    out = tmp_path / "scene.usda"
    args = ["export-usd", str(tmp_path / "g.npz"), "--objects", str(tmp_path / "objects"), "-o", str(out),
            "--report", str(tmp_path / "report.json"), "--physics", "--quiet"]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    st = Usd.Stage.Open(str(out))
    assert st.GetPrimAtPath("/World/Hand").HasAPI(UsdPhysics.ArticulationRootAPI)
    vset = st.GetDefaultPrim().GetVariantSets().GetVariantSet("grasp")
    vset.SetVariantSelection("g002")
    hand = st.GetPrimAtPath("/World/Hand")
    assert hand.GetAttribute("touchgrasp:metric:sim:success").Get() == 1.0
    # the report's figures sit beside the grasp file's own metric of the same name
    assert hand.GetAttribute("touchgrasp:metric:penetration_mm").Get() == pytest.approx(gs.metrics["penetration_mm"][2])
    assert hand.GetAttribute("touchgrasp:metric:sim:penetration_mm").Get() == pytest.approx(0.2)
    pts = np.array(UsdGeom.Points(st.GetPrimAtPath("/World/Contacts")).GetPointsAttr().Get())
    assert pts.shape == (2, 3)
    # exists -> exit 2 with one line naming the file; --force replaces it
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 2 and "exists" in r.output and "Traceback" not in r.output
    assert CliRunner().invoke(cli, args + ["--force"]).exit_code == 0
    # a report for another grasp set is refused
    (tmp_path / "short.json").write_text(json.dumps({"grasps": report["grasps"][:1]}))
    short = [a if a != str(tmp_path / "report.json") else str(tmp_path / "short.json") for a in args]
    r = CliRunner().invoke(cli, short + ["--force"])
    assert r.exit_code == 2 and "1 grasps in the report" in r.output
    assert CliRunner().invoke(cli, ["export-usd", "--help"]).exit_code == 0
    # without a report: the quality check's contacts, marked as such
    out2 = tmp_path / "analytic.usdc"
    r = CliRunner().invoke(cli, ["export-usd", str(tmp_path / "g.npz"), "--objects", str(tmp_path / "objects"),
                                 "-o", str(out2), "--analytic-contacts", "-q"])
    assert r.exit_code == 0, r.output
    st = Usd.Stage.Open(str(out2))
    assert st.GetPrimAtPath("/World/Contacts").GetAttribute("touchgrasp:contactSource").Get() == "analytic"


def test_finger_only_set_with_squeeze(tmp_path):
    """22 finger joints (wrist held at 0) and a squeeze key at 2.5 s, with the default hand."""
    import torch

    from touchgrasp.hand import FINGER_JOINT_NAMES, HandModel

    rng = np.random.default_rng(11)
    model = HandModel.shadow(dtype=torch.float64)
    lo, hi = model.lower.numpy(), model.upper.numpy()
    n = 2
    q = rng.uniform(lo, hi, (n, 22))
    gs = GraspSet("test_box", "press", CODE, list(FINGER_JOINT_NAMES), q, _random_rotations(n, rng),
                  rng.normal(size=(n, 3)) * 0.05, q_squeeze=np.clip(q + 0.1, lo, hi))
    out = export_scene(tmp_path / "s.usda", gs, _box_annotation(), fps=10.0)
    st = Usd.Stage.Open(str(out))
    assert st.GetTimeCodesPerSecond() == 10.0 and st.GetEndTimeCode() == 25.0
    vset = st.GetDefaultPrim().GetVariantSets().GetVariantSet("grasp")
    ref = reference_fk(gs.q_squeeze.astype(float), gs.R.astype(float), gs.T.astype(float), FINGER_JOINT_NAMES)
    for i in range(n):
        vset.SetVariantSelection(f"g{i:03d}")
        got = _link_world(st, 25.0)
        for name in ("thdistal", "rfdistal", "palm", "wrist"):
            np.testing.assert_allclose(got[name], ref[name][i], atol=2e-6, err_msg=name)


def test_read_report_fields(case, tmp_path):
    import json

    from touchgrasp.usd.inputs import read_report

    gs = case[0]
    entries = [
        {"index": 0, "success": True, "epsilon_sim": 0.02, "wrong_contact_parts": ["palm", "index_distal"],
         "contacts": [{"point": [0, 0, 0.08], "normal": [0, 0, -1], "link": "ffdistal"}]},
        {"index": 1, "success": False, "error": "PhysX failed on this grasp"},
        {"index": 2, "success": False, "epsilon_sim": -1.0, "wrong_contact_parts": [],
         "contacts": {"points": [[0, 0.025, 0], [0, -0.025, 0]], "normals": [[0, -1, 0], [0, 1, 0]]}},
    ]
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"schema": "x", "grasps": entries}))
    contacts, metrics, notes = read_report(path, gs)
    assert contacts[1] is None and contacts[0].links == ["ffdistal"] and contacts[2].links is None
    np.testing.assert_allclose(contacts[2].normals, [[0, -1, 0], [0, 1, 0]])
    np.testing.assert_array_equal(metrics["sim/success"], [1.0, 0.0, 0.0])
    assert metrics["sim/epsilon_sim"][0] == 0.02 and np.isnan(metrics["sim/epsilon_sim"][1])
    np.testing.assert_array_equal(metrics["sim/num_wrong_contact_parts"][[0, 2]], [2.0, 0.0])
    assert "sim/index" not in metrics
    assert notes[0]["wrong_contact_parts"] == "palm, index_distal" and "PhysX" in notes[1]["error"]
    for bad, msg in (("not json", "not a JSON report"), (json.dumps({"grasps": 3}), "'grasps' list"),
                     (json.dumps({"grasps": [{"contacts": [{"point": [0, 0]}]}] * 3}), "malformed contacts")):
        path.write_text(bad)
        with pytest.raises(TouchgraspError, match=msg):
            read_report(path, gs)


def test_report_without_contact_positions(case, tmp_path):
    import json

    from touchgrasp.usd.inputs import read_report

    path = tmp_path / "r.json"
    path.write_text(json.dumps({"grasps": [{"index": i, "success": False, "num_contacts": 3} for i in range(3)]}))
    contacts, metrics, _ = read_report(path, case[0])
    assert contacts is None
    np.testing.assert_array_equal(metrics["sim/num_contacts"], [3.0, 3.0, 3.0])


def test_read_report_refuses_another_objects_report_and_fills_unsimulated_grasps(case, tmp_path):
    """A report of another object or task, or of another version of the file, is refused; one of
    the first grasps only (evaluate --first) leaves the others NaN, noted as not simulated."""
    import hashlib
    import json

    from touchgrasp.usd.inputs import read_report

    gs = case[0]
    path = tmp_path / "r.json"
    first = {"grasp_set": {"object": "test_box", "task": "press"}, "grasps": [{"index": 0, "success": True}]}
    path.write_text(json.dumps(first))
    contacts, metrics, notes = read_report(path, gs)
    assert metrics["sim/success"][0] == 1.0 and np.all(np.isnan(metrics["sim/success"][1:]))
    assert contacts is None and all("not simulated" in notes[i]["error"] for i in (1, 2)) and "error" not in notes[0]
    for key, value in (("object", "electric_drill_000"), ("task", "use")):
        path.write_text(json.dumps(dict(first, grasp_set=dict(first["grasp_set"], **{key: value}))))
        with pytest.raises(TouchgraspError, match=f"a report of {key} '{value}'"):
            read_report(path, gs)
    saved = gs.save(tmp_path / "g.npz")
    sha = hashlib.sha256(saved.read_bytes()).hexdigest()
    path.write_text(json.dumps(dict(first, grasps_sha256=sha)))
    read_report(path, gs, grasps_path=saved)  # of this very file
    path.write_text(json.dumps(dict(first, grasps_sha256="0" * 64)))
    with pytest.raises(TouchgraspError, match="another version"):
        read_report(path, gs, grasps_path=saved)
    for bad, msg in (([{"index": 3, "success": True}], "index 3"), ([{"index": 0}, {"index": 0}], "two records")):
        path.write_text(json.dumps({"grasps": bad}))
        with pytest.raises(TouchgraspError, match=msg):
            read_report(path, gs)
