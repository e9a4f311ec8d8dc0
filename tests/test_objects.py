"""The procedural generators: 20 seeds per category, checked against references written here.

Geometry is checked with trimesh and a brute-force edge count; codes against the texts of the
seed's figures typed in by hand; area placement against each category's documented pose.
"""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from touchgrasp import objects
from touchgrasp.dataset.categories import SEED_CATEGORIES

SEEDS = range(20)
CATS = list(SEED_CATEGORIES)


@functools.lru_cache(maxsize=None)
def generated(category: str) -> tuple:
    return tuple(objects.generate(category, s) for s in SEEDS)


def dims(ann) -> dict[str, float]:
    return {k[4:]: float(v) for k, v in ann.metadata.items() if k.startswith("dim:")}


def centroids(ann, task: str, area: str) -> np.ndarray:
    faces = ann.task(task).area(area).faces
    return ann.vertices[ann.faces[faces]].mean(axis=1)


def area_vertices(ann, task: str, area: str) -> np.ndarray:
    faces = ann.task(task).area(area).faces
    return ann.vertices[np.unique(ann.faces[faces])]


# ------------------------------------------------------------------------------------ registry
def test_registry_has_the_18_categories():
    assert objects.list_categories() == CATS
    assert set(objects.CATEGORIES) == set(CATS)
    for c in CATS:
        r = objects.dimension_ranges(c)
        assert r and all(lo <= hi for lo, hi in r.values())


# ------------------------------------------------------------------------------------ geometry
@pytest.mark.parametrize("category", CATS)
def test_watertight_manifold_and_small(category):
    for ann in generated(category):
        m = trimesh.Trimesh(ann.vertices, ann.faces, process=False)
        assert m.is_watertight, ann.name
        assert m.is_winding_consistent, ann.name
        assert m.volume > 0, ann.name
        assert 100 <= ann.num_faces <= 10_000, ann.name
        # brute force: every directed edge appears once and its reverse once (closed, oriented)
        e = ann.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        fwd = {tuple(x) for x in e.tolist()}
        assert len(fwd) == len(e), f"{ann.name}: a directed edge is used twice"
        assert all((b, a) in fwd for a, b in fwd), f"{ann.name}: an edge has no opposite"
        # no degenerate (zero-area) faces
        tri = ann.vertices[ann.faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        assert area.min() > 0, ann.name
        # long edges are split: no face spans the object
        edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)
        assert edges.max() < 0.05, ann.name
        # roughly centred, Z up (bbox centred on the origin)
        lo, hi = ann.vertices.min(0), ann.vertices.max(0)
        np.testing.assert_allclose(0.5 * (lo + hi), 0.0, atol=1e-9)


@pytest.mark.parametrize("category", CATS)
def test_areas_partition_faces_and_are_non_empty(category):
    spec = objects.spec(category)
    for ann in generated(category):
        assert not ann.problems(), ann.problems()
        assert [t.name for t in spec.tasks] == ann.task_names
        for tspec in spec.tasks:
            task = ann.task(tspec.name)
            count = np.zeros(ann.num_faces, dtype=int)
            for a in task.areas:
                assert a.faces.size > 0, f"{ann.name}/{tspec.name}: empty area {a.name}"
                np.add.at(count, a.faces, 1)
            assert np.all(count == 1), f"{ann.name}/{tspec.name}: not a partition"
            declared = {a.name: a.code for a in tspec.areas}
            for a in task.areas:
                if a.name == "rest":
                    assert a.code.is_empty
                else:
                    assert a.code == declared[a.name] and not a.code.is_empty
            assert set(declared) <= {a.name for a in task.areas}


# Codes of the seed's Fig. 2-3 as the issue states them, typed as text (thumb, index, middle,
# ring, little: distal-middle-proximal; palm | press, click, slide, firmly-touch).
EXPECTED_CODES = {
    ("stapler", "staple", "head"): "100,000,000,000,000,0|1000",
    ("bottle", "open", "cap"): "100,100,100,000,000,0|0000",
    ("bottle", "open", "body"): "000,000,000,111,111,1|0001",
    ("electric_drill", "use", "trigger"): "000,100,000,000,000,0|1000",
    ("electric_drill", "use", "handle"): "111,000,111,111,111,1|0001",
    ("nail_gun", "shoot", "trigger"): "000,100,000,000,000,0|1000",
    ("flashlight", "use", "switch"): "100,000,000,000,000,0|1000",
    ("camera", "shoot", "shutter"): "000,100,000,000,000,0|1000",
    ("camera", "shoot", "body"): "111,011,111,111,111,1|0000",
    ("spray_bottle", "spray", "trigger"): "000,100,100,000,000,0|1000",
    ("spray_can", "spray", "actuator"): "000,100,000,000,000,0|1000",
}


