"""Parts, keypoints, surface samples, contact candidates and self-collision spheres, checked
against the collision geometry read back from the shipped URDF with xml.etree and signed
distances written here."""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch

from touchgrasp.codes import PARTS
from touchgrasp.hand import HandModel, shadow_urdf_path

PART_LINK = {
    "thumb_distal": "thdistal", "thumb_middle": "thmiddle", "thumb_proximal": "thproximal",
    "index_distal": "ffdistal", "index_middle": "ffmiddle", "index_proximal": "ffproximal",
    "middle_distal": "mfdistal", "middle_middle": "mfmiddle", "middle_proximal": "mfproximal",
    "ring_distal": "rfdistal", "ring_middle": "rfmiddle", "ring_proximal": "rfproximal",
    "little_distal": "lfdistal", "little_middle": "lfmiddle", "little_proximal": "lfproximal",
    "palm": "palm",
}  # fmt: skip


def _rpy(r, p, y):
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _read_collision(path):
    """link -> list of (kind, params, R, t) from <collision> elements."""
    out = {}
    for link in ET.parse(path).getroot().findall("link"):
        for col in link.findall("collision"):
            o = col.find("origin")
            xyz = np.array([float(v) for v in o.get("xyz").split()])
            rpy = [float(v) for v in o.get("rpy").split()]
            g = col.find("geometry")[0]
            out.setdefault(link.get("name"), []).append((g.tag, dict(g.attrib), _rpy(*rpy), xyz))
    return out


def _sdf(shapes, p):
    """Signed distance (negative inside) of link-frame points [N,3] to a union of URDF shapes."""
    best = np.full(len(p), np.inf)
    for kind, a, R, t in shapes:
        x = (p - t) @ R  # into the shape frame
        if kind == "sphere":
            d = np.linalg.norm(x, axis=1) - float(a["radius"])
        elif kind == "cylinder":
            r, h = float(a["radius"]), float(a["length"])
            w = np.stack((np.hypot(x[:, 0], x[:, 1]) - r, np.abs(x[:, 2]) - h / 2), 1)
            d = np.minimum(w.max(1), 0) + np.linalg.norm(np.maximum(w, 0), axis=1)
        elif kind == "box":
            half = np.array([float(v) for v in a["size"].split()]) / 2
            w = np.abs(x) - half
            d = np.minimum(w.max(1), 0) + np.linalg.norm(np.maximum(w, 0), axis=1)
        else:
            raise AssertionError(kind)
        best = np.minimum(best, d)
    return best


@pytest.fixture(scope="module")
def model():
    return HandModel.shadow(dtype=torch.float64)


@pytest.fixture(scope="module")
def shapes():
    return _read_collision(shadow_urdf_path())


def _local(model, st, points, links):
    """World points of batch element 0 back into their link frames."""
    P = st.link_poses[0].numpy()
    R, t = P[links, :3, :3], P[links, :3, 3]
    return np.einsum("nji,nj->ni", R, points - t)


def test_parts_map_to_links(model):
    assert model.parts == PARTS
    for part, link in PART_LINK.items():
        assert model.part_links[part][0] == link
        assert model.link_names[int(model.keypoint_link[PARTS.index(part)])] == link


def test_keypoints_on_palmar_surface(model, shapes):
    q = model.random_q(3, seed=0)
    st = model.forward(q)
    kp = st.keypoints[0].numpy()
    nrm = st.keypoint_normals[0].numpy()
    links = model.keypoint_link.numpy()
    local = _local(model, st, kp, links)
    P = st.link_poses[0].numpy()
    local_n = np.einsum("nji,nj->ni", P[links, :3, :3], nrm)
    for k, part in enumerate(PARTS):
        s = shapes[PART_LINK[part]]
        d = _sdf(s, local[k : k + 1])[0]
        assert abs(d) <= 2e-3, (part, d)
        # the normal points out of the link: 3 mm along it is outside, 3 mm against it inside
        assert _sdf(s, local[k : k + 1] + 3e-3 * local_n[k])[0] > 1.5e-3, part
        assert _sdf(s, local[k : k + 1] - 3e-3 * local_n[k])[0] < 0, part
        # palmar side: -y of every finger link and of the palm (see the next test)
        assert local_n[k] @ np.array([0.0, -1.0, 0.0]) > 0.95, part


def test_minus_y_is_the_palmar_side():
    """Flexion drives fingertips towards -y of the palm and of each phalanx, so the pads
    (keypoints) on -y face the object held in the hand."""
    m = HandModel.shadow(dtype=torch.float64, num_surface_points=64)
    j = m.joint_names
    q0 = torch.zeros(1, 22, dtype=torch.float64)
    for joint, tip, frame in (("FFJ3", "fftip", "palm"), ("MFJ2", "mftip", "mfproximal"),
                              ("LFJ1", "lftip", "lfmiddle"), ("THJ1", "thtip", "thmiddle"),
                              ("THJ2", "thtip", "thhub")):  # fmt: skip
        q1 = q0.clone()
        q1[0, j.index(joint)] = 0.3
        a, b = m.forward(q0), m.forward(q1)
        frame_pose = a.link_pose(frame)[0]
        move = frame_pose[:3, :3].T @ (b.link_pose(tip)[0, :3, 3] - a.link_pose(tip)[0, :3, 3])
        assert move[1] < -0.005, (joint, move)


