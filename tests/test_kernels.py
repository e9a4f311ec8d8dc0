"""MeshSDF / BatchedMeshSDF against brute-force torch references and trimesh."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from test_kernels_reference import (
    closest_points_brute,
    signed_brute,
    unsigned_brute,
    winding_number_brute,
)
from touchgrasp.kernels import BatchedMeshSDF, MeshSDF

R = 0.05  # hand-scale objects, metres


def noisy_sphere(subdivisions=2, radius=R, noise=0.15, seed=0):
    """Star-shaped, watertight, non-convex: an icosphere with radial noise."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    rng = np.random.default_rng(seed)
    scale = radius * (1.0 + noise * rng.uniform(-1, 1, size=(len(m.vertices), 1)))
    return m.vertices * scale, np.asarray(m.faces)


def sample_points(vertices, faces, seed=0, n_random=150):
    """Random points inside and outside, and points near vertices and edges on both sides."""
    rng = np.random.default_rng(seed)
    v, f = np.asarray(vertices), np.asarray(faces)
    lo, hi = v.min(0), v.max(0)
    span = hi - lo
    random = rng.uniform(lo - 0.3 * span, hi + 0.3 * span, size=(n_random, 3))
    vi = rng.choice(len(v), 30, replace=False)
    radial = v[vi] / np.linalg.norm(v[vi], axis=1, keepdims=True)
    near_vertex = np.concatenate([v[vi] + 0.2 * R * radial, v[vi] - 0.05 * R * radial,
                                  v[vi] + 5e-3 * R * radial])
    fi = rng.choice(len(f), 30, replace=False)
    mid = 0.5 * (v[f[fi, 0]] + v[f[fi, 1]])
    near_edge = np.concatenate([mid * 1.1, mid * 0.97, mid * 1.005])
    return np.concatenate([random, near_vertex, near_edge])


def on_face_points(vertices, faces, seed=0, n=40):
    rng = np.random.default_rng(seed)
    v, f = np.asarray(vertices), np.asarray(faces)
    fi = rng.choice(len(f), n, replace=False)
    w = rng.uniform(0.2, 0.6, size=(n, 3))
    w /= w.sum(1, keepdims=True)
    p = (w[:, :, None] * v[f[fi]]).sum(1)
    return p, fi


def face_normals(vertices, faces):
    v, f = np.asarray(vertices), np.asarray(faces)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _check_against_brute(sdf_query, points, vertices, faces):
    p = torch.tensor(points, dtype=torch.float32, requires_grad=True)
    r = sdf_query(p)
    assert not r.far.any()
    ref_d, ref_c, _, amb, w = signed_brute(p, vertices, faces)
    on_surface = ref_d.abs() < 1e-6
    clear = ~amb & ~on_surface & ((w - 0.5).abs() > 0.1)
    np.testing.assert_allclose(r.distance.detach().abs().numpy(), ref_d.detach().abs().numpy(),
                               atol=2e-6)
    np.testing.assert_allclose(r.distance.detach()[clear].numpy(), ref_d.detach()[clear].numpy(),
                               atol=2e-6)
    np.testing.assert_allclose(r.closest[~amb].numpy(), ref_c[~amb].detach().numpy(), atol=2e-6)
    # gradient: autograd through the brute-force min
    (g,) = torch.autograd.grad(r.distance.sum(), p)
    q = p.detach().double().requires_grad_(True)
    ref_d2, _, _, _, _ = signed_brute(q, vertices, faces)
    (g_ref,) = torch.autograd.grad(ref_d2.sum(), q)
    steep = clear & (ref_d.detach().abs() > 1e-4)  # float32 closest points resolve no finer
    np.testing.assert_allclose(g[steep].numpy(), g_ref[steep].numpy(), atol=1e-4)
    assert clear.sum() > 0.8 * len(points)


@pytest.mark.parametrize("sign", ["normal", "winding", "warp_normal"])
def test_signed_distance_closest_point_and_gradient_match_brute_force(sign):
    v, f = noisy_sphere()
    sdf = MeshSDF(v, f, max_dist=1.0, sign=sign)
    _check_against_brute(sdf.query, sample_points(v, f), v, f)


