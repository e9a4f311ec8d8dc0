"""SAPIEN execution of single grasps (touchgrasp.sim): physics checked on a hand-made bottle grasp.

The grasp below was made by hand for the procedural bottle: the bottle lies across the palm
(its axis along the palm's x, away from the thumb), the palm touches its body and the four
fingers wrap around it. References are independent of touchgrasp.sim: trimesh volumes, the
analytic normal of a cylinder, rigid-motion arithmetic.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("sapien")
pytest.importorskip("coacd")

from touchgrasp import objects  # noqa: E402
from touchgrasp.codes import PARTS  # noqa: E402

BOTTLE = dict(height=0.16, diameter=0.055)
# Object frame -> palm frame: the bottle's axis (object z) along the palm's -x, object x along
# the palm's -y (out of the palm, on the palmar side).
R_PALM_FROM_OBJECT = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
OBJECT_IN_PALM = np.array([-0.05, -0.04, 0.06])  # the bottle's origin in the palm frame, m
FINGERS = {
    "FFJ3": 1.23, "FFJ2": 0.59, "FFJ1": 1.55,
    "MFJ3": 1.20, "MFJ2": 0.58, "MFJ1": 1.55,
    "RFJ3": 1.21, "RFJ2": 0.47, "RFJ1": 1.55,
    "LFJ3": 1.15, "LFJ2": 0.38, "LFJ1": 1.55,
}
JOINTS = [
    "FFJ4", "FFJ3", "FFJ2", "FFJ1", "MFJ4", "MFJ3", "MFJ2", "MFJ1", "RFJ4", "RFJ3", "RFJ2", "RFJ1",
    "LFJ5", "LFJ4", "LFJ3", "LFJ2", "LFJ1", "THJ5", "THJ4", "THJ3", "THJ2", "THJ1",
]


def bottle_annotation():
    ann = objects.generate("bottle", seed=0, **BOTTLE)
    # Float32 vertices, as the USD store keeps them: the CoACD cache then serves both.
    ann.vertices = ann.vertices.astype(np.float32).astype(np.float64)
    return ann


def hand_made_grasp(offset_in_palm=(0.0, 0.0, 0.0)):
    """(joint_names, q, R, T): palm pose in the object frame, moved by ``offset_in_palm``.

    Palm frame: +z along the fingers, -y the palmar normal (towards the bottle).
    """
    R = R_PALM_FROM_OBJECT.T
    T = -R @ OBJECT_IN_PALM + R @ np.asarray(offset_in_palm, dtype=np.float64)
    q = np.array([FINGERS.get(j, 0.0) for j in JOINTS])
    return JOINTS, q, R, T


@pytest.fixture(scope="module")
def sim_cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TOUCHGRASP_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def bottle(sim_cache):
    from touchgrasp.sim import sim_object

    ann = bottle_annotation()
    return sim_object(ann.name, ann.vertices, ann.faces, annotation=ann)


@pytest.fixture(scope="module")
def scene(bottle):
    from touchgrasp.sim import SimScene

    s = SimScene()
    s.set_object(bottle)
    return s


@pytest.fixture(scope="module")
def good(scene, bottle):
    from touchgrasp.sim import execute_grasp

    names, q, R, T = hand_made_grasp()
    code = bottle.annotation.task("hold").area("body").code
    return execute_grasp(scene, names, q, R, T, code=code, task="hold")


def test_mass_from_density_and_volume(bottle):
    import trimesh

    volume = trimesh.Trimesh(bottle.vertices, bottle.faces).volume
    assert bottle.mass_source == "density"
    assert bottle.mass == pytest.approx(500.0 * volume, rel=1e-9)
    # The collision body PhysX simulates has that mass too.
    from touchgrasp.sim import SimScene

    s = SimScene()
    s.set_object(bottle)
    assert s.body.mass == pytest.approx(bottle.mass, rel=1e-3)


def test_convex_parts_cover_the_mesh(bottle):
    import trimesh

    volume = trimesh.Trimesh(bottle.vertices, bottle.faces).volume
    hull_volume = sum(trimesh.convex.convex_hull(h).volume for h in bottle.hulls)
    assert volume <= hull_volume * 1.001
    assert hull_volume < 1.3 * volume
    lo, hi = bottle.vertices.min(0), bottle.vertices.max(0)
    for h in bottle.hulls:
        assert np.all(h >= lo - 1e-3) and np.all(h <= hi + 1e-3)


def test_good_grasp_holds_in_all_six_directions(good):
    assert good["success"], json.dumps(good["directions"])
    assert set(good["directions"]) == {"+x", "-x", "+y", "-y", "+z", "-z"}
    for d in good["directions"].values():
        assert d["success"] and d["drift_m"] < 0.02 and d["rotation_deg"] < 15.0
        assert d["held_s"] == pytest.approx(2.0)
    assert good["penetration_mm"] <= 1.0
    assert {"palm", "index_distal", "middle_distal", "ring_distal", "little_distal"} <= set(good["parts_in_contact"])
    assert good["epsilon_sim"] > 0
    assert good["settle_time_s"] is not None


def test_code_satisfaction_on_the_body_area(good):
    # The body's code requires all 16 parts; the wrapped fingers and palm touch it, the thumb not.
    assert good["parts_required"] == list(PARTS)
    assert set(good["parts_satisfied"]) == set(good["parts_in_contact"])
    assert good["code_satisfaction"] == pytest.approx(len(good["parts_satisfied"]) / 16)
    assert not {"thumb_distal", "thumb_middle"} & set(good["parts_in_contact"])
    assert good["wrong_contact_parts"] == []


def test_contact_normals_point_into_the_bottle(scene, good):
    """Normals at the bottle's cylindrical body equal the analytic inward radial direction."""
    from touchgrasp.sim.contacts import read_contacts

    c = read_contacts(scene).within(0.005)
    # The grasped bottle has moved a little: express the points in its current frame.
    pose = scene.body.entity.get_pose()
    Rb = pose.to_transformation_matrix()[:3, :3]
    p = (c.points - pose.p) @ Rb
    n = c.normals @ Rb
    radius = BOTTLE["diameter"] / 2
    on_body = (np.abs(np.linalg.norm(p[:, :2], axis=1) - radius) < 2e-3) & (np.abs(p[:, 2]) < 0.03)
    assert on_body.sum() >= 4
    inward = -p[on_body, :2] / np.linalg.norm(p[on_body, :2], axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", n[on_body, :2], inward)
    assert np.all(cos > 0.9)


def test_same_grasp_5cm_away_fails_without_contact(scene, bottle):
    from touchgrasp.sim import execute_grasp

    # 5 cm back from the palmar side and up along the fingers: the curled fingers clear the bottle.
    away = 0.05 * np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)
    names, q, R, T = hand_made_grasp(away)
    r = execute_grasp(scene, names, q, R, T, code=bottle.annotation.task("hold").area("body").code, task="hold")
    assert not r["success"]
    assert r["num_contacts"] == 0 and r["parts_in_contact"] == []
    assert r["penetration_mm"] == 0.0
    assert not any(d["success"] for d in r["directions"].values())
    assert r["epsilon_sim"] == -1.0 and r["code_satisfaction"] == 0.0


