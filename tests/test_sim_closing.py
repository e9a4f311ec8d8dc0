"""The default pre-grasp / squeeze of touchgrasp.sim (closing directions from the hand's
kinematics) and the lean start-up of the batch workers.

References are independent of touchgrasp.sim.closing: distances of the posed hand's keypoints
to the bottle's axis (numpy), finite differences of the hand model's forward kinematics, and
the module lists of fresh processes.
"""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("sapien")
torch = pytest.importorskip("torch")

from test_sim import JOINTS, hand_made_grasp  # noqa: E402

from touchgrasp.codes import PARTS  # noqa: E402

# The hand-made bottle wrap of test_sim with the thumb wrapped round the bottle too.
THUMB_WRAP = {"THJ5": 0.3, "THJ4": 1.0, "THJ3": 0.1, "THJ2": 0.2, "THJ1": 0.4}
FINGER_PREFIX = {"thumb": "TH", "index": "FF", "middle": "MF", "ring": "RF", "little": "LF"}


def wrap_grasp():
    names, q, R, T = hand_made_grasp()
    q = q.copy()
    for k, v in THUMB_WRAP.items():
        q[names.index(k)] = v
    return names, q, R, T


@pytest.fixture(scope="module")
def model():
    from touchgrasp.hand import HandModel

    return HandModel.shadow(dtype=torch.float64)


def keypoints(model, q, R=None, T=None) -> np.ndarray:
    Rt = None if R is None else torch.tensor(np.asarray(R)[None])
    Tt = None if T is None else torch.tensor(np.asarray(T)[None])
    with torch.no_grad():
        return model.forward(torch.tensor(np.asarray(q)[None]), Rt, Tt).keypoints[0].numpy()


def test_squeeze_moves_every_fingertip_towards_the_bottle_and_pregrasp_away(model):
    from touchgrasp.sim import SimConfig
    from touchgrasp.sim.closing import closing_directions

    names, q, R, T = wrap_grasp()
    cfg = SimConfig()
    d = closing_directions(names, q)
    assert np.all(np.abs(d) <= 1.0 + 1e-12)

    def axis_distance(qq):
        kp = keypoints(model, qq, R, T)  # object frame: the bottle's axis is the z axis
        return np.array([np.linalg.norm(kp[PARTS.index(f"{f}_distal"), :2]) for f in FINGER_PREFIX])

    at_grasp = axis_distance(q)
    squeezed = axis_distance(q + cfg.squeeze * d)
    opened = axis_distance(q - cfg.pregrasp_open * d)
    assert np.all(squeezed < at_grasp - 2e-4), (at_grasp, squeezed)
    assert np.all(opened > at_grasp + 2e-4), (at_grasp, opened)


def test_each_finger_moves_by_one_on_its_largest_joint_and_the_wrist_never():
    from touchgrasp.sim.closing import closing_directions

    names, q, _, _ = wrap_grasp()
    names = ["rh_WRJ2", "rh_WRJ1"] + [f"rh_{n}" for n in names]
    q = np.concatenate([[0.1, -0.2], q])
    d = closing_directions(names, q)
    assert d[0] == 0.0 and d[1] == 0.0
    for prefix in FINGER_PREFIX.values():
        cols = [i for i, n in enumerate(names) if n.startswith(f"rh_{prefix}")]
        assert np.max(np.abs(d[cols])) == pytest.approx(1.0)
    batch = closing_directions(names, np.stack([q, q]))
    np.testing.assert_allclose(batch, np.stack([d, d]))


def test_closing_direction_is_the_steepest_along_the_palmar_normals(model):
    """Brute force: along its own joints, no unit direction moves a finger's keypoints faster
    along their palmar normals than the closing direction (finite differences of the FK)."""
    from touchgrasp.sim.closing import closing_directions

    names, q, R, T = wrap_grasp()
    d = closing_directions(names, q)
    with torch.no_grad():
        normals = model.forward(torch.tensor(q[None])).keypoint_normals[0].numpy()
    rng = np.random.default_rng(0)
    h = 1e-6
    for finger, prefix in FINGER_PREFIX.items():
        cols = [i for i, n in enumerate(names) if n.startswith(prefix)]
        parts = [PARTS.index(f"{finger}_{s}") for s in ("distal", "middle", "proximal")]

        def rate(u):
            step = np.zeros_like(q)
            step[cols] = h * u
            ahead, back = keypoints(model, q + step)[parts], keypoints(model, q - step)[parts]
            return float(np.sum(normals[parts] * (ahead - back)) / (2 * h))

        best = d[cols] / np.linalg.norm(d[cols])
        top = rate(best)
        assert top > 0
        for _ in range(20):
            u = rng.normal(size=len(cols))
            assert rate(u / np.linalg.norm(u)) <= top + 1e-6 * abs(top)


