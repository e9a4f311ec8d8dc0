"""Which of the grasp network's K hypotheses comes first: the pick rules of ``predict_batch``.

- ``score``: the network's own score head (highest logit first; the order as given without one).
- ``attraction``: the lowest attraction measured on the network's own input, the seed's Eq. 2
  with the input cloud in place of the object's areas: Σ over the parts the code asks for of the
  distance from the part's keypoint to the nearest input point whose touch bits name that part.
  It needs nothing the network did not get (no mesh, no annotation), so it is a pick of the raw
  network, on partial clouds as on full ones; the score head learns an estimate of the same kind
  of thing from the pooled features, this measures it.
"""
from __future__ import annotations

import torch

from touchgrasp.errors import TouchgraspError

PICK_RULES = ("score", "attraction")


def cloud_attraction(keypoints: torch.Tensor, points: torch.Tensor, touch: torch.Tensor) -> torch.Tensor:
    """[B,K]: Σ_j min over the points with touch bit j of ‖keypoint_j - point‖, over the parts j
    that some point's bits name. keypoints [B,K,16,3], points [B,N,3], touch [B,N,16]."""
    B, K, P, _ = keypoints.shape
    # [B,K·P,N] distances; N = 2,048 and K·P = 128 keep this well under 100 MB at B = 16
    d = torch.cdist(keypoints.reshape(B, K * P, 3).float(), points.float()).reshape(B, K, P, -1)
    named = touch.transpose(1, 2) > 0.5  # [B,P,N]
    d = d.masked_fill(~named[:, None], float("inf")).amin(-1)  # [B,K,P]
    asked = named.any(-1)[:, None].expand_as(d)
    return torch.where(asked, d, torch.zeros_like(d)).sum(-1)


def reorder(out: dict[str, torch.Tensor], order: torch.Tensor) -> dict[str, torch.Tensor]:
    """Every [B,K,...] entry of ``out`` in the order [B,K] (indices into K)."""
    res = {}
    for k, v in out.items():
        idx = order.reshape(*order.shape, *([1] * (v.dim() - 2))).expand(*order.shape, *v.shape[2:])
        res[k] = v.gather(1, idx)
    return res


class HypothesisPicker:
    """Orders the network's hypotheses by one of PICK_RULES (the hand model is built once)."""

    def __init__(self, rule: str = "score", device="cpu"):
        if rule not in PICK_RULES:
            raise TouchgraspError(f"pick rule {rule!r}: choose one of {', '.join(PICK_RULES)}")
        self.rule = rule
        self.hand = None
        if rule == "attraction":
            from touchgrasp.hand.model import HandModel

            self.hand = HandModel.shadow(device=torch.device(device))

    def values(self, out: dict[str, torch.Tensor], points: torch.Tensor, touch: torch.Tensor) -> torch.Tensor:
        """[B,K]: the rule's value per hypothesis, lower first (the negated score for ``score``)."""
        if self.rule == "score":
            if "score" not in out:
                B, K = out["q"].shape[:2]
                return torch.arange(K, dtype=torch.float32, device=out["q"].device).expand(B, K)
            return -out["score"].float()
        q, R, T = out["q"].float(), out["R"].float(), out["T"].float()
        B, K = q.shape[:2]
        st = self.hand.forward(q.reshape(B * K, -1), R.reshape(B * K, 3, 3), T.reshape(B * K, 3))
        return cloud_attraction(st.keypoints.reshape(B, K, -1, 3), points, touch)

    def __call__(self, out: dict[str, torch.Tensor], points: torch.Tensor, touch: torch.Tensor) -> dict:
        """``out`` with its K hypotheses in pick order, best first (ties keep the network's order)."""
        with torch.no_grad():
            v = self.values(out, points, touch)
        return reorder(out, torch.sort(v, dim=1, stable=True).indices)