def two_walls():
    """Two separate 1 cm thick slabs, 2 cm apart: a gap whose mid-plane is x = 0."""
    walls = []
    for x in (0.015, -0.015):
        box = trimesh.creation.box(extents=(0.01, 0.05, 0.05)).subdivide().subdivide()
        box.apply_translation((x, 0, 0))
        walls.append(box)
    m = trimesh.util.concatenate(walls)
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.mark.parametrize("sign", ["normal", "winding"])
def test_sign_is_right_where_opposite_walls_are_equally_far(sign):
    # Points within 2 um of the gap's mid-plane are (nearly) equidistant from both walls, and the
    # centre of a sphere from all its faces: summing the normals of every face at the minimum
    # distance (Warp's mesh_query_point_sign_normal) gets most of them wrong.
    v, f = two_walls()
    rng = np.random.default_rng(0)
    p = np.zeros((500, 3))
    p[:, 1:] = rng.uniform(-0.02, 0.02, size=(500, 2))
    p[:, 0] = rng.uniform(-2e-6, 2e-6, size=500)
    r = MeshSDF(v, f, sign=sign).query(torch.tensor(p, dtype=torch.float32))
    assert torch.all(r.distance > 0)
    np.testing.assert_allclose(r.distance.numpy(), 0.01 - np.abs(p[:, 0]), atol=2e-6)
    s = trimesh.creation.icosphere(subdivisions=3, radius=R)
    centre = MeshSDF(s.vertices, s.faces, sign=sign).query(torch.zeros(1, 3))
    assert centre.distance.item() < -0.99 * R
    depth = MeshSDF(v, f, sign=sign).penetration_depth(torch.tensor(p, dtype=torch.float32)[None])
    assert torch.all(depth == 0)


def test_sign_near_sharp_edges_and_vertices_of_a_spiky_shape():
    # strong radial noise: sharp convex and reflex edges and vertices, where only the normal of
    # the right feature (vertex or edge pseudo-normal) gives the right sign for close points
    v, f = noisy_sphere(subdivisions=2, noise=0.6, seed=8)
    rng = np.random.default_rng(8)
    fi = rng.choice(len(f), 120, replace=False)
    corner = v[f[fi, 0]]
    edge = 0.5 * (v[f[fi, 1]] + v[f[fi, 2]])
    base = np.concatenate([corner, edge, corner, edge])
    pts = base + rng.normal(size=base.shape) * 0.03 * R
    ref_d, _, _, amb, w = signed_brute(torch.tensor(pts), v, f)
    r = MeshSDF(v, f).query(torch.tensor(pts, dtype=torch.float32))
    clear = ((w - 0.5).abs() > 0.1) & (ref_d.abs() > 1e-6)
    np.testing.assert_allclose(r.distance.numpy()[clear], ref_d.numpy()[clear], atol=2e-6)
    assert clear.sum() > 0.9 * len(pts)


def test_split_vertex_meshes_get_the_sign_of_their_closed_surface():
    # every face with its own three vertex copies (as some exporters write meshes): the sign
    # comes from the welded surface's vertex and edge normals
    v, f = noisy_sphere(seed=6)
    v_split = v[f].reshape(-1, 3)
    f_split = np.arange(len(v_split)).reshape(-1, 3)
    pts = sample_points(v, f, seed=6)
    ref = signed_brute(torch.tensor(pts), v, f)
    r = MeshSDF(v_split, f_split).query(torch.tensor(pts, dtype=torch.float32))
    clear = ((ref[4] - 0.5).abs() > 0.1) & (ref[0].abs() > 1e-6)
    np.testing.assert_allclose(r.distance.numpy()[clear], ref[0].numpy()[clear], atol=2e-6)


def test_points_on_the_surface_get_the_face_normal_as_gradient():
    v, f = noisy_sphere(seed=3)
    sdf = MeshSDF(v, f)
    pts, fi = on_face_points(v, f)
    p = torch.tensor(pts, dtype=torch.float32, requires_grad=True)
    r = sdf.query(p)
    np.testing.assert_allclose(r.distance.detach().numpy(), 0.0, atol=1e-6)
    (g,) = torch.autograd.grad(r.distance.sum(), p)
    n_ref = face_normals(v, f)[fi]
    assert np.all(np.einsum("ij,ij->i", g.numpy(), n_ref) > 0.999)
    np.testing.assert_allclose(r.normal.numpy(), n_ref, atol=1e-5)
    assert np.array_equal(r.face.numpy(), fi)


