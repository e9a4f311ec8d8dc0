"""Recipes: areas in order, take_from, the code-0 rest, units and pose, errors with lines, and
the committed YCB recipes."""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest
import trimesh

from touchgrasp.codes import SemanticCode
from touchgrasp.dataset import load, save
from touchgrasp.dataset.recipes import RecipeError, annotate, area_table
from touchgrasp.paths import _repo_root

RECIPES = sorted((_repo_root() / "annotations" / "recipes" / "ycb").glob("*.toml"))

# Unit cube in millimetres, centre (1000, 0, 0): top faces z = 500 mm.
CUBE_V = np.array([(x, y, z) for z in (-500, 500) for y in (-500, 500) for x in (500, 1500)], float)
CUBE_F = np.array([[4, 5, 7], [4, 7, 6], [0, 3, 1], [0, 2, 3], [1, 3, 7], [1, 7, 5],
                   [0, 4, 6], [0, 6, 2], [2, 6, 7], [2, 7, 3], [0, 1, 5], [0, 5, 4]])
TOP, BOTTOM, PX, NX = [0, 1], [2, 3], [4, 5], [6, 7]


@pytest.fixture
def workdir(tmp_path):
    trimesh.Trimesh(CUBE_V, CUBE_F, process=False).export(tmp_path / "cube.ply")
    return tmp_path


def write(folder: Path, text: str, name="r.toml") -> Path:
    p = folder / name
    p.write_text(textwrap.dedent(text).lstrip())
    return p


BASE = """
    name = "cube1"
    category = "box"
    [mesh]
    path = "cube.ply"
    units = "mm"
    center = "bbox"
"""


def test_areas_order_rest_and_codes(workdir):
    r = write(workdir, BASE + """
        [tasks.use]
        rest = "other"

        [[tasks.use.areas]]
        name = "lid"
        code = "100,100,000,000,000,0|1000"
        select = { type = "plane", point = [0, 0, 0.4], normal = [0, 0, 1] }

        [[tasks.use.areas]]
        name = "upper half"
        parts = ["palm"]
        intentions = ["firmly_touch"]
        select = { type = "box", min = [-1, -1, 0], max = [1, 1, 1] }

        [[tasks.lift.areas]]
        name = "sides"
        code = 16
        select = { type = "not", of = { type = "union", of = [
            { type = "plane", point = [0, 0, 0.4], normal = [0, 0, 1] },
            { type = "plane", point = [0, 0, -0.4], normal = [0, 0, -1] } ] } }
    """)
    ann = annotate(r)
    assert ann.name == "cube1" and ann.category == "box"
    # Millimetres to metres, then centred on the bounding box.
    np.testing.assert_allclose(ann.vertices, (CUBE_V - [1000, 0, 0]) / 1000)
    use = ann.task("use")
    assert [a.name for a in use.areas] == ["lid", "upper half", "other"]
    assert use.areas[0].faces.tolist() == TOP
    upper = [i for i in range(12) if (CUBE_V[CUBE_F[i]][:, 2].mean()) > 0 and i not in TOP]
    assert use.areas[1].faces.tolist() == upper  # the lid keeps its faces (no take_from)
    assert use.areas[1].code == SemanticCode.from_parts(["palm"], ["firmly_touch"])
    assert use.areas[2].code.is_empty
    assert sorted(use.areas[2].faces.tolist()) == sorted(set(range(12)) - set(TOP) - set(upper))
    lift = ann.task("lift")
    assert int(lift.areas[0].code) == 16 and lift.areas[1].name == "rest"
    assert lift.areas[0].faces.tolist() == list(range(4, 12))
    assert lift.areas[1].faces.tolist() == TOP + BOTTOM
    assert ann.metadata["mesh_source"] == "cube.ply" and ann.metadata["recipe"] == "r.toml"
    rows = area_table(ann)
    assert abs(sum(r["share"] for r in rows if r["task"] == "use") - 1.0) < 1e-12
    assert rows[0]["faces"] == 2 and abs(rows[0]["share"] - 1 / 6) < 1e-12


def test_take_from_moves_faces(workdir):
    r = write(workdir, BASE + """
        [[tasks.use.areas]]
        name = "upper"
        parts = ["palm"]
        select = { type = "box", min = [-1, -1, 0], max = [1, 1, 1] }

        [[tasks.use.areas]]
        name = "lid"
        parts = ["thumb_distal"]
        take_from = ["upper"]
        select = { type = "plane", point = [0, 0, 0.4], normal = [0, 0, 1] }
    """)
    use = annotate(r).task("use")
    assert use.areas[1].faces.tolist() == TOP
    assert not set(use.areas[0].faces.tolist()) & set(TOP)


