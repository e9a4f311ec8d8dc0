"""Force closure of a set of point contacts with friction: Ferrari–Canny ε, an LP test, an energy.

Conventions (the evaluation protocol of docs/evaluation.md):

- contact normals point INTO the object (the direction the finger pushes);
- the friction cone of each contact is linearised with ``num_edges`` edges
  ``f_j = n + mu (cos θ_j t1 + sin θ_j t2)`` (unit normal force, as GraspIt);
- the primitive wrench of an edge is ``[f; (p - c) × f / torque_scale]``; by default ``c`` is the
  centroid of the contacts and ``torque_scale`` their maximum distance from it, but callers that
  know the object pass its centroid and maximum radius (:func:`object_center_and_radius`), as
  GraspIt does;
- ε (GraspIt's "QM") is the distance from the origin to the boundary of the grasp wrench space,
  and −1 when the origin is not strictly inside it.

Two wrench spaces: ``norm="l1"`` (sum of normal forces ≤ 1: the convex hull of all primitive
wrenches) and ``norm="linf"`` (each normal force ≤ 1: the Minkowski sum over contacts of
``conv({0} ∪ primitive wrenches of the contact})``, built contact by contact and pruned to its hull
vertices after each step, which is exact).

Degenerate input never raises: ε is −1 and :class:`EpsilonResult` says why.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from touchgrasp.errors import TouchgraspError

WRENCH_DIM = 6
# The exact L∞ hull grows roughly like (E+1)^K before pruning: beyond this it takes minutes.
MAX_LINF_POINTS = 4000
_JOGGLE_ABOVE = 64
# Relative tolerances: a facet offset or an LP margin below these counts as "on the boundary".
_STRICT_TOL = 1e-9
_RANK_TOL = 1e-9


class EpsilonResult(NamedTuple):
    """ε and why it is −1 (``reason`` is "" for force closure)."""

    value: float
    reason: str

    @property
    def force_closure(self) -> bool:
        return self.value > 0


def _tangent_frame(n: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents per normal n [K,3], the first along the lever arm r [K,3] projected
    onto the tangent plane.

    Tying the cone edges to the lever arm makes ε exactly invariant to rigid motions and to the
    order of the contacts (a world-fixed frame would rotate the linearised cones relative to the
    grasp and change ε by up to the linearisation error). Where the arm is along the normal the
    world axis least aligned with n is used instead.
    """
    t1 = r - np.einsum("ij,ij->i", r, n)[:, None] * n
    length = np.linalg.norm(t1, axis=1)
    weak = length <= 1e-6 * np.maximum(np.linalg.norm(r, axis=1), 1e-300)
    if np.any(weak):
        nw = n[weak]
        axis = np.zeros_like(nw)
        axis[np.arange(len(nw)), np.argmin(np.abs(nw), axis=1)] = 1.0
        t1[weak] = np.cross(nw, axis)
        length[weak] = np.linalg.norm(t1[weak], axis=1)
    t1 = t1 / length[:, None]
    t2 = np.cross(n, t1)
    return t1, t2


