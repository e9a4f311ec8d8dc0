"""The shape a grasp set records of its object (touchgrasp.shapes) and the stages that refuse
another object of the same name: against a box's analytic area, extents and centroid, and
through `touchgrasp evaluate`, `touchgrasp rehearse`'s folder check and export's annotation."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from touchgrasp.grasps import GraspSet
from touchgrasp.shapes import PROVENANCE_KEY, ShapeMismatchError, check_shape, shape_mismatch, shape_signature


def _box(extents=(0.04, 0.06, 0.1), at=(0.01, -0.02, 0.05)):
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(at)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _fields(sig: str) -> dict:
    return {k: np.array([float(x) for x in v.split(",")]) for k, v in (p.split("=") for p in sig.split())}


def test_the_signature_of_a_box_is_its_area_extents_and_centre():
    a, b, c = 0.04, 0.06, 0.1
    f = _fields(shape_signature(*_box((a, b, c), (0.01, -0.02, 0.05))))
    assert f["area_m2"][0] == pytest.approx(2 * (a * b + b * c + c * a), rel=1e-6)
    assert np.allclose(f["extents_m"], [a, b, c], atol=1e-9)
    assert np.allclose(f["centroid_m"], [0.01, -0.02, 0.05], atol=1e-9)


def test_the_same_surface_matches_however_it_is_stored():
    v, f = _box()
    sig = shape_signature(v, f)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(v))  # vertices reordered, faces renumbered and reordered, float16
    inv = np.argsort(perm)
    v2, f2 = v[perm].astype(np.float16).astype(np.float64), inv[f][rng.permutation(len(f))]
    assert shape_mismatch(sig, v2, f2) is None
    split = trimesh.Trimesh(v, f).subdivide()  # the same surface, meshed finer
    assert shape_mismatch(sig, split.vertices, split.faces) is None


def test_another_shape_is_named_and_refused():
    v, f = _box()
    sig = shape_signature(v, f)
    moved = shape_mismatch(sig, v + [0.002, 0, 0], f)  # 2 mm along x: only the centroid differs
    assert moved.startswith("centroid") and "(12.0, -20.0, 50.0) mm against (10.0" in moved
    bigger = shape_mismatch(sig, 1.05 * v - 0.05 * np.array([0.01, -0.02, 0.05]), f)  # 5 % larger, same centre
    assert "surface area" in bigger and "extents" in bigger and "centroid" not in bigger
    gs = GraspSet(object="box", task="hold", code=0b1, joint_names=["a"], q=np.zeros((1, 1)),
                  R=np.eye(3)[None], T=np.zeros((1, 3)), provenance={PROVENANCE_KEY: sig})
    with pytest.raises(ShapeMismatchError, match=r"objects/box.usda: not the object the grasps of 'box' / 'hold'"):
        check_shape(gs, 1.05 * v, f, where="objects/box.usda")
    check_shape(gs, v, f, where="x")  # the same shape passes
    gs.provenance = {}
    check_shape(gs, 1.05 * v, f, where="x")  # a set without the record is not checked
    with pytest.raises(Exception, match="not a shape signature"):
        shape_mismatch("area_m2=1 extents_m=1,2", v, f)


@pytest.fixture()
def two_bottles(tmp_path):
    """(the bottle's annotation, a set planned on it, a folder holding a larger bottle of its name)."""
    from test_sim import JOINTS, bottle_annotation, hand_made_grasp

    from touchgrasp.dataset import store
    from touchgrasp.dataset.annotation import ObjectAnnotation

    ann = bottle_annotation()
    _, q, R, T = hand_made_grasp()
    gs = GraspSet(object=ann.name, task="hold", code=ann.task("hold").area("body").code, joint_names=JOINTS,
                  q=q[None], R=R[None], T=T[None], provenance={PROVENANCE_KEY: shape_signature(ann.vertices, ann.faces)})
    other = tmp_path / "other"
    other.mkdir()
    store.save(ObjectAnnotation(ann.name, ann.category, ann.vertices * 1.1, ann.faces, ann.tasks, ann.source,
                                ann.license), other / f"{ann.name}.usda")
    sets = tmp_path / "sets"
    sets.mkdir()
    gs.save(sets / f"{ann.name}__hold.npz")
    return ann, sets, other


def test_evaluate_refuses_another_object_of_the_name_before_any_work(two_bottles, tmp_path):
    pytest.importorskip("sapien")
    from click.testing import CliRunner

    from touchgrasp.cli import cli

    ann, sets, other = two_bottles
    one = sets / f"{ann.name}__hold.npz"
    for src, out in ((one, tmp_path / "r.json"), (sets, tmp_path / "sim")):
        res = CliRunner().invoke(cli, ["evaluate", str(src), "--objects", str(other), "-o", str(out), "--quiet"])
        assert res.exit_code == 2 and "is the shape its grasps were planned on" in res.output and "surface area" in res.output
        assert f"{ann.name}__hold.npz: object" in res.output  # the set, then the files of its name and why
        assert not out.exists()


def test_the_lookup_passes_over_a_file_of_another_shape(two_bottles, tmp_path, monkeypatch):
    """A set whose annotation entry, relative to the working folder, names another shape there:
    the lookup gives way to --objects, where the shape it was planned on is; where no file of the
    name is that shape, each is named with why; an unreadable candidate or a faceless mesh is not
    the shape either, and a malformed record is refused."""
    from touchgrasp.dataset import store
    from touchgrasp.sim.object import find_object

    ann, sets, other = two_bottles
    gs = GraspSet.load(sets / f"{ann.name}__hold.npz")
    right = tmp_path / "right"
    right.mkdir()
    store.save(ann, right / f"{ann.name}.usdc")
    monkeypatch.chdir(other)  # the annotation entry names other/<name>.usda from here
    gs.annotation = f"{ann.name}.usda"
    shape = gs.provenance[PROVENANCE_KEY]
    assert find_object(gs.object, gs.annotation, right).resolve() == other / f"{ann.name}.usda"  # by name only: the first
    assert find_object(gs.object, gs.annotation, right, shape=shape) == right / f"{ann.name}.usdc"
    with pytest.raises(ShapeMismatchError, match=r"no file of that name is the shape .*other/bottle_000.usda \(surface"):
        find_object(gs.object, gs.annotation, other, shape=shape)
    (right / f"{ann.name}.usdc").unlink()
    (right / f"{ann.name}.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")  # no faces
    (right / f"{ann.name}.stl").write_text("not a mesh")
    with pytest.raises(ShapeMismatchError) as e:
        find_object(gs.object, "", right, shape=shape)
    assert "bottle_000.obj (" in str(e.value) and "bottle_000.stl (" in str(e.value)
    with pytest.raises(ShapeMismatchError, match="not a shape signature"):
        find_object(gs.object, gs.annotation, right, shape="area_m2=1")


def test_rehearse_and_export_refuse_another_object_of_the_name(two_bottles, tmp_path):
    from touchgrasp.usd.inputs import load_annotation

    ann, sets, other = two_bottles
    gs = GraspSet.load(sets / f"{ann.name}__hold.npz")
    with pytest.raises(ShapeMismatchError, match="extents"):
        load_annotation(gs, objects_dir=other)
    pytest.importorskip("sapien")
    pytest.importorskip("coacd")
    pytest.importorskip("open3d")
    from touchgrasp.sim.rehearsal import rehearse_folder

    with pytest.raises(ShapeMismatchError, match=r"__hold\.npz: object 'bottle_000': no file of that name is the shape"):
        rehearse_folder(sets, tmp_path / "out", objects_dir=other)
    assert not (tmp_path / "out").exists()
