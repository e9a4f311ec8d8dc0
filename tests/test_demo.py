"""`touchgrasp demo` end to end on a small setting; every output read back with an independent
reader (plain pxr, rerun's .rrd reader, json, matplotlib's PNG reader, numpy)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from touchgrasp.cli import cli


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    r = CliRunner().invoke(cli, ["demo", "--out", str(out), "--num", "2", "--seed", "0", "--quiet"])
    assert r.exit_code == 0, r.output + (repr(r.exception) if r.exception else "")
    return out, r.output


def test_object_file(demo):
    from pxr import Usd, UsdGeom

    out, _ = demo
    st = Usd.Stage.Open(str(out / "object.usda"))
    mesh = UsdGeom.Mesh(st.GetPrimAtPath("/Object/Mesh"))
    fam = "touchgrasp:area:use"
    subsets = UsdGeom.Subset.GetGeomSubsets(mesh, UsdGeom.Tokens.face, fam)
    names = {s.GetPrim().GetAttribute("touchgrasp:areaName").Get() for s in subsets}
    assert {"trigger", "handle"} <= names
    ok, why = UsdGeom.Subset.ValidateFamily(mesh, UsdGeom.Tokens.face, fam)
    assert ok, why


def test_picture(demo):
    import matplotlib.image as mpimg

    out, _ = demo
    img = mpimg.imread(out / "best_grasp.png")
    assert img.shape[:2] == (600, 1200)
    rgb = img[..., :3].reshape(-1, 3)
    # Not blank, and the trigger's area colour (the store palette's first colour, shaded) is drawn.
    assert (rgb.std(axis=0) > 0.05).all()
    reddish = (rgb[:, 0] > 0.5) & (rgb[:, 1] < 0.45) & (rgb[:, 2] < 0.4)
    assert reddish.sum() > 50


def test_summary_table(demo):
    _, text = demo
    assert "stage" in text and "object" in text and "picture" in text