@pytest.mark.parametrize("key", sorted(EXPECTED_CODES))
def test_codes_follow_the_seed_figures(key):
    category, task, area = key
    ann = generated(category)[0]
    assert str(ann.task(task).area(area).code) == EXPECTED_CODES[key]


@pytest.mark.parametrize("category", CATS)
def test_two_use_objects_have_two_tasks(category):
    n = len(objects.spec(category).tasks)
    assert n >= 1
    if category in ("bottle", "spray_can", "spray_bottle", "banana", "pitcher"):
        assert n == 2


# ------------------------------------------------------------------------------------ dimensions
# Mesh measurements that equal documented dimensions by the category's construction.
MEASURED = {
    "bottle": lambda a, d: (np.ptp(a.vertices[:, 2]), d["height"]),
    "spray_can": lambda a, d: (np.ptp(a.vertices[:, 2]), d["height"] + d["actuator_height"]),
    "flashlight": lambda a, d: (np.ptp(a.vertices[:, 2]), d["length"]),
    "light_bulb": lambda a, d: (np.ptp(a.vertices[:, 2]), d["height"]),
    "stapler": lambda a, d: (np.ptp(a.vertices[:, 0]), d["length"]),
    "camera": lambda a, d: (np.ptp(a.vertices[:, 0]), d["width"]),
    "dumbbell": lambda a, d: (np.ptp(a.vertices[:, 0]), d["handle_length"] + 2 * d["head_width"]),
}


@pytest.mark.parametrize("category", CATS)
def test_dimensions_within_documented_ranges(category):
    spec = objects.spec(category)
    ranges = objects.dimension_ranges(category)
    values = {k: [] for k in ranges}
    for ann in generated(category):
        d = dims(ann)
        assert set(d) == set(ranges)
        for k, v in d.items():
            lo, hi = ranges[k]
            assert lo <= v <= hi, f"{ann.name}: {k}={v} outside {lo}..{hi}"
            values[k].append(v)
        lo, hi = spec.extent
        ext = float(np.ptp(ann.vertices, axis=0).max())
        # (manifold3d's 2D sections round coordinates to float32 precision)
        assert lo - 1e-6 <= ext <= hi + 1e-6, f"{ann.name}: largest side {ext:.3f} m outside {lo}..{hi}"
        if MEASURED.get(category):
            got, want = MEASURED[category](ann, d)
            assert got == pytest.approx(want, abs=2e-4), ann.name
    # sampled, not constant: 20 seeds spread over the range
    for k, v in values.items():
        lo, hi = ranges[k]
        if hi > lo:
            assert max(v) - min(v) > 0.3 * (hi - lo), k


# ------------------------------------------------------------------------------------ placement
def _drill(a):
    trig, handle = centroids(a, "use", "trigger"), area_vertices(a, "use", "handle")
    lo, hi = handle.min(0), handle.max(0)
    assert np.all((trig[:, 2] >= lo[2]) & (trig[:, 2] <= hi[2])), "trigger outside the handle's height"
    assert np.all((trig[:, 1] >= lo[1]) & (trig[:, 1] <= hi[1])), "trigger wider than the handle"
    assert trig[:, 0].mean() > handle[:, 0].mean(), "trigger not in front of the handle"


def _nail_gun(a):
    trig, handle = centroids(a, "shoot", "trigger"), area_vertices(a, "shoot", "handle")
    lo, hi = handle.min(0), handle.max(0)
    assert np.all((trig[:, 0] >= lo[0]) & (trig[:, 0] <= hi[0])), "trigger not under the handle"
    assert trig[:, 2].max() < handle[:, 2].mean(), "trigger not below the handle"


def _hammer(a):
    grip = centroids(a, "hammer", "grip")
    rest = area_vertices(a, "hammer", "rest")
    mid = 0.5 * (a.vertices[:, 0].min() + a.vertices[:, 0].max())
    assert grip[:, 0].max() < mid, "grip not at the butt end"
    axis_y = area_vertices(a, "hammer", "grip")[:, 1].mean()
    head = rest[np.abs(rest[:, 1] - axis_y) > 0.5 * dims(a)["handle_width"] + 0.003]
    assert len(head) and head[:, 0].min() > mid, "head not at the far end"


