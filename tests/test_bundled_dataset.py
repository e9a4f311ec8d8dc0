"""The bundled default dataset: manifest, files, split, byte-for-byte rebuild, validation."""
from __future__ import annotations

import collections
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

import touchgrasp.annotations as bundled
from touchgrasp.dataset.categories import SEED_CATEGORIES

ROOT = Path(__file__).resolve().parent.parent
ANN = ROOT / "annotations"


@pytest.fixture(scope="module")
def manifest() -> dict:
    return json.loads((ANN / "manifest.json").read_text())


@pytest.fixture(scope="module")
def files(manifest) -> dict[str, Path]:
    return {o["name"]: ANN / "objects" / f"{o['name']}.{manifest['format']}" for o in manifest["objects"]}


def test_manifest_covers_the_18_categories(manifest, files):
    objs = manifest["objects"]
    assert len(objs) >= 129
    per_cat = collections.Counter(o["category"] for o in objs)
    assert set(per_cat) == set(SEED_CATEGORIES)
    assert min(per_cat.values()) >= 5
    assert len({o["name"] for o in objs}) == len(objs)
    assert all(p.is_file() for p in files.values()), [n for n, p in files.items() if not p.is_file()]
    on_disk = {p.name for p in (ANN / "objects").iterdir()}
    assert on_disk == {p.name for p in files.values()}, "files no manifest entry makes"
    assert bundled.object_names() == [o["name"] for o in objs]
    assert bundled.objects_dir() == ANN / "objects"


def test_total_size_is_small(files):
    total = sum(p.stat().st_size for p in files.values())
    assert total <= 30 * 2**20, f"bundled objects take {total / 2**20:.1f} MB"


def test_split_is_104_25_and_stratified(manifest):
    data = json.loads((ANN / "split.json").read_text())
    train, test = set(data["train"]), set(data["test"])
    names = {o["name"] for o in manifest["objects"]}
    assert len(train) == 104 and len(test) == 25
    assert not train & test and train | test == names
    cat = {o["name"]: o["category"] for o in manifest["objects"]}
    per_cat = collections.Counter(cat.values())
    test_cat = collections.Counter(cat[n] for n in test)
    for c, n in per_cat.items():
        # stratified: each category's test share is its rounded-down or rounded-up quota
        q = 25 * n / len(names)
        assert math.floor(q) <= test_cat[c] <= math.ceil(q), c
        assert 1 <= test_cat[c] < n, c
    s = bundled.load_split()
    assert set(s.train) == train and set(s.test) == test
    assert len(bundled.object_paths("test")) == 25 and len(bundled.object_paths("train")) == 104


def test_files_read_back_with_plain_pxr(manifest, files):
    from pxr import Usd, UsdGeom

    for entry in manifest["objects"]:
        stage = Usd.Stage.Open(str(files[entry["name"]]))
        assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
        assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
        root = stage.GetDefaultPrim()
        assert root.GetPath() == "/Object"
        assert root.GetAttribute("touchgrasp:category").Get() == entry["category"]
        assert root.GetCustomDataByKey("touchgrasp:metadata")["seed"] == str(entry["seed"])
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Object/Mesh"))
        pts = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
        faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
        assert np.all(counts == 3) and len(faces) <= 10_000
        m = trimesh.Trimesh(pts, faces, process=False)
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0, entry["name"]
        families = {s.GetFamilyNameAttr().Get() for s in UsdGeom.Subset.GetAllGeomSubsets(mesh)}
        assert families
        for fam in families:
            ok, why = UsdGeom.Subset.ValidateFamily(mesh, UsdGeom.Tokens.face, fam)
            assert ok, (entry["name"], fam, why)
            assert UsdGeom.Subset.GetFamilyType(mesh, fam) == UsdGeom.Tokens.partition


def test_rebuild_is_byte_for_byte(manifest, files, tmp_path):
    from touchgrasp.cli import cli

    # one object of a few families, rebuilt in a separate folder and compared with the committed bytes
    picks = ["electric_drill_003", "scissors_005", "pitcher_006", "banana_001"]
    man = {**manifest, "objects": [o for o in manifest["objects"] if o["name"] in picks]}
    mpath = tmp_path / "manifest.json"
    mpath.write_text(json.dumps(man))
    res = CliRunner().invoke(cli, ["dataset", "build", "--manifest", str(mpath), "--quiet"])
    assert res.exit_code == 0, res.output
    for n in picks:
        assert (tmp_path / "objects" / f"{n}.usdc").read_bytes() == files[n].read_bytes(), n
    # the split of the full manifest, rebuilt, is the committed one
    from touchgrasp.objects.bundle import read_manifest, split_text

    assert split_text(read_manifest(ANN / "manifest.json")) == (ANN / "split.json").read_text()
    # --check against the committed files for the same picks passes
    only = [a for n in picks for a in ("--only", n)]
    res = CliRunner().invoke(cli, ["dataset", "build", "--check", "--quiet", *only])
    assert res.exit_code == 0, res.output


def test_build_never_overwrites_silently(manifest, tmp_path):
    from touchgrasp.cli import cli

    man = {**manifest, "objects": manifest["objects"][:2]}
    mpath = tmp_path / "manifest.json"
    mpath.write_text(json.dumps(man))
    runner = CliRunner()
    args = ["dataset", "build", "--manifest", str(mpath), "--quiet"]
    assert runner.invoke(cli, args).exit_code == 0
    target = tmp_path / "objects" / f"{man['objects'][0]['name']}.usdc"
    good = target.read_bytes()
    target.write_bytes(good[:-8] + b"tampered")
    res = runner.invoke(cli, [*args, "--check"])
    assert res.exit_code == 1 and "differs" in res.output
    res = runner.invoke(cli, args)
    assert res.exit_code == 2 and "--force" in res.output
    assert target.read_bytes().endswith(b"tampered")
    res = runner.invoke(cli, [*args, "--force"])
    assert res.exit_code == 0 and target.read_bytes() == good
    shutil.copy(target, tmp_path / "objects" / "stray.usdc")
    res = runner.invoke(cli, [*args, "--check"])
    assert res.exit_code == 1 and "stray.usdc" in res.output
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**man, "objects": [{"name": "x", "category": "teapot", "seed": 0}]}))
    res = runner.invoke(cli, ["dataset", "build", "--manifest", str(bad), "--quiet"])
    assert res.exit_code == 2 and "teapot" in res.output


def test_dataset_validate_passes_on_the_bundle():
    from touchgrasp.cli import cli

    res = CliRunner().invoke(cli, ["dataset", "validate", str(ANN / "objects"), "--quiet"])
    assert res.exit_code == 0, res.output[-2000:]
    assert "129 ok, 0 failed" in res.output


@pytest.mark.parametrize("name", ["bottle_007", "camera_002", "light_bulb_004", "nail_gun_006"])
def test_bundled_objects_are_their_generators_output(name):
    from touchgrasp import objects

    ann = bundled.load(name)
    ref = objects.generate(ann.category, int(ann.metadata["seed"]))
    np.testing.assert_array_equal(ann.faces, ref.faces)
    # points are stored as float32
    np.testing.assert_array_equal(ann.vertices, ref.vertices.astype(np.float32).astype(np.float64))
    assert ann.metadata == ref.metadata
    assert ann.task_names == ref.task_names
    for t in ref.tasks:
        got = [(a.name, int(a.code), a.faces.tolist()) for a in ann.task(t).areas]
        assert got == [(a.name, int(a.code), a.faces.tolist()) for a in ref.task(t).areas]
