"""Point-cloud backbones in plain torch: KPConv (rigid kernel points) and a PointNet++-style one.

Both read a padded batch — points [B,N,3] (metres), features [B,N,C], mask [B,N] (True where a
point is real) — and return the pyramid of levels they built, finest first, each a ``Level``
(points, mask, features). The grasp network pools the coarsest level; the segmentation network
walks the pyramid back up with ``Decoder``.

Neighbourhoods are computed in torch without a compiled extension: grid subsampling by voxel
keys (``torch.unique`` + ``index_add_``), radius neighbours as the ``k`` nearest points
(``torch.cdist`` + ``topk``) cut at the radius. Padding and cut neighbours point at a "shadow"
index one past the last point, whose features are zeros (as in the KPConv reference design).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

# A distance matrix chunk larger than this many entries is split over the batch, which keeps
# neighbour search memory bounded whatever the batch size.
_CDIST_CHUNK = 1 << 25


@dataclass
class Level:
    points: torch.Tensor  # [B,M,3]
    mask: torch.Tensor  # [B,M] bool
    feats: torch.Tensor  # [B,M,C]


# ---------------------------------------------------------------------------------------------
# neighbourhoods


def grid_subsample(points: torch.Tensor, mask: torch.Tensor, dl: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Barycentres of the points in each voxel of side ``dl``, per cloud; padded to the largest.

    Returns (points [B,M,3], mask [B,M]); clouds are ordered by voxel key, so the result does not
    depend on the order of the input points.
    """
    B, N, _ = points.shape
    device = points.device
    with torch.no_grad():
        vox = torch.floor(points.detach().double() / dl).long() + (1 << 15)
        vox = vox.clamp(0, (1 << 16) - 1)
        b = torch.arange(B, device=device).view(B, 1).expand(B, N)
        key = (b << 48) | (vox[..., 0] << 32) | (vox[..., 1] << 16) | vox[..., 2]
        key = key[mask]
        uniq, inv = torch.unique(key, return_inverse=True)
        U = uniq.shape[0]
        batch_u = uniq >> 48
        per_cloud = torch.bincount(batch_u, minlength=B)
        start = torch.cumsum(per_cloud, 0) - per_cloud
        pos = torch.arange(U, device=device) - start[batch_u]
        M = int(per_cloud.max().item()) if U else 1
    pts = points[mask]
    sums = torch.zeros(U, 3, dtype=points.dtype, device=device).index_add_(0, inv, pts)
    counts = torch.zeros(U, dtype=points.dtype, device=device).index_add_(0, inv, torch.ones_like(pts[:, 0]))
    cent = sums / counts[:, None]
    out = torch.zeros(B, M, 3, dtype=points.dtype, device=device)
    out_mask = torch.zeros(B, M, dtype=torch.bool, device=device)
    out[batch_u, pos] = cent
    out_mask[batch_u, pos] = True
    return out, out_mask