def _flashlight(a):
    sw, body = centroids(a, "use", "switch"), area_vertices(a, "use", "body")
    axis = 0.5 * (body.min(0) + body.max(0))
    radial = np.linalg.norm(sw[:, :2] - axis[:2], axis=1)
    assert radial.min() >= 0.9 * dims(a)["body_diameter"] / 2, "switch not on the body's side"
    assert body[:, 2].min() <= sw[:, 2].min() and sw[:, 2].max() <= body[:, 2].max()


def _bottle(a):
    cap, body = centroids(a, "open", "cap"), centroids(a, "open", "body")
    assert cap[:, 2].min() >= body[:, 2].max() - 1e-9, "cap not above the body"
    assert np.array_equal(a.task("open").area("body").faces, a.task("hold").area("body").faces)


def _screwdriver(a):
    h, rest = centroids(a, "turn", "handle"), centroids(a, "turn", "rest")
    assert h[:, 0].max() <= rest[:, 0].min() + 0.005, "handle not behind the shaft"


def _scissors(a):
    t, f, rest = (centroids(a, "cut", n) for n in ("thumb_loop", "finger_loop", "rest"))
    assert t[:, 1].mean() > f[:, 1].mean(), "thumb loop not on +Y"
    assert max(t[:, 0].mean(), f[:, 0].mean()) < rest[:, 0].mean(), "loops not behind the blades"


def _spatula(a):
    h, rest = area_vertices(a, "flip", "handle"), area_vertices(a, "flip", "rest")
    assert h[:, 0].max() < rest[:, 0].max() and h[:, 0].mean() < rest[:, 0].mean()
    assert np.ptp(h[:, 1]) < np.ptp(rest[:, 1]), "the blade is not wider than the handle"


def _spray_can(a):
    act, body = centroids(a, "spray", "actuator"), area_vertices(a, "spray", "body")
    assert act[:, 2].min() >= body[:, 2].max() - 1e-6, "actuator not on top"
    axis = 0.5 * (body.min(0) + body.max(0))
    assert np.linalg.norm(act[:, :2] - axis[:2], axis=1).max() < dims(a)["diameter"] / 2


def _spray_bottle(a):
    trig, neck = centroids(a, "spray", "trigger"), area_vertices(a, "spray", "neck")
    assert trig[:, 0].min() > neck[:, 0].max(), "trigger not in front of the neck"
    assert neck[:, 2].min() <= trig[:, 2].min() and trig[:, 2].max() <= neck[:, 2].max() + 0.003


def _banana(a):
    stem, body = centroids(a, "peel", "stem"), area_vertices(a, "peel", "body")
    centre = body.mean(0)
    assert np.linalg.norm(stem - centre, axis=1).min() > 0.4 * dims(a)["length"], "stem not at an end"


def _pitcher(a):
    h, body = centroids(a, "pour", "handle"), area_vertices(a, "hold", "body")
    axis = 0.5 * (body.min(0) + body.max(0))
    top_r = dims(a)["taper"] * dims(a)["diameter"] / 2
    assert np.linalg.norm(h[:, :2] - axis[:2], axis=1).min() > top_r - 0.006, "handle inside the body"
    assert body[:, 2].min() <= h[:, 2].min() and h[:, 2].max() <= body[:, 2].max()
    assert h[:, 0].mean() < axis[0], "handle not on -X"


def _camera(a):
    sh, body, lens = centroids(a, "shoot", "shutter"), area_vertices(a, "shoot", "body"), centroids(a, "shoot", "rest")
    assert sh[:, 2].min() >= body[:, 2].max() - 0.0025, "shutter not on top"
    assert sh[:, 0].mean() < lens[:, 0].mean(), "shutter not on the grip side"
    assert lens[:, 1].mean() < body[:, 1].mean(), "lens not in front"


def _dumbbell(a):
    h, d = centroids(a, "lift", "handle"), dims(a)
    assert np.abs(h[:, 0]).max() <= d["handle_length"] / 2 + 1e-6
    assert np.linalg.norm(h[:, 1:], axis=1).max() <= d["handle_diameter"] / 2 + 1e-6


def _light_bulb(a):
    g, base = centroids(a, "screw_in", "glass"), centroids(a, "screw_in", "rest")
    assert g[:, 2].min() >= base[:, 2].max() - 1e-9, "glass not above the base"


