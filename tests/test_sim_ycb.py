"""The YCB power drill from ../shared/assets loads and simulates (skips when the assets are absent)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("sapien")
pytest.importorskip("coacd")

DRILL = "035_power_drill"
# A quick CoACD setting: the test checks loading and simulation, not decomposition quality.
FAST_COACD = dict(coacd_threshold=0.1, coacd_max_convex_hull=16, coacd_preprocess="off",
                  coacd_resolution=1000, coacd_mcts_iterations=60)


@pytest.fixture(scope="module")
def drill(ycb_root, tmp_path_factory):
    from touchgrasp.sim import SimConfig, load_sim_object

    config = SimConfig(**FAST_COACD)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TOUCHGRASP_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield config, load_sim_object(ycb_root / DRILL, config, seed=0)


def test_drill_loads_with_its_stated_mass(drill, ycb_root):
    import trimesh

    config, obj = drill
    meta = json.loads((ycb_root / DRILL / "meta.json").read_text())
    assert obj.mass == pytest.approx(meta["mass_kg"]) and obj.mass_source == "annotation"
    mesh = trimesh.load(ycb_root / DRILL / "mesh.obj", force="mesh")
    assert len(obj.hulls) >= 2
    hull_points = np.concatenate(obj.hulls)
    np.testing.assert_allclose(hull_points.min(0), mesh.bounds[0], atol=3e-3)
    np.testing.assert_allclose(hull_points.max(0), mesh.bounds[1], atol=3e-3)


def test_drill_simulates(drill):
    """Far from the hand the drill accelerates freely: it leaves the 2 cm ball when
    0.5 a t^2 > 2 cm with a = 10 m/s^2 (semi-implicit Euler: x_k = a dt^2 k (k+1) / 2);
    with the palm inside its body the grasp is flagged."""
    from touchgrasp.sim import SimScene, execute_grasp

    config, obj = drill
    sim = SimScene(config)
    sim.set_object(obj)
    names = sim.hand.joint_names
    q = np.zeros(len(names))
    far = execute_grasp(sim, names, q, np.eye(3), np.array([0.5, 0.0, 0.0]), directions=["+x", "-z"])
    dt, a = config.timestep, config.force_per_kg
    k = max(k for k in range(1, 100) if a * dt * dt * k * (k + 1) / 2 <= config.max_drift)
    assert not far["success"] and far["num_contacts"] == 0
    for d in far["directions"].values():
        assert d["held_s"] == pytest.approx(k * dt, abs=1e-6)
    assert math.isclose(k * dt, math.sqrt(2 * config.max_drift / a), abs_tol=2 * dt)

    center = obj.vertices.mean(0)
    inside = execute_grasp(sim, names, q, np.eye(3), center, directions=["+x"])
    assert not inside["penetration_ok"] and not inside["success"]
    assert inside["penetration_mm"] > 10.0


def test_find_object_in_a_ycb_folder(ycb_root):
    from touchgrasp.sim import SimulationError, find_object

    assert find_object(DRILL, "", ycb_root) == ycb_root / DRILL
    with pytest.raises(SimulationError, match="no_such_object"):
        find_object("no_such_object", "", ycb_root)