def primitive_wrenches(
    points,
    normals,
    mu: float = 0.5,
    num_edges: int = 8,
    torque_scale: float | None = None,
    center=None,
) -> np.ndarray:
    """[K, num_edges, 6] primitive wrenches of K contacts (see the module docstring).

    Normals are normalised here; inputs are not checked (see :func:`epsilon` for that).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    c = p.mean(axis=0) if center is None else np.asarray(center, dtype=np.float64).reshape(3)
    if torque_scale is None:
        torque_scale = float(np.max(np.linalg.norm(p - c, axis=1))) if len(p) else 1.0
    t1, t2 = _tangent_frame(n, p - c)
    theta = 2.0 * np.pi * np.arange(num_edges) / num_edges
    # [K,E,3]
    f = (
        n[:, None, :]
        + mu * np.cos(theta)[None, :, None] * t1[:, None, :]
        + mu * np.sin(theta)[None, :, None] * t2[:, None, :]
    )
    with np.errstate(divide="ignore", invalid="ignore"):  # callers reject non-finite wrenches
        tau = np.cross((p - c)[:, None, :], f) / torque_scale
    return np.concatenate([f, tau], axis=-1)


def _check_input(points, normals, mu, num_edges, torque_scale, center=None):
    """(points [K,3], normals [K,3]) or the reason the contacts are degenerate.

    Malformed input (not numeric, not [K,3], an impossible friction coefficient, cone, torque
    scale or centre) is a caller's mistake and raises ValueError; a contact set that is well
    formed but cannot be in force closure (fewer than 2 contacts, a NaN from a failed contact
    query, a zero normal) is a physical answer and comes back as a reason (ε = −1).
    """
    try:
        p = np.asarray(points, dtype=np.float64)
        n = np.asarray(normals, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"contacts are not numeric arrays ({e})") from None
    if p.ndim != 2 or p.shape[-1] != 3 or n.shape != p.shape:
        raise ValueError(f"points and normals must both be [K,3], found {p.shape} and {n.shape}")
    if not np.isfinite(mu) or mu < 0:
        raise ValueError(f"friction coefficient must be finite and >= 0, found {mu}")
    if int(num_edges) < 3:
        raise ValueError(f"a friction cone needs at least 3 edges, found {num_edges}")
    if torque_scale is not None and not (np.isfinite(torque_scale) and torque_scale > 0):
        raise ValueError(f"torque_scale must be finite and > 0, found {torque_scale}")
    if center is not None:
        c = np.asarray(center, dtype=np.float64).reshape(-1)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"center must be a finite 3-vector, found {c}")
    if len(p) < 2:
        return f"{len(p)} contact(s): force closure needs at least 2"
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n))):
        return "NaN or infinite contact point or normal"
    if np.any(np.linalg.norm(n, axis=1) < 1e-12):
        return "a contact normal has zero length"
    return p, n


def _rank_deficient(w: np.ndarray) -> bool:
    s = np.linalg.svd(w, compute_uv=False)
    return s.size < WRENCH_DIM or s[WRENCH_DIM - 1] <= _RANK_TOL * max(s[0], 1e-300)


def _hull(points: np.ndarray):
    from scipy.spatial import ConvexHull, QhullError

    if len(points) > _JOGGLE_ABOVE:
        # Many wrenches put many on shared facets; qhull's exact merging then dominates (30 s
        # for 6 contacts x 64 edges against 6 s joggled; 2x on hand grasps) while joggling
        # moves ε by ~1e-8 relative.
        return ConvexHull(points, qhull_options="QJ")
    try:
        return ConvexHull(points)
    except QhullError:
        # Many coplanar wrenches (symmetric grasps, dense cones) can defeat qhull's merging;
        # joggling the input moves ε by about 1e-9 relative, far below the cone linearisation.
        return ConvexHull(points, qhull_options="QJ")


def _origin_distance(hull) -> tuple[float, str]:
    # qhull facets: normal·x + offset <= 0 inside, with unit normals, so the origin's distance
    # to facet k is -offset_k, positive when the origin is on the inner side.
    offsets = hull.equations[:, -1]
    scale = float(np.max(np.abs(hull.points))) or 1.0
    d = float(np.min(-offsets))
    if d <= _STRICT_TOL * scale:
        return -1.0, "the origin is not strictly inside the grasp wrench space"
    return d, ""


class LinfTooLarge(TouchgraspError, ValueError):
    """The L∞ wrench space of this many contacts and edges is too large to build exactly."""


def _minkowski_linf(w: np.ndarray) -> np.ndarray:
    """Hull vertices of Σ_i conv({0} ∪ w_i) for w [K,E,6]."""
    verts = np.vstack([np.zeros((1, WRENCH_DIM)), w[0]])
    for i in range(1, len(w)):
        local = np.vstack([np.zeros((1, WRENCH_DIM)), w[i]])
        if len(verts) * len(local) > MAX_LINF_POINTS:
            raise LinfTooLarge(
                f"the L-infinity wrench space of {len(w)} contacts with {w.shape[1]} cone edges "
                f"needs more than {MAX_LINF_POINTS} candidate vertices; use norm='l1' "
                "(the evaluation protocol), fewer edges or fewer contacts"
            )
        sums = (verts[:, None, :] + local[None, :, :]).reshape(-1, WRENCH_DIM)
        if len(sums) > WRENCH_DIM + 1 and not _rank_deficient(sums - sums.mean(axis=0)):
            sums = sums[_hull(sums).vertices]
        verts = sums
    return verts


def epsilon(
    points,
    normals,
    mu: float = 0.5,
    num_edges: int = 8,
    torque_scale: float | None = None,
    center=None,
    norm: str = "l1",
    return_reason: bool = False,
):
    """Ferrari–Canny ε of K point contacts (normals into the object); −1 without force closure.

    ``points``/``normals``: [K,3]. ``torque_scale``/``center``: see the module docstring (pass the
    object's maximum radius and centroid to follow the evaluation protocol). ``norm``: ``"l1"``
    (GraspIt's QM) or ``"linf"`` (exact, so only for a few contacts: :class:`LinfTooLarge` beyond
    ``MAX_LINF_POINTS`` candidate vertices). With ``return_reason=True`` an :class:`EpsilonResult`
    ``(value, reason)`` comes back instead of a float. Degenerate contacts give −1 with their
    reason; malformed input (not [K,3], μ < 0, fewer than 3 cone edges, ...) raises ValueError.
    """
    if norm not in ("l1", "linf"):
        raise ValueError(f"norm must be 'l1' or 'linf', found {norm!r}")
    result = _epsilon(points, normals, mu, num_edges, torque_scale, center, norm)
    return result if return_reason else result.value


def _epsilon(points, normals, mu, num_edges, torque_scale, center, norm) -> EpsilonResult:
    checked = _check_input(points, normals, mu, num_edges, torque_scale, center)
    if isinstance(checked, str):
        return EpsilonResult(-1.0, checked)
    p, n = checked
    if torque_scale is None and center is None and np.ptp(p, axis=0).max() < 1e-12:
        return EpsilonResult(-1.0, "all contacts coincide")
    w = primitive_wrenches(p, n, mu, int(num_edges), torque_scale, center)
    flat = w.reshape(-1, WRENCH_DIM)
    if not np.all(np.isfinite(flat)):
        return EpsilonResult(-1.0, "non-finite wrenches (zero torque scale?)")
    if _rank_deficient(flat):
        return EpsilonResult(-1.0, "the primitive wrenches do not span 6-D (coplanar or rank-deficient)")
    try:
        hull = _hull(_minkowski_linf(w) if norm == "linf" else flat)
    except LinfTooLarge:
        raise
    except Exception as e:  # scipy.spatial.QhullError and numerical failures inside qhull
        return EpsilonResult(-1.0, f"qhull failed: {str(e).splitlines()[0] if str(e) else type(e).__name__}")
    value, reason = _origin_distance(hull)
    return EpsilonResult(value, reason)


def force_closure(
    points,
    normals,
    mu: float = 0.5,
    num_edges: int = 8,
    torque_scale: float | None = None,
    center=None,
    return_margin: bool = False,
):
    """True when the contacts are in force closure (linearised cones), decided by an LP.

    The primitive wrenches W [6,M] positively span R^6 iff they have rank 6 and some strictly
    positive combination of them is zero. The LP maximises t subject to W α = 0, Σ α = 1,
    α ≥ t; force closure iff t* > 0. No convex hull is built. ``return_margin`` also returns t*.
    """
    from scipy.optimize import linprog

    checked = _check_input(points, normals, mu, num_edges, torque_scale, center)
    if isinstance(checked, str):
        return (False, 0.0) if return_margin else False
    p, n = checked
    flat = primitive_wrenches(p, n, mu, int(num_edges), torque_scale, center).reshape(-1, WRENCH_DIM)
    if not np.all(np.isfinite(flat)) or _rank_deficient(flat):
        return (False, 0.0) if return_margin else False
    m = flat.shape[0]
    # Variables [α_1..α_M, t]; minimise -t.
    cost = np.zeros(m + 1)
    cost[-1] = -1.0
    a_eq = np.zeros((WRENCH_DIM + 1, m + 1))
    a_eq[:WRENCH_DIM, :m] = flat.T
    a_eq[WRENCH_DIM, :m] = 1.0
    b_eq = np.zeros(WRENCH_DIM + 1)
    b_eq[-1] = 1.0
    a_ub = np.hstack([-np.eye(m), np.ones((m, 1))])  # t - α_i <= 0
    b_ub = np.zeros(m)
    bounds = [(0, None)] * m + [(None, 1.0 / m)]
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs")
    margin = float(res.x[-1]) if res.status == 0 else 0.0
    # t* is at most 1/M; compare relative to that so the decision does not depend on M.
    ok = bool(res.status == 0 and margin * m > 1e-9)
    return (ok, margin) if return_margin else ok


def object_center_and_radius(vertices, faces=None) -> tuple[np.ndarray, float]:
    """The object's centroid and maximum radius from it (GraspIt's torque scale).

    The centroid is the volume centroid of a closed mesh, else the area-weighted surface centroid,
    else the vertex mean (no faces).
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    c = v.mean(axis=0)
    if faces is not None and len(faces):
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        a, b, d = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        # Signed tetrahedron volumes against the origin: the volume centroid of a closed mesh.
        vol6 = np.einsum("ij,ij->i", a, np.cross(b, d))
        total = vol6.sum()
        area = 0.5 * np.linalg.norm(np.cross(b - a, d - a), axis=1)
        if abs(total) > 1e-12 * max(np.ptp(v, axis=0).max(), 1e-12) ** 3 * 6 and _is_closed(f):
            c = (vol6[:, None] * (a + b + d)).sum(axis=0) / (4.0 * total)
        elif area.sum() > 0:
            c = (area[:, None] * (a + b + d) / 3.0).sum(axis=0) / area.sum()
    return c, float(np.max(np.linalg.norm(v - c, axis=1)))


