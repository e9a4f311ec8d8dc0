"""Rehearsal on a shape rebuilt from a full cloud (touchgrasp.sim.rehearsal).

References: the analytic surface of a box and of a sphere (the cloud and the rebuilt shape), and
the hand-made bottle grasp of test_sim.py, which holds on the true bottle, moved 5 cm off it,
where it touches nothing.
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from touchgrasp.grasps import GraspSet
from touchgrasp.sim.rehearsal import full_cloud, rebuilt_shape, rehearse
from touchgrasp.sim.scene import SimulationError


def test_full_cloud_lies_on_the_box_with_outward_normals():
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.04))
    pts, nrm = full_cloud(box.vertices, box.faces, points=500, seed=3)
    half = np.array([0.05, 0.03, 0.02])
    # every point on one face plane, its normal that face's outward axis
    on_face = np.abs(np.abs(pts) - half) < 1e-9
    assert pts.shape == nrm.shape == (500, 3) and np.all(on_face.any(axis=1))
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    axis = np.abs(nrm).argmax(axis=1)
    assert np.all(on_face[np.arange(500), axis])
    assert np.all(np.sign(nrm[np.arange(500), axis]) == np.sign(pts[np.arange(500), axis]))
    again, _ = full_cloud(box.vertices, box.faces, points=500, seed=3)
    assert np.array_equal(pts, again)  # the seed fixes the sample


def test_rebuilt_shape_of_a_sphere_cloud_is_the_sphere():
    r = 0.04
    rng = np.random.default_rng(0)
    n = rng.normal(size=(2048, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v, f, depth = rebuilt_shape(r * n, n, depth=7, faces=1500)
    assert depth == 7 and len(f) <= 1500
    radius = np.linalg.norm(v, axis=1)
    assert np.abs(radius - r).max() < 0.002  # 5 % of the radius
    mesh = trimesh.Trimesh(v, f, process=False)
    assert abs(mesh.volume - 4 / 3 * np.pi * r**3) < 0.05 * 4 / 3 * np.pi * r**3
    again = rebuilt_shape(r * n, n, depth=7, faces=1500)
    assert np.array_equal(v, again[0]) and np.array_equal(f, again[1])  # one thread: the same shape each run


def test_rebuilt_shape_refuses_a_bad_cloud():
    with pytest.raises(SimulationError, match="one normal each"):
        rebuilt_shape(np.zeros((100, 3)), np.zeros((99, 3)))
    pts = np.ones((100, 3))
    pts[0, 0] = np.nan
    with pytest.raises(SimulationError, match="NaN"):
        rebuilt_shape(pts, np.ones((100, 3)))


def _set(grasps) -> GraspSet:
    from test_sim import JOINTS

    q = np.stack([g[1] for g in grasps])
    return GraspSet(object="bottle_000", task="hold", code=0b1, joint_names=JOINTS, q=q,
                    R=np.stack([g[2] for g in grasps]), T=np.stack([g[3] for g in grasps]), method="hand",
                    metrics={"rank": np.arange(len(grasps), dtype=float)})


def test_without_a_shape_the_order_stands():
    from test_sim import hand_made_grasp

    gs = _set([hand_made_grasp(), hand_made_grasp((0.0, 0.05, 0.0))])
    out = rehearse(gs, None)
    assert np.array_equal(out.metrics["rank"], [0, 1]) and np.all(np.isnan(out.metrics["rehearsal_holds"]))
    assert out.method == "hand" and out.provenance["rehearsal"].startswith("none")  # nothing was tried
    with pytest.raises(SimulationError, match="at least one"):
        rehearse(gs, None, want=0)


@pytest.fixture(scope="module")
def rebuilt_bottle(tmp_path_factory):
    pytest.importorskip("sapien")
    pytest.importorskip("coacd")
    from test_sim import bottle_annotation

    from touchgrasp.sim.rehearsal import rebuilt_object

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TOUCHGRASP_CACHE", str(tmp_path_factory.mktemp("cache")))
        ann = bottle_annotation()
        pts, nrm = full_cloud(ann.vertices, ann.faces, seed=0)
        yield ann, rebuilt_object(ann.name, pts, nrm)


def test_the_grasp_that_holds_comes_first_and_the_rest_is_not_tried(rebuilt_bottle):
    from test_sim import hand_made_grasp

    ann, shape = rebuilt_bottle
    assert shape.name == "bottle_000_rebuilt" and "Poisson depth" in shape.source
    # the rebuilt bottle has the true bottle's size: its volume within 5 % of the mesh's
    true_volume = trimesh.Trimesh(ann.vertices, ann.faces, process=False).volume
    assert abs(trimesh.Trimesh(shape.vertices, shape.faces, process=False).volume - true_volume) < 0.05 * true_volume
    away = (0.0, 0.05 / np.sqrt(2), 0.05 / np.sqrt(2))  # test_sim's grasp that touches nothing
    gs = _set([hand_made_grasp(away), hand_made_grasp(), hand_made_grasp(away)])
    out = rehearse(gs, shape, want=1, workers=1)
    assert np.array_equal(out.metrics["rank"], [1, 0, 2])
    holds = out.metrics["rehearsal_holds"]
    assert holds[0] == 1.0 and holds[1] == 0.0 and np.isnan(holds[2])
    assert np.array_equal(out.q[0], gs.q[1]) and "convex parts" in out.provenance["rehearsal"]


def _folders(ann, gs: GraspSet, tmp_path):
    """(objects folder with the bottle as bottle_000.obj, sets folder with ``gs`` as its hold set)."""
    objects, src = tmp_path / "objects", tmp_path / "sets"
    objects.mkdir()
    src.mkdir()
    trimesh.Trimesh(ann.vertices, ann.faces, process=False).export(objects / "bottle_000.obj")
    gs.save(src / "bottle_000__hold.npz")
    return objects, src


def test_a_folder_is_rehearsed_resumed_and_guarded(rebuilt_bottle, tmp_path):
    from test_sim import hand_made_grasp

    from touchgrasp.io import file_sha256
    from touchgrasp.sim.rehearsal import rehearse_folder

    gs = _set([hand_made_grasp(), hand_made_grasp((0.0, 0.05, 0.0))])
    objects, src = _folders(rebuilt_bottle[0], gs, tmp_path)
    out = tmp_path / "out"
    seen = []
    written = rehearse_folder(src, out, objects, on_set=lambda name, g: seen.append(name))
    assert [p.name for p in written] == ["bottle_000__hold.npz"] and seen == ["bottle_000__hold"]
    back = GraspSet.load(out / "bottle_000__hold.npz")
    assert back.provenance["rehearsed_from_sha256"] == file_sha256(src / "bottle_000__hold.npz")
    assert back.metrics["rehearsal_holds"][0] == 1.0 and np.isnan(back.metrics["rehearsal_holds"][1])
    assert rehearse_folder(src, out, objects, resume=True) == []  # done: nothing rerun
    with pytest.raises(SimulationError, match="is not a rehearsal of .* with -n 2"):
        rehearse_folder(src, out, objects, want=2, resume=True)  # other settings are not resumed
    with pytest.raises(SimulationError, match="is not a rehearsal of .* --firm 8.0"):
        rehearse_folder(src, out, objects, resume=True, firm_rotation_deg=8.0)  # nor another firm bound
    turned = back.metrics["rehearsal_rotation_deg"]  # the simulation's own record of the hold
    assert 0.0 <= turned[0] < 15.0 and np.isnan(turned[1]) and back.provenance["rehearsal_firm_rotation_deg"] == "none"
    with pytest.raises(SimulationError, match="pass overwrite=True"):
        rehearse_folder(src, out, objects)
    gs.subset([1, 0]).save(src / "bottle_000__hold.npz", overwrite=True)  # another file under that name
    with pytest.raises(SimulationError, match="is not a rehearsal of .*sets.bottle_000__hold.npz with -n 1"):
        rehearse_folder(src, out, objects, resume=True)
    with pytest.raises(SimulationError, match="would replace the sets"):
        rehearse_folder(src, src, objects)


def test_a_folder_rehearsed_on_two_clouds_checks_the_hold_on_the_second(rebuilt_bottle, tmp_path):
    """The hand-made grasp that holds on the true bottle holds on the shapes of clouds 0 and 1 of
    it: checked and kept first. The grasp 5 cm away fails on the first shape and is not checked
    (nor, being after the decision, the one behind it). Resume compares the clouds."""
    from test_sim import hand_made_grasp

    from touchgrasp.sim.rehearsal import rehearse_folder

    away = (0.0, 0.05 / np.sqrt(2), 0.05 / np.sqrt(2))
    objects, src = _folders(rebuilt_bottle[0], _set([hand_made_grasp(away), hand_made_grasp(), hand_made_grasp(away)]),
                            tmp_path)
    out = tmp_path / "out"
    rehearse_folder(src, out, objects, clouds=2)
    back = GraspSet.load(out / "bottle_000__hold.npz")
    assert np.array_equal(back.metrics["rank"], [1, 0, 2])
    assert np.array_equal(back.metrics["rehearsal_holds"], [1, 0, np.nan], equal_nan=True)
    assert np.array_equal(back.metrics["rehearsal_checks"], [1, np.nan, np.nan], equal_nan=True)
    p = back.provenance
    assert p["rehearsal_clouds"] == "2" and p["rehearsal_check_shapes"].startswith("bottle_000_rebuilt: Poisson depth")
    assert "(cloud seed 0)" in p["rehearsal"] and "(cloud seed 1)" in p["rehearsal_check_shapes"]  # another cloud
    assert rehearse_folder(src, out, objects, resume=True, clouds=2) == []
    with pytest.raises(SimulationError, match="is not a rehearsal of .* --clouds 1"):
        rehearse_folder(src, out, objects, resume=True)


def test_predict_refuses_rehearsal_of_a_single_view():
    from touchgrasp.errors import TouchgraspError
    from touchgrasp.models.predict import predict_grasps
    from touchgrasp.objects import generate

    with pytest.raises(TouchgraspError, match="full cloud"):
        predict_grasps(generate("bottle", seed=0), None, 1, observation="partial", rehearse=True)


def test_a_set_without_a_shape_is_tried_again_on_resume(rebuilt_bottle, tmp_path, monkeypatch):
    from test_sim import hand_made_grasp

    from touchgrasp.sim import rehearsal
    from touchgrasp.sim.rehearsal import NO_SHAPE, NOT_BUILT, rehearse_folder

    objects, src = _folders(rebuilt_bottle[0], _set([hand_made_grasp((0.0, 0.05, 0.05)), hand_made_grasp()]), tmp_path)
    built = []

    def no_shape(*a, **k):
        built.append(a[4])  # rebuilt_object(name, points, normals, config, seed): the cloud's seed
        raise SimulationError("the Poisson surface of the cloud failed (test)")

    with monkeypatch.context() as mp:
        mp.setattr(rehearsal, "rebuilt_object", no_shape)
        rehearse_folder(src, tmp_path / "out", objects)
        rehearse_folder(src, tmp_path / "out3", objects, clouds=3)  # no check shape is built without the main one
    first = GraspSet.load(tmp_path / "out" / "bottle_000__hold.npz")
    assert first.provenance["rehearsal"] == NO_SHAPE and np.array_equal(first.metrics["rank"], [0, 1])
    three = GraspSet.load(tmp_path / "out3" / "bottle_000__hold.npz")
    assert three.provenance["rehearsal_clouds"] == "3" and three.provenance["rehearsal_check_shapes"] == NOT_BUILT
    assert built == [0, 0]  # the main shape was tried in each run, the checks never
    assert [p.name for p in rehearse_folder(src, tmp_path / "out", objects, resume=True)] == ["bottle_000__hold.npz"]
    again = GraspSet.load(tmp_path / "out" / "bottle_000__hold.npz")
    assert np.array_equal(again.metrics["rank"], [1, 0]) and again.method == "hand+rehearse"


# predict's rehearsal as it was before the confirmed defaults: one cloud, the fallback's two steps
ONE_CLOUD = dict(rehearse_clouds=1, rehearse_fallback_rounds=0)


def _stub_simulation(monkeypatch, holds) -> list:
    """Stand-ins for the rebuilt shape and the pool: grasp i of a set holds where ``holds(set, i)``.
    Returns the list of (set, records) each rehearsal ran, in order."""
    import types

    from touchgrasp.sim import batch, rehearsal

    runs = []

    def fake_run(grasps, shape, enough, config=None, workers=1, **k):
        records = {}
        runs.append((grasps, records))
        for i in range(len(grasps)):
            h = holds(grasps, i)  # held, or (held, the object's rotation in degrees; None: an error)
            held, turned = h if isinstance(h, tuple) else (h, 0.0)
            records[i] = {"index": i, "success": bool(held), "error": None if turned is not None else "crash",
                          **({"rotation_deg": float(turned)} if turned is not None else {})}
            if enough(records):
                break
        return records

    monkeypatch.setattr(rehearsal, "check_dependencies", lambda: None)
    monkeypatch.setattr(rehearsal, "rebuilt_object",
                        lambda name, *a, **k: types.SimpleNamespace(name=name + "_rebuilt", source="stub", hulls=[0]))
    monkeypatch.setattr(batch, "run_in_order", fake_run)
    return runs


def test_predict_rehearses_every_ranked_candidate_and_keeps_n(monkeypatch):
    """predict --rehearse tries the whole ranking, not only the first N, and returns N: a stub
    shape on which every third candidate holds stands for the simulation."""
    from touchgrasp.models.predict import predict_grasps
    from touchgrasp.objects import generate

    tried = _stub_simulation(monkeypatch, lambda grasps, i: i % 3 == 2)
    ann = generate("bottle", seed=0)
    plain = predict_grasps(ann, None, 2, device="cpu")
    got = predict_grasps(ann, None, 2, device="cpu", rehearse=True)  # without the fallback: one cloud by default
    assert got.provenance["rehearsal_clouds"] == "1"
    ranked = tried[0][0]  # the whole ranking, as rehearsal saw it
    assert len(ranked) == 16 and np.array_equal(ranked.q[:2], plain.q)  # the same candidates, the same order
    assert list(tried[0][1]) == [0, 1, 2, 3, 4, 5]  # in order, until two held
    assert len(got) == 2 and np.array_equal(got.q, ranked.q[[2, 5]])
    assert np.array_equal(got.metrics["rehearsal_holds"], [1.0, 1.0])
    assert np.array_equal(got.metrics["pick_utility"], ranked.metrics["pick_utility"][[2, 5]])
    assert got.method == plain.method + "+rehearse"


def test_predict_falls_back_to_the_optimiser_then_network_optimise_where_none_holds(monkeypatch):
    """predict --rehearse-fallback on a stub shape where the optimiser's third grasp and the first
    network+optimise grasp hold, and the network's candidates only where told: the set is the
    held grasps by source (network, optimiser, network+optimise), then the network's others."""
    from touchgrasp.models.predict import FALLBACK_GRASPS, FALLBACK_OPTIMISER_STEPS, predict_grasps
    from touchgrasp.objects import generate
    from touchgrasp.synthesis import synthesize

    network_holds = set()
    runs = _stub_simulation(monkeypatch, lambda grasps, i: (
        (grasps.method == "optimise/functional" and i == 2) or (grasps.method.endswith("+optimise100") and i == 0)
        or (grasps.method.endswith("clear1mm") and i in network_holds)))

    def tried():  # (method, size) of each set rehearsed
        return [(g.method, len(g)) for g, _ in runs]

    ann = generate("bottle", seed=0)
    plain = predict_grasps(ann, None, 16, device="cpu", rehearse=True, rehearse_clouds=1)  # nothing holds: the ranking stands
    assert plain.method.endswith("+rehearse") and np.all(plain.metrics["rehearsal_holds"] == 0)
    runs.clear()
    got = predict_grasps(ann, None, 2, device="cpu", rehearse=True, rehearse_fallback=True, **ONE_CLOUD)
    methods = [m for m, _ in tried()]
    assert methods[:2] == [plain.method.replace("+rehearse", ""), "optimise/functional"] and len(methods) == 3
    assert methods[2].endswith("+optimise100") and [n for _, n in tried()] == [16, FALLBACK_GRASPS, FALLBACK_GRASPS]
    assert np.array_equal(got.metrics["rehearsal_source"], [1, 2]) and np.all(got.metrics["rehearsal_holds"] == 1)
    assert got.method == plain.method + "+fallback"  # the optimiser's 8 all tried for two, then B's first
    assert got.provenance["rehearsal_fallback"] == "optimise/functional: 1 of 8 tried held; network+optimise100: 1 of 1 tried held"
    assert np.isnan(got.metrics["pick_utility"]).all()  # the optimiser's grasps have no learned utility
    opt = synthesize(ann, ann.task(None).name, num=FALLBACK_GRASPS, steps=FALLBACK_OPTIMISER_STEPS, seed=0)
    assert np.allclose(got.q[0], opt.q[2]) and np.allclose(got.q_squeeze[0], opt.q_squeeze[2])  # the one that held
    one = predict_grasps(ann, None, 1, device="cpu", rehearse=True, rehearse_fallback=True, **ONE_CLOUD)  # one asked: no B
    assert np.array_equal(one.metrics["rehearsal_source"], [1]) and np.allclose(one.q, got.q[:1])
    assert one.provenance["rehearsal_fallback"] == "optimise/functional: 1 of 3 tried held"
    # the network holds one of the two asked: it comes first, then the optimiser's, and B never runs
    network_holds.add(5)
    runs.clear()
    mixed = predict_grasps(ann, None, 2, device="cpu", rehearse=True, rehearse_fallback=True, **ONE_CLOUD, squeeze=None)
    assert [m for m, _ in tried()] == [plain.method.replace("+rehearse", ""), "optimise/functional"]
    assert np.array_equal(mixed.metrics["rehearsal_source"], [0, 1]) and np.allclose(mixed.q[0], runs[0][0].q[5])
    assert mixed.q_pregrasp is None and mixed.q_squeeze is None  # the protocol's squeeze, for every part
    runs.clear()
    enough = predict_grasps(ann, None, 1, device="cpu", rehearse=True, rehearse_fallback=True, **ONE_CLOUD)  # held: no fallback
    assert len(runs) == 1 and np.array_equal(enough.metrics["rehearsal_source"], [0]) and "rehearsal_fallback" not in enough.provenance
    for kw, why in (({}, "give --rehearse too"), ({"rehearse": True, "optimise_steps": 10}, "--optimise"),
                    ({"rehearse": True, "refine_steps": 2}, "--refine"),
                    ({"rehearse": True, "max_object_depth_mm": 5.0}, "--max-object-depth")):
        with pytest.raises(Exception, match=f"--rehearse-fallback: .*{why}"):
            predict_grasps(ann, None, 1, device="cpu", rehearse_fallback=True, **kw)


