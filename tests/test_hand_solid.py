"""HandSolid: depth of points inside the posed hand's collision primitives."""
import numpy as np
import pytest
import torch
import trimesh

from touchgrasp.hand import HandModel
from touchgrasp.hand.geometry import primitive_trimesh
from touchgrasp.hand.solid import HandSolid


@pytest.fixture(scope="module")
def model():
    return HandModel.shadow(device="cpu", dtype=torch.float64, num_surface_points=64)


def _pose(model, seed=3):
    q = model.random_q(2, seed=seed)
    R = torch.eye(3, dtype=torch.float64).expand(2, 3, 3).clone()
    T = torch.tensor([[0.0, 0.0, 0.0], [0.01, -0.02, 0.03]], dtype=torch.float64)
    return q, R, T


def test_depth_matches_trimesh_on_the_posed_meshes(model):
    """Against an independent reference: trimesh's signed distance to the posed hand's meshes
    (finely faceted), for points inside the primitives and around them."""
    q, R, T = _pose(model)
    st = model.forward(q, R, T)
    solid = HandSolid(model)
    rng = np.random.default_rng(0)
    for b in (1,):  # the grasp moved off the origin
        # the meshes of each primitive: trimesh's signed distance needs one closed body each
        poses = st.link_poses[b].numpy()
        bodies = []
        for p in model.collision_geometry():
            m = primitive_trimesh(p, sections=64)  # in its link's frame
            m.apply_transform(poses[model.link_index(p.link)])
            bodies.append(m)
        # points scattered around the finger segments: many inside, many just outside
        centres = st.sphere_centers[b].numpy()
        pts = centres[rng.integers(0, len(centres), 200)] + rng.normal(scale=0.008, size=(200, 3))
        ref = np.max([trimesh.proximity.signed_distance(m, pts) for m in bodies], axis=0)  # + inside
        got = solid.depth(st, torch.as_tensor(pts))[b].numpy()
        inside = ref > 0
        assert inside.sum() > 40 and (~inside).sum() > 40
        # the facets cut the round shapes by r(1 - cos(pi/64)) < 0.02 mm
        np.testing.assert_allclose(got, np.clip(ref, 0, None), atol=3e-5)


def test_capsule_depth_is_radius_minus_axis_distance(model):
    """Analytic: a point on a distal capsule's axis lies one radius deep; 2 mm off the axis,
    radius - 2 mm; beyond the radius, zero."""
    q, R, T = _pose(model)
    st = model.forward(q, R, T)
    solid = HandSolid(model)
    prim = next(p for p in model.collision_geometry() if p.link == "ffdistal")
    r = prim.size[0]
    frame = st.link_poses[0, model.link_index("ffdistal")].numpy() @ prim.transform
    # the capsule's x axis is perpendicular to its segment (z): steps sideways from the middle
    local = np.array([[0.0, 0.0, 0.0, 1.0], [0.002, 0.0, 0.0, 1.0], [r + 0.001, 0.0, 0.0, 1.0]])
    pts = (local @ frame.T)[:, :3]
    got = solid.depth(st, torch.as_tensor(pts)[None].expand(2, -1, -1))[0].numpy()
    np.testing.assert_allclose(got[:2], [r, r - 0.002], atol=1e-9)
    assert got[2] == 0.0


def test_depth_gradient_matches_finite_differences(model):
    q, R, T = _pose(model)
    solid = HandSolid(model)
    st0 = model.forward(q, R, T)
    rng = np.random.default_rng(1)
    centres = st0.sphere_centers[0].detach().numpy()
    pts = torch.as_tensor(centres[rng.integers(0, len(centres), 64)] + rng.normal(scale=0.004, size=(64, 3)))
    Tv = T.clone().requires_grad_(True)
    qv = q.clone().requires_grad_(True)
    f = lambda qq, tt: solid.depth(model.forward(qq, R, tt), pts).sum()  # noqa: E731
    f(qv, Tv).backward()
    assert float(f(q, T)) > 0
    h = 1e-6
    for i in range(3):
        dT = torch.zeros_like(T)
        dT[0, i] = h
        fd = (float(f(q, T + dT)) - float(f(q, T - dT))) / (2 * h)
        assert abs(float(Tv.grad[0, i]) - fd) < 1e-4 * max(1.0, abs(fd))
    j = 5  # a finger joint of grasp 0
    dq = torch.zeros_like(q)
    dq[0, j] = h
    fd = (float(f(q + dq, T)) - float(f(q - dq, T))) / (2 * h)
    assert abs(float(qv.grad[0, j]) - fd) < 1e-4 * max(1.0, abs(fd))


def test_outside_points_give_zero_depth_and_a_zero_gradient(model):
    q, R, T = _pose(model)
    Tv = T.clone().requires_grad_(True)
    st = model.forward(q, R, Tv)
    far = torch.full((2, 5, 3), 5.0, dtype=torch.float64)
    d = HandSolid(model).depth(st, far)
    assert torch.all(d == 0)
    d.sum().backward()
    assert torch.all(Tv.grad == 0)


def test_bad_points_shape_is_refused(model):
    q, R, T = _pose(model)
    st = model.forward(q, R, T)
    with pytest.raises(ValueError, match="points must be"):
        HandSolid(model).depth(st, torch.zeros(3, 4, 3, dtype=torch.float64))