def test_surface_samples_lie_on_collision_surface(model, shapes):
    assert model.num_surface_points == 1024
    st = model.forward(model.random_q(2, seed=1))
    pts = st.surface_points[1].numpy()
    nrm = st.surface_normals[1].numpy()
    links = model.surface_link.numpy()
    P = st.link_poses[1].numpy()
    local = np.einsum("nji,nj->ni", P[links, :3, :3], pts - P[links, :3, 3])
    local_n = np.einsum("nji,nj->ni", P[links, :3, :3], nrm)
    for li in np.unique(links):
        sel = links == li
        s = shapes[model.link_names[li]]
        d = _sdf(s, local[sel])
        assert np.abs(d).max() < 1e-6, model.link_names[li]  # on the union's surface, not buried
        # normals point outwards (a few samples sit in concave corners between palm boxes)
        assert (_sdf(s, local[sel] + 1e-3 * local_n[sel]) > 5e-4).mean() > 0.95
    # every link with geometry except forearm and wrist is sampled; parts follow the links
    sampled = {model.link_names[i] for i in np.unique(links)}
    assert sampled == set(shapes) - {"forearm", "wrist"}
    part = model.surface_part.numpy()
    for i, li in enumerate(links):
        name = model.link_names[li]
        expect = "palm" if name in ("palm", "lfmetacarpal") else next(p for p, lk in PART_LINK.items() if lk == name)
        assert PARTS[part[i]] == expect


def test_surface_samples_cover_the_surface(model, shapes):
    """Dense random points on the palm's collision surface are all near some sample."""
    rng = np.random.default_rng(0)
    li = model.link_index("palm")
    st = model.forward(torch.zeros(1, 22, dtype=torch.float64))
    samples = st.surface_points[0].numpy()[model.surface_link.numpy() == li]
    probe = rng.uniform([-0.04, -0.03, -0.02], [0.045, 0.03, 0.095], size=(20000, 3))
    d = _sdf(shapes["palm"], probe)
    probe = probe[np.abs(d) < 5e-4]
    gap = np.min(np.linalg.norm(probe[:, None] - samples[None], axis=2), axis=1).max()
    assert gap < 0.012


def test_surface_samples_deterministic_and_seeded():
    from touchgrasp.hand import model as model_module

    a = HandModel.shadow(num_surface_points=128, seed=3)
    model_module._POINTS_CACHE.clear()  # sample again rather than share the first result
    b = HandModel.shadow(num_surface_points=128, seed=3)
    c = HandModel.shadow(num_surface_points=128, seed=4)
    q = torch.zeros(1, 22)
    pa, pb, pc = (m.forward(q).surface_points for m in (a, b, c))
    assert pa.shape == (1, 128, 3) and torch.equal(pa, pb) and not torch.equal(pa, pc)
    assert HandModel.shadow(num_surface_points=100).num_surface_points == 100


def test_contact_candidates(model, shapes):
    st = model.forward(model.random_q(1, seed=2))
    part = model.contact_part.numpy()
    assert list(np.unique(part)) == list(range(16)) and (np.diff(part) >= 0).all()
    assert (np.bincount(part)[:15] == 12).all() and np.bincount(part)[15] == 32
    links = model.contact_link.numpy()
    local = _local(model, st, st.contact_points[0].numpy(), links)
    P = st.link_poses[0].numpy()
    local_n = np.einsum("nji,nj->ni", P[links, :3, :3], st.contact_normals[0].numpy())
    for i in range(len(part)):
        s = shapes[model.link_names[links[i]]]
        assert abs(_sdf(s, local[i : i + 1])[0]) < 1e-6
        # palmar-facing, or the very tip of a distal phalanx
        assert -local_n[i, 1] >= 0.25 or (PARTS[part[i]].endswith("distal") and local_n[i, 2] >= 0.7)


def test_part_candidate_table_holds_each_parts_candidates(model):
    table, has = model.part_candidate_table()
    part = model.contact_part.numpy()
    t = table.numpy()
    assert t.shape == (16, np.bincount(part).max()) and has.all()
    for j in range(16):
        # every candidate of the part, and nothing else (the padding repeats one of them)
        assert set(t[j]) == set(np.flatnonzero(part == j).tolist())
        assert t[j, 0] == np.flatnonzero(part == j)[0]