def test_predict_fallback_rounds_rehearse_more_optimiser_grasps_where_the_two_steps_hold_nothing(monkeypatch):
    """--rehearse-fallback-rounds 2 with --seed 3 on a stub shape where only the fifth grasp of the
    optimiser's seed-5 round holds: the network's 16, the optimiser's 8 and network+optimise's 8
    (seed 3), then 16 of seed 4 and 5 of seed 5 are tried, and the set is that grasp (source 4);
    where nothing holds at all, the ranking's first stands and every round was tried; where the
    optimiser's first step holds, no round runs."""
    from touchgrasp.models.predict import FALLBACK_GRASPS, FALLBACK_OPTIMISER_STEPS, FALLBACK_ROUND_GRASPS, predict_grasps
    from touchgrasp.objects import generate
    from touchgrasp.synthesis import synthesize

    hold = {"seed": 5, "index": 4}
    runs = _stub_simulation(monkeypatch, lambda grasps, i: (
        grasps.method == "optimise/functional" and grasps.seed == hold["seed"] and i == hold["index"]))
    ann = generate("bottle", seed=0)
    kw = dict(device="cpu", seed=3, rehearse=True, rehearse_fallback=True, rehearse_clouds=1)
    got = predict_grasps(ann, None, 1, rehearse_fallback_rounds=2, **kw)
    assert [(g.seed, len(g), len(r)) for g, r in runs][1:] == [(3, FALLBACK_GRASPS, FALLBACK_GRASPS),
                                                              (3, FALLBACK_GRASPS, FALLBACK_GRASPS),
                                                              (4, FALLBACK_ROUND_GRASPS, FALLBACK_ROUND_GRASPS),
                                                              (5, FALLBACK_ROUND_GRASPS, 5)]
    assert np.array_equal(got.metrics["rehearsal_source"], [4]) and np.array_equal(got.metrics["rehearsal_holds"], [1])
    opt = synthesize(ann, ann.task(None).name, num=FALLBACK_ROUND_GRASPS, steps=FALLBACK_OPTIMISER_STEPS, seed=5)
    assert np.allclose(got.q[0], opt.q[4]) and np.allclose(got.T[0], opt.T[4]) and got.method.endswith("+fallback")
    assert got.provenance["rehearsal_fallback"] == (
        "optimise/functional: 0 of 8 tried held; network+optimise100: 0 of 8 tried held; "
        "optimise/functional (seed 4): 0 of 16 tried held; optimise/functional (seed 5): 1 of 5 tried held")
    hold["seed"] = None  # nothing holds: the ranking's first, after every round
    runs.clear()
    none = predict_grasps(ann, None, 1, **kw)  # two rounds by default
    assert len(runs) == 5 and np.array_equal(none.q, runs[0][0].q[:1]) and np.array_equal(none.metrics["rehearsal_source"], [0])
    assert not none.method.endswith("+fallback")
    hold.update(seed=3, index=2)  # the optimiser's first step holds: the rounds never run
    runs.clear()
    first = predict_grasps(ann, None, 1, rehearse_fallback_rounds=2, **kw)
    assert len(runs) == 2 and np.array_equal(first.metrics["rehearsal_source"], [1])
    runs.clear()
    hold["seed"] = None
    predict_grasps(ann, None, 1, rehearse_fallback_rounds=0, **kw)  # 0 rounds: the two steps
    assert len(runs) == 3
    with pytest.raises(Exception, match="--rehearse-fallback-rounds lengthens the fallback: give --rehearse-fallback"):
        predict_grasps(ann, None, 1, device="cpu", rehearse=True, rehearse_fallback_rounds=1)
    for bad in (-1, 1.5, True):
        with pytest.raises(Exception, match=r"--rehearse-fallback-rounds\) must be a whole number >= 0"):
            predict_grasps(ann, None, 1, rehearse_fallback_rounds=bad, **kw)
    with pytest.raises(Exception, match=r"--rehearse-fallback-rounds\) must be a whole number >= 0"):
        predict_grasps(ann, None, 1, device="cpu", rehearse_fallback_rounds=-1)  # the value first, then the flag
    runs.clear()
    plain = predict_grasps(ann, None, 1, device="cpu", rehearse_clouds=1, rehearse_fallback_rounds=0)  # the "off" values
    assert not runs and "rehearsal" not in plain.provenance


