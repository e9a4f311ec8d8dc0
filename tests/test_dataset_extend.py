"""`touchgrasp dataset extend`: more procedural objects beside the bundled ones, with a split."""
from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

import touchgrasp.annotations as bundled
from touchgrasp.cli import cli
from touchgrasp.dataset import load
from touchgrasp.dataset.split import load_split
from touchgrasp.objects import generate
from touchgrasp.objects.bundle import BundleError, build, read_manifest
from touchgrasp.objects.extend import extend, parse_seeds


def test_parse_seeds():
    assert parse_seeds("100-102,7,200") == [100, 101, 102, 7, 200]
    assert parse_seeds("5") == [5]
    for bad in ("9-5", "a", "1,1", "-3", ""):
        with pytest.raises(BundleError, match="seeds"):
            parse_seeds(bad)


@pytest.fixture(scope="module")
def grown(tmp_path_factory):
    out = tmp_path_factory.mktemp("grown")
    extend(out, [100, 101], categories=["bottle", "stapler"])
    return out


def test_new_objects_join_train_and_the_bundled_split_stays(grown):
    split = load_split(grown / "split.json")
    base = load_split(bundled.split_path())
    new = {"bottle_100", "bottle_101", "stapler_100", "stapler_101"}
    assert set(split.test) == set(base.test)
    assert set(split.train) == set(base.train) | new
    files = {p.stem for p in grown.glob("*.usdc")}
    assert files == set(split.train) | set(split.test)
    for name in bundled.object_names():  # the bundled objects are copied as they are
        assert (grown / f"{name}.usdc").read_bytes() == (bundled.objects_dir() / f"{name}.usdc").read_bytes()


def test_new_objects_are_the_generators_and_rebuild_from_the_manifest(grown, tmp_path):
    ann = load(grown / "stapler_101.usdc")
    ref = generate("stapler", 101, name="stapler_101")  # the generator, called directly
    assert ann.category == "stapler" and ann.faces.shape == ref.faces.shape
    assert abs(ann.vertices - ref.vertices).max() < 1e-6
    assert set(ann.tasks) == set(ref.tasks)
    # the folder's manifest names every object; the bundle build remakes one byte for byte
    m = read_manifest(grown / "manifest.json")
    assert {e.name for e in m.entries} == {p.stem for p in grown.glob("*.usdc")}
    build(grown / "manifest.json", tmp_path, names=["bottle_100"])
    assert (tmp_path / "bottle_100.usdc").read_bytes() == (grown / "bottle_100.usdc").read_bytes()


def test_held_out_set_without_bundled_objects(tmp_path):
    r = CliRunner().invoke(cli, ["dataset", "extend", str(tmp_path / "val"), "--seeds", "200", "--as", "test",
                                 "--no-bundled", "--category", "banana", "-q"])
    assert r.exit_code == 0, r.output
    split = json.loads((tmp_path / "val" / "split.json").read_text())
    assert split["train"] == [] and split["test"] == ["banana_200"] and split["test_fraction"] == 1.0
    assert sorted(p.name for p in (tmp_path / "val").iterdir()) == ["banana_200.usdc", "manifest.json", "split.json"]


def test_refusals_name_the_problem_and_write_nothing(tmp_path):
    with pytest.raises(BundleError, match="bottle_003 already bundled"):
        extend(tmp_path / "a", [3], categories=["bottle"])
    assert not (tmp_path / "a").exists()
    with pytest.raises(Exception, match="nope"):
        extend(tmp_path / "a", [100], categories=["nope"])
    with pytest.raises(BundleError, match="named twice"):
        extend(tmp_path / "a", [100], categories=["bottle", "bottle"])
    with pytest.raises(BundleError, match="role"):
        extend(tmp_path / "a", [100], role="val")
    out = tmp_path / "b"
    extend(out, [100], categories=["banana"], with_bundled=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(BundleError, match="nothing was written"):
        extend(out, [100, 101], categories=["banana"], with_bundled=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # no banana_101, same split
    extend(out, [100, 101], categories=["banana"], with_bundled=False, overwrite=True)
    assert json.loads((out / "split.json").read_text())["train"] == ["banana_100", "banana_101"]
