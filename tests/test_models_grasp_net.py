"""The grasp network's canonical frame: grasps follow a turn of the input about Z by construction."""
from __future__ import annotations

import math

import pytest
import torch

from touchgrasp.models.grasp_net import GraspNet, canonical_angle, coded_anchor
from touchgrasp.models.losses import finger_limits
from touchgrasp.models.rotation import rotation_from_6d


def _rz(a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _item(seed: int, B: int = 2, N: int = 200):
    """An elongated cloud whose coded points (bits 0-2) sit off-centre on one side."""
    g = torch.Generator().manual_seed(seed)
    pts = (torch.rand(B, N, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([0.12, 0.05, 0.1], dtype=torch.float64)
    nrm = torch.nn.functional.normalize(pts, dim=-1)
    touch = torch.zeros(B, N, 16, dtype=torch.float64)
    side = pts[..., 0] > 0.03
    touch[..., :3] = side[..., None].to(touch.dtype)
    return pts, nrm, touch, torch.ones(B, N, dtype=torch.bool)


def _net(canonical: bool, backbone: str) -> GraspNet:
    lo, hi = finger_limits()
    torch.manual_seed(0)
    args = {"widths": [8, 16, 32], "first_dl": 0.01, "max_neighbors": 8} if backbone == "kpconv" else {}
    net = GraspNet(torch.tensor(lo), torch.tensor(hi), backbone=backbone, backbone_args=args,
                   hypotheses=3, hidden=32, canonical_z=canonical)
    # a random head, so the check does not pass on the near-constant initial output alone
    with torch.no_grad():
        for p in net.head.parameters():
            p.normal_(0, 0.3)
    return net.double().eval()


def test_canonical_angle_turns_with_the_cloud_and_points_at_the_area():
    pts, nrm, touch, mask = _item(0)
    a0 = canonical_angle(pts, nrm, touch, mask)
    # the coded points are on +x: the direction points there
    assert torch.all(a0.abs() < 0.3)
    for turn in (0.4, 2.0, -2.9):
        R = _rz(turn)
        a = canonical_angle(pts @ R.T, nrm @ R.T, touch, mask)
        diff = torch.remainder(a - a0 - turn + math.pi, 2 * math.pi) - math.pi
        assert diff.abs().max() < 1e-9


def test_coded_anchor_is_the_centroid_of_the_coded_points_or_the_origin():
    pts, _, touch, mask = _item(1)
    want = torch.stack([pts[b][touch[b, :, 0] > 0].mean(0) for b in range(pts.shape[0])])
    assert torch.allclose(coded_anchor(pts, touch, mask), want, atol=1e-12)
    assert torch.equal(coded_anchor(pts, torch.zeros_like(touch), mask), torch.zeros(pts.shape[0], 3, dtype=pts.dtype))


@pytest.mark.parametrize("backbone", ["kpconv", "pointnet2"])
def test_canonical_grasps_follow_a_turn_about_z(backbone):
    pts, nrm, touch, mask = _item(2)
    R = _rz(0.7)
    out = {}
    for canonical in (True, False):
        net = _net(canonical, backbone)
        with torch.no_grad():
            a = net(pts, nrm, touch, mask)
            b = net(pts @ R.T, nrm @ R.T, touch, mask)
        Rf = R.float()
        out[canonical] = (
            (Rf @ a["R"] - b["R"]).abs().max().item(),
            ((Rf @ a["T"][..., None])[..., 0] - b["T"]).abs().max().item(),
            (a["q"] - b["q"]).abs().max().item(),
        )
        # rot6d stays the 6D form of R (refinement starts from it)
        assert torch.allclose(rotation_from_6d(b["rot6d"]), b["R"], atol=1e-6)
    assert max(out[True]) < 1e-5, out[True]
    # without the frame the same network is not equivariant (so the check above can fail)
    assert out[False][0] > 1e-2, out[False]