def test_grasp_deep_inside_is_flagged_not_success(scene):
    from touchgrasp.sim import execute_grasp

    depth = 0.03
    names, q, R, T = hand_made_grasp((0.0, -depth, 0.0))
    r = execute_grasp(scene, names, q, R, T, directions=["+x"])
    assert not r["penetration_ok"] and not r["success"]
    # The palm sits ~depth inside the body (the good grasp touches at ~0 mm).
    assert r["penetration_mm"] > 0.7 * depth * 1000


def test_same_input_same_result_whatever_ran_before(scene):
    from touchgrasp.sim import execute_grasp

    names, q, R, T = hand_made_grasp()
    a = execute_grasp(scene, names, q, R, T, directions=["-z"])
    execute_grasp(scene, names, q, R, T + np.array([0.0, 0.0, 0.004]), directions=["+y"])
    b = execute_grasp(scene, names, q, R, T, directions=["-z"])
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_palm_is_placed_at_the_grasp_pose(scene):
    """The simulated palm link ends where (R, T) says, for any root convention of the URDF."""
    names, q, R, T = hand_made_grasp()
    scene.hand.set_root_pose(R, T)
    palm = next(l for l in scene.hand.links if l.name == "palm")
    M = palm.entity_pose.to_transformation_matrix()
    np.testing.assert_allclose(M[:3, :3], R, atol=1e-5)
    np.testing.assert_allclose(M[:3, 3], T, atol=1e-5)