def test_points_exactly_on_vertices_and_edges():
    v, f = noisy_sphere(seed=4)
    sdf = MeshSDF(v, f)
    rng = np.random.default_rng(4)
    fi = rng.choice(len(f), 30, replace=False)
    on_vertex = v[f[fi, 0]]
    on_edge = 0.5 * (v[f[fi, 1]] + v[f[fi, 2]])
    p = torch.tensor(np.concatenate([on_vertex, on_edge]), dtype=torch.float32,
                     requires_grad=True)
    r = sdf.query(p)
    np.testing.assert_allclose(r.distance.detach().numpy(), 0.0, atol=1e-6)
    np.testing.assert_allclose(r.closest.numpy(), p.detach().numpy(), atol=1e-6)
    (g,) = torch.autograd.grad(r.distance.sum(), p)
    # on the surface the gradient is the normal of one of the faces meeting there: unit length
    # and outward (the sphere is star-shaped around the origin)
    np.testing.assert_allclose(g.norm(dim=1).numpy(), 1.0, atol=1e-5)
    per_face = closest_points_brute(p.detach().double(), v, f)  # [N,F,3]
    gap = (per_face - p.detach().double().unsqueeze(1)).norm(dim=-1)
    chosen = gap[torch.arange(len(p)), r.face]
    assert torch.all(chosen < 1e-6)  # the reported face holds the point
    normals = face_normals(v, f)[r.face.numpy()]
    np.testing.assert_allclose(np.einsum("ij,ij->i", normals, g.numpy()), 1.0, atol=1e-4)
    assert np.all(np.einsum("ij,ij->i", g.numpy(), p.detach().numpy()) > 0)


def test_normal_and_face_index_of_clear_points():
    v, f = noisy_sphere(seed=1)
    sdf = MeshSDF(v, f)
    pts = sample_points(v, f, seed=1)
    r = sdf.query(torch.tensor(pts, dtype=torch.float32))
    ref_d, ref_c, ref_face, amb = unsigned_brute(torch.tensor(pts), v, f)
    # the reported face holds the reported closest point, and its normal is reported
    np.testing.assert_allclose(r.normal.numpy(), face_normals(v, f)[r.face.numpy()], atol=1e-5)
    interior = ~amb
    c_on_face = unsigned_brute(r.closest[interior].double(), v, f, face_subset=None)[0]
    np.testing.assert_allclose(c_on_face.numpy(), 0.0, atol=2e-6)
    assert r.face.dtype == torch.int64


def test_distances_match_trimesh_closest_point():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=R)
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(300, 3)) * R
    sdf = MeshSDF(mesh.vertices, mesh.faces, sign="none")
    r = sdf.query(torch.tensor(pts, dtype=torch.float32))
    closest, dist, tri = trimesh.proximity.closest_point(mesh, pts)
    np.testing.assert_allclose(r.distance.numpy(), dist, atol=2e-6)
    np.testing.assert_allclose(r.closest.numpy(), closest, atol=2e-6)
    # and the sign: inside the sphere is negative
    signed = MeshSDF(mesh.vertices, mesh.faces).query(torch.tensor(pts, dtype=torch.float32))
    inside = mesh.contains(pts)
    clear = np.abs(dist) > 1e-5
    assert np.array_equal((signed.distance.numpy() < 0)[clear], inside[clear])


def test_far_points_are_reported_with_max_dist_and_no_gradient():
    v, f = noisy_sphere()
    sdf = MeshSDF(v, f, max_dist=0.01)
    p = torch.tensor([[0.0, 0.0, 0.3], [0.0, 0.0, R + 0.005], [0.0, 0.0, 0.0]],
                     requires_grad=True)
    r = sdf.query(p)
    ref = unsigned_brute(p, v, f)[0].detach().numpy()
    assert r.far.tolist() == [True, False, ref[2] > 0.01]
    assert r.distance[0].item() == pytest.approx(0.01)
    assert r.face[0].item() == -1
    np.testing.assert_allclose(r.closest[0].numpy(), p[0].detach().numpy())
    r.distance.sum().backward()
    assert torch.all(p.grad[0] == 0)
    assert p.grad[1].norm().item() == pytest.approx(1.0, abs=1e-5)
    # a per-call bound overrides the constructor's
    r2 = sdf.query(p.detach(), max_dist=1.0)
    assert not r2.far.any()
    np.testing.assert_allclose(r2.distance.abs().numpy(), ref, atol=2e-6)


