"""Clearing grasps out of the object's cloud (touchgrasp.models.clearance), judged on the mesh."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from test_sim import bottle_annotation, hand_made_grasp
from touchgrasp.errors import TouchgraspError

# palm offsets (palm frame, -y towards the bottle): 8 and 12 mm into it, and 20 cm off it
DEEP, DEEPER, AWAY = (0.0, -0.008, 0.0), (0.0, -0.012, 0.004), (0.0, 0.2, 0.0)


@pytest.fixture(scope="module")
def bottle():
    return bottle_annotation()


@pytest.fixture(scope="module")
def hand():
    from touchgrasp.hand import HandModel

    return HandModel.shadow()


def grasps(offsets):
    rows = [hand_made_grasp(o) for o in offsets]
    q = np.stack([r[1] for r in rows]).astype(np.float32)
    return q, np.stack([r[2] for r in rows]).astype(np.float32), np.stack([r[3] for r in rows]).astype(np.float32)


def cloud(ann, seed=7):
    from touchgrasp.dataset import sample_points

    s = sample_points(ann, "hold", 2048, seed=seed)
    return s.points, s.normals


def mesh_depths(ann, q, R, T):
    """(hand in the mesh, mesh in the hand) mm: the shared metrics, on the mesh and its own samples."""
    from touchgrasp.quality.metrics import grasp_metrics

    m = grasp_metrics(np.asarray(q, np.float64), np.asarray(R, np.float64), np.asarray(T, np.float64), ann, "hold")
    return m["penetration_mm"], m["object_penetration_mm"]


def test_deep_grasps_come_out_of_the_mesh_and_clear_ones_do_not_move(bottle, hand):
    """Placed 8-12 mm into the bottle, the hand leaves it to about the margin, as the mesh reads
    it (the metrics' own samples, not the cloud the step saw); a grasp 20 cm away is returned as
    it was, bit for bit; the joints stay within their limits."""
    from touchgrasp.models.clearance import clear_grasps

    q, R, T = grasps([DEEP, DEEPER, AWAY])
    hand_in, obj_in = mesh_depths(bottle, q, R, T)
    assert min(max(hand_in[0], obj_in[0]), max(hand_in[1], obj_in[1])) > 5.0, (hand_in, obj_in)
    points, normals = cloud(bottle)
    qc, Tc, info = clear_grasps(hand, q, R, T, points, normals, margin_mm=1.0)
    after_hand, after_obj = mesh_depths(bottle, qc.numpy(), R, Tc.numpy())
    assert np.all(after_hand[:2] < 2.5) and np.all(after_obj[:2] < 2.5), (after_hand, after_obj)
    assert np.all(info["depth_before_mm"][:2].numpy() > 5.0) and np.all(info["depth_after_mm"][:2].numpy() <= 1.0)
    assert np.all(info["steps"][:2].numpy() > 0)
    assert torch.equal(qc[2], torch.as_tensor(q[2])) and torch.equal(Tc[2], torch.as_tensor(T[2]))
    assert int(info["steps"][2]) == 0 and float(info["depth_before_mm"][2]) == 0.0
    lo, hi = hand.limits(22)
    assert bool(((qc >= lo - 1e-6) & (qc <= hi + 1e-6)).all())
    # the palm moved away by millimetres, not centimetres: the grasp stays where it was
    assert float((Tc[:2] - torch.as_tensor(T[:2])).norm(dim=-1).max()) < 0.02


def test_a_batch_clears_each_grasp_as_alone(bottle, hand):
    """The batch's grasps move as if cleared one by one (each loss depends on its own pose; a
    grasp that is clear early keeps its pose while the others move on)."""
    from touchgrasp.models.clearance import clear_grasps

    q, R, T = grasps([DEEP, AWAY, DEEPER])
    points, normals = cloud(bottle)
    qb, Tb, info = clear_grasps(hand, q, R, T, points, normals)
    assert len(set(info["steps"].tolist())) > 1  # they stop at different steps
    for i in range(3):
        qa, Ta, _ = clear_grasps(hand, q[i : i + 1], R[i : i + 1], T[i : i + 1], points, normals)
        np.testing.assert_allclose(qb[i].numpy(), qa[0].numpy(), atol=1e-5)
        np.testing.assert_allclose(Tb[i].numpy(), Ta[0].numpy(), atol=1e-6)


def test_bad_margins_and_clouds_are_refused(bottle, hand):
    from touchgrasp.models.clearance import check_clear, clear_grasps

    q, R, T = grasps([DEEP])
    points, normals = cloud(bottle)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(TouchgraspError, match="--clear"):
            check_clear(bad)
    check_clear(None)
    with pytest.raises(TouchgraspError, match=r"points and normals"):
        clear_grasps(hand, q, R, T, points, normals[:10])
    with pytest.raises(TouchgraspError, match="steps"):
        clear_grasps(hand, q, R, T, points, normals, steps=-1)


def test_the_cli_starts_without_torch():
    """The CLI reads the clearing's default at start-up: that must not load torch (~2 s)."""
    import subprocess
    import sys

    code = "import sys, touchgrasp.cli, touchgrasp.models.clearance; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
