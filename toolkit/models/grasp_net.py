"""The semantic grasp network M: {object points, normals, 16 touch bits per point} -> K grasps.

Each grasp is Shadow Hand joint angles (22, the hand without the wrist; squashed into the joint
limits by a sigmoid), a 6D rotation and a translation (metres, object frame). K hypotheses per
input, trained with a best-of-K term, give several distinct grasps for one object and code
instead of the average of the many good ones.

With ``canonical_z`` the network works in a frame of its input: the cloud is turned about
gravity (Z) so that the coded area lies along +X from the object's centre (``canonical_angle``),
and the grasps are turned back. The training data rotates every object about Z at random, so
without it the network must learn that equivariance from the data; with it the output follows any
turn about Z by construction and the capacity goes to the grasp itself.
"""
from __future__ import annotations

import torch
from torch import nn

from touchgrasp.models.backbones import global_pool, make_backbone
from touchgrasp.models.rotation import rotation_about_z, rotation_from_6d, rotation_to_6d

NUM_JOINTS = 22
_POSE = NUM_JOINTS + 6 + 3
# Translations are predicted in decimetres: hand offsets from the object centre are ~0.1 m, so
# outputs of order one keep the head well conditioned.
_T_SCALE = 0.1
# Initial hand placement: the functional area 4 cm in front of the palm, 5 cm up from the wrist.
_PALM_STANDOFF, _PALM_MID = 0.04, 0.05
# Coordinates enter the backbone in decimetres for the same reason.
_XYZ_SCALE = 10.0


def coded_anchor(points, touch, mask) -> torch.Tensor:
    """[B,3]: centroid of the coded (functional) points seen; the origin (the object's centre)
    without any."""
    w = touch.amax(-1).to(points.dtype) * mask.to(points.dtype)
    return (w[..., None] * points).sum(1) / w.sum(1, keepdim=True).clamp_min(1.0)


def canonical_angle(points, normals, touch, mask) -> torch.Tensor:
    """[B]: the angle about Z of the coded area's horizontal direction, seen from the cloud.

    The direction is the horizontal offset of the coded points' centroid from the cloud's
    centroid (relative to the cloud's horizontal radius) plus the coded points' mean horizontal
    normal: both follow the object when it turns about Z, so ``canonical_angle`` of a turned
    cloud is the angle plus the turn. For an area around the whole object (both terms near zero)
    the angle is as arbitrary as the object is symmetric about Z.
    """
    m = mask.to(points.dtype)
    centre = (m[..., None] * points).sum(1) / m.sum(1, keepdim=True).clamp_min(1.0)
    w = touch.amax(-1).to(points.dtype) * m
    none = w.sum(1, keepdim=True) <= 0
    w = torch.where(none, m, w)
    wn = w / w.sum(1, keepdim=True).clamp_min(1.0)
    rel = points - centre[:, None]
    radius = ((rel[..., :2].square().sum(-1) * m).sum(1) / m.sum(1).clamp_min(1.0)).sqrt().clamp_min(1e-6)
    offset = (wn[..., None] * rel).sum(1)[:, :2] / radius[:, None]
    normal = (wn[..., None] * normals).sum(1)[:, :2]
    d = offset + normal
    return torch.atan2(d[:, 1], d[:, 0])


def turn_about_z(v: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """[B,M,3] vectors turned about Z by the angle of cosine ``c`` and sine ``s`` ([B,1] each).
    Written out rather than as a matrix product, which autocast would run in bfloat16 (a
    millimetre at a 0.1 m offset); this stays in the vectors' precision."""
    c, s = c.to(v.dtype), s.to(v.dtype)
    x, y = v[..., 0], v[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y, v[..., 2]], -1)


def point_features(points, normals, touch, use_normals: bool = True) -> torch.Tensor:
    parts = [points * _XYZ_SCALE]
    if use_normals:
        parts.append(normals)
    if touch is not None:
        parts.append(touch)
    return torch.cat(parts, -1)


