"""Which of the grasp network's K hypotheses comes first: the pick rules of ``predict_batch``.

- ``score``: the network's own score head (highest logit first; the order as given without one).
- ``attraction``: the lowest attraction measured on the network's own input, the seed's Eq. 2
  with the input cloud in place of the object's areas: Σ over the parts the code asks for of the
  distance from the part's keypoint to the nearest input point whose touch bits name that part.
  It needs nothing the network did not get (no mesh, no annotation), so it is a pick of the raw
  network, on partial clouds as on full ones; the score head learns an estimate of the same kind
  of thing from the pooled features, this measures it.
- ``qm``: the highest force-closure ε (GraspIt's QM, touchgrasp.quality.epsilon) measured on the
  input cloud (``cloud_qm``), also mesh-free. Hypotheses without closure follow the closing ones
  in the score head's order. A qhull per hypothesis (~20 ms) makes it the slowest rule, and a
  partial view hides the far side a closing grasp holds, so it is a rule for full clouds.
- ``closing``: the hypotheses that close on the input cloud (``cloud_qm`` > 0) first, among them
  the lowest cloud attraction first; the others follow in the score head's order. Closure decides
  whether, attraction which: the rule chosen on a held-out set of new objects, not on the test
  split (docs/benchmarks.md, "Choosing a pick rule on held-out objects").
- ``learned``: the highest utility of the learned pick (touchgrasp.models.ranker: trees over eight
  mesh-free values of each hypothesis, fitted on simulated outcomes). It was fitted on hypotheses
  cleared at the planner's 1 mm, so the evaluation and predict apply it after clearing only (a
  HypothesisPicker refuses it).

``predict_hypotheses`` pools the hypotheses of several inputs of an item (``inputs``); the score
head's logits are then compared as log-softmax within each input.
"""
from __future__ import annotations

import numpy as np
import torch

from touchgrasp.errors import TouchgraspError

PICK_RULES = ("score", "attraction", "qm", "closing", "learned")
# the rules that read their hypotheses after clearing (touchgrasp.models.clearance), not before
AFTER_CLEARING = ("learned",)
# a hand candidate touches the cloud where it is within the protocol's 5 mm of the tangent plane of
# its nearest point (at most CLOUD_INSIDE behind it: a partial view says nothing of what lies far
# behind its points) and at most CLOUD_LATERAL off that point sideways (point spacing)
CLOUD_INSIDE = 0.02  # metres
CLOUD_LATERAL = 0.005  # metres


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


def cloud_qm(candidates: torch.Tensor, parts, points: torch.Tensor, normals: torch.Tensor) -> np.ndarray:
    """[B,K] ε of each hypothesis on its input cloud, −1 without force closure.

    The evaluation protocol's contacts (quality.contacts.hand_contacts: the hand's candidates within
    5 mm of the surface, the deepest one per part), found against the cloud instead of the mesh:
    each candidate's signed distance is the one to the tangent plane of its nearest point (see
    CLOUD_INSIDE, CLOUD_LATERAL), the contact its foot on that plane with the point's normal turned
    inward; ε with the protocol's friction (μ 0.5, 8 cone edges) and the cloud's centroid and
    maximum radius for the object's. candidates [B,K,C,3] (quality.contacts.candidate_points),
    parts [C] their part, points/normals [B,N,3] (outward normals)."""
    from touchgrasp.quality.contacts import CONTACT_THRESHOLD
    from touchgrasp.quality.epsilon import epsilon, object_center_and_radius
    from touchgrasp.quality.metrics import DEFAULT_EDGES, DEFAULT_MU

    B, K, C, _ = candidates.shape
    onehot = torch.as_tensor(np.asarray(parts), dtype=torch.long)[:, None] == torch.arange(16)  # [C,16]
    res = np.full((B, K), -1.0)
    for b in range(B):  # one item at a time: [K·C, N] distances are ~15 MB at C = 228, N = 2,048
        p, n = points[b].detach().cpu().double(), normals[b].detach().cpu().double()
        c = candidates[b].detach().cpu().double().reshape(K * C, 3)
        dist, idx = torch.cdist(c, p).min(-1)
        side = ((c - p[idx]) * n[idx]).sum(-1)
        lateral = (dist.square() - side.square()).clamp_min(0).sqrt()
        touching = (side <= CONTACT_THRESHOLD) & (side >= -CLOUD_INSIDE) & (lateral <= CLOUD_LATERAL)
        sig = side.masked_fill(~touching, float("inf")).view(K, C, 1).expand(K, C, 16)
        best, which = sig.masked_fill(~onehot, float("inf")).min(1)  # [K,16]: each part's deepest
        centre, radius = object_center_and_radius(p.numpy())
        for k in range(K):
            j = which[k][torch.isfinite(best[k])] + k * C
            if len(j) >= 2:  # one contact cannot close; epsilon would say −1 after the work
                foot = c[j] - side[j, None] * n[idx[j]]
                res[b, k] = epsilon(foot.numpy(), -n[idx[j]].numpy(), mu=DEFAULT_MU, num_edges=DEFAULT_EDGES,
                                    torque_scale=radius, center=centre)  # fmt: skip
    return res


