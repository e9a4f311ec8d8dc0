"""Surface sampling, the torch Dataset and splits, against references written here."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from touchgrasp.codes import SemanticCode
from touchgrasp.dataset import (
    AnnotationDataset, Area, ObjectAnnotation, load_split, sample_area_points, sample_points,
    save, split,
)
from touchgrasp.errors import AnnotationError, TouchgraspError

PRESS = SemanticCode.parse("000,100,000,000,000,0|1000")
HOLD = SemanticCode.parse("111,011,011,000,000,1|0001")


def two_squares():
    """A unit square (2 faces) in z=0 and a 3x1 rectangle (split into 12 faces) in z=1."""
    v = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    f = [[0, 1, 2], [0, 2, 3]]
    xs = np.linspace(0, 3, 7)
    base = len(v)
    for x in xs:
        v += [[x, 0, 1], [x, 1, 1]]
    for i in range(6):
        a, b, c, d = base + 2 * i, base + 2 * i + 2, base + 2 * i + 3, base + 2 * i + 1
        f += [[a, b, c], [a, c, d]]
    ann = ObjectAnnotation("squares", "box", np.array(v, float), np.array(f))
    ann.add_task("use", [Area("small", PRESS, [0, 1]), Area("big", HOLD, range(2, 14))])
    ann.add_task("other", [Area("all", 0, range(14))])
    return ann


def sphere():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    ann = ObjectAnnotation("ball", "ball", m.vertices, m.faces)
    top = np.flatnonzero(m.triangles_center[:, 2] > 0.02)
    rest = np.setdiff1d(np.arange(len(m.faces)), top)
    ann.add_task("use", [Area("cap", PRESS, top), Area("rest", 0, rest)])
    return ann


def test_area_weighting_not_face_count():
    # The big rectangle has 3x the area and 6x the faces: 3/4 of the points, not 6/7.
    n = 40000
    s = sample_points(two_squares(), n=n, seed=1)
    frac = np.mean(s.area == 1)
    sigma = np.sqrt(0.75 * 0.25 / n)
    assert abs(frac - 0.75) < 5 * sigma
    assert np.all(s.points[s.area == 1][:, 2] == 1.0)
    assert np.all(s.points[s.area == 0][:, 2] == 0.0)


def test_uniform_inside_a_triangle():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    ann = ObjectAnnotation("t", "box", v, [[0, 1, 2]])
    ann.add_task("use", [Area("all", 0, [0])])
    p = sample_points(ann, n=50000, seed=3).points.astype(np.float64)
    assert np.all(p[:, 0] >= 0) and np.all(p[:, 1] >= 0) and np.all(p.sum(1) <= 1 + 1e-6)
    # Uniform on the triangle: E[x] = 1/3, P(x + y < 1/2) = 1/4.
    assert abs(p[:, 0].mean() - 1 / 3) < 0.005
    assert abs(np.mean(p.sum(1) < 0.5) - 0.25) < 0.01


def test_points_on_their_face_normals_and_codes():
    ann = sphere()
    s = sample_points(ann, n=3000, seed=0)
    assert s.points.shape == (3000, 3) and s.normals.shape == (3000, 3)
    assert s.points.dtype == np.float32
    tri = ann.vertices[ann.faces[s.face]]
    n_ref = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n_ref /= np.linalg.norm(n_ref, axis=1, keepdims=True)
    np.testing.assert_allclose(s.normals, n_ref, atol=1e-6)
    # Each point lies in its face's plane, and the normal points outward on a sphere.
    dist = np.einsum("ij,ij->i", s.points - tri[:, 0], n_ref)
    assert np.abs(dist).max() < 1e-7
    radial = s.points / np.linalg.norm(s.points, axis=1, keepdims=True)
    assert np.einsum("ij,ij->i", radial, s.normals).min() > 0.95
    cap = set(ann.task("use").area("cap").faces.tolist())
    expect_area = np.array([0 if f in cap else 1 for f in s.face])
    np.testing.assert_array_equal(s.area, expect_area)
    np.testing.assert_array_equal(s.code, np.where(expect_area == 0, int(PRESS), 0))
    assert s.of_area("cap").shape[0] == (s.area == 0).sum()


def test_deterministic_per_seed_and_task():
    ann = two_squares()
    a, b, c = (sample_points(ann, n=100, seed=s) for s in (5, 5, 6))
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.array_equal(a.points, c.points)
    o = sample_points(ann, task="other", n=100, seed=5)
    assert o.task == "other" and np.all(o.code == 0)
    with pytest.raises(AnnotationError, match="no task 'nope'"):
        sample_points(ann, task="nope")
    with pytest.raises(AnnotationError, match="at least 1"):
        sample_points(ann, n=0)
    ann.add_task("partial", [Area("some", 0, [0, 1, 2])])
    with pytest.raises(AnnotationError, match="task 'partial': 11 faces in no area"):
        sample_points(ann, task="partial")


def test_area_point_sets():
    ann = two_squares()
    sets = sample_area_points(ann, n=500, seed=2)
    assert list(sets) == ["small", "big"]
    small, big = sets["small"], sets["big"]
    assert small.shape == big.shape == (500, 3)
    assert np.all(small[:, 2] == 0) and np.all((small[:, :2] >= 0) & (small[:, :2] <= 1))
    assert np.all(big[:, 2] == 1) and abs(big[:, 0].mean() - 1.5) < 0.1


def test_torch_dataset_fields(tmp_path):
    ann = sphere()
    save(ann, tmp_path / "ball.usdc")
    save(two_squares(), tmp_path / "squares.usda")
    ds = AnnotationDataset(tmp_path, n=256, seed=4)
    assert len(ds) == 2
    item = ds[0]
    assert item["object"] == "ball" and item["task"] == "use" and item["category"] == "ball"
    assert item["points"].shape == (256, 3) and item["points"].dtype == torch.float32
    assert item["touch"].shape == (256, 16) and item["intention"].shape == (256, 4)
    for k in range(256):
        c = SemanticCode.from_int(int(item["code"][k]))
        np.testing.assert_array_equal(item["touch"][k].numpy(), c.touch_bits)
        np.testing.assert_array_equal(item["intention"][k].numpy(), c.intention_bits)
    assert int(item["task_code"]) == int(PRESS)
    again = AnnotationDataset(tmp_path, n=256, seed=4)[0]
    assert torch.equal(item["points"], again["points"])
    ds.set_epoch(1)
    assert not torch.equal(ds[0]["points"], item["points"])
    all_tasks = AnnotationDataset(tmp_path, n=8, task="all")
    assert [(all_tasks[i]["object"], all_tasks[i]["task"]) for i in range(len(all_tasks))] == [
        ("ball", "use"), ("squares", "use"), ("squares", "other")]
    batch = next(iter(torch.utils.data.DataLoader(all_tasks, batch_size=3)))
    assert batch["points"].shape == (3, 8, 3) and batch["task"] == ["use", "use", "other"]
    only = AnnotationDataset(tmp_path, n=8, names=["squares"])
    assert len(only) == 1 and only[0]["object"] == "squares"


def test_split_stratified_counts_and_determinism():
    objs = {f"{c}_{i}": c for c in ("drill", "mug", "hammer") for i in range(10)}
    s = split(objs, seed=0, test_fraction=0.2)
    assert set(s.train) | set(s.test) == set(objs) and not set(s.train) & set(s.test)
    for c in ("drill", "mug", "hammer"):
        assert sum(objs[n] == c for n in s.test) == 2
    assert split(objs, seed=0, test_fraction=0.2) == s
    assert split(objs, seed=1, test_fraction=0.2) != s


def test_split_total_by_largest_remainder():
    # 18 categories of 7 objects + 3 more in the first three: 129 objects, 25 to test.
    objs = {}
    for k in range(18):
        for i in range(7 + (k < 3)):
            objs[f"c{k}_{i}"] = f"c{k}"
    s = split(objs, seed=3, test_fraction=25 / 129)
    assert len(s.test) == 25 and len(s.train) == 104
    for k in range(18):
        n_test = sum(objs[n] == f"c{k}" for n in s.test)
        n_all = 7 + (k < 3)
        q = 25 / 129 * n_all
        assert np.floor(q) <= n_test <= np.ceil(q)


def test_split_by_object_is_stable_and_keeps_one_train():
    objs = {f"m{i}": "mug" for i in range(10)}
    a = split(objs, seed=0, test_fraction=0.3)
    objs2 = dict(objs, **{f"d{i}": "drill" for i in range(5)})
    b = split(objs2, seed=0, test_fraction=0.3)
    assert [n for n in b.test if n.startswith("m")] == list(a.test)
    assert split({"a": "x", "b": "x"}, test_fraction=1.0).train != ()
    assert split(["p", "q", "r", "s"], seed=0, test_fraction=0.5).test.__len__() == 2


def test_split_file_round_trip(tmp_path):
    s = split({f"o{i}": "mug" for i in range(6)}, seed=2, test_fraction=0.5)
    p = s.save(tmp_path / "split.json")
    data = json.loads(p.read_text())
    assert data["version"] == 1 and data["train"] == list(s.train) and data["test"] == list(s.test)
    back = load_split(p)
    assert (back.train, back.test, back.seed) == (s.train, s.test, 2)
    with pytest.raises(TouchgraspError, match="exists"):
        s.save(p)
    (tmp_path / "bad.json").write_text('{"version": 1, "train": ["a"], "test": ["a"]}')
    with pytest.raises(TouchgraspError, match="both train and test"):
        load_split(tmp_path / "bad.json")
    with pytest.raises(TouchgraspError, match="test_fraction"):
        split(["a"], test_fraction=1.5)
