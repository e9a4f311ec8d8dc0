"""BatchedAreaSet / AreaSet: per-part attraction and repulsion distances against brute force."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from test_kernels_reference import unsigned_brute
from touchgrasp.kernels import AreaSet, BatchedAreaSet, TaskAreas

P = 16


def object_with_areas(subdivisions=2, radius=0.05, num_areas=4, seed=0):
    """An icosphere cut into `num_areas` areas by the azimuth of the face centres."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    ang = np.arctan2(m.triangles_center[:, 1], m.triangles_center[:, 0])
    label = np.minimum(((ang + np.pi) / (2 * np.pi) * num_areas).astype(int), num_areas - 1)
    areas = [np.flatnonzero(label == a) for a in range(num_areas)]
    return np.asarray(m.vertices), np.asarray(m.faces), areas


def random_masks(num_areas, seed, zero_rows=(0,)):
    rng = np.random.default_rng(seed)
    masks = (rng.uniform(size=(num_areas, P)) < 0.35).astype(np.uint8)
    for r in zero_rows:
        masks[r] = 0  # a non-functional area (code 0)
    masks[:, 15] = 0  # the palm touches nothing: no attraction target for part 15
    masks[1:, 14] = 1  # part 14 touches every functional area: nothing to avoid
    return masks


def brute_regions(keypoints, v, f, areas, masks, functional):
    """Reference [B,P] attraction/repulsion distances (float64, differentiable) and validity."""
    b = keypoints.shape[0]
    att = torch.zeros(b, P, dtype=torch.float64)
    rep = torch.zeros(b, P, dtype=torch.float64)
    att_ok = torch.zeros(b, P, dtype=torch.bool)
    rep_ok = torch.zeros(b, P, dtype=torch.bool)
    att_c = torch.zeros(b, P, 3, dtype=torch.float64)
    for j in range(P):
        o = [a for a in range(len(areas)) if functional[a] and masks[a, j]]
        n = [a for a in range(len(areas)) if functional[a] and not masks[a, j]]
        for region, out, ok in ((o, att, att_ok), (n, rep, rep_ok)):
            if not region:
                continue
            faces = np.concatenate([areas[a] for a in region])
            d, c, _, _ = unsigned_brute(keypoints[:, j], v, f, face_subset=faces)
            out[:, j] = d
            ok[:, j] = True
            if out is att:
                att_c[:, j] = c.detach()
    return att, att_ok, rep, rep_ok, att_c


