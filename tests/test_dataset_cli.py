"""`touchgrasp annotate` and `touchgrasp dataset ...` through click's CliRunner."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from pxr import Usd

from touchgrasp.cli import cli
from touchgrasp.codes import SemanticCode
from touchgrasp.dataset import Area, ObjectAnnotation, save

PRESS = "000,100,000,000,000,0|1000"


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def make(name, category, code=PRESS):
    m = trimesh.creation.box((0.1, 0.05, 0.02))
    ann = ObjectAnnotation(name, category, m.vertices, m.faces, source="test", license="CC0")
    top = [i for i, f in enumerate(m.faces) if np.all(m.vertices[f][:, 2] == 0.01)]
    ann.add_task("use", [Area("top", code, top), Area("rest", 0, sorted(set(range(12)) - set(top)))])
    return ann


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "objs"
    for i in range(3):
        save(make(f"mug{i}", "mug"), d / f"mug{i}.usdc")
    for i in range(2):
        save(make(f"can{i}", "can", code="100,000,000,000,000,1|0001"), d / "sub" / f"can{i}.usda")
    return d


RECIPE = """
category = "box"
[mesh]
path = "cube.obj"
[[tasks.use.areas]]
name = "lid"
parts = ["thumb_distal"]
intentions = ["press"]
select = { type = "plane", point = [0, 0, 0.4], normal = [0, 0, 1] }
"""


@pytest.fixture
def recipe(tmp_path):
    trimesh.creation.box((1, 1, 1)).export(tmp_path / "cube.obj")
    p = tmp_path / "cube.toml"
    p.write_text(RECIPE)
    return p


def test_help_everywhere():
    for args in (["annotate"], ["dataset"], ["dataset", "list"], ["dataset", "validate"],
                 ["dataset", "stats"], ["dataset", "split"], ["dataset", "sample"]):
        r = run(*args, "--help")
        assert r.exit_code == 0 and "Usage" in r.output


def test_annotate_check_and_write(recipe, tmp_path):
    r = run("annotate", recipe, "--check")
    assert r.exit_code == 0, r.output
    lines = [l for l in r.output.splitlines() if l.startswith("use")]
    assert len(lines) == 2 and "lid" in lines[0] and "16.7%" in lines[0] and "rest" in lines[1]
    assert not list(tmp_path.glob("*.usd*"))
    out = tmp_path / "cube.usda"
    r = run("annotate", recipe, "-o", out)
    assert r.exit_code == 0, r.output
    stage = Usd.Stage.Open(str(out))
    subset = stage.GetPrimAtPath("/Object/Mesh/use__lid")
    assert subset.GetAttribute("touchgrasp:code").Get() == int(
        SemanticCode.from_parts(["thumb_distal"], ["press"]))
    r = CliRunner().invoke(cli, ["annotate", str(recipe), "-o", str(out)])
    assert r.exit_code == 2 and "exists" in r.output and "Traceback" not in r.output
    assert run("annotate", recipe, "-o", out, "--force").exit_code == 0


def test_annotate_error_is_one_line(recipe, tmp_path):
    recipe.write_text(RECIPE.replace('"thumb_distal"', '"thumb_tip"'))
    r = CliRunner().invoke(cli, ["annotate", str(recipe), "--check"])
    assert r.exit_code == 2
    assert "cube.toml:5: task 'use', area 'lid': unknown hand part 'thumb_tip'" in r.output
    assert len(r.output.strip().splitlines()) == 1
    r = CliRunner().invoke(cli, ["annotate", str(recipe)])
    assert r.exit_code != 0 and "--check" in r.output


def test_list_and_validate(folder):
    r = run("dataset", "list", folder)
    assert r.exit_code == 0
    assert sorted(l.split("\t")[1] for l in r.output.splitlines()) == [
        "can0", "can1", "mug0", "mug1", "mug2"]
    r = run("dataset", "validate", folder, "--quiet")
    assert r.exit_code == 0 and "5 file(s), 5 ok, 0 failed" in r.output
    (folder / "broken.usda").write_text("#usda 1.0\n(\n")
    bad = folder / "bad.usda"
    save(make("mugX", "mug"), bad)
    bad.write_text(bad.read_text().replace('"mug"', '"spaceship"'))
    save(make("mug0", "mug"), folder / "dup.usdc")
    r = CliRunner().invoke(cli, ["dataset", "validate", str(folder), "--quiet"])
    assert r.exit_code == 1
    assert "8 file(s), 5 ok, 3 failed" in r.output
    assert f"FAIL  {folder / 'broken.usda'}" in r.output
    assert "unknown category 'spaceship'" in r.output
    assert "object name 'mug0' is also used by" in r.output
    r = CliRunner().invoke(cli, ["dataset", "stats", str(folder)])
    assert r.exit_code == 2 and "invalid file(s)" in r.output
    r = CliRunner().invoke(cli, ["dataset", "validate", str(folder / "empty")])
    assert r.exit_code == 2 and "no such file or folder" in r.output


def test_stats_json(folder):
    r = run("dataset", "stats", folder, "--json", "--quiet")
    s = json.loads(r.output)
    assert s["objects"] == 5 and s["categories"] == {"can": 2, "mug": 3}
    assert s["areas"] == 10 and s["faces"]["total"] == 60
    assert s["codes"] == {"000,000,000,000,000,0|0000": 5, PRESS: 3, "100,000,000,000,000,1|0001": 2}
    r = run("dataset", "stats", folder, "--quiet")
    assert "objects: 5" in r.output and "index_distal, press" in r.output


def test_split_command(folder, tmp_path):
    out = tmp_path / "split.json"
    r = run("dataset", "split", folder, "--seed", 3, "--test-fraction", 0.4, "-o", out, "--quiet")
    assert r.exit_code == 0, r.output
    s = json.loads(out.read_text())
    assert len(s["test"]) == 2 and len(s["train"]) == 3 and s["seed"] == 3
    cats = {n[:3] for n in s["test"]}
    assert cats == {"mug", "can"}  # one per category: 0.4 x 3 = 1.2, 0.4 x 2 = 0.8
    assert CliRunner().invoke(cli, ["dataset", "split", str(folder), "-o", str(out)]).exit_code == 2
    before = out.read_text()
    run("dataset", "split", folder, "--seed", 3, "--test-fraction", 0.4, "-o", out, "--force", "-q")
    assert out.read_text() == before


def test_sample_command(folder, tmp_path):
    out = tmp_path / "s.npz"
    r = run("dataset", "sample", folder, "-n", 64, "-o", out, "--per-area", 16, "--quiet")
    assert r.exit_code == 0, r.output
    d = np.load(out)
    assert sorted(d["object"].tolist()) == ["can0", "can1", "mug0", "mug1", "mug2"]
    assert d["points"].shape == (5, 64, 3) and d["normals"].shape == (5, 64, 3)
    assert d["area_points"].shape == (5, 2, 16, 3)
    for row in range(5):
        codes = d["area_codes"][row]
        np.testing.assert_array_equal(d["code"][row], codes[d["area"][row]])
        # Points of the "top" area lie on the box's top face z = 0.01.
        top = d["points"][row][d["area"][row] == 0]
        np.testing.assert_allclose(top[:, 2], 0.01, atol=1e-7)
        np.testing.assert_allclose(d["area_points"][row, 0][:, 2], 0.01, atol=1e-7)
    again = tmp_path / "t.npz"
    run("dataset", "sample", folder, "-n", 64, "-o", again, "--per-area", 16, "--quiet")
    e = np.load(again)
    for k in d.files:
        np.testing.assert_array_equal(d[k], e[k])
    r = CliRunner().invoke(cli, ["dataset", "sample", str(folder), "-o", str(out)])
    assert r.exit_code == 2 and "exists" in r.output
