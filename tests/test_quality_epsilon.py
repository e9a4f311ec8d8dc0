"""Ferrari–Canny ε, the force-closure LP and the force-closure energy against independent references."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation

from touchgrasp.quality.epsilon import (
    EpsilonResult,
    epsilon,
    force_closure,
    force_closure_energy,
    object_center_and_radius,
    primitive_wrenches,
)

AXES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def _polar_vertex_reference(w):
    """Distance from the origin to the boundary of conv(w), origin inside, with no hull code:
    it is 1 / max |v| over the vertices of the polar polytope {v : w_j·v <= 1}, and every vertex
    solves six active constraints, so enumerate all six-subsets."""
    from itertools import combinations

    subsets = np.array(list(combinations(range(len(w)), 6)))
    a = w[subsets]  # [S,6,6]
    ok = np.abs(np.linalg.det(a)) > 1e-10
    v = np.linalg.solve(a[ok], np.ones((int(ok.sum()), 6, 1)))[..., 0]
    feasible = (v @ w.T <= 1 + 1e-9).all(axis=1)
    return 1.0 / np.linalg.norm(v[feasible], axis=1).max()


def _ray_inside(w, u, t):
    """Is t·u in conv(w)? (LP feasibility)"""
    m = len(w)
    a_eq = np.vstack([w.T, np.ones((1, m))])
    b_eq = np.concatenate([t * u, [1.0]])
    r = linprog(np.zeros(m), A_eq=a_eq, b_eq=b_eq, bounds=[(0, None)] * m, method="highs")
    return r.status == 0


def test_six_contacts_on_unit_sphere_converge_to_analytic_value():
    target = 0.5 * np.sqrt(2.0 / 3.0)  # μ·√(2/3)
    values = {e: epsilon(AXES, -AXES, mu=0.5, num_edges=e) for e in (4, 8, 16, 32)}
    # Linearised cones are inscribed in the true cones: ε can only grow with the edge count
    # (16 and 32 edges contain the 8 and 16 edge cones) and never pass the limit; large
    # wrench sets are joggled by qhull, which moves ε by ~1e-8.
    assert values[8] <= values[16] + 1e-7 <= values[32] + 2e-7
    assert all(v <= target + 1e-7 for v in values.values())
    assert values[4] < values[8]
    assert values[32] == pytest.approx(target, rel=0.01)


@pytest.mark.slow
def test_six_contacts_64_edges_within_one_percent():
    assert epsilon(AXES, -AXES, mu=0.5, num_edges=64) == pytest.approx(0.5 * np.sqrt(2 / 3), rel=0.01)


def test_epsilon_matches_support_function_reference():
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(40):
        k = int(rng.integers(3, 5))
        p = rng.normal(size=(k, 3))
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        n = -p + 0.3 * rng.normal(size=(k, 3))
        c = np.zeros(3)
        eps = epsilon(p, n, mu=0.5, num_edges=4, torque_scale=1.0, center=c)
        # the wrenches follow the definition (unit normal force, tangential μ, p × f) ...
        w = primitive_wrenches(p, n, 0.5, 4, 1.0, c).reshape(-1, 6)
        nn = n / np.linalg.norm(n, axis=1, keepdims=True)
        f = w[:, :3].reshape(k, 4, 3)
        assert np.allclose(np.einsum("ke,ke->k", (f - nn[:, None]).reshape(-1, 3), np.repeat(nn, 4, 0)), 0)
        assert np.allclose(np.linalg.norm((f - nn[:, None]), axis=-1), 0.5)
        assert np.allclose(w[:, 3:], np.cross(np.repeat(p, 4, 0), w[:, :3]))
        if eps <= 0:
            continue
        # ... and ε is the distance from the origin to their hull, found here without a hull
        checked += 1
        assert _polar_vertex_reference(w) == pytest.approx(eps, rel=1e-7)
        for u in rng.normal(size=(5, 6)):
            u /= np.linalg.norm(u)
            assert _ray_inside(w, u, 0.999 * eps)
    assert checked >= 4


def test_two_antipodal_contacts_are_not_force_closure():
    p = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    r = epsilon(p, -p, mu=0.5, return_reason=True)
    assert isinstance(r, EpsilonResult) and r.value == -1.0 and r.reason
    assert not force_closure(p, -p, mu=0.5)


def test_invariant_to_rigid_motion_and_reordering():
    rng = np.random.default_rng(2)
    found = 0
    for _ in range(20):
        k = int(rng.integers(3, 7))
        p = rng.normal(size=(k, 3))
        n = -p + 0.2 * rng.normal(size=(k, 3))
        e0 = epsilon(p, n)
        if e0 <= 0:
            continue
        found += 1
        rot = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        t = rng.normal(size=3) * 5
        e1 = epsilon(p @ rot.T + t, n @ rot.T)
        perm = rng.permutation(k)
        e2 = epsilon(p[perm], n[perm])
        c = rng.normal(size=3)
        e3 = epsilon(p, n, center=c, torque_scale=2.0)
        e4 = epsilon(p @ rot.T + t, n @ rot.T, center=c @ rot.T + t, torque_scale=2.0)
        assert e1 == pytest.approx(e0, rel=1e-7)
        assert e2 == pytest.approx(e0, rel=1e-7)
        assert e4 == pytest.approx(e3, rel=1e-7)
    assert found >= 5


def _box_contacts(rng, k, half=np.array([0.05, 0.03, 0.02])):
    face = rng.integers(0, 6, size=k)
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    p = rng.uniform(-1, 1, size=(k, 3)) * half
    p[np.arange(k), axis] = sign * half[axis]
    n = np.zeros((k, 3))
    n[np.arange(k), axis] = -sign
    return p, n


def _cylinder_contacts(rng, k, r=0.03, h=0.1):
    p, n = np.zeros((k, 3)), np.zeros((k, 3))
    for i in range(k):
        if rng.random() < 0.7:
            a = rng.uniform(0, 2 * np.pi)
            p[i] = [r * np.cos(a), r * np.sin(a), rng.uniform(-h / 2, h / 2)]
            n[i] = [-np.cos(a), -np.sin(a), 0]
        else:
            s = rng.choice([-1.0, 1.0])
            rad, a = r * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
            p[i] = [rad * np.cos(a), rad * np.sin(a), s * h / 2]
            n[i] = [0, 0, -s]
    return p, n


@pytest.mark.parametrize("shape", ["box", "cylinder"])
def test_force_closure_lp_agrees_with_epsilon(shape):
    rng = np.random.default_rng(3 if shape == "box" else 4)
    sampler = _box_contacts if shape == "box" else _cylinder_contacts
    positives = negatives = 0
    for _ in range(60):
        k = int(rng.integers(2, 6))
        p, n = sampler(rng, k)
        mu = float(rng.choice([0.2, 0.5, 1.0]))
        eps = epsilon(p, n, mu=mu, center=np.zeros(3), torque_scale=0.06)
        if 0 < abs(eps) < 1e-6:
            continue
        fc = force_closure(p, n, mu=mu, center=np.zeros(3), torque_scale=0.06)
        assert fc == (eps > 0), (p, n, mu, eps)
        positives += fc
        negatives += not fc
    assert positives >= 5 and negatives >= 5


@pytest.mark.parametrize(
    "points,normals",
    [
        (np.zeros((0, 3)), np.zeros((0, 3))),
        (np.ones((1, 3)), -np.ones((1, 3))),
        (np.array([[0, 0, 0], [1.0, np.nan, 0]]), np.ones((2, 3))),
        (AXES, np.zeros((6, 3))),  # zero normals
        (np.array([[0.0, 0, z] for z in (-1, 0, 1, 2)]), np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]])),  # collinear
        (np.ones((4, 3)), -np.ones((4, 3))),  # coincident contacts
    ],
)
def test_degenerate_inputs_return_minus_one_with_reason(points, normals):
    r = epsilon(points, normals, return_reason=True)
    assert r.value == -1.0 and isinstance(r.reason, str) and r.reason
    assert force_closure(points, normals) is False


@pytest.mark.parametrize(
    "points,normals,kwargs,match",
    [
        (np.ones((3, 2)), np.ones((3, 2)), {}, r"\[K,3\], found \(3, 2\)"),
        (AXES, -AXES[:4], {}, r"\[K,3\]"),
        ("abc", None, {}, "not numeric"),
        (AXES, -AXES, {"mu": -0.1}, "friction coefficient"),
        (AXES, -AXES, {"num_edges": 2}, "at least 3 edges"),
        (AXES, -AXES, {"torque_scale": 0.0}, "torque_scale"),
        (AXES, -AXES, {"center": [0.0, 0.0]}, "center must be a finite 3-vector"),
    ],
)
def test_malformed_inputs_raise(points, normals, kwargs, match):
    # A caller's mistake must not read as "no force closure".
    with pytest.raises(ValueError, match=match):
        epsilon(points, normals, **kwargs)
    with pytest.raises(ValueError, match=match):
        force_closure(points, normals, **kwargs)


def test_frictionless_six_contacts_have_no_strict_interior():
    r = epsilon(AXES, -AXES, mu=0.0, return_reason=True)
    assert r.value == -1.0 and r.reason


def test_linf_contains_l1_and_is_invariant():
    rng = np.random.default_rng(5)
    p = np.array([[0.03, 0, 0], [-0.03, 0.0, 0.01], [0, 0.03, -0.01], [0.0, -0.03, 0.0]])
    # normals off the lever arms, so the cone edges are tied to the grasp (see _tangent_frame)
    n = -p / np.linalg.norm(p, axis=1, keepdims=True) + 0.2 * rng.normal(size=(4, 3))
    l1 = epsilon(p, n, num_edges=4, center=np.zeros(3), torque_scale=0.03)
    linf = epsilon(p, n, num_edges=4, center=np.zeros(3), torque_scale=0.03, norm="linf")
    assert l1 > 0 and linf >= l1 - 1e-12  # the L∞ space contains the L1 space
    rot = Rotation.random(random_state=7).as_matrix()
    t = rng.normal(size=3)
    linf2 = epsilon(p @ rot.T + t, n @ rot.T, num_edges=4, center=t, torque_scale=0.03, norm="linf")
    assert linf2 == pytest.approx(linf, rel=1e-6)
    # Reference: the L∞ space is the hull of every sum of one wrench (or nothing) per contact.
    w = primitive_wrenches(p, n, 0.5, 4, 0.03, np.zeros(3))
    sums = np.array([a + b + c + d for a in np.vstack([[0] * 6, w[0]]) for b in np.vstack([[0] * 6, w[1]])
                     for c in np.vstack([[0] * 6, w[2]]) for d in np.vstack([[0] * 6, w[3]])])
    from scipy.spatial import ConvexHull

    ref = float(np.min(-ConvexHull(sums).equations[:, -1]))  # all sums, no pruning
    assert ref == pytest.approx(linf, rel=1e-6)  # joggled hulls differ by ~1e-9


def test_object_center_and_radius_of_a_box():
    import trimesh

    m = trimesh.creation.box(extents=(0.2, 0.1, 0.04))
    m.apply_translation((1.0, 2.0, 3.0))
    c, r = object_center_and_radius(m.vertices, m.faces)
    assert np.allclose(c, (1, 2, 3))
    assert r == pytest.approx(np.linalg.norm([0.1, 0.05, 0.02]))


def _energy_reference(p, n, c, s):
    """‖G n‖ with G = [I ... I; [p1-c]x/s ... [pk-c]x/s] built explicitly."""
    def skew(v):
        return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])

    g = np.vstack([np.hstack([np.eye(3)] * len(p)), np.hstack([skew(pi - c) / s for pi in p])])
    return np.linalg.norm(g @ n.reshape(-1))


def test_force_closure_energy_matches_grasp_matrix_and_gradcheck():
    rng = np.random.default_rng(6)
    p = rng.normal(size=(4, 5, 3))
    n = rng.normal(size=(4, 5, 3))
    c = rng.normal(size=3)
    pt = torch.tensor(p, requires_grad=True)
    nt = torch.tensor(n)
    e = force_closure_energy(pt, nt, center=torch.tensor(c), torque_scale=0.5)
    ref = [_energy_reference(p[b], n[b], c, 0.5) for b in range(4)]
    assert np.allclose(e.detach().numpy(), ref, rtol=1e-6)
    assert torch.autograd.gradcheck(
        lambda x: force_closure_energy(x, nt, center=torch.tensor(c), torque_scale=0.5), (pt,)
    )
    # balanced antipodal pair: zero net wrench
    q = torch.tensor([[[1.0, 0, 0], [-1.0, 0, 0]]])
    assert float(force_closure_energy(q, -q)) < 1e-5
