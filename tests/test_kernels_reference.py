"""Brute-force torch references for the kernel tests, and checks of the references themselves.

Closest point on a triangle = the best of its three edge segments and, when the projection falls
inside, the projection on its plane: no barycentric special cases, so degenerate triangles
(zero area, repeated vertices) are handled by the segment candidates. Signs come from the
generalised winding number (sum of solid angles / 4π, Van Oosterom–Strackee).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh


def _closest_on_segments(p, a, b):
    # p [N,1,3]; a, b [1,F,3] -> closest [N,F,3]
    ab = b - a
    denom = (ab * ab).sum(-1)
    t = ((p - a) * ab).sum(-1) / torch.where(denom > 0, denom, torch.ones_like(denom))
    t = torch.where(denom > 0, t.clamp(0.0, 1.0), torch.zeros_like(t))
    return a + t.unsqueeze(-1) * ab


def closest_points_brute(points, vertices, faces):
    """For points [N,3] and a mesh: closest point per (point, face) [N,F,3] (float64)."""
    p = torch.as_tensor(points, dtype=torch.float64).unsqueeze(1)
    v = torch.as_tensor(np.asarray(vertices), dtype=torch.float64)
    f = torch.as_tensor(np.asarray(faces), dtype=torch.int64)
    a, b, c = (v[f[:, i]].unsqueeze(0) for i in range(3))
    cands = [_closest_on_segments(p, a, b), _closest_on_segments(p, b, c),
             _closest_on_segments(p, c, a)]
    n = torch.cross(b - a, c - a, dim=-1)
    nn = (n * n).sum(-1)
    ok = nn > 1e-30
    nsafe = torch.where(ok.unsqueeze(-1), n, torch.ones_like(n))
    proj = p - (((p - a) * nsafe).sum(-1) / torch.where(ok, nn, torch.ones_like(nn))).unsqueeze(-1) * nsafe
    # inside test: proj on the same side of all three edges (w.r.t. the normal)
    e0 = (torch.cross(b - a, proj - a, dim=-1) * nsafe).sum(-1)
    e1 = (torch.cross(c - b, proj - b, dim=-1) * nsafe).sum(-1)
    e2 = (torch.cross(a - c, proj - c, dim=-1) * nsafe).sum(-1)
    inside = ok & (e0 >= 0) & (e1 >= 0) & (e2 >= 0)
    stacked = torch.stack(cands, dim=0)  # [3,N,F,3]
    d2 = ((stacked - p.unsqueeze(0)) ** 2).sum(-1)  # [3,N,F]
    best = d2.argmin(0)
    closest = torch.gather(stacked, 0, best.unsqueeze(0).unsqueeze(-1).expand(1, *best.shape, 3))[0]
    closest = torch.where(inside.unsqueeze(-1), proj, closest)
    return closest


def unsigned_brute(points, vertices, faces, face_subset=None):
    """(distance [N], closest [N,3], face [N], ambiguous [N]) by brute force over all faces.

    Differentiable w.r.t. points (autograd through the min). `ambiguous` marks points whose
    nearest faces (within float32 reach of the minimum) disagree on the closest point (medial
    axis, or faces meeting at a crease: the gradient is not unique at float32 precision).
    """
    faces = np.asarray(faces)
    idx = np.arange(len(faces)) if face_subset is None else np.asarray(face_subset)
    pts = points if isinstance(points, torch.Tensor) else torch.as_tensor(points)
    pts = pts.to(torch.float64)
    c = closest_points_brute(pts, vertices, faces[idx])
    d = torch.sqrt(((pts.unsqueeze(1) - c) ** 2).sum(-1) + 0.0)
    dist, j = d.min(1)
    closest = c[torch.arange(len(pts)), j]
    with torch.no_grad():
        near = d <= dist.unsqueeze(1) + 1e-7
        spread = ((c - closest.unsqueeze(1)).norm(dim=-1) * near).amax(1)
        # closest points differing by more than float32 resolves, or by enough to turn the
        # direction (p - c)/|p - c| noticeably: either way the kernel may pick the other face
        ambiguous = (spread > 1e-5) | (spread > 5e-5 * dist)
    return dist, closest, torch.as_tensor(idx)[j], ambiguous


def winding_number_brute(points, vertices, faces):
    """Generalised winding number [N] of points w.r.t. a triangle mesh (float64)."""
    p = torch.as_tensor(points, dtype=torch.float64).detach()
    v = torch.as_tensor(np.asarray(vertices), dtype=torch.float64)
    f = torch.as_tensor(np.asarray(faces), dtype=torch.int64)
    a, b, c = (v[f[:, i]].unsqueeze(0) - p.unsqueeze(1) for i in range(3))
    la, lb, lc = a.norm(dim=-1), b.norm(dim=-1), c.norm(dim=-1)
    det = (a * torch.cross(b, c, dim=-1)).sum(-1)
    den = la * lb * lc + (a * b).sum(-1) * lc + (b * c).sum(-1) * la + (c * a).sum(-1) * lb
    return (2.0 * torch.atan2(det, den)).sum(1) / (4.0 * math.pi)


def signed_brute(points, vertices, faces):
    """Signed distance by brute force (negative where the winding number exceeds 0.5)."""
    dist, closest, face, amb = unsigned_brute(points, vertices, faces)
    w = winding_number_brute(points, vertices, faces)
    sign = torch.where(w > 0.5, -1.0, 1.0).to(torch.float64)
    return sign * dist, closest, face, amb, w


# ------------------------------------------------------------------------------------------
# the references against independent ground truth


def test_reference_matches_trimesh_closest_point():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(200, 3)) * 0.8
    dist, closest, _, _ = unsigned_brute(torch.as_tensor(pts), mesh.vertices, mesh.faces)
    t_closest, t_dist, _ = trimesh.proximity.closest_point(mesh, pts)
    np.testing.assert_allclose(dist.numpy(), t_dist, atol=1e-9)
    np.testing.assert_allclose(closest.numpy(), t_closest, atol=1e-7)


def test_reference_handles_degenerate_triangles():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 3, 1]])  # collinear, and a repeated vertex
    p = torch.tensor([[0.5, 1.0, 0.0], [3.0, 0.0, 0.0], [-1.0, 0.0, 2.0]], dtype=torch.float64)
    dist, _, _, _ = unsigned_brute(p, v, f)
    np.testing.assert_allclose(dist.numpy(), [1.0, 1.0, math.sqrt(5.0)], atol=1e-12)


def test_reference_winding_number_of_a_box():
    box = trimesh.creation.box(extents=(1, 1, 1))
    p = np.array([[0, 0, 0], [0.4, -0.3, 0.2], [2, 0, 0], [0, 0.6, 0]])
    w = winding_number_brute(p, box.vertices, box.faces).numpy()
    np.testing.assert_allclose(w, [1, 1, 0, 0], atol=1e-9)


@pytest.mark.parametrize("subdivisions", [1, 3])
def test_reference_sphere_distance_is_analytic_on_the_normals(subdivisions):
    # along a vertex's direction, the closest point of an icosphere is that vertex
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = mesh.vertices[:20]
    p = v * 1.3
    dist, closest, _, _ = unsigned_brute(torch.as_tensor(p), mesh.vertices, mesh.faces)
    np.testing.assert_allclose(dist.numpy(), 0.3, atol=1e-12)
    np.testing.assert_allclose(closest.numpy(), v, atol=1e-12)