def _two_handles(task):
    def check(a):
        t, f, rest = (centroids(a, task, n) for n in ("thumb_handle", "finger_handle", "rest"))
        assert t[:, 1].mean() > 0 > f[:, 1].mean(), "handles not on either side"
        assert max(t[:, 0].mean(), f[:, 0].mean()) < rest[:, 0].mean(), "handles not behind the jaws"

    return check


def _stapler(a):
    head, rest = centroids(a, "staple", "head"), centroids(a, "staple", "rest")
    assert head[:, 2].min() >= a.vertices[:, 2].min() + dims(a)["base_height"], "head not above the base"
    assert head[:, 2].mean() > rest[:, 2].mean()


PLACEMENT = {
    "electric_drill": _drill,
    "clamp": _two_handles("squeeze"),
    "hammer": _hammer,
    "flashlight": _flashlight,
    "bottle": _bottle,
    "screwdriver": _screwdriver,
    "scissors": _scissors,
    "spatula": _spatula,
    "spray_can": _spray_can,
    "spray_bottle": _spray_bottle,
    "banana": _banana,
    "pitcher": _pitcher,
    "camera": _camera,
    "dumbbell": _dumbbell,
    "light_bulb": _light_bulb,
    "pliers": _two_handles("squeeze"),
    "nail_gun": _nail_gun,
    "stapler": _stapler,
}


@pytest.mark.parametrize("category", CATS)
def test_areas_are_where_the_category_says(category):
    for ann in generated(category):
        PLACEMENT[category](ann)


# ------------------------------------------------------------------------------------ determinism
def _digest(ann) -> str:
    h = hashlib.sha256(ann.vertices.tobytes() + ann.faces.tobytes())
    for t in ann.tasks.values():
        for a in t.areas:
            h.update(a.name.encode() + a.faces.tobytes() + int(a.code).to_bytes(4, "little"))
    return h.hexdigest()


@pytest.mark.parametrize("category", CATS)
def test_same_seed_same_mesh_different_seeds_differ(category):
    first = generated(category)
    again = [objects.generate(category, s) for s in (0, 7, 19)]
    for s, ann in zip((0, 7, 19), again):
        assert _digest(ann) == _digest(first[s])
    digests = {_digest(a) for a in first}
    assert len(digests) == len(first)
    v0, v1 = first[0].vertices, first[1].vertices
    assert v0.shape != v1.shape or not np.allclose(v0, v1)


# ------------------------------------------------------------------------------------ overrides
def test_overrides_fix_a_dimension_and_leave_the_others():
    base = objects.generate("bottle", 4)
    ann = objects.generate("bottle", 4, height=0.2)
    assert np.ptp(ann.vertices[:, 2]) == pytest.approx(0.2, abs=1e-9)
    d0, d1 = dims(base), dims(ann)
    assert d1["height"] == 0.2
    assert {k: v for k, v in d0.items() if k != "height"} == {k: v for k, v in d1.items() if k != "height"}


def test_bad_requests_raise_object_errors():
    from touchgrasp.errors import TouchgraspError

    with pytest.raises(TouchgraspError, match="bottle.*height.*outside"):
        objects.generate("bottle", 0, height=2.0)
    with pytest.raises(TouchgraspError, match="unknown dimension 'colour'"):
        objects.generate("bottle", 0, colour=1.0)
    with pytest.raises(TouchgraspError, match="no generator for category 'teapot'"):
        objects.generate("teapot", 0)
    with pytest.raises(TouchgraspError, match="height must be a number"):
        objects.generate("bottle", 0, height="tall")
    with pytest.raises(TouchgraspError, match="seed"):
        objects.generate("bottle", -1)