def test_the_order_does_not_depend_on_how_many_are_tried_at_once(monkeypatch):
    """With 4 workers, 4 grasps run at once and two of them hold: only the first N (1) moves up,
    and what is recorded stops at the grasp that decided, as with one worker; the simulation
    errors are counted. (A stub pool: every grasp of a round of ``workers`` finishes before
    ``enough`` is asked again.)"""
    import types

    from test_sim import hand_made_grasp

    from touchgrasp.sim import batch

    def fake_run(grasps, shape, enough, config=None, workers=1, **k):
        records = {}
        for start in range(0, len(grasps), workers):
            for i in range(start, min(len(grasps), start + workers)):
                records[i] = {"index": i, "success": i in (2, 3), "error": "timeout" if i == 0 else None}
            if enough(records):
                break
        return records

    monkeypatch.setattr(batch, "run_in_order", fake_run)
    gs = _set([hand_made_grasp((0.0, 0.0, 0.001 * i)) for i in range(6)])
    shape = types.SimpleNamespace(name="stub", source="stub", hulls=[0])
    one, four = rehearse(gs, shape, workers=1), rehearse(gs, shape, workers=4)
    assert np.array_equal(one.metrics["rank"], [2, 0, 1, 3, 4, 5]) and np.array_equal(four.metrics["rank"], one.metrics["rank"])
    for out in (one, four):  # grasp 3 ran with 4 workers, and held: not read
        assert np.array_equal(out.metrics["rehearsal_holds"], [1, 0, 0, np.nan, np.nan, np.nan], equal_nan=True)
        assert out.provenance["rehearsal_errors"] == "1" and out.provenance["rehearsal_tried"] == "3"
    two = rehearse(gs, shape, want=2, workers=4)  # the second to hold decides
    assert np.array_equal(two.metrics["rank"], [2, 3, 0, 1, 4, 5]) and two.provenance["rehearsal_tried"] == "4"