def test_unknown_joint_and_moved_wrist_are_user_errors(scene):
    from touchgrasp.sim import SimulationError, execute_grasp

    names, q, R, T = hand_made_grasp()
    with pytest.raises(SimulationError, match="XXJ9"):
        execute_grasp(scene, names[:-1] + ["XXJ9"], q, R, T)
    with pytest.raises(SimulationError, match="wrist"):
        execute_grasp(scene, ["WRJ2", "WRJ1"] + names, np.r_[0.3, 0.0, q], R, T)


def test_link_parts_cover_every_code_part(scene):
    assert sorted(set(scene.hand.part_of_link.values())) == sorted(PARTS)


def test_convex_decomposition_is_cached(bottle, monkeypatch):
    import touchgrasp.sim.object as sim_object_module
    from touchgrasp.sim import convex_decomposition

    def boom(*a, **k):
        raise AssertionError("CoACD ran although the parts are cached")

    monkeypatch.setattr(sim_object_module, "_run_coacd", boom)
    again = convex_decomposition(bottle.vertices, bottle.faces)
    assert len(again) == len(bottle.hulls)
    for a, b in zip(again, bottle.hulls):
        np.testing.assert_array_equal(a, b)


def _box_with_sliver():
    """A closed 4 cm box plus one sliver triangle: two box corners and a point 1e-12 m off the
    midpoint of their edge (zero area for any purpose, as the slivers of procedural meshes)."""
    import trimesh

    box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    v = np.asarray(box.vertices, dtype=np.float64)
    f = np.asarray(box.faces, dtype=np.int64)
    i, j = int(f[0, 0]), int(f[0, 1])
    mid = 0.5 * (v[i] + v[j]) + np.array([0.0, 0.0, 1e-12])
    v2 = np.vstack([v, mid])
    f2 = np.vstack([f, [i, j, len(v)]])
    return v2, f2, len(f)


def test_sliver_faces_are_dropped_from_coacd_input_only():
    import trimesh

    from touchgrasp.sim.object import without_slivers

    v, f, n_box = _box_with_sliver()
    kept = without_slivers(v, f)
    # the reference: trimesh's face areas of the same mesh; only the zero-area face goes
    areas = trimesh.Trimesh(v, f, process=False).area_faces
    assert areas[-1] < 1e-12 and areas[:-1].min() > 1e-4
    np.testing.assert_array_equal(kept, f[:n_box])
    # a mesh without slivers is passed through as it is (so its cache key does not change)
    np.testing.assert_array_equal(without_slivers(v, f[:n_box]), f[:n_box])


def test_procedural_pliers_that_made_coacd_abort_now_decompose(sim_cache):
    """objects.generate("pliers", seed=300) has two sliver faces; CoACD given them aborted the
    whole process (a failed C++ assertion). Without them it decomposes."""
    from touchgrasp.sim import sim_object

    ann = objects.generate("pliers", seed=300)
    obj = sim_object(ann.name, ann.vertices, ann.faces)
    assert len(obj.hulls) >= 2
    lo, hi = ann.vertices.min(axis=0), ann.vertices.max(axis=0)
    pts = np.concatenate(obj.hulls)
    assert np.all(pts >= lo - 0.01) and np.all(pts <= hi + 0.01)


def test_a_coacd_crash_is_an_error_naming_the_object(sim_cache, monkeypatch):
    import touchgrasp.sim.object as sim_object_module
    from touchgrasp.sim import SimulationError, sim_object

    v, f, _ = _box_with_sliver()
    v = v * 1.2345  # a mesh no cache holds
    monkeypatch.setattr(sim_object_module, "_COACD_CHILD", "import os; os.abort()")
    with pytest.raises(SimulationError, match=r"object 'crate': CoACD failed on this mesh \(killed by signal 6"):
        sim_object("crate", v, f)
    monkeypatch.setattr(sim_object_module, "_COACD_CHILD", "raise ValueError('bad mesh here')")
    with pytest.raises(SimulationError, match=r"exit status 1: ValueError: bad mesh here"):
        sim_object("crate", v, f)


