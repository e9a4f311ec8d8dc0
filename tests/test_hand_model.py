"""HandModel kinematics against independent references: a numpy chain parsed from the URDF XML
in this file, the reference Shadow Hand URDF, finite differences (gradcheck) and scipy."""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from touchgrasp.errors import TouchgraspError
from touchgrasp.hand import (
    FINGER_JOINT_NAMES,
    JOINT_NAMES,
    HandModel,
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    matrix_to_quaternion,
    matrix_to_rotation_6d,
    quaternion_to_matrix,
    rotation_6d_to_matrix,
    shadow_urdf_path,
)

EXPECTED_JOINTS = [
    "WRJ2", "WRJ1", "FFJ4", "FFJ3", "FFJ2", "FFJ1", "MFJ4", "MFJ3", "MFJ2", "MFJ1",
    "RFJ4", "RFJ3", "RFJ2", "RFJ1", "LFJ5", "LFJ4", "LFJ3", "LFJ2", "LFJ1",
    "THJ5", "THJ4", "THJ3", "THJ2", "THJ1",
]  # fmt: skip


# -- an independent chain: URDF XML -> numpy forward kinematics --------------------------------
def _rpy(r, p, y):
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _axis_rot(axis, a):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


class NumpyChain:
    def __init__(self, path):
        root = ET.parse(path).getroot()
        self.joints = {}
        for j in root.findall("joint"):
            o = j.find("origin")
            xyz = [float(v) for v in o.get("xyz", "0 0 0").split()] if o is not None else [0, 0, 0]
            rpy = [float(v) for v in o.get("rpy", "0 0 0").split()] if o is not None else [0, 0, 0]
            ax = j.find("axis")
            lim = j.find("limit")
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = _rpy(*rpy), xyz
            self.joints[j.find("child").get("link")] = dict(
                name=j.get("name"), type=j.get("type"), parent=j.find("parent").get("link"), T=T,
                axis=[float(v) for v in ax.get("xyz").split()] if ax is not None else None,
                lower=float(lim.get("lower")) if lim is not None else None,
                upper=float(lim.get("upper")) if lim is not None else None,
            )  # fmt: skip
        self.links = [link.get("name") for link in root.findall("link")]

    def pose(self, link, q: dict):
        if link not in self.joints:
            return np.eye(4)
        j = self.joints[link]
        local = j["T"].copy()
        if j["type"] != "fixed":
            M = np.eye(4)
            M[:3, :3] = _axis_rot(j["axis"], q.get(j["name"], 0.0))
            local = local @ M
        return self.pose(j["parent"], q) @ local

    def in_palm(self, link, q):
        return np.linalg.inv(self.pose("palm", q)) @ self.pose(link, q)

    def limits(self):
        return {j["name"]: (j["lower"], j["upper"]) for j in self.joints.values() if j["type"] != "fixed"}


@pytest.fixture(scope="module")
def model64():
    return HandModel.shadow(dtype=torch.float64, num_surface_points=64)


def _random_q(chain: NumpyChain, names, n, seed):
    rng = np.random.default_rng(seed)
    lim = chain.limits()
    lo = np.array([lim[k][0] for k in names])
    hi = np.array([lim[k][1] for k in names])
    return lo + rng.random((n, len(names))) * (hi - lo)


def test_joint_order_and_names():
    assert list(JOINT_NAMES) == EXPECTED_JOINTS
    assert list(FINGER_JOINT_NAMES) == EXPECTED_JOINTS[2:]
    m = HandModel.shadow()
    assert m.joint_names == EXPECTED_JOINTS[2:] and m.num_joints == 22
    m24 = HandModel.shadow(wrist=True)
    assert m24.joint_names == EXPECTED_JOINTS and m24.num_joints == 24
    for name in ("forearm", "wrist", "palm", "ffknuckle", "ffproximal", "ffmiddle", "ffdistal", "fftip",
                 "lfmetacarpal", "thbase", "thproximal", "thhub", "thmiddle", "thdistal", "thtip"):  # fmt: skip
        assert name in m.link_names