def test_pose_normalisation(tmp_path):
    # A box 0.3 x 0.1 x 0.05 with its long side along y, rotated 30 degrees about z.
    box = trimesh.creation.box((0.1, 0.3, 0.05))
    a = np.deg2rad(30)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    v = box.vertices @ R.T + [0.5, 0.2, 0.1]
    trimesh.Trimesh(v, box.faces, process=False).export(tmp_path / "box.stl")
    areas = """
        [[tasks.use.areas]]
        name = "all"
        code = 0
        select = { type = "all" }
    """
    for align in ("principal", "principal_z"):
        r = write(tmp_path, f"""
            category = "box"
            [mesh]
            path = "box.stl"
            align = "{align}"
            center = "bbox"
        """ + areas, f"{align}.toml")
        out = annotate(r).vertices
        ext = out.max(0) - out.min(0)
        # STL stores float32: micrometre-level agreement is what the file can give.
        np.testing.assert_allclose(ext, [0.3, 0.1, 0.05], atol=1e-6)
        np.testing.assert_allclose(0.5 * (out.max(0) + out.min(0)), 0, atol=1e-12)
    r = write(tmp_path, """
        category = "box"
        [mesh]
        path = "box.stl"
        scale = 2.0
        rotate_deg = [0, 0, -30]
        translate = [0, 0, 1]
    """ + areas, "rot.toml")
    out = annotate(r).vertices
    ext = out.max(0) - out.min(0)
    np.testing.assert_allclose(ext, [0.2, 0.6, 0.1], atol=1e-6)


ERRORS = [
    ("selects nothing", """
        [[tasks.use.areas]]
        name = "ghost"
        code = 0
        select = { type = "sphere", center = [5, 5, 5], radius = 0.1 }
    """, r"r\.toml:8: task 'use', area 'ghost': selector selects nothing: sphere"),
    ("unknown part", """
        [[tasks.use.areas]]
        name = "lid"
        parts = ["thumb_tip"]
        select = { type = "all" }
    """, r"r\.toml:8: task 'use', area 'lid': unknown hand part 'thumb_tip'"),
    ("unknown intention", """
        [[tasks.use.areas]]
        name = "a"
        code = 0
        select = { type = "box", min = [-1, -1, -1], max = [0, 1, 1] }

        [[tasks.use.areas]]
        name = "lid"
        intentions = ["squeeze"]
        select = { type = "all" }
    """, r"r\.toml:13: task 'use', area 'lid': unknown intention 'squeeze'"),
    ("bad code text", """
        [[tasks.use.areas]]
        name = "lid"
        code = "1,0|1"
        select = { type = "all" }
    """, r"r\.toml:8: task 'use', area 'lid': malformed code text"),
    ("already taken", """
        [[tasks.use.areas]]
        name = "all"
        code = 0
        select = { type = "all" }

        [[tasks.use.areas]]
        name = "lid"
        code = 0
        select = { type = "plane", point = [0, 0, 0.4], normal = [0, 0, 1] }
    """, r"r\.toml:13: task 'use', area 'lid': every face it selects belongs to earlier area\(s\) \['all'\]"),
    ("bad take_from", """
        [[tasks.use.areas]]
        name = "lid"
        code = 0
        take_from = ["handle"]
        select = { type = "all" }
    """, r"area 'lid': take_from names 'handle', not an earlier area"),
    ("bad selector", """
        [[tasks.use.areas]]
        name = "lid"
        code = 0
        select = { type = "sphere", centre = [0, 0, 0], radius = 1 }
    """, r"r\.toml:8: task 'use', area 'lid': sphere selector: unknown parameter\(s\) centre"),
    ("no select", """
        [[tasks.use.areas]]
        name = "lid"
        code = 0
    """, r"area 'lid': an area needs a 'select' selector"),
]


@pytest.mark.parametrize("case,areas,message", ERRORS, ids=[e[0] for e in ERRORS])
def test_recipe_errors_name_the_line(workdir, case, areas, message):
    r = write(workdir, BASE + areas)
    with pytest.raises(RecipeError, match=message):
        annotate(r)