# ------------------------------------------------------------------------------------ CLI
def test_cli_list_and_generate(tmp_path: Path):
    from pxr import Usd, UsdGeom

    from touchgrasp.cli import cli

    runner = CliRunner()
    res = runner.invoke(cli, ["objects", "list"])
    assert res.exit_code == 0, res.output
    for c in CATS:
        assert c in res.output
    res = runner.invoke(cli, ["objects", "info", "bottle"])
    assert res.exit_code == 0 and "100,100,100,000,000,0|0000" in res.output and "neck_diameter" in res.output
    out = tmp_path / "out"
    res = runner.invoke(cli, ["objects", "generate", "stapler", "--count", "2", "--seed", "5", "-o", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    files = sorted(out.glob("*.usdc"))
    assert [f.name for f in files] == ["stapler_005.usdc", "stapler_006.usdc"]
    # read back with plain pxr: the head subset holds exactly the generator's head faces
    ref = objects.generate("stapler", 6)
    stage = Usd.Stage.Open(str(files[1]))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Object/Mesh"))
    assert len(mesh.GetFaceVertexCountsAttr().Get()) == ref.num_faces
    subsets = UsdGeom.Subset.GetGeomSubsets(mesh, familyName="touchgrasp:area:staple")
    by_name = {s.GetPrim().GetAttribute("touchgrasp:areaName").Get(): s for s in subsets}
    np.testing.assert_array_equal(np.asarray(by_name["head"].GetIndicesAttr().Get()), ref.task("staple").area("head").faces)
    # no silent overwrite
    res = runner.invoke(cli, ["objects", "generate", "stapler", "--count", "1", "--seed", "5", "-o", str(out), "--quiet"])
    assert res.exit_code == 2 and "exists" in res.output
    res = runner.invoke(cli, ["objects", "generate", "stapler", "--count", "1", "--seed", "5", "-o", str(out), "--force", "--quiet"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(cli, ["objects", "generate", "bottle", "-o", str(out), "--set", "height=0.2", "--quiet"])
    assert res.exit_code == 0, res.output
    stage = Usd.Stage.Open(str(out / "bottle_000.usdc"))
    pts = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/Object/Mesh")).GetPointsAttr().Get())
    assert np.ptp(pts[:, 2]) == pytest.approx(0.2, abs=1e-6)
    res = runner.invoke(cli, ["objects", "generate", "bottle", "-o", str(out), "--set", "height=9", "--force"])
    assert res.exit_code == 2 and "outside the documented range" in res.output
    res = runner.invoke(cli, ["objects", "generate", "teapot", "-o", str(out)])
    assert res.exit_code == 2 and "teapot" in res.output


# ------------------------------------------------------------------------------------ docs
def test_docs_catalogue_is_up_to_date():
    from touchgrasp.objects.render import catalogue_markdown

    root = Path(__file__).resolve().parent.parent / "docs"
    text = (root / "objects.md").read_text()
    begin, end = "<!-- catalogue: begin -->\n", "<!-- catalogue: end -->"
    section = text[text.index(begin) + len(begin) : text.index(end)]
    assert section == catalogue_markdown(), "docs/objects.md is stale: regenerate its catalogue"
    for c in CATS:
        assert (root / "img" / "objects" / f"{c}.png").is_file(), c


def test_render_draws_the_areas(tmp_path):
    pytest.importorskip("matplotlib")
    from PIL import Image

    from touchgrasp.errors import TouchgraspError
    from touchgrasp.objects.render import AREA_COLOURS, render_png

    ann = objects.generate("stapler", 0)
    out = tmp_path / "s.png"
    render_png(ann, out, size_px=200)
    img = np.asarray(Image.open(out).convert("RGB")).astype(float) / 255
    assert img.shape[:2] == (200, 200)
    # the head's colour (first functional area), darkened by shading but of the same hue
    ref = np.array([int(AREA_COLOURS[0][i : i + 2], 16) for i in (1, 3, 5)]) / 255
    px = img.reshape(-1, 3)
    scale = (px @ ref) / (ref @ ref)
    close = np.linalg.norm(px - scale[:, None] * ref, axis=1) < 0.03
    assert np.count_nonzero(close & (scale > 0.4)) > 200
    with pytest.raises(TouchgraspError, match="s.png: exists"):
        render_png(ann, out)


@pytest.mark.parametrize("category", CATS)
def test_extreme_dimensions_still_make_valid_objects(category):
    # corners of the documented ranges: every dimension at its low or high end
    ranges = objects.dimension_ranges(category)
    rng = np.random.default_rng(7)
    corners = [{k: lo for k, (lo, hi) in ranges.items()}, {k: hi for k, (lo, hi) in ranges.items()}]
    corners += [{k: (lo, hi)[int(rng.integers(2))] for k, (lo, hi) in ranges.items()} for _ in range(4)]
    lo, hi = objects.spec(category).extent
    for ov in corners:
        ann = objects.generate(category, 0, **ov)
        m = trimesh.Trimesh(ann.vertices, ann.faces, process=False)
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0, ov
        assert not ann.problems(), ann.problems()
        assert lo - 1e-6 <= float(np.ptp(ann.vertices, axis=0).max()) <= hi + 1e-6, ov
        PLACEMENT[category](ann)
        if category in MEASURED:
            got, want = MEASURED[category](ann, dims(ann))
            assert got == pytest.approx(want, abs=2e-4), ov