def test_limits_match_reference(shadow_urdf_reference):
    ref = NumpyChain(shadow_urdf_reference).limits()
    m = HandModel.shadow(wrist=True, dtype=torch.float64)
    for i, name in enumerate(EXPECTED_JOINTS):
        assert m.lower[i].item() == pytest.approx(ref[name][0], abs=1e-9), name
        assert m.upper[i].item() == pytest.approx(ref[name][1], abs=1e-9), name
    m22 = HandModel.shadow()
    assert torch.allclose(m22.lower.double(), m.lower[2:]) and torch.allclose(m22.upper.double(), m.upper[2:])


def test_shipped_model_agrees_with_reference(shadow_urdf_reference, model64):
    ref = NumpyChain(shadow_urdf_reference)
    common = [n for n in model64.link_names if n in ref.links]
    assert len(common) >= 28
    q = _random_q(ref, EXPECTED_JOINTS, 60, seed=1)
    st = model64.forward(torch.as_tensor(q))
    ours = torch.linalg.solve(st.link_pose("palm")[:, None], st.link_poses).numpy()  # palm frame
    worst = 0.0
    for b in range(len(q)):
        qd = dict(zip(EXPECTED_JOINTS, q[b]))
        for name in common:
            theirs = ref.in_palm(name, qd)
            worst = max(worst, np.linalg.norm(ours[b, model64.link_index(name), :3, 3] - theirs[:3, 3]))
    assert worst < 1e-3
    assert worst < 1e-9  # the figures are the same, so in float64 the agreement is exact


@pytest.mark.parametrize("wrist", [False, True])
def test_fk_matches_numpy_chain_of_shipped_urdf(wrist):
    chain = NumpyChain(shadow_urdf_path(wrist=True))  # the file with every joint movable
    m = HandModel.shadow(dtype=torch.float64, wrist=wrist, num_surface_points=64)
    q = _random_q(chain, m.joint_names, 20, seed=2)
    R = Rotation.random(20, random_state=3).as_matrix()
    T = np.random.default_rng(4).normal(size=(20, 3)) * 0.1
    st = m.forward(torch.as_tensor(q), torch.as_tensor(R), torch.as_tensor(T))
    poses = st.link_poses.numpy()
    for b in range(20):
        qd = dict(zip(m.joint_names, q[b]))
        # (R, T) is the palm pose at zero wrist: the forearm-fixed frame that is the palm at 0
        base = chain.pose("palm", {})
        world = np.eye(4)
        world[:3, :3], world[:3, 3] = R[b], T[b]
        for name in m.link_names:
            expect = world @ np.linalg.inv(base) @ chain.pose(name, qd)
            np.testing.assert_allclose(poses[b, m.link_index(name)], expect, atol=1e-10, err_msg=name)


def test_22_joint_vector_equals_24_with_zero_wrist(model64):
    m24 = HandModel.shadow(dtype=torch.float64, wrist=True, num_surface_points=64)
    q = model64.random_q(5, seed=5)
    q24 = torch.cat((torch.zeros(5, 2, dtype=q.dtype), q), 1)
    a, b = model64.forward(q), m24.forward(q24)
    assert torch.allclose(a.link_poses, b.link_poses, atol=1e-12)
    assert torch.allclose(a.surface_points, b.surface_points, atol=1e-12)
    # the palm is exactly (R, T)
    assert torch.allclose(a.link_pose("palm"), torch.eye(4, dtype=q.dtype).expand(5, 4, 4), atol=1e-12)