def test_degenerate_triangles_do_not_disturb_the_distance():
    mesh = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    v = np.concatenate([mesh.vertices, [[0.05, 0.0, 0.0], [0.05, 0.02, 0.0], [0.05, 0.04, 0.0]]])
    n = len(mesh.vertices)
    # a sliver with three collinear points on the +x face and one with a repeated vertex
    f = np.concatenate([mesh.faces, [[n, n + 1, n + 2], [n, n, n + 1]]])
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.1, 0.1, size=(200, 3))
    p = torch.tensor(pts, dtype=torch.float32)
    ref_d, _, _, _ = unsigned_brute(p, v, f)
    inside = np.all(np.abs(pts) < 0.05, axis=1)
    clear = ref_d.numpy() > 1e-4
    for sign in ("none", "winding", "normal"):
        r = MeshSDF(v, f, sign=sign).query(p)
        assert torch.isfinite(r.distance).all() and torch.isfinite(r.closest).all()
        np.testing.assert_allclose(r.distance.abs().numpy(), ref_d.numpy(), atol=2e-6)
        if sign != "none":
            assert np.array_equal((r.distance.numpy() < 0)[clear], inside[clear])


def test_open_mesh_winding_number_sign():
    # a box with its top removed: the pseudo-normal sign is meaningless near the hole, the
    # winding number stays right away from the rim
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    keep = box.face_normals[:, 2] < 0.5
    v, f = box.vertices, box.faces[keep]
    rng = np.random.default_rng(4)
    pts = rng.uniform(-0.09, 0.09, size=(300, 3))
    w = winding_number_brute(pts, v, f).numpy()
    clear = np.abs(w - 0.5) > 0.1
    r = MeshSDF(v, f, sign="winding").query(torch.tensor(pts, dtype=torch.float32))
    ref_d, _, _, _ = unsigned_brute(torch.tensor(pts), v, f)
    np.testing.assert_allclose(r.distance.abs().numpy(), ref_d.numpy(), atol=2e-6)
    assert np.array_equal((r.distance.numpy() < 0)[clear], (w > 0.5)[clear])
    assert clear.sum() > 150


def test_batched_meshes_of_different_sizes():
    meshes = [noisy_sphere(1, seed=0), noisy_sphere(3, radius=0.03, seed=1),
              (trimesh.creation.box(extents=(0.08, 0.02, 0.05)).vertices,
               trimesh.creation.box(extents=(0.08, 0.02, 0.05)).faces)]
    sdf = BatchedMeshSDF(meshes, max_dist=1.0)
    rng = np.random.default_rng(7)
    pts = rng.uniform(-0.08, 0.08, size=(240, 3))
    idx = torch.as_tensor(rng.integers(0, 3, size=240))
    p = torch.tensor(pts, dtype=torch.float32, requires_grad=True)
    r = sdf.query(p, idx)
    (g,) = torch.autograd.grad(r.distance.sum(), p)
    for k, (v, f) in enumerate(meshes):
        sel = (idx == k).numpy()
        q = torch.tensor(pts[sel], requires_grad=True)
        ref_d, _, face, amb, w = signed_brute(q, v, f)
        (g_ref,) = torch.autograd.grad(ref_d.sum(), q)
        clear = (~amb & ((w - 0.5).abs() > 0.1)).numpy()
        np.testing.assert_allclose(r.distance.detach().numpy()[sel][clear],
                                   ref_d.detach().numpy()[clear], atol=2e-6)
        # float32 closest points: the direction is only resolved away from the surface
        steep = clear & (ref_d.detach().abs().numpy() > 1e-4)
        np.testing.assert_allclose(g.numpy()[sel][steep], g_ref.numpy()[steep], atol=1e-4)
        assert r.face.numpy()[sel].max() < len(f)


def test_float64_input_gives_float64_results_and_gradients():
    v, f = noisy_sphere()
    sdf = MeshSDF(v, f)
    p = torch.tensor(sample_points(v, f)[:50], dtype=torch.float64, requires_grad=True)
    r = sdf.query(p)
    assert r.distance.dtype == torch.float64 and r.closest.dtype == torch.float64
    r.distance.sum().backward()
    assert p.grad.dtype == torch.float64
    r32 = sdf.query(p.detach().float())
    np.testing.assert_allclose(r.distance.detach().numpy(), r32.distance.numpy(), atol=1e-7)