class GraspNet(nn.Module):
    def __init__(
        self,
        q_lower: torch.Tensor,
        q_upper: torch.Tensor,
        backbone: str = "kpconv",
        backbone_args: dict | None = None,
        hypotheses: int = 8,
        hidden: int = 256,
        use_normals: bool = True,
        canonical_z: bool = False,
        score_head: bool = False,
    ):
        super().__init__()
        self.K, self.use_normals = int(hypotheses), bool(use_normals)
        self.canonical_z = bool(canonical_z)
        in_ch = 3 + (3 if use_normals else 0) + 16
        self.backbone = make_backbone(backbone, in_ch, **(backbone_args or {}))
        c = self.backbone.out_channels * 2 + 16
        self.head = nn.Sequential(
            nn.Linear(c, hidden), nn.LayerNorm(hidden), nn.LeakyReLU(0.1),
            nn.Linear(hidden, hidden), nn.LayerNorm(hidden), nn.LeakyReLU(0.1),
            nn.Linear(hidden, self.K * _POSE),
        )
        # the network's own pick among its K hypotheses: logits of "this one is the best", learned
        # from which hypothesis had the lowest loss (GraspObjective); it reads the pooled features
        # detached, so ranking does not pull on the features the grasps come from
        self.scorer = nn.Sequential(
            nn.Linear(c, hidden), nn.LayerNorm(hidden), nn.LeakyReLU(0.1), nn.Linear(hidden, self.K),
        ) if score_head else None
        self.register_buffer("q_lower", torch.as_tensor(q_lower, dtype=torch.float32).reshape(NUM_JOINTS))
        self.register_buffer("q_upper", torch.as_tensor(q_upper, dtype=torch.float32).reshape(NUM_JOINTS))
        self._init_hypotheses()

    def _init_hypotheses(self) -> None:
        # Start the K hypotheses from K palms around the object (rotations about Z), the coded
        # area's centroid in front of the palm (palmar side is -y in the palm frame, fingers along +z),
        # so best-of-K has distinct candidates to choose from from the first step on.
        last = self.head[-1]
        nn.init.normal_(last.weight, std=1e-3)
        bias = torch.zeros(self.K, _POSE)
        angles = torch.arange(self.K, dtype=torch.float32) * (2 * torch.pi / self.K)
        R = rotation_about_z(angles)
        bias[:, NUM_JOINTS : NUM_JOINTS + 6] = rotation_to_6d(R)
        in_front = torch.tensor([0.0, -_PALM_STANDOFF, _PALM_MID])
        bias[:, NUM_JOINTS + 6 :] = -(R @ in_front) / _T_SCALE
        with torch.no_grad():
            last.bias.copy_(bias.reshape(-1))

    def forward(self, points, normals, touch, mask=None) -> dict[str, torch.Tensor]:
        """points/normals [B,N,3], touch [B,N,16] -> q [B,K,22], rot6d [B,K,6], R [B,K,3,3], T [B,K,3]
        (and score [B,K] with a score head)."""
        if mask is None:
            mask = torch.ones(points.shape[:2], dtype=torch.bool, device=points.device)
        turn = None
        if self.canonical_z:
            # work in the input's own frame (module docstring); turn the grasps back at the end
            phi = canonical_angle(points.float(), normals.float(), touch.float(), mask)
            turn = (torch.cos(phi)[:, None], torch.sin(phi)[:, None])  # [B,1] each
            points = turn_about_z(points, turn[0], -turn[1])
            normals = turn_about_z(normals, turn[0], -turn[1])
        feats = point_features(points, normals, touch, self.use_normals)
        levels = self.backbone(points, feats, mask)
        code = touch.amax(1)  # the task's touch bits, also as a global input
        g = torch.cat([global_pool(levels[-1]), code.to(levels[-1].feats.dtype)], -1)
        out = self.head(g).float().view(-1, self.K, _POSE)
        raw_q, r6, t = out[..., :NUM_JOINTS], out[..., NUM_JOINTS : NUM_JOINTS + 6], out[..., NUM_JOINTS + 6 :]
        # translations are offsets from the centroid of the coded (functional) points seen, so
        # every hypothesis starts at the area the code asks for; the object centre without one
        T = coded_anchor(points.float(), touch.float(), mask)[:, None, :] + t * _T_SCALE
        if turn is not None:
            T = turn_about_z(T, *turn)
            # Gram-Schmidt commutes with a rotation, so turning both 6D columns turns R
            r6 = torch.cat([turn_about_z(r6[..., :3], *turn), turn_about_z(r6[..., 3:], *turn)], -1)
        q = self.q_lower + (self.q_upper - self.q_lower) * torch.sigmoid(raw_q)
        # rounding can put q one ulp past a limit; the hand's limits are exact
        q = torch.maximum(torch.minimum(q, self.q_upper), self.q_lower)
        res = {"q": q, "rot6d": r6, "R": rotation_from_6d(r6), "T": T}
        if self.scorer is not None:
            res["score"] = self.scorer(g.detach()).float()
        return res


def rank_hypotheses(out: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The K hypotheses of each item ordered by the network's own score, best first (unchanged
    for a network without a score head). The other pick rules: touchgrasp.models.pick."""
    if "score" not in out:
        return out
    from touchgrasp.models.pick import reorder

    return reorder(out, out["score"].argsort(1, descending=True))
