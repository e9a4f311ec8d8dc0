"""Selectors against face sets worked out by hand or by brute force written here."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from touchgrasp.dataset.selectors import MeshFaces, SelectorError, select

# A unit cube centred at 0; vertex i = (x_bit + 2 y_bit + 4 z_bit) at +-0.5. Faces two per side:
# 0,1 top (+z); 2,3 bottom; 4,5 +x; 6,7 -x; 8,9 +y; 10,11 -y.
CUBE_V = np.array([(x, y, z) for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)])
CUBE_F = np.array([[4, 5, 7], [4, 7, 6], [0, 3, 1], [0, 2, 3], [1, 3, 7], [1, 7, 5],
                   [0, 4, 6], [0, 6, 2], [2, 6, 7], [2, 7, 3], [0, 1, 5], [0, 5, 4]])
TOP, BOTTOM, PX, NX, PY, NY = [0, 1], [2, 3], [4, 5], [6, 7], [8, 9], [10, 11]


def cube(**kw):
    return MeshFaces(CUBE_V.astype(float), CUBE_F, **kw)


def faces(spec, mesh):
    return np.flatnonzero(select(spec, mesh)).tolist()


def test_all_plane_box():
    m = cube()
    assert faces({"type": "all"}, m) == list(range(12))
    assert faces({"type": "plane", "point": [0, 0, 0.4], "normal": [0, 0, 1]}, m) == TOP
    assert faces({"type": "plane", "point": [0.4, 0, 0], "normal": [1, 0, 0]}, m) == PX
    # Centroids of the +y side sit at y = 0.5; a plane through them keeps them (boundary in).
    assert faces({"type": "plane", "point": [0, 0.5, 0], "normal": [0, 1, 0]}, m) == PY
    assert faces({"type": "box", "min": [-1, -1, 0.4], "max": [1, 1, 1]}, m) == TOP
    inf = float("inf")
    assert faces({"type": "box", "min": [-inf, -inf, -inf], "max": [inf, inf, -0.4]}, m) == BOTTOM


def test_vertex_membership_modes():
    m = cube()
    corner = {"type": "box", "min": [-0.6, -0.6, -0.6], "max": [-0.4, -0.4, -0.4]}
    assert faces(corner, m) == []  # no centroid near a corner
    touching_vertex_0 = [i for i, f in enumerate(CUBE_F) if 0 in f]
    assert faces({**corner, "by": "any"}, m) == touching_vertex_0
    assert faces({**corner, "by": "all"}, m) == []
    upper = {"type": "plane", "point": [0, 0, 0.5], "normal": [0, 0, 1]}
    assert faces({**upper, "by": "all"}, m) == TOP
    assert faces({**upper, "by": "any"}, m) == sorted(TOP + PX + NX + PY + NY)


def test_set_operations_and_area():
    m = cube(areas={"lid": np.isin(np.arange(12), TOP)})
    top = {"type": "plane", "point": [0, 0, 0.4], "normal": [0, 0, 1]}
    px = {"type": "plane", "point": [0.4, 0, 0], "normal": [1, 0, 0]}
    upper = {"type": "box", "min": [-1, -1, 0.0], "max": [1, 1, 1]}
    assert faces({"type": "union", "of": [top, px]}, m) == TOP + PX
    assert faces({"type": "intersection", "of": [upper, px]}, m) == [5]  # [1,7,5]: centroid z = 1/6
    assert faces({"type": "difference", "of": [upper, top]}, m) == [
        i for i in range(12) if CUBE_V[CUBE_F[i]].mean(0)[2] > 0 and i not in TOP]
    assert faces({"type": "not", "of": top}, m) == list(range(2, 12))
    assert faces({"type": "area", "name": "lid"}, m) == TOP
    with pytest.raises(SelectorError, match="no earlier area 'handle'"):
        select({"type": "area", "name": "handle"}, m)


def icosphere():
    s = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    return MeshFaces(np.asarray(s.vertices), np.asarray(s.faces)), s


def brute(mesh, pred):
    out = []
    for i, f in enumerate(mesh.faces):
        c = sum(mesh.vertices[j] for j in f) / 3.0
        if pred(c):
            out.append(i)
    return out


def test_sphere_and_cylinder_brute_force():
    m, _ = icosphere()
    c = np.array([0.3, -0.2, 0.8])
    got = faces({"type": "sphere", "center": c.tolist(), "radius": 0.5}, m)
    assert got and got == brute(m, lambda p: np.sqrt(((p - c) ** 2).sum()) <= 0.5)

    def in_cyl(p):  # axis along y from y=-0.5 to 0.5, radius 0.4 about (x, z) = (0, 0)
        return -0.5 <= p[1] <= 0.5 and np.hypot(p[0], p[2]) <= 0.4

    # The sphere's surface is at distance ~1, so no centroid is within this cylinder ...
    assert faces({"type": "cylinder", "start": [0, -0.5, 0], "end": [0, 0.5, 0], "radius": 0.4}, m) == []
    # ... while a long thin one along y through the whole sphere picks both poles' caps.
    got = faces({"type": "cylinder", "start": [0, -2, 0], "end": [0, 2, 0], "radius": 0.4}, m)
    assert got == brute(m, lambda p: -2 <= p[1] <= 2 and np.hypot(p[0], p[2]) <= 0.4)
    assert got and all(abs(m.centroids[i][1]) > 0.8 for i in got)
    assert not [i for i in got if in_cyl(m.centroids[i])]


def test_oriented_box_brute_force():
    m, _ = icosphere()
    a = np.deg2rad(30.0)
    # Box axes: x' = (cos a, sin a, 0), y' = (-sin a, cos a, 0), z' = z.
    xp = np.array([np.cos(a), np.sin(a), 0.0])
    yp = np.array([-np.sin(a), np.cos(a), 0.0])
    size = np.array([2.5, 0.6, 2.5])

    def inside(p):
        return abs(p @ xp) <= size[0] / 2 and abs(p @ yp) <= size[1] / 2 and abs(p[2]) <= size[2] / 2

    want = brute(m, inside)
    assert want
    by_euler = {"type": "oriented_box", "center": [0, 0, 0], "size": size.tolist(), "rotate_deg": [0, 0, 30]}
    by_axes = {"type": "oriented_box", "center": [0, 0, 0], "size": size.tolist(),
               "axes": [xp.tolist(), yp.tolist(), [0, 0, 1]]}
    assert faces(by_euler, m) == want
    assert faces(by_axes, m) == want
    with pytest.raises(SelectorError, match="orthogonal"):
        select({**by_axes, "axes": [[1, 0, 0], [1, 1, 0], [0, 0, 1]]}, m)


def two_cubes():
    v = np.concatenate([CUBE_V, CUBE_V + [3.0, 0, 0]])
    f = np.concatenate([CUBE_F, CUBE_F + 8])
    return MeshFaces(v.astype(float), f)


def test_connected_components():
    m = two_cubes()
    assert faces({"type": "component", "seed": [3.2, 0, 0.6]}, m) == list(range(12, 24))
    assert faces({"type": "component", "seed": [-1, 0, 0]}, m) == list(range(12))
    assert faces({"type": "component", "rank": 0}, m) == list(range(12))  # equal area: lower id
    assert faces({"type": "component", "rank": 1}, m) == list(range(12, 24))
    # Within the upper half only, the top and sides of one cube stay connected through edges.
    upper = {"type": "box", "min": [-9, -9, 0.0], "max": [9, 9, 9]}
    got = faces({"type": "component", "seed": [0, 0, 1], "within": upper}, m)
    assert got == [i for i in range(12) if m.centroids[i][2] > 0]
    with pytest.raises(SelectorError, match="2 components"):
        select({"type": "component", "rank": 2}, m)
    with pytest.raises(SelectorError, match="exactly one"):
        select({"type": "component", "rank": 0, "seed": [0, 0, 0]}, m)


def test_region_growing():
    m = cube()
    assert faces({"type": "grow", "seeds": [[0.1, 0.1, 0.5]], "max_angle_deg": 30}, m) == TOP
    assert faces({"type": "grow", "seeds": [[0.1, 0.1, 0.5]], "max_angle_deg": 100}, m) == list(range(12))
    two = {"type": "grow", "seeds": [[0, 0, 0.5], [0.5, 0, 0]], "max_angle_deg": 30}
    assert faces(two, m) == TOP + PX
    cyl = trimesh.creation.cylinder(radius=0.5, height=2.0, sections=24)
    cm = MeshFaces(np.asarray(cyl.vertices), np.asarray(cyl.faces))
    # Adjacent wall faces turn by 15 degrees; the caps meet the wall at 90.
    wall = [i for i, n in enumerate(cyl.face_normals) if abs(n[2]) < 0.5]
    got = faces({"type": "grow", "seeds": [[0.5, 0, 0]], "max_angle_deg": 20}, cm)
    assert got == wall
    # From the seed's normal only faces within 50 degrees of it: 7 wall sections of 24.
    seed_ref = faces({"type": "grow", "seeds": [[0.5, 0, 0]], "max_angle_deg": 50,
                      "reference": "seed"}, cm)
    n0 = cyl.face_normals[cm.nearest_face(np.array([0.5, 0, 0]))]
    assert seed_ref == [i for i in wall if cyl.face_normals[i] @ n0 >= np.cos(np.deg2rad(50))
                        and i in got]
    limited = faces({"type": "grow", "seeds": [[0.5, 0, 0]], "max_angle_deg": 20,
                     "max_distance": 0.6}, cm)
    assert limited == [i for i in wall if np.linalg.norm(cm.centroids[i] - [0.5, 0, 0]) <= 0.6]


def test_nearest_faces():
    m, _ = icosphere()
    pts = np.array([[0.13, 0.07, 1.2], [1.1, 0.23, 0.05]])
    d = np.array([[np.sqrt(((c - p) ** 2).sum()) for c in m.centroids] for p in pts])
    assert faces({"type": "nearest", "points": pts.tolist()}, m) == sorted(set(d.argmin(1)))
    want3 = sorted({int(i) for row in d for i in np.argsort(row)[:3]})
    assert faces({"type": "nearest", "points": pts.tolist(), "count": 3}, m) == want3
    assert faces({"type": "nearest", "points": pts.tolist(), "radius": 0.4}, m) == sorted(
        set(np.flatnonzero((d <= 0.4).any(0))))


def test_label_files(tmp_path):
    m = cube(base_dir=tmp_path)
    np.save(tmp_path / "lab.npy", np.array([0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5]))
    assert faces({"type": "labels", "file": "lab.npy", "values": [2, 5]}, m) == PX + NY
    header = "\n".join([
        "ply", "format ascii 1.0", "element vertex 8", "property float x", "property float y",
        "property float z", "element face 12", "property list uchar int vertex_indices",
        "property int part", "end_header"])
    rows = [" ".join(map(str, v)) for v in CUBE_V]
    rows += [f"3 {a} {b} {c} {7 if i in (8, 9) else 0}" for i, (a, b, c) in enumerate(CUBE_F)]
    (tmp_path / "lab.ply").write_text(header + "\n" + "\n".join(rows) + "\n")
    assert faces({"type": "labels", "file": "lab.ply", "property": "part", "values": [7]}, m) == PY
    with pytest.raises(SelectorError, match="no face property 'label'"):
        select({"type": "labels", "file": "lab.ply", "values": [7]}, m)
    np.save(tmp_path / "short.npy", np.zeros(5, int))
    with pytest.raises(SelectorError, match="5 labels for 12 faces"):
        select({"type": "labels", "file": "short.npy", "values": [0]}, m)
    with pytest.raises(SelectorError, match="does not exist"):
        select({"type": "labels", "file": "absent.npy", "values": [0]}, m)


def test_malformed_selectors():
    m = cube()
    with pytest.raises(SelectorError, match="unknown selector type 'blob'"):
        select({"type": "blob"}, m)
    with pytest.raises(SelectorError, match="unknown parameter.*radiu"):
        select({"type": "sphere", "center": [0, 0, 0], "radiu": 1}, m)
    with pytest.raises(SelectorError, match="'center' must be a list of 3 numbers"):
        select({"type": "sphere", "center": [0, 0], "radius": 1}, m)
    with pytest.raises(SelectorError, match="needs 'radius'"):
        select({"type": "sphere", "center": [0, 0, 0]}, m)
    with pytest.raises(SelectorError, match="exceeds"):
        select({"type": "box", "min": [1, 0, 0], "max": [0, 1, 1]}, m)
    with pytest.raises(SelectorError, match="needs 'of'"):
        select({"type": "union", "of": []}, m)