def test_empty_query_and_bad_input():
    v, f = noisy_sphere(1)
    sdf = MeshSDF(v, f)
    r = sdf.query(torch.zeros(0, 3))
    assert r.distance.shape == (0,) and r.closest.shape == (0, 3)
    with pytest.raises(ValueError, match=r"\[N,3\]"):
        sdf.query(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="face indices"):
        MeshSDF(v, np.array([[0, 1, len(v)]]))
    with pytest.raises(ValueError, match="sign"):
        MeshSDF(v, f, sign="parity")
    batch = BatchedMeshSDF([(v, f)])
    with pytest.raises(ValueError, match="mesh_index"):
        batch.query(torch.zeros(2, 3), torch.tensor([0, 1]))


@pytest.mark.parametrize("sign", ["normal", "winding"])
def test_penetration_depth_is_the_depth_inside_with_its_gradient(sign):
    meshes = [noisy_sphere(2, seed=0), noisy_sphere(1, radius=0.03, seed=1)]
    batch = BatchedMeshSDF(meshes, sign=sign)
    rng = np.random.default_rng(9)
    pts = rng.uniform(-0.04, 0.04, size=(3, 80, 3))
    index = torch.tensor([1, 0, 1])
    p = torch.tensor(pts, dtype=torch.float32, requires_grad=True)
    depth = batch.penetration_depth(p, index)
    (g,) = torch.autograd.grad((depth * torch.arange(80.0)).sum(), p)
    for b in range(3):
        v, f = meshes[int(index[b])]
        q = torch.tensor(pts[b], requires_grad=True)
        sd, _, _, amb, w = signed_brute(q, v, f)
        ref = torch.relu(-sd)
        (g_ref,) = torch.autograd.grad((ref * torch.arange(80.0, dtype=torch.float64)).sum(), q)
        clear = (~amb & ((w - 0.5).abs() > 0.1) & (sd.abs() > 1e-4)).numpy()
        np.testing.assert_allclose(depth[b].detach().numpy()[clear], ref.detach().numpy()[clear],
                                   atol=2e-6)
        np.testing.assert_allclose(g[b].numpy()[clear], g_ref.numpy()[clear], atol=1e-3)
        assert (ref > 0).sum() > 10 and (ref == 0).sum() > 10
    with pytest.raises(ValueError, match="signed"):
        BatchedMeshSDF(meshes, sign="none").penetration_depth(p, index)


