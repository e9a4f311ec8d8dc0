"""Test-time refinement: a few Adam steps on the semantic losses, starting from the network's grasps.

The network's K grasps per item are the starting point; joint angles stay inside the limits
(optimised through the same sigmoid the network uses), rotations through their 6D form. The
refined grasps are reported separately from the raw network (evaluation rows ``+refine N``).
"""
from __future__ import annotations

import torch

from touchgrasp.models.rotation import rotation_from_6d


def refine_grasps(objective, batch: dict, out: dict, steps: int = 50, lr: float = 3e-3) -> dict:
    """``out`` (q [B,K,22], rot6d, T in the item frame, score) -> refined copy, same layout."""
    if steps <= 0:
        return out
    lo, hi = objective.q_lower, objective.q_upper
    frac = ((out["q"].detach().float() - lo) / (hi - lo)).clamp(1e-4, 1 - 1e-4)
    raw = torch.logit(frac).clone().requires_grad_(True)
    r6 = out["rot6d"].detach().float().clone().requires_grad_(True)
    T = out["T"].detach().float().clone().requires_grad_(True)
    opt = torch.optim.Adam([raw, r6, T], lr=lr)
    with torch.enable_grad():
        for _ in range(int(steps)):
            q = lo + (hi - lo) * torch.sigmoid(raw)
            terms = objective({"q": q, "R": rotation_from_6d(r6), "T": T}, batch)
            opt.zero_grad(set_to_none=True)
            terms["total"].sum().backward()
            opt.step()
    with torch.no_grad():
        q = lo + (hi - lo) * torch.sigmoid(raw)
        res = {"q": q, "rot6d": r6.detach(), "R": rotation_from_6d(r6.detach()), "T": T.detach()}
    if "score" in out:
        res["score"] = out["score"]  # the network's own ranking stays a pick rule after refinement
    return res