def test_a_set_of_single_views_is_refused(tmp_path):
    pytest.importorskip("sapien")
    pytest.importorskip("coacd")
    pytest.importorskip("open3d")
    from test_sim import hand_made_grasp

    from touchgrasp.sim.rehearsal import rehearse_file, rehearse_folder

    gs = _set([hand_made_grasp()])
    gs.provenance["observation"] = "partial"
    src = tmp_path / "sets"
    src.mkdir()
    gs.save(src / "bottle_000__hold.npz")
    with pytest.raises(SimulationError, match="planned from partial views"):
        rehearse_folder(src, tmp_path / "out")
    with pytest.raises(SimulationError, match="planned from partial views"):
        rehearse_file(src / "bottle_000__hold.npz")
    assert not (tmp_path / "out").exists()  # refused before any work


def test_a_firm_hold_is_one_that_turned_the_shape_no_more_than_the_bound(monkeypatch):
    """With a firm bound the rehearsal goes on past a grasp that held but turned the object more;
    the firm one comes first, then the looser hold, then the rest. Without the bound the first
    hold decides, as before, and ``rehearsal_firm`` equals ``rehearsal_holds``."""
    import types

    from test_sim import hand_made_grasp

    turned = {0: (False, 40.0), 1: (True, 12.0), 2: (True, 8.0), 3: (True, 3.0), 4: (False, None)}
    _stub_simulation(monkeypatch, lambda grasps, i: turned[i])
    gs = _set([hand_made_grasp((0.0, 0.0, 0.001 * i)) for i in range(5)])
    shape = types.SimpleNamespace(name="stub", source="stub", hulls=[0])
    firm = rehearse(gs, shape, firm_rotation_deg=8.0)  # 8 degrees is firm: the bound is inclusive
    assert np.array_equal(firm.metrics["rank"], [2, 1, 0, 3, 4])
    assert np.array_equal(firm.metrics["rehearsal_holds"], [1, 1, 0, np.nan, np.nan], equal_nan=True)
    assert np.array_equal(firm.metrics["rehearsal_firm"], [1, 0, 0, np.nan, np.nan], equal_nan=True)
    assert np.array_equal(firm.metrics["rehearsal_rotation_deg"], [8, 12, 40, np.nan, np.nan], equal_nan=True)
    assert firm.provenance["rehearsal_firm_rotation_deg"] == "8.0" and firm.provenance["rehearsal_tried"] == "3"
    two = rehearse(gs, shape, want=2, firm_rotation_deg=5.0)  # only grasp 3 is that firm; 4 crashed
    assert np.array_equal(two.metrics["rank"], [3, 1, 2, 0, 4]) and two.provenance["rehearsal_tried"] == "5"
    assert np.array_equal(two.metrics["rehearsal_firm"], [1, 0, 0, 0, 0]) and two.provenance["rehearsal_errors"] == "1"
    assert np.isnan(two.metrics["rehearsal_rotation_deg"][-1])  # the crashed grasp has no rotation: not firm
    plain = rehearse(gs, shape)
    assert np.array_equal(plain.metrics["rank"], [1, 0, 2, 3, 4]) and plain.provenance["rehearsal_firm_rotation_deg"] == "none"
    assert np.array_equal(plain.metrics["rehearsal_firm"], plain.metrics["rehearsal_holds"], equal_nan=True)
    for bad in (-1.0, float("nan"), "firm", True):
        with pytest.raises(SimulationError, match="firm-hold bound"):
            rehearse(gs, shape, firm_rotation_deg=bad)


