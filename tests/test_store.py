"""The USD annotation store: files read back with plain pxr, round trips, every bad input."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from pxr import Sdf, Usd, UsdGeom, UsdSemantics, Vt

from touchgrasp.codes import SemanticCode
from touchgrasp.dataset import Area, ObjectAnnotation, load, save
from touchgrasp.dataset import store
from touchgrasp.errors import AnnotationError, TouchgraspError

TRIGGER = "000,100,000,000,000,0|1000"
HANDLE = "111,011,011,011,011,1|0001"


def make_annotation() -> ObjectAnnotation:
    m = trimesh.creation.box((0.1, 0.2, 0.3))
    F = len(m.faces)
    ann = ObjectAnnotation(
        "test box", "box", m.vertices, m.faces, source="made in test", license="CC0",
        metadata={"seed": "7", "mesh sha256": "abc"},
    )
    ann.add_task("use", [
        Area("trigger", TRIGGER, [0, 1]),
        Area("handle", HANDLE, [2, 3, 4, 5]),
        Area("rest", 0, range(6, F)),
    ])
    ann.add_task("hand_over", [Area("whole object", 0, range(F))])
    return ann


def open_plain(path):
    stage = Usd.Stage.Open(str(path))
    assert stage, path
    return stage


@pytest.mark.parametrize("ext", ["usda", "usdc"])
def test_file_layout_read_with_plain_pxr(tmp_path, ext):
    ann = make_annotation()
    path = save(ann, tmp_path / f"obj.{ext}")
    stage = open_plain(path)
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdGeom.GetStageUpAxis(stage) == "Z"
    root = stage.GetDefaultPrim()
    assert root.GetPath() == Sdf.Path("/Object") and root.IsA(UsdGeom.Xform)
    assert root.GetAttribute("touchgrasp:category").Get() == "box"
    assert root.GetAttribute("touchgrasp:name").Get() == "test box"
    assert root.GetAttribute("touchgrasp:license").Get() == "CC0"
    assert list(root.GetAttribute("semantics:labels:class").Get()) == ["box"]
    assert root.HasAPI(UsdSemantics.LabelsAPI, "class")

    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Object/Mesh"))
    assert mesh
    pts = np.array(mesh.GetPointsAttr().Get())
    np.testing.assert_allclose(pts, ann.vertices, atol=1e-7)
    np.testing.assert_array_equal(np.array(mesh.GetFaceVertexCountsAttr().Get()), 3)
    np.testing.assert_array_equal(
        np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), ann.faces
    )

    fam = "touchgrasp:area:use"
    assert UsdGeom.Subset.GetFamilyType(mesh, fam) == "partition"
    ok, why = UsdGeom.Subset.ValidateFamily(mesh, "face", fam)
    assert ok, why
    subs = UsdGeom.Subset.GetGeomSubsets(mesh, "face", fam)
    names = [s.GetPrim().GetAttribute("touchgrasp:areaName").Get() for s in subs]
    assert names == ["trigger", "handle", "rest"]
    trig = subs[0].GetPrim()
    assert trig.GetAttribute("touchgrasp:code").Get() == int(SemanticCode.parse(TRIGGER))
    assert trig.GetAttribute("touchgrasp:codeText").Get() == TRIGGER
    assert list(trig.GetAttribute("semantics:labels:part").Get()) == ["trigger"]
    assert len(trig.GetAttribute("primvars:displayColor").Get()) == 1
    assert list(subs[0].GetIndicesAttr().Get()) == [0, 1]
    # An area name with a space still gives a valid prim name; the attribute keeps the name.
    hold = UsdGeom.Subset.GetGeomSubsets(mesh, "face", "touchgrasp:area:hand_over")
    assert len(hold) == 1 and Sdf.Path.IsValidIdentifier(hold[0].GetPath().name)
    assert hold[0].GetPrim().GetAttribute("touchgrasp:areaName").Get() == "whole object"


@pytest.mark.parametrize("ext", ["usda", "usdc"])
def test_round_trip(tmp_path, ext):
    ann = make_annotation()
    back = load(save(ann, tmp_path / f"obj.{ext}"))
    assert (back.name, back.category, back.source, back.license) == (
        ann.name, ann.category, ann.source, ann.license)
    assert back.metadata == ann.metadata
    np.testing.assert_array_equal(back.vertices, ann.vertices.astype(np.float32))
    np.testing.assert_array_equal(back.faces, ann.faces)
    assert list(back.tasks) == ["use", "hand_over"]
    for t in ann.tasks:
        a, b = ann.tasks[t], back.tasks[t]
        assert [x.name for x in a.areas] == [x.name for x in b.areas]
        assert [x.code for x in a.areas] == [x.code for x in b.areas]
        for x, y in zip(a.areas, b.areas):
            np.testing.assert_array_equal(x.faces, y.faces)


def test_deterministic_bytes_across_processes(tmp_path):
    # One child process writes both formats (a fresh USD runtime: no shared caches or tokens).
    ann = make_annotation()
    mine = [save(ann, tmp_path / f"a.{ext}") for ext in ("usda", "usdc")]
    code = (
        "import sys; sys.path.insert(0, %r); from test_store import make_annotation;"
        "from touchgrasp.dataset import save; a = make_annotation();"
        "save(a, %r); save(a, %r)"
        % (str(Path(__file__).parent), str(tmp_path / "b.usda"), str(tmp_path / "b.usdc"))
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    assert mine[0].read_bytes() == (tmp_path / "b.usda").read_bytes()
    assert mine[1].read_bytes() == (tmp_path / "b.usdc").read_bytes()


def test_refuses_overwrite(tmp_path):
    p = save(make_annotation(), tmp_path / "a.usda")
    with pytest.raises(TouchgraspError, match="exists"):
        save(make_annotation(), p)
    save(make_annotation(), p, overwrite=True)


def test_task_name_must_be_identifier(tmp_path):
    ann = make_annotation()
    ann.tasks["hand over"] = ann.tasks.pop("hand_over")
    with pytest.raises(AnnotationError, match="task name 'hand over' is not an identifier"):
        save(ann, tmp_path / "a.usda")


def test_invalid_annotation_not_written(tmp_path):
    ann = make_annotation()
    ann.category = "spaceship"
    with pytest.raises(AnnotationError, match="unknown category 'spaceship'"):
        save(ann, tmp_path / "a.usda")
    assert not (tmp_path / "a.usda").exists()


def test_interrupted_write_keeps_previous_file(tmp_path, monkeypatch):
    p = save(make_annotation(), tmp_path / "a.usdc")
    before = p.read_bytes()

    class HalfWriter:
        def Export(self, target):
            with open(target, "wb") as f:
                f.write(before[: len(before) // 2])
            raise KeyboardInterrupt  # the writer dies midway

    monkeypatch.setattr(store, "_build_layer", lambda ann, suffix: HalfWriter())
    with pytest.raises(KeyboardInterrupt):
        save(make_annotation(), p, overwrite=True)
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.usdc"]  # no temp file left


# --------------------------------------------------------------------------- bad inputs
def edit(path, fn):
    """Break a valid file with plain pxr (not through the store)."""
    layer = Sdf.Layer.FindOrOpen(str(path))
    stage = Usd.Stage.Open(layer)
    fn(stage)
    layer.Save()
    del stage
    return path


def sub(stage, name):
    return stage.GetPrimAtPath(f"/Object/Mesh/{name}")


def set_points(stage, pts):
    UsdGeom.Mesh(stage.GetPrimAtPath("/Object/Mesh")).GetPointsAttr().Set(
        Vt.Vec3fArray.FromNumpy(np.asarray(pts, np.float32)))


def bad_face_index(stage):
    attr = UsdGeom.Mesh(stage.GetPrimAtPath("/Object/Mesh")).GetFaceVertexIndicesAttr()
    idx = np.array(attr.Get())
    idx[4] = 99
    attr.Set(Vt.IntArray.FromNumpy(idx))


def nan_vertex(stage):
    pts = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Object/Mesh")).GetPointsAttr().Get())
    pts[3, 1] = np.nan
    set_points(stage, pts)


def inf_vertex(stage):
    pts = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Object/Mesh")).GetPointsAttr().Get())
    pts[0, 0] = np.inf
    set_points(stage, pts)


def empty_mesh(stage):
    m = UsdGeom.Mesh(stage.GetPrimAtPath("/Object/Mesh"))
    m.GetPointsAttr().Set(Vt.Vec3fArray())
    m.GetFaceVertexCountsAttr().Set(Vt.IntArray())
    m.GetFaceVertexIndicesAttr().Set(Vt.IntArray())


def overlap(stage):
    UsdGeom.Subset(sub(stage, "use__handle")).GetIndicesAttr().Set(Vt.IntArray([1, 2, 3, 4, 5]))


def missing_face(stage):
    UsdGeom.Subset(sub(stage, "use__handle")).GetIndicesAttr().Set(Vt.IntArray([2, 3, 4]))


def empty_area(stage):
    UsdGeom.Subset(sub(stage, "use__trigger")).GetIndicesAttr().Set(Vt.IntArray())
    UsdGeom.Subset(sub(stage, "use__handle")).GetIndicesAttr().Set(Vt.IntArray([0, 1, 2, 3, 4, 5]))


BAD = [
    ("no_default_prim", lambda s: s.GetRootLayer().ClearDefaultPrim(), "no defaultPrim"),
    ("no_mesh", lambda s: s.RemovePrim("/Object/Mesh"), "no Mesh"),
    ("face_index", bad_face_index, "face index out of range"),
    ("nan_vertex", nan_vertex, "non-finite vertex coordinate (first at vertex 3)"),
    ("inf_vertex", inf_vertex, "non-finite vertex coordinate (first at vertex 0)"),
    ("empty_mesh", empty_mesh, "empty mesh"),
    ("overlap", overlap, "task 'use': areas overlap (not a partition): 1 faces"),
    ("missing_face", missing_face, "task 'use': 1 faces in no area"),
    ("empty_area", empty_area, "area 'trigger' is empty"),
    ("code_bits", lambda s: sub(s, "use__trigger").GetAttribute("touchgrasp:code").Set(1 << 20),
     "area 'trigger': code 1048576 is outside 20 bits"),
    ("negative_code", lambda s: sub(s, "use__trigger").GetAttribute("touchgrasp:code").Set(-3),
     "code -3 is outside 20 bits"),
    ("code_text", lambda s: sub(s, "use__handle").GetAttribute("touchgrasp:codeText").Set(TRIGGER),
     f"area 'handle': codeText '{TRIGGER}' disagrees with code"),
    ("no_code_text", lambda s: sub(s, "use__handle").RemoveProperty("touchgrasp:codeText"),
     "area 'handle': no touchgrasp:codeText attribute"),
    ("code_not_int", lambda s: (sub(s, "use__handle").RemoveProperty("touchgrasp:code"),
                               sub(s, "use__handle").CreateAttribute("touchgrasp:code", Sdf.ValueTypeNames.String).Set("7")),
     "area 'handle': touchgrasp:code must be an int, found str"),
    ("category", lambda s: s.GetPrimAtPath("/Object").GetAttribute("touchgrasp:category").Set("spaceship"),
     "unknown category 'spaceship'"),
    ("family_type", lambda s: UsdGeom.Subset.SetFamilyType(
        UsdGeom.Mesh(s.GetPrimAtPath("/Object/Mesh")), "touchgrasp:area:use", "nonOverlapping"),
     "familyType is 'nonOverlapping', expected 'partition'"),
]


@pytest.mark.parametrize("ext", ["usda", "usdc"])
@pytest.mark.parametrize("case,breaker,message", BAD, ids=[b[0] for b in BAD])
def test_bad_file_message(tmp_path, ext, case, breaker, message):
    path = edit(save(make_annotation(), tmp_path / f"{case}.{ext}"), breaker)
    with pytest.raises(AnnotationError) as ei:
        load(path)
    text = str(ei.value)
    assert str(path) in text
    assert message in text
    assert message in " ".join(store.check(path))


def test_not_usd_and_truncated(tmp_path):
    junk = tmp_path / "junk.usda"
    junk.write_text("this is not a USD layer\n")
    with pytest.raises(AnnotationError, match=r"junk\.usda: not a readable USD file"):
        load(junk)
    good = save(make_annotation(), tmp_path / "good.usdc")
    for frac in (0.0, 0.1, 0.5, 0.95):
        cut = tmp_path / f"cut{int(frac * 100)}.usdc"
        data = good.read_bytes()
        cut.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(AnnotationError, match=str(cut.name)) as ei:
            load(cut)
        assert "not a readable USD file" in str(ei.value)
    cut_text = tmp_path / "cut.usda"
    text = save(make_annotation(), tmp_path / "good.usda").read_text()
    cut_text.write_text(text[: len(text) // 2])
    with pytest.raises(AnnotationError, match="not a readable USD file"):
        load(cut_text)
    with pytest.raises(AnnotationError, match="no such file"):
        load(tmp_path / "absent.usda")
    (tmp_path / "mesh.obj").write_text("v 0 0 0\n")
    with pytest.raises(AnnotationError, match="not a USD file"):
        load(tmp_path / "mesh.obj")
    scene = Usd.Stage.CreateNew(str(tmp_path / "scene.usda"))  # what export-usd writes: /World
    scene.SetDefaultPrim(UsdGeom.Xform.Define(scene, "/World").GetPrim())
    UsdGeom.Mesh.Define(scene, "/World/Object/Mesh")
    scene.GetRootLayer().Save()
    with pytest.raises(AnnotationError, match=r"scene\.usda: a scene .*not an object annotation"):
        load(tmp_path / "scene.usda")


def test_rewrite_same_path_reads_new_content(tmp_path):
    p = save(make_annotation(), tmp_path / "a.usdc")
    assert load(p).category == "box"
    ann = make_annotation()
    ann.category = "mug"
    save(ann, p, overwrite=True)
    assert load(p).category == "mug"