def test_rotation_6d_input_equals_matrix(model64):
    q = model64.random_q(4, seed=6)
    R = torch.as_tensor(Rotation.random(4, random_state=7).as_matrix())
    T = torch.randn(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    d6 = torch.cat((R[:, :, 0], R[:, :, 1]), 1)  # first two columns, written out
    a, b = model64.forward(q, R, T), model64.forward(q, d6, T)
    assert torch.allclose(a.keypoints, b.keypoints, atol=1e-12)


def test_gradcheck_q_R6_T(model64):
    g = torch.Generator().manual_seed(8)
    q = model64.random_q(2, seed=9).clone().requires_grad_(True)
    R6 = torch.randn(2, 6, dtype=torch.float64, generator=g).requires_grad_(True)
    T = torch.randn(2, 3, dtype=torch.float64, generator=g).requires_grad_(True)

    def f(q, R6, T):
        st = model64.forward(q, R6, T)
        return torch.cat(
            (st.keypoints.flatten(1), st.surface_points.flatten(1), st.contact_points[:, ::7].flatten(1),
             st.sphere_centers[:, ::5].flatten(1), st.keypoint_normals.flatten(1)), 1
        )  # fmt: skip

    assert torch.autograd.gradcheck(f, (q, R6, T), eps=1e-6, atol=1e-6)


def test_gradcheck_24_joints_and_link_poses():
    m = HandModel.shadow(dtype=torch.float64, wrist=True, num_surface_points=32)
    q = m.random_q(2, seed=12).clone().requires_grad_(True)
    R6 = torch.randn(2, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(3)).requires_grad_(True)
    T = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda q, R6, T: m.forward(q, R6, T).link_poses, (q, R6, T), eps=1e-6, atol=1e-6)


def test_no_grad_path_equals_grad_path(model64):
    q = model64.random_q(3, seed=13)
    with torch.no_grad():
        a = model64.forward(q).link_poses
    b = model64.forward(q.clone().requires_grad_(True)).link_poses
    assert torch.equal(a, b.detach())


def test_float32_close_to_float64(model64):
    m32 = HandModel.shadow(dtype=torch.float32, num_surface_points=64)
    q = model64.random_q(8, seed=10)
    a = model64.forward(q).surface_points
    b = m32.forward(q.float()).surface_points
    assert b.dtype == torch.float32
    assert (a - b.double()).abs().max() < 1e-6


def test_clamp_and_limit_violation(model64):
    lo, hi = model64.lower, model64.upper
    q = torch.stack((lo - 0.1, hi + 0.2, 0.5 * (lo + hi)))
    c = model64.clamp(q)
    assert torch.equal(c[0], lo) and torch.equal(c[1], hi) and torch.equal(c[2], q[2])
    v = model64.limit_violation(q)
    assert v[0].item() == pytest.approx(0.1 * 22) and v[1].item() == pytest.approx(0.2 * 22) and v[2] == 0


def test_coupling_reduced_vector(model64):
    names = model64.reduced_joint_names
    assert len(names) == 18 and "FFJ1" not in names and "FFJ2" in names and "THJ1" in names
    qr = torch.arange(18, dtype=torch.float64)[None]
    q = model64.expand_coupled(qr)
    full = model64.joint_names
    for f in ("FF", "MF", "RF", "LF"):
        assert q[0, full.index(f + "J1")] == q[0, full.index(f + "J2")] == qr[0, names.index(f + "J2")]
    for n in names:
        assert q[0, full.index(n)] == qr[0, names.index(n)]
    assert torch.equal(model64.reduce_coupled(q), qr)
    assert HandModel.shadow(wrist=True).expand_coupled(torch.zeros(2, 20)).shape == (2, 24)


def test_named_poses_within_limits_and_coupled(model64):
    for name in model64.named_pose_names:
        q = model64.named_pose(name)
        assert q.shape == (22,)
        assert model64.limit_violation(q[None]).item() == 0, name
        for f in ("FF", "MF", "RF", "LF"):
            assert q[model64.joint_names.index(f + "J1")] == q[model64.joint_names.index(f + "J2")]
    with pytest.raises(TouchgraspError, match="poses"):
        model64.named_pose("fist")