def test_predict_counts_firm_holds_and_keeps_a_looser_one_before_nothing(monkeypatch):
    """predict --rehearse-firm on a stub shape: the network's third candidate holds loosely (20
    degrees), the optimiser's second firmly. The fallback runs, its firm grasp comes first, then
    the network's loose one. Where nothing holds firmly, the looser holds come first (the
    ranking's, then the fallback's) before the grasps that held nothing."""
    from touchgrasp.models.predict import predict_grasps
    from touchgrasp.objects import generate

    firm_optimiser = [True]
    runs = _stub_simulation(monkeypatch, lambda grasps, i: (
        (i == 2, 20.0) if grasps.method.endswith("clear1mm") else
        (i == 1, 2.0 if firm_optimiser[0] else 30.0) if grasps.method == "optimise/functional" else (False, 0.0)))
    ann = generate("bottle", seed=0)
    loose = predict_grasps(ann, None, 1, device="cpu", rehearse=True, rehearse_fallback=True, **ONE_CLOUD)  # no bound: it holds
    ranked = runs[0][0]
    assert len(runs) == 1 and np.allclose(loose.q[0], ranked.q[2])
    runs.clear()
    got = predict_grasps(ann, None, 2, device="cpu", rehearse=True, rehearse_fallback=True, **ONE_CLOUD, rehearse_firm_deg=8.0)
    assert [g.method for g, _ in runs][1] == "optimise/functional" and len(runs) == 3  # B too: one firm of two
    assert np.array_equal(got.metrics["rehearsal_source"], [1, 0]) and np.allclose(got.q[1], ranked.q[2])
    assert np.array_equal(got.metrics["rehearsal_firm"], [1, 0]) and np.array_equal(got.metrics["rehearsal_holds"], [1, 1])
    assert got.provenance["rehearsal_fallback"].startswith("optimise/functional: 1 of 8 tried held firmly (1 at all)")
    firm_optimiser[0] = False  # now nothing holds firmly: the network's loose hold, then the optimiser's
    none = predict_grasps(ann, None, 2, device="cpu", rehearse=True, rehearse_fallback=True, **ONE_CLOUD, rehearse_firm_deg=8.0)
    assert np.array_equal(none.metrics["rehearsal_source"], [0, 1]) and np.allclose(none.q[0], ranked.q[2])
    assert np.array_equal(none.metrics["rehearsal_holds"], [1, 1]) and none.method.endswith("+fallback")
    with pytest.raises(Exception, match="--rehearse-firm .*give --rehearse too"):
        predict_grasps(ann, None, 1, device="cpu", rehearse_firm_deg=8.0)
    with pytest.raises(Exception, match="firm-hold bound"):
        predict_grasps(ann, None, 1, device="cpu", rehearse=True, rehearse_firm_deg=-2.0)