def keypoints_near(v, b, seed):
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(b, P, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    scale = np.abs(v).max() * rng.uniform(0.6, 1.8, size=(b, P, 1))
    return dirs * scale


def test_attraction_and_repulsion_match_brute_force_with_gradients():
    v, f, areas = object_with_areas()
    masks = random_masks(len(areas), seed=1)
    functional = masks.any(1)
    aset = AreaSet(v, f, areas, masks)
    kp = torch.tensor(keypoints_near(v, 6, seed=2), dtype=torch.float32, requires_grad=True)
    d = aset.query(kp)
    ref_att, ok_att, ref_rep, ok_rep, ref_c = brute_regions(kp.double(), v, f, areas, masks,
                                                           functional)
    assert torch.equal(d.attraction_valid, ok_att) and torch.equal(d.repulsion_valid, ok_rep)
    assert not ok_att[:, 15].any() and not ok_rep[:, 14].any()  # both kinds of empty region
    np.testing.assert_allclose(d.attraction[ok_att].detach().numpy(),
                               ref_att[ok_att].detach().numpy(), atol=2e-6)
    np.testing.assert_allclose(d.repulsion[ok_rep].detach().numpy(),
                               ref_rep[ok_rep].detach().numpy(), atol=2e-6)
    np.testing.assert_allclose(d.attraction_closest[ok_att].numpy(), ref_c[ok_att].numpy(),
                               atol=2e-6)
    # empty regions: max_dist, the keypoint itself, area -1
    assert torch.all(d.attraction[~ok_att] == aset.batched.max_dist)
    assert torch.all(d.attraction_area[~ok_att] == -1)
    # the reported area holds the closest point and carries bit j
    ai = d.attraction_area[ok_att].numpy()
    jj = torch.nonzero(ok_att)[:, 1].numpy()
    assert np.all(masks[ai, jj] == 1)
    # gradients of a weighted sum of both distances
    w1, w2 = torch.rand(6, P, dtype=torch.float64), torch.rand(6, P, dtype=torch.float64)
    loss = (w1.float() * d.attraction * ok_att).sum() + (w2.float() * d.repulsion * ok_rep).sum()
    (g,) = torch.autograd.grad(loss, kp)
    q = kp.detach().double().requires_grad_(True)
    ra, oka, rr, okr, _ = brute_regions(q, v, f, areas, masks, functional)
    (g_ref,) = torch.autograd.grad((w1 * ra * oka).sum() + (w2 * rr * okr).sum(), q)
    np.testing.assert_allclose(g.numpy(), g_ref.numpy(), atol=1e-4)


def test_batch_mixing_tasks_of_different_objects_and_sizes():
    tasks = []
    refs = []
    for t, (sub, n_areas, rad) in enumerate([(1, 3, 0.03), (3, 5, 0.06), (2, 2, 0.04)]):
        v, f, areas = object_with_areas(sub, rad, n_areas, seed=t)
        masks = random_masks(n_areas, seed=10 + t, zero_rows=(0,) if n_areas > 2 else ())
        tasks.append(TaskAreas(v, f, areas, masks))
        refs.append((v, f, areas, masks))
    batch = BatchedAreaSet(tasks)
    b = 9
    task_index = torch.tensor([0, 1, 2, 2, 1, 0, 1, 2, 0])
    kp = torch.tensor(keypoints_near(np.full((1, 3), 0.05), b, seed=3), dtype=torch.float32,
                      requires_grad=True)
    d = batch.query(kp, task_index)
    assert_matches_brute_force(d, kp, task_index, refs)
    for t, (_v, _f, areas, _masks) in enumerate(refs):
        assert d.attraction_area[task_index == t].max() < len(areas)


def assert_matches_brute_force(d, kp, task_index, refs):
    """Distances, validity and the gradient of both valid sums of a batch query `d` of keypoints
    `kp` against brute_regions, task by task (refs[t] = (v, f, areas, masks))."""
    (g,) = torch.autograd.grad((d.attraction * d.attraction_valid).sum()
                               + (d.repulsion * d.repulsion_valid).sum(), kp)
    for t, (v, f, areas, masks) in enumerate(refs):
        sel = task_index == t
        if not sel.any():
            continue
        q = kp.detach()[sel].double().requires_grad_(True)
        ra, oka, rr, okr, _ = brute_regions(q, v, f, areas, masks, masks.any(1))
        assert torch.equal(d.attraction_valid[sel], oka)
        np.testing.assert_allclose(d.attraction[sel][oka].detach().numpy(),
                                   ra[oka].detach().numpy(), atol=2e-6)
        np.testing.assert_allclose(d.repulsion[sel][okr].detach().numpy(),
                                   rr[okr].detach().numpy(), atol=2e-6)
        (g_ref,) = torch.autograd.grad((ra * oka).sum() + (rr * okr).sum(), q)
        np.testing.assert_allclose(g[sel].numpy(), g_ref.numpy(), atol=1e-4)


def test_functional_flags_put_bitless_areas_into_repulsion():
    v, f, areas = object_with_areas(num_areas=3)
    masks = np.zeros((3, P), dtype=np.uint8)
    masks[1, 0] = 1
    kp = torch.tensor(keypoints_near(v, 2, seed=5), dtype=torch.float32)
    default = AreaSet(v, f, areas, masks).query(kp)
    flagged = AreaSet(v, f, areas, masks, functional=[False, True, True]).query(kp)
    # by default only area 1 is functional: part 0 has nothing to avoid, others avoid area 1
    assert not default.repulsion_valid[:, 0].any()
    assert flagged.repulsion_valid[:, 0].all()
    ref = unsigned_brute(kp[:, 0].double(), v, f, face_subset=areas[2])[0]
    np.testing.assert_allclose(flagged.repulsion[:, 0].numpy(), ref.numpy(), atol=2e-6)
    assert torch.all(flagged.repulsion_area[:, 0] == 2)


def test_beyond_max_dist_is_invalid_without_gradient():
    v, f, areas = object_with_areas()
    masks = random_masks(len(areas), seed=1)
    aset = AreaSet(v, f, areas, masks, max_dist=0.02)
    kp = torch.full((1, P, 3), 0.5, requires_grad=True)
    d = aset.query(kp)
    assert not d.attraction_valid.any() and not d.repulsion_valid.any()
    (d.attraction.sum() + d.repulsion.sum()).backward()
    assert torch.all(kp.grad == 0)


def test_repulsion_bound_keeps_near_regions_and_drops_far_ones():
    """The repulsion search bound of the loss: within it the brute-force distance, beyond it
    invalid at the bound without gradient; the attraction is untouched."""
    v, f, areas = object_with_areas()
    masks = random_masks(len(areas), seed=3)
    functional = masks.any(axis=1)
    aset = AreaSet(v, f, areas, masks)
    kp = torch.tensor(keypoints_near(v, 6, seed=4), dtype=torch.float32, requires_grad=True)
    bound = 0.02
    d = aset.query(kp, repulsion_max_dist=bound)
    att, att_ok, rep, rep_ok, _ = brute_regions(kp.detach().double(), v, f, areas, masks, functional)
    near = rep_ok & (rep < bound - 1e-5)
    far = ~rep_ok | (rep > bound + 1e-5)
    assert near.any() and far.any()
    np.testing.assert_allclose(d.repulsion[near].detach().numpy(), rep[near].numpy(), atol=2e-6)
    assert d.repulsion_valid[near].all() and not d.repulsion_valid[far].any()
    assert torch.all(d.repulsion[far] == bound)
    np.testing.assert_allclose(d.attraction[att_ok].detach().numpy(), att[att_ok].numpy(), atol=2e-6)
    (g,) = torch.autograd.grad(d.repulsion.sum(), kp)
    assert torch.all(g[far] == 0) and torch.all(g[near].norm(dim=-1) > 0.99)
    with pytest.raises(ValueError, match="repulsion_max_dist"):
        aset.query(kp, repulsion_max_dist=0.0)


def test_float64_keypoints_and_zero_grasps():
    v, f, areas = object_with_areas()
    aset = AreaSet(v, f, areas, random_masks(len(areas), seed=1))
    kp = torch.tensor(keypoints_near(v, 2, seed=6), dtype=torch.float64, requires_grad=True)
    d = aset.query(kp)
    assert d.attraction.dtype == torch.float64
    (d.attraction * d.attraction_valid).sum().backward()
    assert kp.grad.dtype == torch.float64
    empty = aset.query(torch.zeros(0, P, 3))
    assert empty.attraction.shape == (0, P)


def test_empty_area_and_bad_input_raise_clear_errors():
    v, f, areas = object_with_areas()
    masks = random_masks(len(areas), seed=1)
    bad = list(areas)
    bad[2] = np.array([], dtype=np.int64)
    with pytest.raises(ValueError, match="area 2 has no faces"):
        AreaSet(v, f, bad, masks)
    with pytest.raises(ValueError, match="task 1: area 2 has no faces"):
        BatchedAreaSet([(v, f, areas, masks), (v, f, bad, masks)])
    with pytest.raises(ValueError, match="touch_masks"):
        AreaSet(v, f, areas, masks[:2])
    with pytest.raises(ValueError, match="0/1"):
        AreaSet(v, f, areas, masks * 3)
    with pytest.raises(ValueError, match="face indices"):
        AreaSet(v, f, [areas[0], areas[1] + len(f)] + areas[2:], masks)
    aset = AreaSet(v, f, areas, masks)
    with pytest.raises(ValueError, match="keypoints"):
        aset.query(torch.zeros(2, 5, 3))
    with pytest.raises(ValueError, match="task_index"):
        BatchedAreaSet([(v, f, areas, masks)]).query(torch.zeros(2, P, 3), torch.tensor([0, 3]))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_brute_force():
    v, f, areas = object_with_areas()
    masks = random_masks(len(areas), seed=1)
    aset = AreaSet(v, f, areas, masks, device="cuda")
    kp = torch.tensor(keypoints_near(v, 8, seed=8), dtype=torch.float32)
    kc = kp.cuda().requires_grad_(True)
    d = aset.query(kc)
    (g,) = torch.autograd.grad((d.attraction * d.attraction_valid).sum()
                               + (d.repulsion * d.repulsion_valid).sum(), kc)
    q = kp.double().requires_grad_(True)
    ra, oka, rr, okr, _ = brute_regions(q, v, f, areas, masks, masks.any(1))
    (g_ref,) = torch.autograd.grad((ra * oka).sum() + (rr * okr).sum(), q)
    assert torch.equal(d.attraction_valid.cpu(), oka)
    np.testing.assert_allclose(d.attraction.detach().cpu().numpy()[oka.numpy()],
                               ra.detach().numpy()[oka.numpy()], atol=2e-6)
    np.testing.assert_allclose(d.repulsion.detach().cpu().numpy()[okr.numpy()],
                               rr.detach().numpy()[okr.numpy()], atol=2e-6)
    np.testing.assert_allclose(g.cpu().numpy(), g_ref.numpy(), atol=1e-4)


@pytest.mark.parametrize("node_grid", [2, 6, 32])
def test_node_grid_changes_no_distance(node_grid):
    """The area query with the node grid (areas skipped by their nodes' bounds, searches cut to
    them) against brute force and against the query without the grid, on keypoints near the
    surface, in the grid and far outside it (the nearest node then gives loose bounds), with
    a repulsion bound as the loss passes it, in a batch of tasks of different sizes."""
    tasks, refs = [], []
    for t, (sub, n_areas, rad) in enumerate([(1, 3, 0.03), (3, 5, 0.06), (2, 4, 0.04)]):
        v, f, areas = object_with_areas(sub, rad, n_areas, seed=t)
        masks = random_masks(n_areas, seed=20 + t)
        tasks.append(TaskAreas(v, f, areas, masks))
        refs.append((v, f, areas, masks))
    grid = BatchedAreaSet(tasks, node_grid=node_grid)
    plain = BatchedAreaSet(tasks, node_grid=0)
    assert grid.nodes().resolution == node_grid and plain.nodes() is None
    rng = np.random.default_rng(node_grid)
    b = 12
    task_index = torch.tensor(rng.integers(0, 3, size=b))
    kp = keypoints_near(np.full((1, 3), 0.05), b, seed=4)
    kp[:2] *= 6.0  # far outside every grid
    kp = torch.tensor(kp, dtype=torch.float32, requires_grad=True)
    for beta in (None, 0.01):
        d = grid.query(kp, task_index, repulsion_max_dist=beta)
        d0 = plain.query(kp, task_index, repulsion_max_dist=beta)
        for name in ("attraction", "repulsion", "attraction_closest", "repulsion_closest"):
            np.testing.assert_allclose(getattr(d, name).detach().numpy(),
                                       getattr(d0, name).detach().numpy(), atol=1e-7)
        for name in ("attraction_valid", "repulsion_valid", "attraction_area", "repulsion_area"):
            assert torch.equal(getattr(d, name), getattr(d0, name))
    assert_matches_brute_force(grid.query(kp, task_index), kp, task_index, refs)


def test_node_grid_distances_are_the_areas_distances():
    v, f, areas = object_with_areas(2, 0.05, 3, seed=0)
    masks = random_masks(3, seed=30)
    aset = BatchedAreaSet([TaskAreas(v, f, areas, masks)], node_grid=5)
    g = aset.nodes()
    n = g.resolution
    i = torch.arange(n, dtype=torch.float64)
    ijk = torch.stack(torch.meshgrid(i, i, i, indexing="ij"), -1).reshape(-1, 3)
    nodes = g.lo[0].double() + (ijk + torch.tensor(g.offset, dtype=torch.float64)) * g.step[0].double()
    for a in range(3):
        if not masks[a].any():
            assert int(g.base[a]) == -1
            continue
        ref = unsigned_brute(nodes, v, f, face_subset=areas[a])[0].numpy()
        base = int(g.base[a])
        np.testing.assert_allclose(g.distance[base:base + n ** 3].numpy(), ref, atol=5e-8)
    with pytest.raises(ValueError, match="node_grid"):
        BatchedAreaSet([TaskAreas(v, f, areas, masks)], node_grid=1)