def knn_within(
    queries: torch.Tensor,
    support: torch.Tensor,
    support_mask: torch.Tensor,
    k: int,
    radius: float | None = None,
) -> torch.Tensor:
    """Indices [B,M,k] of the ``k`` nearest support points of each query, nearest first.

    Support padding and (with ``radius``) points farther than ``radius`` are replaced by the
    shadow index N. Gradients do not flow through neighbour selection.
    """
    B, M, _ = queries.shape
    N = support.shape[1]
    k = min(k, N)
    out = []
    step = max(1, _CDIST_CHUNK // max(1, M * N))
    with torch.no_grad():
        q_all, s_all = queries.detach().float(), support.detach().float()
        for b0 in range(0, B, step):
            q, s, sm = q_all[b0 : b0 + step], s_all[b0 : b0 + step], support_mask[b0 : b0 + step]
            d2 = torch.cdist(q, s).square()
            d2 = d2.masked_fill(~sm[:, None, :], float("inf"))
            vals, idx = d2.topk(k, dim=-1, largest=False)
            bad = ~torch.isfinite(vals)
            if radius is not None:
                bad |= vals > radius * radius
            out.append(idx.masked_fill(bad, N))
    return torch.cat(out, 0)


def gather_rows(x: torch.Tensor, idx: torch.Tensor, pad_value: float = 0.0) -> torch.Tensor:
    """x [B,N,C] gathered by idx [B,M,K] (the shadow index N reads ``pad_value``) -> [B,M,K,C]."""
    B, N, C = x.shape
    pad = torch.full((B, 1, C), pad_value, dtype=x.dtype, device=x.device)
    xp = torch.cat([x, pad], 1)
    M, K = idx.shape[1], idx.shape[2]
    flat = idx.reshape(B, M * K, 1).expand(B, M * K, C)
    return torch.gather(xp, 1, flat).view(B, M, K, C)


# ---------------------------------------------------------------------------------------------
# KPConv


def rigid_kernel_points(radius: float) -> torch.Tensor:
    """15 kernel points: the centre, the 6 octahedron and 8 cube directions at 0.66 ``radius``.

    A fixed symmetric disposition (no per-run optimisation), so every run and every checkpoint
    share the same kernel geometry.
    """
    octa = torch.tensor([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=torch.float64)
    cube = torch.tensor([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=torch.float64)
    cube = cube / math.sqrt(3.0)
    shell = torch.cat([octa, cube], 0) * (0.66 * radius)
    return torch.cat([torch.zeros(1, 3, dtype=torch.float64), shell], 0).float()


class KPConv(nn.Module):
    """Kernel point convolution with rigid kernel points and linear correlation.

    out_q = (1 / n_q) * sum_{j in N(q)} sum_k max(0, 1 - |x_j - q - k_k| / sigma) f_j W_k,
    where n_q is the number of real neighbours of q (density normalisation).
    """

    def __init__(self, in_ch: int, out_ch: int, radius: float, sigma: float):
        super().__init__()
        self.in_ch, self.out_ch, self.radius, self.sigma = in_ch, out_ch, float(radius), float(sigma)
        self.register_buffer("kernel_points", rigid_kernel_points(radius), persistent=False)
        kp = self.kernel_points.shape[0]
        self.weight = nn.Parameter(torch.empty(kp, in_ch, out_ch))
        nn.init.kaiming_uniform_(self.weight.view(kp * in_ch, out_ch).T, a=math.sqrt(5))

    def forward(self, q_pts, s_pts, neighbors, feats):
        N = s_pts.shape[1]
        valid = (neighbors < N).to(feats.dtype)  # [B,M,K]
        with torch.autocast(device_type=q_pts.device.type, enabled=False):
            # far shadow point: its kernel weights are 0, whatever sigma
            gdt = torch.promote_types(s_pts.dtype, torch.float32)
            nb = gather_rows(s_pts.to(gdt), neighbors, pad_value=1e6) - q_pts.to(gdt)[:, :, None, :]
            diff = nb[:, :, :, None, :] - self.kernel_points.to(gdt).view(1, 1, 1, -1, 3)
            w = (1.0 - diff.square().sum(-1).sqrt() / self.sigma).clamp_min(0.0)  # [B,M,K,Kp]
        nf = gather_rows(feats, neighbors)  # [B,M,K,C]
        wf = torch.einsum("bmkp,bmkc->bmpc", w.to(nf.dtype), nf)
        out = torch.einsum("bmpc,pco->bmo", wf, self.weight.to(wf.dtype))
        return out / valid.sum(-1, keepdim=True).clamp_min(1.0)


def _unary(i: int, o: int, act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Linear(i, o), nn.LayerNorm(o)]
    if act:
        layers.append(nn.LeakyReLU(0.1))
    return nn.Sequential(*layers)


class KPResBlock(nn.Module):
    """Bottleneck residual block: unary -> KPConv -> unary, plus a (max-pooled if strided) shortcut."""

    def __init__(self, in_ch: int, out_ch: int, radius: float, sigma: float, strided: bool):
        super().__init__()
        mid = max(out_ch // 4, 8)
        self.strided = strided
        self.unary1 = _unary(in_ch, mid)
        self.conv = KPConv(mid, mid, radius, sigma)
        self.norm = nn.Sequential(nn.LayerNorm(mid), nn.LeakyReLU(0.1))
        self.unary2 = _unary(mid, out_ch, act=False)
        self.shortcut = nn.Identity() if in_ch == out_ch else _unary(in_ch, out_ch, act=False)
        self.act = nn.LeakyReLU(0.1)

    def forward(self, q_pts, s_pts, neighbors, feats):
        x = self.unary1(feats)
        x = self.norm(self.conv(q_pts, s_pts, neighbors, x))
        x = self.unary2(x)
        if self.strided:
            sc = gather_rows(feats, neighbors, pad_value=-1e4).amax(2)
        else:
            sc = feats
        return self.act(x + self.shortcut(sc))


class KPConvBackbone(nn.Module):
    """KPConv encoder: level 0 on the input points, then one grid-subsampled level per width.

    ``first_dl`` is the voxel size of level 1's subsampling and the scale of level 0's kernel;
    level l has voxel ``first_dl * 2**l``, convolution radius ``conv_radius * dl`` and kernel
    influence ``kp_extent * dl`` (the KPConv reference ratios 2.5 and 1.2).
    """

    def __init__(
        self,
        in_ch: int,
        widths=(32, 64, 128, 256),
        first_dl: float = 0.01,
        conv_radius: float = 2.5,
        kp_extent: float = 1.2,
        max_neighbors: int = 24,
        blocks_per_level: int = 1,
    ):
        super().__init__()
        self.widths = tuple(int(w) for w in widths)
        self.dls = [first_dl * (2**l) for l in range(len(self.widths))]
        self.conv_radius, self.kp_extent, self.max_neighbors = conv_radius, kp_extent, int(max_neighbors)
        r0, s0 = conv_radius * self.dls[0], kp_extent * self.dls[0]
        self.stem = KPConv(in_ch, self.widths[0], r0, s0)
        self.stem_norm = nn.Sequential(nn.LayerNorm(self.widths[0]), nn.LeakyReLU(0.1))
        self.levels = nn.ModuleList()
        prev = self.widths[0]
        for l, w in enumerate(self.widths):
            r, s = conv_radius * self.dls[l], kp_extent * self.dls[l]
            blocks = nn.ModuleList()
            if l > 0:
                blocks.append(KPResBlock(prev, w, r, s, strided=True))
            for _ in range(blocks_per_level):
                blocks.append(KPResBlock(w, w, r, s, strided=False))
            self.levels.append(blocks)
            prev = w
        self.out_channels = prev

    def radius(self, level: int) -> float:
        return self.conv_radius * self.dls[level]

    def forward(self, points, feats, mask) -> list[Level]:
        pts, m = points, mask
        nb = knn_within(pts, pts, m, self.max_neighbors, self.radius(0))
        x = self.stem_norm(self.stem(pts, pts, nb, feats))
        out = []
        for l, blocks in enumerate(self.levels):
            start = 0
            if l > 0:
                sub, sub_m = grid_subsample(pts, m, self.dls[l])
                snb = knn_within(sub, pts, m, self.max_neighbors, self.radius(l))
                x = blocks[0](sub, pts, snb, x)
                pts, m = sub, sub_m
                start = 1
                x = x * m[..., None].to(x.dtype)
            nb = knn_within(pts, pts, m, self.max_neighbors, self.radius(l))
            for blk in blocks[start:]:
                x = blk(pts, pts, nb, x) * m[..., None].to(x.dtype)
            out.append(Level(pts, m, x))
        return out


# ---------------------------------------------------------------------------------------------
# PointNet++


def farthest_point_sample(points: torch.Tensor, mask: torch.Tensor, n: int) -> torch.Tensor:
    """[B,n] indices by iterative farthest point sampling, starting at each cloud's first point."""
    B, N, _ = points.shape
    n = min(n, N)
    with torch.no_grad():
        p = points.detach().float()
        dist = torch.full((B, N), float("inf"), device=p.device).masked_fill(~mask, -1.0)
        idx = torch.zeros(B, n, dtype=torch.long, device=p.device)
        cur = torch.zeros(B, dtype=torch.long, device=p.device)
        ar = torch.arange(B, device=p.device)
        for i in range(n):
            idx[:, i] = cur
            d = (p - p[ar, cur][:, None, :]).square().sum(-1)
            dist = torch.minimum(dist, d.masked_fill(~mask, -1.0))
            cur = dist.argmax(-1)
    return idx


class SetAbstraction(nn.Module):
    """FPS centres, ball query (k nearest within the radius), shared MLP on [dxyz/r, f], max pool."""

    def __init__(self, npoint: int, radius: float, nsample: int, in_ch: int, out_ch: int):
        super().__init__()
        self.npoint, self.radius, self.nsample = int(npoint), float(radius), int(nsample)
        self.mlp = nn.Sequential(_unary(in_ch + 3, out_ch // 2), _unary(out_ch // 2, out_ch))

    def forward(self, points, mask, feats) -> Level:
        idx = farthest_point_sample(points, mask, self.npoint)
        cent = torch.gather(points, 1, idx[..., None].expand(-1, -1, 3))
        cmask = torch.gather(mask, 1, idx)
        nb = knn_within(cent, points, mask, self.nsample, self.radius)
        # the nearest point (the centre itself) is always within the radius: keep slot 0
        rel = (gather_rows(points, nb, pad_value=0.0) - cent[:, :, None, :]) / self.radius
        f = gather_rows(feats, nb)
        h = self.mlp(torch.cat([rel, f], -1))
        valid = (nb < points.shape[1])[..., None]
        h = h.masked_fill(~valid, -1e4).amax(2)
        return Level(cent, cmask, h * cmask[..., None].to(h.dtype))


class PointNet2Backbone(nn.Module):
    """PointNet++ (single-scale grouping) encoder; level 0 is a shared MLP on the input points."""

    def __init__(self, in_ch: int, widths=(32, 64, 128, 256), npoints=(512, 128, 32), radii=(0.02, 0.05, 0.1), nsample: int = 32):
        super().__init__()
        self.widths = tuple(int(w) for w in widths)
        self.stem = nn.Sequential(_unary(in_ch, self.widths[0]), _unary(self.widths[0], self.widths[0]))
        self.sa = nn.ModuleList(
            SetAbstraction(npoints[i], radii[i], nsample, self.widths[i], self.widths[i + 1])
            for i in range(len(self.widths) - 1)
        )
        self.out_channels = self.widths[-1]

    def forward(self, points, feats, mask) -> list[Level]:
        x = self.stem(feats) * mask[..., None].to(feats.dtype)
        out = [Level(points, mask, x)]
        for sa in self.sa:
            lv = out[-1]
            out.append(sa(lv.points, lv.mask, lv.feats))
        return out


# ---------------------------------------------------------------------------------------------
# shared pieces


def global_pool(level: Level) -> torch.Tensor:
    """[B, 2C]: masked max and mean of a level's features."""
    m = level.mask[..., None].to(level.feats.dtype)
    mx = level.feats.masked_fill(~level.mask[..., None], -1e4).amax(1)
    mean = (level.feats * m).sum(1) / m.sum(1).clamp_min(1.0)
    return torch.cat([mx, mean], -1)


def interpolate(fine_pts, coarse_pts, coarse_mask, coarse_feats, k: int = 3) -> torch.Tensor:
    """Inverse-distance interpolation of coarse features at fine points (k nearest)."""
    idx = knn_within(fine_pts, coarse_pts, coarse_mask, k)
    N = coarse_pts.shape[1]
    with torch.no_grad():
        d = (gather_rows(coarse_pts.float(), idx, pad_value=1e6) - fine_pts.float()[:, :, None]).norm(dim=-1)
        w = 1.0 / (d + 1e-8)
        w = w.masked_fill(idx >= N, 0.0)
        w = w / w.sum(-1, keepdim=True).clamp_min(1e-12)
    f = gather_rows(coarse_feats, idx)
    return (f * w[..., None].to(f.dtype)).sum(2)


class Decoder(nn.Module):
    """Feature propagation back to level 0: interpolate, concatenate the skip, unary."""

    def __init__(self, widths, out_ch: int):
        super().__init__()
        widths = list(widths)
        self.ups = nn.ModuleList()
        prev = widths[-1]
        for l in range(len(widths) - 2, -1, -1):
            o = max(widths[l], out_ch) if l == 0 else widths[l]
            self.ups.append(_unary(prev + widths[l], o))
            prev = o
        self.out_channels = prev

    def forward(self, levels: list[Level]) -> torch.Tensor:
        x = levels[-1].feats
        for j, up in enumerate(self.ups):
            coarse, fine = levels[-1 - j], levels[-2 - j]
            xi = interpolate(fine.points, coarse.points, coarse.mask, x)
            x = up(torch.cat([xi, fine.feats], -1))
        return x


def make_backbone(name: str, in_ch: int, **kwargs) -> nn.Module:
    if name == "kpconv":
        return KPConvBackbone(in_ch, **kwargs)
    if name == "pointnet2":
        return PointNet2Backbone(in_ch, **kwargs)
    from touchgrasp.models.config import ConfigError

    raise ConfigError(f"unknown backbone {name!r}; known: kpconv, pointnet2")