def test_bad_shapes_raise(model64):
    with pytest.raises(TouchgraspError, match="22 or 24"):
        model64.forward(torch.zeros(3, 21, dtype=torch.float64))
    with pytest.raises(TouchgraspError, match="6D"):
        model64.forward(torch.zeros(3, 22, dtype=torch.float64), torch.zeros(3, 5, dtype=torch.float64))
    q, eye = torch.zeros(3, 22, dtype=torch.float64), torch.eye(3, dtype=torch.float64)
    with pytest.raises(TouchgraspError, match="R has batch size 2, q has 3"):
        model64.forward(q, eye.expand(2, 3, 3))
    with pytest.raises(TouchgraspError, match="T has batch size 2, q has 3"):
        model64.forward(q, eye.expand(3, 3, 3), torch.zeros(2, 3, dtype=torch.float64))
    with pytest.raises(TouchgraspError, match=r"T is \[B, 3\]"):
        model64.forward(q, eye, torch.zeros(3, 4, dtype=torch.float64))
    # one pose broadcasts over the batch
    one = model64.forward(q, eye[None], torch.ones(1, 3, dtype=torch.float64))
    assert torch.equal(one.keypoints[0], one.keypoints[2])


# -- rotation helpers against scipy ----------------------------------------------------------
def test_rotation_helpers_against_scipy():
    rot = Rotation.random(200, random_state=11)
    R = torch.as_tensor(rot.as_matrix())
    xyzw = rot.as_quat()
    wxyz = torch.as_tensor(np.concatenate((xyzw[:, 3:], xyzw[:, :3]), 1))
    ours = matrix_to_quaternion(R)
    assert torch.allclose(ours.abs(), wxyz.abs(), atol=1e-10)  # same up to sign
    assert (ours[:, 0] >= 0).all()
    assert torch.allclose(quaternion_to_matrix(wxyz), R, atol=1e-12)
    assert torch.allclose(axis_angle_to_matrix(torch.as_tensor(rot.as_rotvec())), R, atol=1e-12)
    assert torch.allclose(axis_angle_to_matrix(matrix_to_axis_angle(R)), R, atol=1e-10)
    d6 = matrix_to_rotation_6d(R)
    assert torch.allclose(d6[:, :3], R[:, :, 0]) and torch.allclose(d6[:, 3:], R[:, :, 1])
    assert torch.allclose(rotation_6d_to_matrix(d6), R, atol=1e-12)
    # Gram-Schmidt returns a rotation for any 6-vector
    M = rotation_6d_to_matrix(torch.randn(50, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(1)))
    assert torch.allclose(M @ M.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(50, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(M), torch.ones(50, dtype=torch.float64))


def test_rotation_gradients_finite_at_special_angles():
    R = torch.as_tensor(Rotation.from_rotvec([[0, 0, 0], [math.pi, 0, 0], [0, 1e-9, 0], [0.3, -2, 1]]).as_matrix())
    R.requires_grad_(True)
    matrix_to_axis_angle(R).sum().backward()
    assert torch.isfinite(R.grad).all()
    aa = torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.2, -0.3]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (aa,))


def test_coupling_matches_mjcf_tendons(shared_assets):
    path = shared_assets / "shadow_hand_mjcf" / "right_hand.xml"
    if not path.is_file():
        pytest.skip("../shared/assets/shadow_hand_mjcf is absent")
    from touchgrasp.hand import COUPLED_JOINTS

    pairs = set()
    for fixed in ET.parse(path).getroot().iter("fixed"):
        joints = frozenset(j.get("joint").removeprefix("rh_") for j in fixed.findall("joint"))
        pairs.add(joints)
    assert pairs == {frozenset(p) for p in COUPLED_JOINTS}


def test_gpu_matrix_product_path(monkeypatch, model64):
    """The broadcast 3x3 product used on GPUs gives the same poses and exact gradients."""
    from touchgrasp.hand import model as model_module

    q = model64.random_q(3, seed=14).clone().requires_grad_(True)
    R6 = torch.randn(3, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(4)).requires_grad_(True)
    expect = model64.forward(q, R6).link_poses.detach()
    monkeypatch.setattr(model_module, "_mm", lambda a, b: (a[..., :, :, None] * b[..., None, :, :]).sum(-2))
    assert torch.allclose(model64.forward(q, R6).link_poses, expect, atol=1e-12)
    assert torch.autograd.gradcheck(lambda q, R6: model64.forward(q, R6).keypoints, (q, R6), eps=1e-6, atol=1e-6)