def _is_closed(faces: np.ndarray) -> bool:
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


# --- differentiable energy --------------------------------------------------------------------


def force_closure_energy(points, normals, center=None, torque_scale=None, weights=None):
    """Batched differentiable force-closure energy (DexGraspNet): ``‖G n‖₂`` per grasp.

    ``points``, ``normals``: torch tensors [B,K,3] (normals into the object, unit length expected);
    ``G`` stacks ``[I; [p - c]×]`` per contact, so ``G n`` is the net wrench of unit normal forces
    at the contacts — zero for a frictionless equilibrium, which with friction is a proxy for force
    closure. ``center`` [3] or [B,3] (default: the origin, the object frame), ``torque_scale``
    float or [B] (default 1). ``weights`` [B,K] scale each contact (0 = not a contact).
    Returns [B].
    """
    import torch

    p = points
    n = normals
    if weights is not None:
        n = n * weights.unsqueeze(-1)
    if center is not None:
        c = torch.as_tensor(center, dtype=p.dtype, device=p.device)
        p = p - (c.unsqueeze(-2) if c.dim() == 2 else c)
    force = n.sum(dim=-2)
    torque = torch.cross(p, n, dim=-1).sum(dim=-2)
    if torque_scale is not None:
        s = torch.as_tensor(torque_scale, dtype=p.dtype, device=p.device)
        torque = torque / (s.unsqueeze(-1) if s.dim() == 1 else s)
    # A small floor keeps the gradient of the norm finite at an exact equilibrium.
    return torch.sqrt((force * force).sum(-1) + (torque * torque).sum(-1) + 1e-12)