def test_a_simulated_squeeze_closes_the_fingers_on_the_bottle(tmp_path, monkeypatch):
    """The default squeeze drives the fingers past q: in the simulation the wrapped fingers
    then press on the bottle (the object's rest pose needs the contact forces)."""
    monkeypatch.setenv("TOUCHGRASP_CACHE", str(tmp_path))
    from test_sim import bottle_annotation

    from touchgrasp.sim import SimScene, execute_grasp, sim_object

    ann = bottle_annotation()
    obj = sim_object(ann.name, ann.vertices, ann.faces, hulls=[ann.vertices], annotation=ann)
    s = SimScene()
    s.set_object(obj)
    names, q, R, T = wrap_grasp()
    r = execute_grasp(s, names, q, R, T, directions=["-z"])
    forces = r["contact_forces_N"]
    for f in ("index", "middle", "ring", "little"):
        assert sum(v for k, v in forces.items() if k.startswith(f)) > 0.05, forces


LEAN_WORKER = textwrap.dedent("""
    import json, sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_sim import bottle_annotation, hand_made_grasp
    from touchgrasp.sim.object import sim_object
    from touchgrasp.sim.worker import Runner
    from touchgrasp.sim import SimConfig
    ann = bottle_annotation()
    obj = sim_object(ann.name, ann.vertices, ann.faces, hulls=[ann.vertices])
    names, q, R, T = hand_made_grasp()
    part_of_link = {{"palm": "palm", "ffdistal": "index_distal"}}
    r = Runner(SimConfig(), {urdf!r}, part_of_link, obj, names, 0, None, ["-z"])
    out = r.run({{"index": 0, "q": q, "R": R, "T": T, "q_pregrasp": None, "q_squeeze": None,
                 "closing": np.ones(len(names))}})
    print(json.dumps({{"error": out["error"], "eps": out["epsilon_sim"], "modules": sorted(sys.modules)}}))
""")


def test_a_worker_runs_a_grasp_without_torch_the_cli_or_the_hand_model(tmp_path):
    """A fresh interpreter that runs a grasp the way a worker does (closing given by the
    parent) loads neither torch, nor the CLI, nor touchgrasp.quality's package or the hand."""
    import os
    from pathlib import Path

    env = dict(os.environ, TOUCHGRASP_CACHE=str(tmp_path))
    from touchgrasp.sim import default_hand_urdf

    script = LEAN_WORKER.format(tests=str(Path(__file__).parent), urdf=str(default_hand_urdf()))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["error"] is None
    mods = set(out["modules"])
    assert not {"torch", "touchgrasp.cli", "touchgrasp.quality", "touchgrasp.hand"} & mods
    assert "sapien" in mods


def test_spawned_workers_do_not_rerun_the_parents_main(tmp_path, monkeypatch):
    """Under pytest the parent's __main__ is pytest: a worker started by the pool loads none
    of it, nor torch (the ready message lists the worker's modules)."""
    import multiprocessing as mp

    monkeypatch.setenv("TOUCHGRASP_CACHE", str(tmp_path))
    from test_sim import bottle_annotation

    from touchgrasp.sim import SimConfig, sim_object
    from touchgrasp.sim.batch import _Worker

    ann = bottle_annotation()
    obj = sim_object(ann.name, ann.vertices, ann.faces, hulls=[ann.vertices])
    from touchgrasp.sim import default_hand_urdf

    init = {"config": SimConfig(), "hand_urdf": str(default_hand_urdf()), "part_of_link": {"palm": "palm"}, "sim_object": obj,
            "joint_names": JOINTS, "code": 0, "task": None, "directions": ["-z"]}
    w = _Worker(mp.get_context("spawn"), init, frozenset())
    try:
        assert w.conn.poll(240)
        kind, modules = w.conn.recv()
    finally:
        w.stop()
    assert kind == "ready"
    assert not {"pytest", "_pytest", "test_sim_closing"} & set(modules)
    assert not {"torch", "touchgrasp.cli", "touchgrasp.quality", "touchgrasp.hand"} & set(modules)
    assert "sapien" in modules