# -- the Warp FK kernel (the CUDA default in float32), run here on Warp's CPU backend ----------
@pytest.mark.parametrize("wrist", [False, True])
def test_warp_fk_matches_numpy_chain(wrist):
    chain = NumpyChain(shadow_urdf_path(wrist=True))
    m = HandModel.shadow(wrist=wrist, num_surface_points=64, fk="warp")
    q = _random_q(chain, m.joint_names, 16, seed=7)
    R = Rotation.random(16, random_state=8).as_matrix()
    T = np.random.default_rng(9).normal(size=(16, 3)) * 0.1
    poses = m.forward(torch.tensor(q, dtype=torch.float32), torch.tensor(R, dtype=torch.float32),
                      torch.tensor(T, dtype=torch.float32)).link_poses.double().numpy()  # fmt: skip
    base = chain.pose("palm", {})
    for b in range(16):
        qd = dict(zip(m.joint_names, q[b]))
        world = np.eye(4)
        world[:3, :3], world[:3, 3] = R[b], T[b]
        for name in m.link_names:
            expect = world @ np.linalg.inv(base) @ chain.pose(name, qd)
            np.testing.assert_allclose(poses[b, m.link_index(name)], expect, atol=2e-6, err_msg=name)


def test_warp_fk_gradients_match_finite_differences():
    """The hand-written backward kernel against central differences of the float64 torch FK
    (an independent path), for every input at once through a random linear functional."""
    m32 = HandModel.shadow(num_surface_points=64, fk="warp")
    m64 = HandModel.shadow(dtype=torch.float64, num_surface_points=64, fk="torch")
    g = torch.Generator().manual_seed(11)
    q = m64.random_q(4, seed=12)
    R6, T = torch.randn(4, 6, dtype=torch.float64, generator=g), torch.randn(4, 3, dtype=torch.float64, generator=g) * 0.1
    w_rot = torch.randn(4, m64.num_links, 3, 3, dtype=torch.float64, generator=g)
    w_pos = torch.randn(4, m64.num_links, 3, dtype=torch.float64, generator=g)
    w_kp = torch.randn(4, 16, 3, dtype=torch.float64, generator=g)

    def f(model, q, R6, T):
        st = model.forward(q, R6, T)
        return (st.link_rot.double() * w_rot).sum() + (st.link_pos.double() * w_pos).sum() + (st.keypoints.double() * w_kp).sum()

    xs = [x.float().requires_grad_(True) for x in (q, R6, T)]
    f(m32, *xs).backward()
    for i, x in enumerate((q, R6, T)):
        num = torch.zeros_like(x)
        for idx in np.ndindex(*x.shape):
            hi, lo = [y.clone() for y in (q, R6, T)], [y.clone() for y in (q, R6, T)]
            hi[i][idx] += 1e-6
            lo[i][idx] -= 1e-6
            num[idx] = (f(m64, *hi) - f(m64, *lo)) / 2e-6
        np.testing.assert_allclose(xs[i].grad.double().numpy(), num.numpy(), rtol=1e-3, atol=2e-3)


def test_fk_backend_choice():
    assert HandModel.shadow(num_surface_points=64).fk == "auto"
    assert HandModel.shadow(num_surface_points=64)._warp_fk_here()  # float32: Warp
    assert not HandModel.shadow(dtype=torch.float64, num_surface_points=64)._warp_fk_here()
    with pytest.raises(TouchgraspError, match="fk must be one of"):
        HandModel.shadow(num_surface_points=64, fk="jax")


def test_model_pickles_after_a_warp_forward():
    """A posed model (its Warp FK uploads cached) pickles without them, e.g. into a spawned
    worker: the cached Warp descriptors hold raw device pointers, stale in another process."""
    import pickle

    m = HandModel.shadow(num_surface_points=64, fk="warp")
    q = m.random_q(2, seed=3)
    before = m.forward(q).keypoints
    assert m._kinematic_tree()._dev
    again = pickle.loads(pickle.dumps(m))
    assert again._kinematic_tree()._dev == {}
    assert torch.allclose(again.forward(q).keypoints, before)