def test_file_level_errors(workdir):
    r = write(workdir, BASE.replace("cube.ply", "missing.obj") + """
        [[tasks.use.areas]]
        name = "all"
        code = 0
        select = { type = "all" }
    """)
    with pytest.raises(RecipeError, match=r"r\.toml:4: mesh file 'missing.obj' does not exist"):
        annotate(r)
    r = write(workdir, BASE.replace('"box"', '"spaceship"') + "[[tasks.use.areas]]\nname='a'\ncode=0\nselect={type='all'}\n")
    with pytest.raises(RecipeError, match=r"r\.toml:2: unknown category 'spaceship'"):
        annotate(r)
    r = write(workdir, BASE.replace('category = "box"', '') + "[[tasks.use.areas]]\nname='a'\ncode=0\nselect={type='all'}\n")
    with pytest.raises(RecipeError, match=r"r\.toml: no 'category' key"):
        annotate(r)
    r = write(workdir, BASE + "colour = 'red'\n[[tasks.use.areas]]\nname='a'\ncode=0\nselect={type='all'}\n")
    with pytest.raises(RecipeError, match=r"r\.toml:7: \[mesh\]: unknown key\(s\) colour"):
        annotate(r)
    r = write(workdir, "category = \n")
    with pytest.raises(RecipeError, match=r"r\.toml:1: not valid TOML"):
        annotate(r)
    with pytest.raises(RecipeError, match="no such recipe file"):
        annotate(workdir / "absent.toml")
    r = write(workdir, BASE.replace("cube.ply", "ycb:no_such_object") + "[[tasks.use.areas]]\nname='a'\ncode=0\nselect={type='all'}\n")
    with pytest.raises(RecipeError, match=r"mesh 'ycb:no_such_object'.*does not exist"):
        annotate(r, ycb_root=workdir)


def test_at_least_ten_ycb_recipes():
    assert len(RECIPES) >= 10


@pytest.mark.parametrize("recipe", RECIPES, ids=[p.stem for p in RECIPES])
def test_ycb_recipe_builds_and_round_trips(recipe, ycb_root, tmp_path):
    ann = annotate(recipe, ycb_root=ycb_root)
    assert ann.name == recipe.stem and ann.license.startswith("CC-BY-4.0")
    assert not ann.problems()
    tri = ann.vertices[ann.faces]
    w = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    for task in ann.tasks.values():
        functional = [a for a in task.areas if not a.code.is_empty]
        assert functional, f"{recipe.name}: task {task.name} has no functional area"
        for a in functional:
            share = w[a.faces].sum() / w.sum()
            assert 0.01 < share < 0.9, f"{recipe.name}: {task.name}/{a.name} covers {share:.1%}"
    back = load(save(ann, tmp_path / f"{ann.name}.usdc"))
    assert [a.name for a in back.task().areas] == [a.name for a in ann.task().areas]


def test_drill_codes_follow_the_issue(ycb_root):
    ann = annotate(_repo_root() / "annotations/recipes/ycb/035_power_drill.toml", ycb_root=ycb_root)
    use = ann.task("use")
    trigger, handle = use.area("trigger"), use.area("handle")
    assert trigger.code == SemanticCode.from_parts(["index_distal"], ["press"])
    assert handle.code.touches("palm") and handle.code.intends("firmly_touch")
    assert not handle.code.touches("index_distal")
    assert {"thumb_distal", "middle_distal", "ring_distal", "little_distal"} <= set(handle.code.parts)
    # The trigger sits between the handle and the chuck side, right next to the handle.
    c = ann.vertices[ann.faces].mean(1)
    assert c[trigger.faces][:, 1].mean() < c[handle.faces][:, 1].mean()


YAML = """
category: box
mesh:
  path: cube.ply
  units: mm
  center: bbox
tasks:
  use:
    rest: other
    areas:
      - name: lid
        parts: [thumb_distal]
        intentions: [press]
        select: {type: plane, point: [0, 0, 0.4], normal: [0, 0, 1]}
      - name: side
        code: 16
        select: {type: box, min: [0.4, -1, -1], max: [1, 1, 1]}
"""


def test_yaml_recipe_matches_toml(workdir):
    y = workdir / "cube.yaml"
    y.write_text(YAML.lstrip())
    t = write(workdir, BASE + """
        [tasks.use]
        rest = "other"
        [[tasks.use.areas]]
        name = "lid"
        parts = ["thumb_distal"]
        intentions = ["press"]
        select = { type = "plane", point = [0, 0, 0.4], normal = [0, 0, 1] }
        [[tasks.use.areas]]
        name = "side"
        code = 16
        select = { type = "box", min = [0.4, -1, -1], max = [1, 1, 1] }
    """, "cube.toml")
    a, b = annotate(y), annotate(t)
    assert [(x.name, int(x.code), x.faces.tolist()) for x in a.task("use").areas] == [
        (x.name, int(x.code), x.faces.tolist()) for x in b.task("use").areas]
    assert a.task("use").areas[1].faces.tolist() == PX
    y.write_text(YAML.lstrip().replace("[thumb_distal]", "[thumb_tip]"))
    with pytest.raises(RecipeError, match=r"cube\.yaml:10: task 'use', area 'lid': unknown hand part"):
        annotate(y)
    y.write_text("category: [unclosed\n")
    with pytest.raises(RecipeError, match=r"cube\.yaml:2: not valid YAML"):
        annotate(y)