def test_inner_bound_covers_the_deepest_point_and_stays_tight():
    """The search radius of penetration_depth: a box's deepest points (its centre plane) lie
    half its smallest side deep; the bound must not be below that, nor much above."""
    box = trimesh.creation.box((0.10, 0.06, 0.04))
    thin = trimesh.creation.box((0.20, 0.01, 0.08))
    batch = BatchedMeshSDF([(box.vertices, box.faces), (thin.vertices, thin.faces)])
    bound = batch.inner_bound().numpy()
    n = batch.nodes().resolution
    for b, (mesh, r_in) in enumerate(((box, 0.02), (thin, 0.005))):
        # no point of the box is farther from its nearest node than 0.59 of a cell diagonal
        # (nodes sit at most 0.59 of a step in from the faces, half a step apart inside)
        cell = np.linalg.norm(mesh.extents / n)
        assert r_in <= bound[b] <= r_in + 1.01 * 0.59 * cell + 1e-4
    # the centre of each box is found at its full depth (a radius cut below it would miss it)
    depth = batch.penetration_depth(torch.zeros(2, 1, 3), torch.tensor([0, 1]))
    np.testing.assert_allclose(depth[:, 0].numpy(), [0.02, 0.005], atol=1e-6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_brute_force():
    v, f = noisy_sphere()
    sdf = MeshSDF(v, f, device="cuda")
    pts = sample_points(v, f)
    p = torch.tensor(pts, dtype=torch.float32, device="cuda", requires_grad=True)
    r = sdf.query(p)
    (g,) = torch.autograd.grad(r.distance.sum(), p)
    assert r.distance.device.type == "cuda" and g.device.type == "cuda"
    q = torch.tensor(pts, requires_grad=True)
    ref_d, _, _, amb, w = signed_brute(q, v, f)
    (g_ref,) = torch.autograd.grad(ref_d.sum(), q)
    clear = (~amb & ((w - 0.5).abs() > 0.1) & (ref_d.abs() > 1e-4)).numpy()
    np.testing.assert_allclose(r.distance.detach().cpu().numpy()[clear],
                               ref_d.detach().numpy()[clear], atol=2e-6)
    np.testing.assert_allclose(g.cpu().numpy()[clear], g_ref.numpy()[clear], atol=1e-4)
    depth = sdf.penetration_depth(p.detach().reshape(1, -1, 3))
    np.testing.assert_allclose(depth.cpu().numpy()[0][clear],
                               torch.relu(-ref_d).detach().numpy()[clear], atol=2e-6)


def _cull_meshes():
    """Watertight test shapes for the node grid: non-convex, with a hole through, thin, boxy
    (mid-plane ties between features), and two spheres of different sizes in one batch."""
    torus = trimesh.creation.torus(major_radius=0.04, minor_radius=0.012, major_sections=32,
                                   minor_sections=16)
    thin = trimesh.creation.box((0.12, 0.008, 0.05))
    box = trimesh.creation.box((0.06, 0.06, 0.06))
    return [noisy_sphere(2, seed=3), (torus.vertices, torus.faces), (thin.vertices, thin.faces),
            (box.vertices, box.faces), noisy_sphere(1, radius=0.02, seed=4)]


def _cull_points(v, rng, n=400):
    """Points of every kind the node grid decides on: far outside, outside the box, in the box
    but outside the object, near the surface on both sides, deep inside."""
    lo, hi = v.min(0), v.max(0)
    span = hi - lo
    box = rng.uniform(lo - 0.2 * span, hi + 0.2 * span, size=(n, 3))
    fi = rng.integers(0, len(v), size=n // 2)
    near = v[fi] + rng.normal(scale=0.003, size=(n // 2, 3))
    far = rng.normal(size=(20, 3)) * 0.5
    return np.concatenate([box, near, far, [(lo + hi) / 2]])


@pytest.mark.parametrize("node_grid", [2, 7, 32])
def test_node_grid_changes_no_depth_or_gradient(node_grid):
    """penetration_depth with the node grid against the brute-force reference and against
    itself without the grid (the same kernel's older path): the grid only prunes."""
    meshes = _cull_meshes()
    with_grid = BatchedMeshSDF(meshes, node_grid=node_grid)
    without = BatchedMeshSDF(meshes, node_grid=0)
    assert with_grid.uses_node_grid() and not without.uses_node_grid()
    rng = np.random.default_rng(node_grid)
    pts = [_cull_points(np.asarray(v), rng) for v, _ in meshes]
    s = min(len(p) for p in pts)
    p = torch.tensor(np.stack([x[:s] for x in pts]), dtype=torch.float32, requires_grad=True)
    index = torch.arange(len(meshes))
    depth = with_grid.penetration_depth(p, index)
    (g,) = torch.autograd.grad(depth.sum(), p)
    p0 = p.detach().clone().requires_grad_(True)
    depth0 = without.penetration_depth(p0, index)
    (g0,) = torch.autograd.grad(depth0.sum(), p0)
    np.testing.assert_allclose(depth.detach().numpy(), depth0.detach().numpy(), atol=1e-7)
    np.testing.assert_allclose(g.numpy(), g0.numpy(), atol=1e-6)
    for b, (v, f) in enumerate(meshes):
        q = torch.tensor(np.stack(pts[b][:s]), dtype=torch.float64)
        sd, _, _, amb, w = signed_brute(q, v, f)
        clear = (~amb & ((w - 0.5).abs() > 0.1) & (sd.abs() > 1e-5)).numpy()
        np.testing.assert_allclose(depth[b].detach().numpy()[clear],
                                   torch.relu(-sd).numpy()[clear], atol=2e-6)
        assert (sd < -1e-3).sum() > 20  # inside points of every shape are exercised
    # every branch of the kernel is taken: outside the box, proved outside by its node, proved
    # inside (no sign test), searched with the sign test
    counts = _node_branches(with_grid, p.detach().reshape(-1, 3), index.repeat_interleave(s))
    assert all(c > 0 for c in counts.values()), counts


def _node_branches(batch, points, mesh_index):
    """How many points [N,3] take each branch of the node-grid penetration kernel (recomputed
    here from the grid: nearest node, its distance u and sign, r = |p - node|)."""
    g = batch.nodes()
    n = g.resolution
    lo, step = g.lo[mesh_index], g.step[mesh_index]
    hi = torch.stack([torch.as_tensor(batch.mesh(int(m))[0].max(0)) for m in mesh_index])
    in_box = ((points > lo) & (points < hi)).all(1)
    off = torch.tensor(g.offset)
    idx = torch.where(step > 0, torch.floor((points - lo) / step.clamp(min=1e-30) - off + 0.5),
                      torch.zeros_like(points)).long().clamp(0, n - 1)
    r = (points - (lo + (idx + off) * step)).norm(dim=1)
    k = g.base[mesh_index].long() + (idx[:, 0] * n + idx[:, 1]) * n + idx[:, 2]
    u, sg = g.distance[k], g.sign[k]
    out = in_box & (sg > 0) & (u - r > 1e-5)
    inside = in_box & ~out & (sg < 0) & (r < u - 1e-5)
    return {"outside box": int((~in_box).sum()), "proved outside": int(out.sum()),
            "proved inside": int(inside.sum()), "searched": int((in_box & ~out & ~inside).sum())}


def test_node_grid_leaves_open_and_inverted_meshes_to_the_exact_path():
    """Meshes that are not closed with outward faces (an open box, an inverted box) are not
    culled: their depths are those of the path without the grid, sample for sample."""
    box = trimesh.creation.box((0.06, 0.05, 0.04))
    meshes = [(box.vertices, box.faces), (box.vertices, box.faces[:-2]),
              (box.vertices, box.faces[:, ::-1])]
    grid = BatchedMeshSDF(meshes, node_grid=8)
    assert grid.nodes().closed.tolist() == [1, 0, 0]
    rng = np.random.default_rng(2)
    pts = torch.tensor(rng.uniform(-0.04, 0.04, size=(3, 300, 3)), dtype=torch.float32)
    index = torch.arange(3)
    np.testing.assert_array_equal(grid.penetration_depth(pts, index).numpy(),
                                  BatchedMeshSDF(meshes, node_grid=0).penetration_depth(pts, index).numpy())


def test_node_grid_signs_match_an_independent_inside_test():
    """Each node's sign against trimesh's ray-based contains(), its distance against the
    brute-force reference (trimesh's closest_point is off by microns on these meshes); nodes the
    two sign methods dispute (sign 0) prove nothing and change no result."""
    meshes = _cull_meshes()
    batch = BatchedMeshSDF(meshes, node_grid=12)
    g = batch.nodes()
    n3 = g.resolution ** 3
    i = torch.arange(g.resolution, dtype=torch.float64)
    ijk = torch.stack(torch.meshgrid(i, i, i, indexing="ij"), -1).reshape(-1, 3)
    for m, (v, f) in enumerate(meshes):
        nodes = (g.lo[m].double() + (ijk + torch.tensor(g.offset, dtype=torch.float64))
                 * g.step[m].double()).numpy()
        mesh = trimesh.Trimesh(v, f, process=False)
        dist = unsigned_brute(torch.as_tensor(nodes), v, f)[0].numpy()
        np.testing.assert_allclose(g.distance[m * n3:(m + 1) * n3].numpy(), dist, atol=5e-8)
        sign = g.sign[m * n3:(m + 1) * n3].numpy()
        clear = dist > 1e-4
        inside = mesh.contains(nodes)
        assert (sign[clear] != 0).mean() > 0.99
        known = clear & (sign != 0)
        np.testing.assert_array_equal(sign[known] < 0, inside[known])
    # a grid that trusts no node (all signs 0) must give the same depths as the full one
    rng = np.random.default_rng(5)
    pts = torch.tensor(np.stack([_cull_points(np.asarray(v), rng)[:300] for v, _ in meshes]),
                       dtype=torch.float32)
    index = torch.arange(len(meshes))
    full = batch.penetration_depth(pts, index)
    g.sign.zero_()
    np.testing.assert_allclose(batch.penetration_depth(pts, index).numpy(), full.numpy(), atol=1e-7)


def _trilinear_reference(g, m: int, points: torch.Tensor) -> torch.Tensor:
    """The trilinear interpolant of mesh m's node grid at points [N,3] (float64, autograd),
    written out from the grid's layout: corners around the point, clamped to the grid."""
    n = g.resolution
    lo, step = g.lo[m].double(), g.step[m].double()
    c = (points - lo) / step - torch.tensor(g.offset, dtype=torch.float64)
    i0 = torch.clamp(torch.floor(c.detach()), 0, n - 2).long()
    t = torch.clamp(c - i0, 0, 1)
    value = torch.zeros(len(points), dtype=torch.float64)
    for di in (0, 1):
        for dj in (0, 1):
            for dk in (0, 1):
                k = g.base[m].long() + ((i0[:, 0] + di) * n + i0[:, 1] + dj) * n + i0[:, 2] + dk
                f = g.sign[k].double() * g.distance[k].double()
                w = ((t[:, 0] if di else 1 - t[:, 0]) * (t[:, 1] if dj else 1 - t[:, 1])
                     * (t[:, 2] if dk else 1 - t[:, 2]))
                value = value + f * w
    return value


@pytest.mark.parametrize("node_grid", [7, 32])
def test_penetration_depth_approximate_beyond(node_grid):
    """approximate_beyond: samples the nearest node proves deeper than the bound take the grid's
    trilinear depth (against the interpolant written out here, value and gradient), every other
    sample keeps the exact depth; on the sphere the approximation stays within a cell of the
    brute-force depth."""
    meshes = [noisy_sphere(3, seed=7), noisy_sphere(2, radius=0.03, seed=8)]
    batch = BatchedMeshSDF(meshes, node_grid=node_grid)
    g = batch.nodes()
    rng = np.random.default_rng(node_grid)
    pts = [_cull_points(np.asarray(v), rng, n=600) for v, _ in meshes]
    # and a shell of deep points, where the approximation applies
    pts = [np.concatenate([x, rng.normal(size=(300, 3)) * 0.012]) for x in pts]
    s = min(len(x) for x in pts)
    p = torch.tensor(np.stack([x[:s] for x in pts]), dtype=torch.float32, requires_grad=True)
    index = torch.arange(2)
    beyond = 0.008
    exact = batch.penetration_depth(p, index)
    (g_exact,) = torch.autograd.grad(exact.sum(), p)
    approx = batch.penetration_depth(p, index, approximate_beyond=beyond)
    (g_approx,) = torch.autograd.grad(approx.sum(), p)
    for m, (v, f) in enumerate(meshes):
        q = p.detach()[m].double()
        # which samples the kernel approximates: the nearest node inside and u - r > beyond
        n = g.resolution
        off = torch.tensor(g.offset, dtype=torch.float64)
        idx = torch.floor((q - g.lo[m].double()) / g.step[m].double() - off + 0.5).long().clamp(0, n - 1)
        r = (q - (g.lo[m].double() + (idx + off) * g.step[m].double())).norm(dim=1)
        k = g.base[m].long() + (idx[:, 0] * n + idx[:, 1]) * n + idx[:, 2]
        hi = torch.as_tensor(v.max(0))
        in_box = ((q > g.lo[m].double()) & (q < hi)).all(1)
        deep = in_box & (g.sign[k] < 0) & (g.distance[k].double() - r > beyond)
        assert 20 < int(deep.sum()) < s // 2
        # the others: exact, value and gradient
        np.testing.assert_allclose(approx[m].detach().numpy()[~deep], exact[m].detach().numpy()[~deep], atol=1e-7)
        np.testing.assert_allclose(g_approx[m].numpy()[~deep], g_exact[m].numpy()[~deep], atol=1e-6)
        # the deep ones: minus the interpolant and its gradient
        qd = q[deep].clone().requires_grad_(True)
        ref = -_trilinear_reference(g, m, qd)
        (g_ref,) = torch.autograd.grad(ref.sum(), qd)
        np.testing.assert_allclose(approx[m].detach().numpy()[deep], ref.detach().numpy(), atol=2e-6)
        np.testing.assert_allclose(g_approx[m].numpy()[deep], g_ref.numpy(), atol=2e-4, rtol=1e-4)
        # and within a cell diagonal of the exact depth (brute force)
        sd = signed_brute(q[deep], v, f)[0]
        cell = float(g.step[m].norm())
        assert (approx[m].detach().double()[deep] - torch.relu(-sd)).abs().max() < cell
    # samples deeper than a search bound count as not penetrating, with or without it
    short = batch.penetration_depth(p, index, max_dist=0.01).detach()
    short_approx = batch.penetration_depth(p, index, max_dist=0.01, approximate_beyond=beyond).detach()
    beyond_bound = exact.detach() > 0.0101
    assert beyond_bound.sum() > 20 and (short[beyond_bound] == 0).all()
    assert (short_approx[beyond_bound] == 0).all()
    with pytest.raises(ValueError, match="approximate_beyond"):
        batch.penetration_depth(p, index, approximate_beyond=0.0)


def test_node_grid_rejects_bad_resolutions():
    v, f = noisy_sphere(1)
    for bad in (-1, 1, 2.5, True, "32"):
        with pytest.raises(ValueError, match="node_grid"):
            BatchedMeshSDF([(v, f)], node_grid=bad)
    assert not BatchedMeshSDF([(v, f)], sign="winding").uses_node_grid()
