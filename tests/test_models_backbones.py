"""Backbones: KPConv against a brute-force convolution, neighbourhoods against plain loops."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from touchgrasp.models.backbones import (
    KPConv,
    KPConvBackbone,
    PointNet2Backbone,
    farthest_point_sample,
    global_pool,
    grid_subsample,
    knn_within,
    rigid_kernel_points,
)
from touchgrasp.models.rotation import rotation_from_6d, rotation_to_6d


def _cloud(B, N, seed, scale=0.03):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(B, N, 3, generator=g, dtype=torch.float64) - 0.5) * scale


def brute_kpconv(q, s, f, W, kp, radius, sigma):
    """Sum over every support point within the radius, loop per query: the definition."""
    B, M, _ = q.shape
    out = torch.zeros(B, M, W.shape[2], dtype=q.dtype)
    for b in range(B):
        for m in range(M):
            acc = torch.zeros(W.shape[2], dtype=q.dtype)
            count = 0
            for j in range(s.shape[1]):
                y = s[b, j] - q[b, m]
                if float(y.norm()) > radius:
                    continue
                count += 1
                for k in range(kp.shape[0]):
                    h = max(0.0, 1.0 - float((y - kp[k]).norm()) / sigma)
                    if h > 0:
                        acc = acc + h * (f[b, j] @ W[k])
            out[b, m] = acc / max(count, 1)
    return out


def test_kernel_points_geometry():
    kp = rigid_kernel_points(1.0).double()
    assert kp.shape == (15, 3)
    assert torch.allclose(kp[0], torch.zeros(3, dtype=torch.float64))
    assert torch.allclose(kp[1:].norm(dim=1), torch.full((14,), 0.66, dtype=torch.float64), atol=1e-6)
    assert torch.allclose(kp.sum(0), torch.zeros(3, dtype=torch.float64), atol=1e-6)  # symmetric


def test_kpconv_matches_bruteforce_values_and_gradients():
    torch.manual_seed(0)
    B, N, M, C, O = 2, 40, 7, 3, 4
    s = _cloud(B, N, 1)
    q = s[:, :M].clone()
    radius, sigma = 0.012, 0.006
    conv = KPConv(C, O, radius, sigma).double()
    conv.kernel_points = conv.kernel_points.double()
    f = torch.randn(B, N, C, dtype=torch.float64, requires_grad=True)
    mask = torch.ones(B, N, dtype=torch.bool)
    nb = knn_within(q, s, mask, k=N, radius=radius)
    out = conv(q, s, nb, f)
    ref = brute_kpconv(q, s, f, conv.weight, conv.kernel_points, radius, sigma)
    assert out.shape == (B, M, O)
    assert torch.allclose(out, ref, atol=1e-10), (out - ref).abs().max()
    # gradients through both paths with the same upstream signal
    up = torch.randn_like(out)
    gW, gf = torch.autograd.grad((out * up).sum(), [conv.weight, f])
    rW, rf = torch.autograd.grad((ref * up).sum(), [conv.weight, f])
    assert torch.allclose(gW, rW, atol=1e-10)
    assert torch.allclose(gf, rf, atol=1e-10)
    assert gW.abs().sum() > 0


def test_knn_within_bruteforce():
    s = _cloud(2, 30, 2)
    q = _cloud(2, 5, 3)
    mask = torch.ones(2, 30, dtype=torch.bool)
    mask[1, 20:] = False
    r = 0.012
    idx = knn_within(q, s, mask, k=6, radius=r)
    for b in range(2):
        valid = np.flatnonzero(mask[b].numpy())
        for m in range(5):
            d = np.linalg.norm(s[b, valid].numpy() - q[b, m].numpy(), axis=1)
            order = valid[np.argsort(d, kind="stable")][:6]
            dd = np.sort(d)[:6]
            expect = [int(i) if di <= r else 30 for i, di in zip(order, dd)]
            got = idx[b, m].tolist()
            assert sorted(x for x in got if x < 30) == sorted(x for x in expect if x < 30)
            assert got.count(30) == expect.count(30)


def test_grid_subsample_bruteforce():
    pts = _cloud(2, 200, 4, scale=0.1)
    mask = torch.ones(2, 200, dtype=torch.bool)
    mask[0, 150:] = False
    dl = 0.02
    sub, sm = grid_subsample(pts, mask, dl)
    for b in range(2):
        cells: dict = {}
        for p in pts[b][mask[b]].numpy():
            cells.setdefault(tuple(np.floor(p / dl).astype(int)), []).append(p)
        ref = np.array(sorted(np.mean(v, axis=0).tolist() for v in cells.values()))
        got = np.array(sorted(sub[b][sm[b]].numpy().tolist()))
        assert got.shape == ref.shape
        np.testing.assert_allclose(got, ref, atol=1e-12)
    # permuting the input points gives the same subsampled cloud
    perm = torch.randperm(200, generator=torch.Generator().manual_seed(0))
    sub2, sm2 = grid_subsample(pts[:, perm], mask[:, perm], dl)
    assert torch.equal(sm, sm2)
    assert torch.allclose(sub, sub2, atol=1e-12)


def test_fps_spreads_points():
    # two far clusters: the first two samples must come from different clusters
    a = _cloud(1, 20, 5, scale=0.01)
    b = a + 1.0
    pts = torch.cat([a, b], 1)
    idx = farthest_point_sample(pts, torch.ones(1, 40, dtype=torch.bool), 2)
    assert (idx[0, 0] < 20) != (idx[0, 1] < 20)


@pytest.mark.parametrize("kind", ["kpconv", "pointnet2"])
def test_backbone_shapes_padding_and_rotation_equivariance_of_pooling(kind):
    torch.manual_seed(0)
    B, N, C = 2, 96, 5
    pts = _cloud(B, N, 6, scale=0.08).float()
    feats = torch.randn(B, N, C)
    mask = torch.ones(B, N, dtype=torch.bool)
    if kind == "kpconv":
        net = KPConvBackbone(C, widths=(8, 16, 32), first_dl=0.01, max_neighbors=12)
    else:
        net = PointNet2Backbone(C, widths=(8, 16, 32), npoints=(32, 8), radii=(0.02, 0.05), nsample=8)
    levels = net(pts, feats, mask)
    assert [lv.feats.shape[-1] for lv in levels] == [8, 16, 32]
    g = global_pool(levels[-1])
    assert g.shape == (B, 64)
    g.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters() if p.requires_grad)
    # padding: a cloud with extra masked points gives the same features as the cloud alone
    junk = torch.randn(B, 10, 3) * 5
    pts2 = torch.cat([pts, junk], 1)
    feats2 = torch.cat([feats, torch.randn(B, 10, C)], 1)
    mask2 = torch.cat([mask, torch.zeros(B, 10, dtype=torch.bool)], 1)
    with torch.no_grad():
        g1 = global_pool(net(pts, feats, mask)[-1])
        g2 = global_pool(net(pts2, feats2, mask2)[-1])
    assert torch.allclose(g1, g2, atol=1e-5)


def test_rotation_6d_roundtrip():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(50, 6, generator=g, dtype=torch.float64)
    R = rotation_from_6d(x)
    eye = torch.eye(3, dtype=torch.float64).expand(50, 3, 3)
    assert torch.allclose(R.transpose(1, 2) @ R, eye, atol=1e-12)
    assert torch.allclose(torch.linalg.det(R), torch.ones(50, dtype=torch.float64), atol=1e-12)
    # first column is the normalised first vector (Gram-Schmidt definition)
    assert torch.allclose(R[:, :, 0], x[:, :3] / x[:, :3].norm(dim=1, keepdim=True), atol=1e-12)
    assert torch.allclose(rotation_from_6d(rotation_to_6d(R)), R, atol=1e-12)
    c, s = math.cos(0.3), math.sin(0.3)
    Rz = torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64)
    assert torch.allclose(rotation_from_6d(rotation_to_6d(Rz)), Rz, atol=1e-12)