def test_rest_exit_keeps_outcomes_and_stops_early(bottle, good):
    """With rest_exit the trajectory is the same up to the early stop: same outcome per
    direction, and the drift seen so far can only be at most the full run's."""
    from touchgrasp.sim import SimConfig, SimScene, execute_grasp

    s = SimScene(SimConfig(rest_exit=True))
    s.set_object(bottle)
    names, q, R, T = hand_made_grasp()
    code = bottle.annotation.task("hold").area("body").code
    r = execute_grasp(s, names, q, R, T, code=code, task="hold")
    # rest_exit is the default: the reference runs every direction for the full 2 s.
    full_scene = SimScene(SimConfig(rest_exit=False))
    full_scene.set_object(bottle)
    good = execute_grasp(full_scene, names, q, R, T, code=code, task="hold")
    assert all("rest_exit_s" not in d for d in good["directions"].values())
    assert r["success"] == good["success"]
    for name, d in r["directions"].items():
        full = good["directions"][name]
        assert d["success"] == full["success"]
        assert d["drift_m"] <= full["drift_m"] + 1e-9
        assert 0.25 <= d["rest_exit_s"] < 2.0
    assert r["settle_time_s"] == good["settle_time_s"] and r["epsilon_sim"] == good["epsilon_sim"]


def _palm_matrix(sim):
    palm = next(l for l in sim.hand.links if l.name == "palm")
    return palm.entity_pose.to_transformation_matrix()


def test_wrist_variant_places_the_palm_too(bottle):
    from touchgrasp.hand import shadow_urdf_path
    from touchgrasp.sim import SimScene

    s = SimScene(hand_urdf=shadow_urdf_path(wrist=True))
    assert {"WRJ1", "WRJ2"} <= set(s.hand.joint_names)
    names, q, R, T = hand_made_grasp()
    s.hand.set_root_pose(R, T)
    M = _palm_matrix(s)
    np.testing.assert_allclose(M[:3, :3], R, atol=1e-5)
    np.testing.assert_allclose(M[:3, 3], T, atol=1e-5)


def test_official_urdf_with_visual_meshes_loads(shadow_urdf_reference, tmp_path, monkeypatch):
    """The reference URDF has <visual> meshes SAPIEN cannot build without a renderer: a copy
    without them goes to the cache (never beside the original), read back with ElementTree."""
    import xml.etree.ElementTree as ET

    from touchgrasp.sim import SimScene
    from touchgrasp.sim.scene import physics_only_urdf

    monkeypatch.setenv("TOUCHGRASP_CACHE", str(tmp_path))
    copy = physics_only_urdf(shadow_urdf_reference)
    assert copy.parent != shadow_urdf_reference.parent and tmp_path in copy.parents
    root = ET.parse(copy).getroot()
    original = ET.parse(shadow_urdf_reference).getroot()
    assert not list(root.iter("visual"))
    assert len(list(root.iter("collision"))) == len(list(original.iter("collision")))
    s = SimScene(hand_urdf=shadow_urdf_reference)
    assert len(s.hand.joint_names) == 24
    names, q, R, T = hand_made_grasp()
    s.hand.set_root_pose(R, T)
    np.testing.assert_allclose(_palm_matrix(s)[:3, 3], T, atol=1e-5)


def test_open_hand_cannot_hold_a_pull_away_from_the_palm(scene):
    """Fingers straight (only the default squeeze bends them a little): pulled away from the
    palm, the bottle leaves. Away from the palm is the palm's +(-y), i.e. object +x here."""
    from touchgrasp.sim import execute_grasp

    names, q, R, T = hand_made_grasp()
    away = R @ np.array([0.0, -1.0, 0.0])
    np.testing.assert_allclose(away, [1.0, 0.0, 0.0], atol=1e-12)
    r = execute_grasp(scene, names, np.zeros_like(q), R, T, directions=["+x"])
    assert not r["directions"]["+x"]["success"] and not r["success"]