def test_the_cli_refuses_a_bad_firm_bound_before_any_work(tmp_path):
    pytest.importorskip("sapien")
    pytest.importorskip("coacd")
    from click.testing import CliRunner
    from test_sim import hand_made_grasp

    from touchgrasp.cli import cli

    _set([hand_made_grasp()]).save(tmp_path / "bottle_000__hold.npz")
    r = CliRunner().invoke(cli, ["rehearse", str(tmp_path / "bottle_000__hold.npz"), "-o", str(tmp_path / "out.npz"),
                                  "--firm", "-1"])
    assert r.exit_code != 0 and "firm-hold bound" in r.output and not (tmp_path / "out.npz").exists()


def test_resume_compares_the_firm_bound_and_reads_an_older_set_as_without_one():
    """_rehearsal_state: the same bound is done, another is not; a set written before the bound
    existed (no rehearsal_firm_rotation_deg) was rehearsed without one; -0 is the bound 0."""
    import types

    from touchgrasp.sim.rehearsal import _rehearsal_state, check_firm

    p = {"rehearsed_from_sha256": "abc", "rehearsal_want": "1", "rehearsal_seed": "0", "rehearsal": "shape: x",
         "rehearsal_tried": "2", "rehearsal_errors": "0"}
    older = types.SimpleNamespace(provenance=p)
    assert _rehearsal_state(older, "abc", 1, 0) == "done" and _rehearsal_state(older, "abc", 1, 0, 8.0) is None
    firm = types.SimpleNamespace(provenance=dict(p, rehearsal_firm_rotation_deg="8.0"))
    assert _rehearsal_state(firm, "abc", 1, 0, 8.0) == "done"
    assert _rehearsal_state(firm, "abc", 1, 0, 8.0000001) is None and _rehearsal_state(firm, "abc", 1, 0) is None
    assert check_firm(-0.0) == 0.0 and str(check_firm(-0.0)) == "0.0"


def _stub_shapes(monkeypatch, holds) -> list:
    """A stub pool where grasp g (its metric ``rank``: its place in the set) holds on shape s
    where ``holds(s, g)`` (held, or (held, rotation)). Returns the (shape name, grasps, records)
    of each run, in order."""
    from touchgrasp.sim import batch

    runs = []

    def fake_run(grasps, shape, enough, config=None, workers=1, **k):
        records = {}
        runs.append((shape.name, [int(r) for r in grasps.metrics["rank"]], records))
        for i in range(len(grasps)):
            h = holds(shape.name, int(grasps.metrics["rank"][i]))
            held, turned = h if isinstance(h, tuple) else (h, 0.0)
            records[i] = {"index": i, "success": bool(held), "error": None, "rotation_deg": float(turned)}
            if enough(records):
                break
        return records

    monkeypatch.setattr(batch, "run_in_order", fake_run)
    return runs


def _shape(name):
    import types

    return types.SimpleNamespace(name=name, source="stub", hulls=[0])


def test_check_shapes_count_a_hold_only_where_every_shape_holds_it(monkeypatch):
    """Grasps 0-5. On the main shape 1, 2, 4 and 5 hold; shape c1 holds all but 1,
    shape c2 all but 2. The rehearsal checks 1 (fails on c1: c2 is not asked), runs on to 2
    (fails on c2), then 4, which passes both and decides; 5 is never run. Without checks, 1
    decides. The records, metrics and provenance say what each grasp did."""
    from test_sim import hand_made_grasp

    main = {1, 2, 4, 5}
    runs = _stub_shapes(monkeypatch, lambda s, g: g in main if s == "main" else g != {"c1": 1, "c2": 2}[s])
    gs = _set([hand_made_grasp((0.0, 0.0, 0.001 * i)) for i in range(6)])
    out = rehearse(gs, _shape("main"), check_shapes=[_shape("c1"), _shape("c2")])
    assert np.array_equal(out.metrics["rank"], [4, 0, 1, 2, 3, 5])
    assert np.array_equal(out.metrics["rehearsal_holds"], [1, 0, 0, 0, 0, np.nan], equal_nan=True)
    assert np.array_equal(out.metrics["rehearsal_firm"], out.metrics["rehearsal_holds"], equal_nan=True)
    assert np.array_equal(out.metrics["rehearsal_checks"], [1, np.nan, 0, 0, np.nan, np.nan], equal_nan=True)
    # the main shape runs up to the first hold, its check, then on from where it stopped
    assert [(s, g) for s, g, _ in runs] == [("main", [0, 1, 2, 3, 4, 5]), ("c1", [1]), ("main", [2, 3, 4, 5]),
                                            ("c1", [2]), ("c2", [2]), ("main", [3, 4, 5]), ("c1", [4]), ("c2", [4])]
    assert [len(r) for s, _, r in runs if s == "main"] == [2, 1, 2]  # each main run stopped at its decision
    p = out.provenance
    assert p["rehearsal_clouds"] == "3" and p["rehearsal_tried"] == "5" and p["rehearsal_check_errors"] == "0"
    assert p["rehearsal_check_shapes"] == "c1: stub, 1 convex parts; c2: stub, 1 convex parts"
    runs.clear()
    plain = rehearse(gs, _shape("main"))
    assert np.array_equal(plain.metrics["rank"], [1, 0, 2, 3, 4, 5]) and len(runs) == 1
    assert plain.provenance["rehearsal_clouds"] == "1" and plain.provenance["rehearsal_check_shapes"] == "none"
    assert np.isnan(plain.metrics["rehearsal_checks"]).all()
    # a check shape that could not be built is left out, and said so; two wanted: 4 and 5
    skip = rehearse(gs, _shape("main"), want=2, check_shapes=[None, _shape("c2")])
    assert np.array_equal(skip.metrics["rank"], [1, 4, 0, 2, 3, 5])
    assert np.array_equal(skip.metrics["rehearsal_checks"], [1, 1, np.nan, 0, np.nan, np.nan], equal_nan=True)
    assert skip.provenance["rehearsal_clouds"] == "3" and skip.provenance["rehearsal_check_shapes"].startswith("none")