def cloud_penetration(surface: torch.Tensor, points: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
    """[B,K] the deepest hand surface sample behind the input cloud (metres, 0 for none): each
    sample's depth is the one behind the tangent plane of its nearest point, counted where it lies
    at most CLOUD_INSIDE behind that plane and at most CLOUD_LATERAL off the point sideways (the
    contact test of ``cloud_qm``, on the inside). The evaluation's ``penetration_mm`` measures the
    same samples against the mesh. surface [B,K,S,3], points/normals [B,N,3] (outward normals)."""
    B, K, S, _ = surface.shape
    res = torch.zeros(B, K, device=surface.device)
    for b in range(B):  # [K·S, N] distances: 8 x 1,024 x 2,048 floats are 64 MB
        p, n = points[b].float(), normals[b].float()
        c = surface[b].float().reshape(K * S, 3)
        dist, idx = torch.cdist(c, p).min(-1)
        side = ((c - p[idx]) * n[idx]).sum(-1)
        lateral = (dist.square() - side.square()).clamp_min(0).sqrt()
        inside = (side < 0) & (side >= -CLOUD_INSIDE) & (lateral <= CLOUD_LATERAL)
        res[b] = torch.where(inside, -side, torch.zeros_like(side)).view(K, S).amax(-1)
    return res


def reorder(out: dict[str, torch.Tensor], order: torch.Tensor) -> dict[str, torch.Tensor]:
    """Every [B,K,...] entry of ``out`` in the order [B,K] (indices into K)."""
    res = {}
    for k, v in out.items():
        idx = order.reshape(*order.shape, *([1] * (v.dim() - 2))).expand(*order.shape, *v.shape[2:])
        res[k] = v.gather(1, idx)
    return res


class HypothesisPicker:
    """Orders the network's hypotheses by one of PICK_RULES (the hand model is built once)."""

    def __init__(self, rule: str = "score", device="cpu", hand=None):
        """``hand``: a HandModel to use instead of building one (the rules that pose the hand)."""
        if rule not in PICK_RULES:
            raise TouchgraspError(f"pick rule {rule!r}: choose one of {', '.join(PICK_RULES)}")
        if rule in AFTER_CLEARING:  # it orders cleared hypotheses: the evaluation and predict apply it
            raise TouchgraspError(f"pick rule {rule!r} orders cleared hypotheses: use evaluate_grasp(pick={rule!r}, "
                                  f"clear_mm=...) or predict_grasps(rank_by={rule!r}), not a picker")
        self.rule = rule
        self.hand = None
        if rule in ("attraction", "qm", "closing"):
            from touchgrasp.hand.model import HandModel

            self.hand = hand if hand is not None else HandModel.shadow(device=torch.device(device))

    def values(self, out: dict[str, torch.Tensor], points: torch.Tensor, touch: torch.Tensor,
               normals: torch.Tensor | None = None, known: dict | None = None) -> torch.Tensor:
        """[B,K]: the rule's value per hypothesis, lower first: the negated score (log-softmax over
        K) for ``score``, −ε for ``qm`` (which needs the cloud's ``normals``), the cloud attraction
        of closing hypotheses and +inf for the others for ``closing``. ``known``: values of the
        rules already computed for ``out`` ({rule: [B,K]}), used instead of computing them again
        (``closing`` is made of ``attraction`` and ``qm``)."""
        if self.rule == "score":
            return score_values(out)
        known = dict(known or {})
        missing = [r for r in (("attraction", "qm") if self.rule == "closing" else (self.rule,)) if r not in known]
        if "qm" in missing and normals is None:
            raise TouchgraspError(f"pick rule {self.rule!r} needs the input cloud's normals")
        if missing:  # one FK pass serves both parts of ``closing``
            q, R, T = out["q"].float(), out["R"].float(), out["T"].float()
            B, K = q.shape[:2]
            st = self.hand.forward(q.reshape(B * K, -1), R.reshape(B * K, 3, 3), T.reshape(B * K, 3))
            if "attraction" in missing:
                known["attraction"] = cloud_attraction(st.keypoints.reshape(B, K, -1, 3), points, touch)
            if "qm" in missing:
                from touchgrasp.quality.contacts import candidate_points

                cand, part = candidate_points(self.hand, st)
                eps = cloud_qm(cand.reshape(B, K, -1, 3), part, points, normals)
                known["qm"] = -torch.as_tensor(eps, dtype=torch.float32, device=q.device)
        if self.rule == "closing":
            att, qm = known["attraction"], known["qm"]
            return torch.where(qm < 0, att, torch.full_like(att, float("inf")))
        return known[self.rule]

    def order(self, v: torch.Tensor, score: torch.Tensor) -> torch.Tensor:
        """[B,K] indices that put the hypotheses in pick order from this rule's ``values`` ``v``:
        ascending; ties (for ``qm`` all the hypotheses without closure) in the order of ``score``
        (the ``score`` rule's values, lower first)."""
        first = torch.sort(score, dim=1, stable=True).indices
        return first.gather(1, torch.sort(v.gather(1, first), dim=1, stable=True).indices)

    def __call__(self, out: dict[str, torch.Tensor], points: torch.Tensor, touch: torch.Tensor,
                 normals: torch.Tensor | None = None) -> dict:
        """``out`` with its K hypotheses in pick order, best first (ties in the score head's order)."""
        with torch.no_grad():
            v = self.values(out, points, touch, normals)
        return reorder(out, self.order(v, score_values(out)))


def score_values(out: dict[str, torch.Tensor]) -> torch.Tensor:
    """[B,K] the ``score`` rule's values: the negated log-softmax of the score head's logits (so
    that the hypotheses of several inputs compare), or the hypotheses' index without a head."""
    if "score" not in out:
        B, K = out["q"].shape[:2]
        return torch.arange(K, dtype=torch.float32, device=out["q"].device).expand(B, K)
    return -torch.log_softmax(out["score"].float(), dim=1)