def test_rest_exit_agrees_with_the_full_run_on_slipping_and_perturbed_grasps(bottle):
    """Low friction and perturbed joints give held, slipping and lost directions: the early
    stop changes no outcome, and what the full run adds after it stays within the creep the
    criterion allows for (rest_speed over the time left)."""
    from touchgrasp.sim import SimConfig, SimScene, execute_grasp

    names, q, R, T = hand_made_grasp()
    rng = np.random.default_rng(5)
    # the wrap, two perturbed copies, and the open hand (loses +x)
    qs = [q] + [q + rng.normal(0, 0.05, len(q)) * (q != 0) for _ in range(2)] + [np.zeros_like(q)]
    runs = {}
    for early in (False, True):
        s = SimScene(SimConfig(static_friction=0.3, dynamic_friction=0.3, rest_exit=early))
        s.set_object(bottle)
        runs[early] = [execute_grasp(s, names, qq, R, T, directions=["+x", "-y", "+z"]) for qq in qs]
    cfg = SimConfig()
    outcomes = set()
    for full, stopped in zip(runs[False], runs[True]):
        for name, d in full["directions"].items():
            e = stopped["directions"][name]
            assert d["success"] == e["success"]
            outcomes.add(d["success"])
            if "rest_exit_s" in e:
                left = cfg.force_time - e["rest_exit_s"]
                assert d["drift_m"] - e["drift_m"] <= cfg.rest_speed * left + 1e-6
    assert outcomes == {True, False}


def test_report_contacts_lie_on_the_object_in_its_own_frame(bottle, good):
    """The record's contacts are in the annotation's frame: on the mesh surface (trimesh), with
    normals pointing into it, one link and part name per point."""
    import trimesh

    c = good["contacts"]
    assert c["frame"] == "object"
    P, N = np.asarray(c["points"]), np.asarray(c["normals"])
    assert len(P) == good["num_contacts"] >= 4 and P.shape == N.shape
    assert len(c["links"]) == len(P) == len(c["parts"])
    mesh = trimesh.Trimesh(bottle.annotation.vertices, bottle.annotation.faces, process=False)
    _, dist, tri = trimesh.proximity.closest_point(mesh, P)
    # CoACD parts sit up to a few mm off the true surface
    assert np.percentile(dist, 90) < 0.004
    assert np.mean(np.einsum("ij,ij->i", N, mesh.face_normals[tri]) < 0) > 0.9


def _pushed_out(bottle, max_depenetration_velocity, steps=5, overlap=0.01):
    """How far the solver moves the bottle out of a static wall it overlaps by ``overlap`` in
    ``steps`` steps (the hand far away)."""
    import sapien
    import sapien.physx as physx

    from touchgrasp.sim import SimScene
    from touchgrasp.sim.scene import SimConfig

    s = SimScene(config=SimConfig(max_depenetration_velocity=max_depenetration_velocity))
    s.set_object(bottle)
    s.hand.set_root_pose(np.eye(3), np.array([0.0, 0.0, 1.0]))
    wall = physx.PhysxRigidStaticComponent()
    half = 0.02
    wall.attach(physx.PhysxCollisionShapeBox(np.array([half, 0.1, 0.1], np.float32), s.material))
    e = sapien.Entity()
    e.add_component(wall)
    e.set_pose(sapien.Pose([BOTTLE["diameter"] / 2 + half - overlap, 0.0, 0.0]))
    s.scene.add_entity(e)
    for _ in range(steps):
        s.step()
    return float(np.linalg.norm(s.body.entity.get_pose().p)), steps * s.config.timestep


def test_overlap_is_resolved_at_the_bounded_depenetration_speed(bottle):
    """An object overlapping something is pushed out no faster than max_depenetration_velocity:
    0.1 m/s moves it at most 0.1 m/s x the elapsed time, where PhysX's unbounded default
    clears the whole 1 cm overlap at once."""
    moved, elapsed = _pushed_out(bottle, 0.1)
    assert 0.5 * 0.1 * elapsed < moved <= 0.1 * elapsed * 1.05 + 1e-4
    unbounded, _ = _pushed_out(bottle, None)
    assert unbounded > 0.008
    from touchgrasp.sim.scene import SimConfig

    assert SimConfig().max_depenetration_velocity == 1.0
    for bad in (0.0, -1.0, "fast"):
        with pytest.raises(ValueError, match="max_depenetration_velocity"):
            SimConfig(max_depenetration_velocity=bad)