def test_check_shapes_with_a_firm_bound_check_loose_holds_too(monkeypatch):
    """With the firm bound, a hold that turned the shape too far is checked as well: one that
    fails a check shape is not a loose hold, it held nothing. Grasp 0 held loosely (20 degrees)
    and fails c1, 1 held loosely and passes, 2 held firmly and passes and decides."""
    from test_sim import hand_made_grasp

    main = {0: (True, 20.0), 1: (True, 15.0), 2: (True, 3.0), 3: (True, 1.0)}
    runs = _stub_shapes(monkeypatch, lambda s, g: main[g] if s == "main" else g != 0)
    gs = _set([hand_made_grasp((0.0, 0.0, 0.001 * i)) for i in range(4)])
    out = rehearse(gs, _shape("main"), firm_rotation_deg=8.0, check_shapes=[_shape("c1")])
    assert np.array_equal(out.metrics["rank"], [2, 1, 0, 3])
    assert np.array_equal(out.metrics["rehearsal_firm"], [1, 0, 0, np.nan], equal_nan=True)
    assert np.array_equal(out.metrics["rehearsal_holds"], [1, 1, 0, np.nan], equal_nan=True)
    assert np.array_equal(out.metrics["rehearsal_checks"], [1, 1, 0, np.nan], equal_nan=True)
    assert [(s, g) for s, g, _ in runs] == [("main", [0, 1, 2, 3]), ("c1", [0, 1, 2])]  # the three checked at once


def test_the_checked_order_does_not_depend_on_how_many_are_tried_at_once(monkeypatch):
    """A stub pool that runs ``workers`` grasps per round and finishes each round's last first:
    with several workers grasps beyond the decision run and records come with gaps, and the
    result is the one of a single worker."""
    from test_sim import hand_made_grasp

    from touchgrasp.sim import batch

    holds = {"main": {1, 2, 3, 5}, "c1": {2, 5}}

    def fake_run(grasps, shape, enough, config=None, workers=1, **k):
        records = {}
        for start in range(0, len(grasps), workers):
            # the round's grasps finish last first: records with gaps ({2} before {0, 1}) are asked too
            for i in reversed(range(start, min(len(grasps), start + workers))):
                g = int(grasps.metrics["rank"][i])
                records[i] = {"index": i, "success": g in holds[shape.name], "error": None}
                if enough(records):
                    return records
        return records

    monkeypatch.setattr(batch, "run_in_order", fake_run)
    gs = _set([hand_made_grasp((0.0, 0.0, 0.001 * i)) for i in range(8)])
    got = [rehearse(gs, _shape("main"), want=2, workers=w, check_shapes=[_shape("c1")]) for w in (1, 3, 8)]
    for out in got:
        assert np.array_equal(out.metrics["rank"], [2, 5, 0, 1, 3, 4, 6, 7])
        assert np.array_equal(out.metrics["rehearsal_checks"], [1, 1, np.nan, 0, 0, np.nan, np.nan, np.nan], equal_nan=True)
        assert out.provenance == got[0].provenance


def test_resume_compares_the_clouds_and_reads_an_older_set_as_of_one():
    import types

    from touchgrasp.sim.rehearsal import _rehearsal_state, check_clouds

    p = {"rehearsed_from_sha256": "abc", "rehearsal_want": "1", "rehearsal_seed": "0", "rehearsal": "shape: x",
         "rehearsal_tried": "2", "rehearsal_errors": "0"}
    older = types.SimpleNamespace(provenance=p)
    assert _rehearsal_state(older, "abc", 1, 0) == "done" and _rehearsal_state(older, "abc", 1, 0, None, 3) is None
    three = types.SimpleNamespace(provenance=dict(p, rehearsal_clouds="3"))
    assert _rehearsal_state(three, "abc", 1, 0, None, 3) == "done" and _rehearsal_state(three, "abc", 1, 0) is None
    for bad in (0, 1.5, True, "2"):
        with pytest.raises(SimulationError, match="rehearsal clouds"):
            check_clouds(bad)
    # every simulation on the check shapes failed with an error: tried again
    errored = types.SimpleNamespace(provenance=dict(p, rehearsal_clouds="3", rehearsal_check_tried="2",
                                                    rehearsal_check_errors="2"))
    assert _rehearsal_state(errored, "abc", 1, 0, None, 3) == "retry"
    errored.provenance["rehearsal_check_errors"] = "1"
    assert _rehearsal_state(errored, "abc", 1, 0, None, 3) == "done"


def test_a_check_simulation_error_is_a_failed_check_and_counted(monkeypatch, capsys):
    from test_sim import hand_made_grasp

    from touchgrasp.sim import batch

    def fake_run(grasps, shape, enough, config=None, workers=1, **k):
        records = {}
        for i in range(len(grasps)):
            crash = shape.name == "c1" and int(grasps.metrics["rank"][i]) == 0
            records[i] = {"index": i, "success": not crash, "error": "crash" if crash else None}
            if enough(records):
                break
        return records

    monkeypatch.setattr(batch, "run_in_order", fake_run)
    gs = _set([hand_made_grasp((0.0, 0.0, 0.001 * i)) for i in range(3)])
    out = rehearse(gs, _shape("main"), check_shapes=[_shape("c1")])
    assert np.array_equal(out.metrics["rank"], [1, 0, 2])  # 0's check crashed: not held; 1 passed
    assert np.array_equal(out.metrics["rehearsal_checks"], [1, 0, np.nan], equal_nan=True)
    assert out.provenance["rehearsal_check_errors"] == "1" and out.provenance["rehearsal_check_tried"] == "2"
    assert out.provenance["rehearsal_errors"] == "0" and "and 1 on the check shapes" in capsys.readouterr().err
    assert np.array_equal(rehearse(gs, _shape("main"), check_shapes=None).metrics["rank"], [0, 1, 2])