def test_self_collision_spheres(model, shapes):
    st = model.forward(torch.zeros(1, 22, dtype=torch.float64))
    links = model.sphere_link.numpy()
    local = _local(model, st, st.sphere_centers[0].numpy(), links)
    r = model.sphere_radii.numpy()
    for i in range(len(r)):
        # each sphere lies inside its link's geometry
        assert _sdf(shapes[model.link_names[links[i]]], local[i : i + 1])[0] <= -r[i] + 1e-9
    pairs = model.self_collision_pairs.numpy()
    la, lb = links[pairs[:, 0]], links[pairs[:, 1]]
    assert (la != lb).all()
    names = {(model.link_names[a], model.link_names[b]) for a, b in zip(la, lb)}
    names |= {(b, a) for a, b in names}
    for a, b in (("palm", "ffproximal"), ("ffproximal", "ffmiddle"), ("thproximal", "thmiddle"),
                 ("palm", "thproximal"), ("lfmetacarpal", "lfproximal")):  # fmt: skip
        assert (a, b) not in names  # neighbours (through geometry-less knuckles) are skipped
    for a, b in (("ffdistal", "thdistal"), ("palm", "ffdistal"), ("ffproximal", "mfproximal"), ("thdistal", "mfmiddle")):
        assert (a, b) in names
    assert st.self_penetration().item() == 0.0


def test_self_penetration_against_brute_force(model):
    q = model.random_q(16, seed=5)
    j = model.joint_names
    q[:8, j.index("FFJ4")], q[:8, j.index("MFJ4")] = 0.349, -0.349  # index and middle crossed
    for name in ("FFJ3", "FFJ2", "FFJ1", "MFJ3", "MFJ2", "MFJ1"):
        q[:8, j.index(name)] = 0.0
    st = model.forward(q)
    c = st.sphere_centers.numpy()
    r = model.sphere_radii.numpy()
    expect = np.zeros(16)
    for a, b in model.self_collision_pairs.numpy():
        expect += np.maximum(r[a] + r[b] - np.linalg.norm(c[:, a] - c[:, b], axis=1), 0)
    np.testing.assert_allclose(st.self_penetration().numpy(), expect, atol=1e-12)
    assert (expect[:8] > 1e-3).all()


def test_named_poses_without_self_collision(model):
    for name in model.named_pose_names:
        assert model.forward(model.named_pose(name)[None]).self_penetration().item() < 1e-9, name
    st = model.forward(model.named_pose("pinch")[None])
    kp = st.keypoints[0]
    assert (kp[PARTS.index("thumb_distal")] - kp[PARTS.index("index_distal")]).norm() < 0.01


def test_collision_geometry_and_meshes(model, shapes):
    prims = model.collision_geometry()
    assert {p.link for p in prims} == set(shapes)
    kinds = {p.kind for p in prims}
    assert kinds <= {"box", "sphere", "capsule", "cylinder"}
    for name, m in model.link_meshes().items():
        # mesh vertices lie on the link's primitives: on or inside the union, mostly on it
        d = _sdf(shapes[name], np.asarray(m.vertices))
        assert d.max() < 1e-6 and (np.abs(d) < 1e-6).mean() > 0.5, name
    mesh = model.hand_mesh(model.named_pose("open"))
    assert mesh.bounds[1][2] > 0.2  # fingertips above the palm
    st = model.forward(model.named_pose("open")[None])
    tip = st.link_pose("mftip")[0, :3, 3].numpy()
    assert np.linalg.norm(mesh.vertices - tip, axis=1).min() < 0.01


def test_primitives_are_sized_to_the_real_hand(shadow_urdf_reference, shapes):
    """Surface samples of the reference hand's meshes lie on (phalanges) or inside (palm) the
    shipped primitives, read back from the shipped URDF."""
    import trimesh

    ref = ET.parse(shadow_urdf_reference).getroot()
    frames = {}  # link frames of the reference at q = 0, in the palm frame, for the metacarpal
    for j in ref.findall("joint"):
        if j.find("child").get("link") == "lfmetacarpal":
            o = j.find("origin")
            T = np.eye(4)
            T[:3, :3] = _rpy(*[float(v) for v in o.get("rpy").split()])
            T[:3, 3] = [float(v) for v in o.get("xyz").split()]
            frames["lfmetacarpal"] = T
    palm_shapes = list(shapes["palm"])
    for kind, a, R, t in shapes["lfmetacarpal"]:
        T = frames["lfmetacarpal"]
        palm_shapes.append((kind, a, T[:3, :3] @ R, T[:3, :3] @ t + T[:3, 3]))
    for link in ref.findall("link"):
        name = link.get("name")
        vis = [v for v in link.findall("visual") if v.find("geometry")[0].tag == "mesh"]
        if name not in PART_LINK.values() or not vis:
            continue
        g, o = vis[0].find("geometry")[0], vis[0].find("origin")
        mesh = trimesh.load(shadow_urdf_reference.parent / g.get("filename"), force="mesh")
        pts, _ = trimesh.sample.sample_surface(mesh, 2000, seed=0)
        pts = pts * np.array([float(v) for v in g.get("scale", "1 1 1").split()])
        R = _rpy(*[float(v) for v in o.get("rpy", "0 0 0").split()]) if o is not None else np.eye(3)
        t = np.array([float(v) for v in o.get("xyz", "0 0 0").split()]) if o is not None else np.zeros(3)
        pts = pts @ R.T + t
        if name == "palm":
            d = _sdf(palm_shapes, pts)
            assert (d > 2e-3).mean() < 0.05, name
        else:
            d = np.abs(_sdf(shapes[name], pts))
            assert np.percentile(d, 90) < 3e-3, (name, np.percentile(d, 90))