def urdf_limits(names):
    """Joint limits read from the shipped URDF's <limit> tags (xml, not the hand model)."""
    import xml.etree.ElementTree as ET

    from touchgrasp.hand import shadow_urdf_path

    root = ET.parse(shadow_urdf_path()).getroot()
    lim = {j.get("name"): j.find("limit") for j in root.findall("joint") if j.find("limit") is not None}
    return (np.array([float(lim[n].get("lower")) for n in names]),
            np.array([float(lim[n].get("upper")) for n in names]))


def test_planner_targets_follow_the_closing_direction_inside_the_joint_limits():
    from touchgrasp.sim.closing import closing_directions, closing_targets

    names, q, R, T = wrap_grasp()
    lo, hi = urdf_limits(names)
    # one grasp as is, one with the index finger near its upper limits: the squeeze must stop there
    near = q.copy()
    for j in ("FFJ3", "FFJ2", "FFJ1"):
        near[names.index(j)] = hi[names.index(j)] - 0.05
    Q = np.stack([q, near])
    pre, sq = closing_targets(names, Q, squeeze=0.5, pregrasp_open=0.3)
    d = closing_directions(names, Q)
    np.testing.assert_allclose(sq, np.clip(Q + 0.5 * d, lo, hi), atol=1e-12)
    np.testing.assert_allclose(pre, np.clip(Q - 0.3 * d, lo, hi), atol=1e-12)
    assert np.all(sq >= lo - 1e-12) and np.all(sq <= hi + 1e-12)
    # unclipped joints moved by exactly 0.5 x the direction; the near-limit ones stopped at the limit
    free = (Q + 0.5 * d <= hi) & (Q + 0.5 * d >= lo)
    np.testing.assert_allclose((sq - Q)[free], 0.5 * d[free], atol=1e-12)
    assert (~free[1]).any() and np.allclose(sq[1][~free[1]], hi[~free[1]])
    # one grasp in, one out; a squeeze of 0 commands the grasp itself
    _, sq1 = closing_targets(names, q, 0.0)
    assert sq1.shape == q.shape and np.allclose(sq1, np.clip(q, lo, hi))
    with pytest.raises(ValueError, match="finite"):
        closing_targets(names, q, float("nan"))


def test_the_planners_squeeze_holds_a_bottle_the_protocols_default_lets_slip(tmp_path, monkeypatch):
    """A 0.6 kg bottle in the hand-made wrap: the protocol's default squeeze (0.15 rad) lets it slip
    under a load of 10 N/kg x its mass, the planners' (0.5 rad along the same directions, the drives'
    torque limits unchanged) holds it in all six directions. The reason predict writes its own."""
    monkeypatch.setenv("TOUCHGRASP_CACHE", str(tmp_path))
    from test_sim import bottle_annotation

    from touchgrasp.sim.closing import PLANNER_SQUEEZE
    from touchgrasp.sim import SimScene, execute_grasp, sim_object
    from touchgrasp.sim.closing import closing_targets

    ann = bottle_annotation()
    obj = sim_object(ann.name, ann.vertices, ann.faces, hulls=[ann.vertices], annotation=ann, mass=0.6)
    s = SimScene()
    s.set_object(obj)
    names, q, R, T = wrap_grasp()
    default = execute_grasp(s, names, q, R, T)
    pre, sq = closing_targets(names, q, PLANNER_SQUEEZE)
    planner = execute_grasp(s, names, q, R, T, q_pregrasp=pre, q_squeeze=sq)
    assert not default["success"] and planner["success"], (default["success"], planner["success"])
    assert planner["penetration_mm"] == default["penetration_mm"]  # the placement is the same


def test_the_module_commands_squeeze_arguments():
    """--squeeze RAD, --protocol-squeeze (None), the planner's default, and never both."""
    import argparse

    from touchgrasp.sim.closing import PLANNER_SQUEEZE, add_squeeze_arguments, squeeze_argument

    ap = argparse.ArgumentParser()
    add_squeeze_arguments(ap, "help")
    assert squeeze_argument(ap.parse_args([])) == PLANNER_SQUEEZE
    assert squeeze_argument(ap.parse_args(["--squeeze", "0.3"])) == 0.3
    assert squeeze_argument(ap.parse_args(["--protocol-squeeze"])) is None
    with pytest.raises(SystemExit):
        ap.parse_args(["--squeeze", "0.3", "--protocol-squeeze"])