def test_predict_checks_holds_on_the_shapes_of_other_clouds_and_its_fallback_too(monkeypatch, capfd):
    """predict --rehearse-clouds 3: the shapes of cloud seeds 1 and 2 (predict's seed 0 + 1, + 2)
    check each hold. The network's candidate 0 holds on the seed-0 shape but not on seed 1's, 3
    holds on all three and is the grasp returned. Where no network candidate passes, the
    optimiser's fallback is checked the same way and its provenance says how many failed."""
    import types

    from touchgrasp.models.predict import predict_grasps
    from touchgrasp.objects import generate
    from touchgrasp.sim import batch, rehearsal

    first_seen: dict = {}  # method: the set as first rehearsed (candidate identities)

    def ident(grasps, i):
        ref = first_seen.setdefault(grasps.method, grasps)
        return next(j for j in range(len(ref)) if np.array_equal(ref.T[j], grasps.T[i]))

    holds = {}  # (kind, candidate) -> the seeds of the shapes it holds on
    runs = []

    def fake_run(grasps, shape, enough, config=None, workers=1, **k):
        kind = "network" if grasps.method.endswith("clear1mm") else grasps.method
        records = {}
        runs.append((shape.name, kind, [ident(grasps, i) for i in range(len(grasps))]))
        for i in range(len(grasps)):
            ok = shape.name in holds.get((kind, ident(grasps, i)), ())
            records[i] = {"index": i, "success": ok, "error": None, "rotation_deg": 0.0}
            if enough(records):
                break
        return records

    monkeypatch.setattr(rehearsal, "check_dependencies", lambda: None)
    monkeypatch.setattr(rehearsal, "rebuilt_object", lambda name, points, normals, config=None, seed=0:
                        types.SimpleNamespace(name=f"seed{seed}", source="stub", hulls=[0]))
    monkeypatch.setattr(batch, "run_in_order", fake_run)
    ann = generate("bottle", seed=0)
    holds.update({("network", 0): {"seed0", "seed2"}, ("network", 3): {"seed0", "seed1", "seed2"}})
    got = predict_grasps(ann, None, 1, device="cpu", rehearse=True, rehearse_fallback=True)  # 3 clouds by default
    ranked = next(v for m, v in first_seen.items() if m.endswith("clear1mm"))
    assert np.allclose(got.q[0], ranked.q[3]) and got.metrics["rehearsal_checks"][0] == 1
    assert [(s, g) for s, _, g in runs] == [("seed0", list(range(16))), ("seed1", [0]), ("seed0", list(range(1, 16))),
                                            ("seed1", [3]), ("seed2", [3])]
    assert got.provenance["rehearsal_clouds"] == "3" and "seed1: stub" in got.provenance["rehearsal_check_shapes"]
    runs.clear()
    one = predict_grasps(ann, None, 1, device="cpu", rehearse=True, rehearse_fallback=True,
                         rehearse_clouds=1)  # one cloud: 0 holds
    assert np.allclose(one.q[0], ranked.q[0]) and one.provenance["rehearsal_clouds"] == "1"
    assert [(s, g) for s, _, g in runs] == [("seed0", list(range(16)))]  # as before check shapes existed
    holds.clear()
    holds.update({("network", 0): {"seed0"}, ("optimise/functional", 1): {"seed0"},
                  ("optimise/functional", 2): {"seed0", "seed1", "seed2"}})
    runs.clear()
    fell = predict_grasps(ann, None, 1, device="cpu", rehearse=True, rehearse_fallback=True, rehearse_clouds=3)
    assert np.array_equal(fell.metrics["rehearsal_source"], [1]) and fell.method.endswith("+fallback")
    assert fell.provenance["rehearsal_fallback"] == ("optimise/functional: 1 of 3 tried held "
                                                     "(1 more held but not on every other cloud's shape)")
    # the shape of cloud 1 cannot be built: that check is left out, said so, and 0 passes on cloud 2's
    holds.clear()
    holds.update({("network", 0): {"seed0", "seed2"}})

    def seed1_fails(name, points, normals, config=None, seed=0):
        if seed == 1:
            raise rehearsal.SimulationError("the Poisson surface of the cloud failed (test)")
        return types.SimpleNamespace(name=f"seed{seed}", source="stub", hulls=[0])

    monkeypatch.setattr(rehearsal, "rebuilt_object", seed1_fails)
    runs.clear()
    left = predict_grasps(ann, None, 1, device="cpu", rehearse=True, rehearse_clouds=3)
    assert np.allclose(left.q[0], ranked.q[0]) and [s for s, _, _ in runs] == ["seed0", "seed2"]
    assert left.provenance["rehearsal_check_shapes"].startswith(rehearsal.NO_SHAPE + "; seed2: stub")
    assert "this check is left out" in capfd.readouterr().err
    with pytest.raises(Exception, match="--rehearse-clouds .*give --rehearse too"):
        predict_grasps(ann, None, 1, device="cpu", rehearse_clouds=3)
    with pytest.raises(Exception, match="rehearsal clouds"):
        predict_grasps(ann, None, 1, device="cpu", rehearse=True, rehearse_clouds=0)


def test_the_cli_refuses_a_bad_number_of_clouds_before_any_work(tmp_path):
    from click.testing import CliRunner
    from test_sim import hand_made_grasp

    from touchgrasp.cli import cli

    _set([hand_made_grasp()]).save(tmp_path / "bottle_000__hold.npz")
    r = CliRunner().invoke(cli, ["rehearse", str(tmp_path / "bottle_000__hold.npz"), "-o", str(tmp_path / "out.npz"),
                                  "--clouds", "0"])
    assert r.exit_code != 0 and "--clouds" in r.output and not (tmp_path / "out.npz").exists()
    help_text = CliRunner().invoke(cli, ["predict", "--help"]).output
    assert "--rehearse-clouds" in help_text and "--rehearse-fallback-rounds" in help_text
    obj = tmp_path / "bottle.usda"
    obj.write_text("#usda 1.0\n")  # refused at the option, before the object is read
    r = CliRunner().invoke(cli, ["predict", str(obj), "-o", str(tmp_path / "p.npz"), "--rehearse", "--rehearse-fallback",
                                 "--rehearse-fallback-rounds", "-1"])
    assert r.exit_code != 0 and "--rehearse-fallback-rounds" in r.output and not (tmp_path / "p.npz").exists()
