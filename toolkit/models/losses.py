"""The training objectives: semantic grasp losses through the hand model and the Warp kernels,
and the segmentation losses.

GraspObjective maps the network's grasps (in the rotated, centred frame of the item) back to the
object's mesh frame, runs the batched hand forward kinematics, and evaluates the seed's losses
with touchgrasp.kernels on the exact meshes: attraction (each coded part's keypoint to its area),
repulsion (parts away from areas whose code excludes them), joint-angle limits, self-collision
and penetration of the hand surface samples; optionally (``loss.object_penetration`` > 0) the
other side of penetration, object surface samples inside the hand's collision primitives
(touchgrasp.hand.solid), which the hand's samples miss where a part thinner than a finger lies
inside it. Stage 1 adds a set-to-prediction regression term:
the distance to the nearest grasp of the item's bank (so the target is one grasp, not the
average of many): the task's functional grasps where a functional bank has them, else the
object's stable grasps. ``loss.regression_stage2`` > 0 keeps that term in stage 2 at its own
weight, e.g. towards a bank of the network's own grasps refined by the optimiser (distillation,
``stable_bank --mode network``). Every term comes back per grasp, [B,K].
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from touchgrasp.codes import touch_bits_matrix
from touchgrasp.quality.epsilon import force_closure_energy, object_center_and_radius

_WEIGHT_KEYS = ("attraction", "repulsion", "angle", "self_collision", "penetration")


def finger_limits() -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper limits (radians) of the 22 finger joints, in the hand model's order."""
    from touchgrasp.hand.description import FINGER_JOINT_NAMES, SHADOW_HAND

    lo = np.array([SHADOW_HAND.joint(n).lower for n in FINGER_JOINT_NAMES], dtype=np.float32)
    hi = np.array([SHADOW_HAND.joint(n).upper for n in FINGER_JOINT_NAMES], dtype=np.float32)
    return lo, hi


def to_mesh_frame(R: torch.Tensor, T: torch.Tensor, rot_z: torch.Tensor, centre: torch.Tensor):
    """Grasps predicted in an item's frame (object rotated by rot_z about Z, then centred) back to
    the annotation's mesh frame: R [B,K,3,3], T [B,K,3], rot_z [B,3,3], centre [B,3]."""
    Rt = rot_z.transpose(-1, -2)[:, None]
    return Rt @ R, (Rt @ T[..., None])[..., 0] + centre[:, None]


class HandAdapter:
    """The hand quantities the losses need, from touchgrasp.hand.HandModel, batched [N,...]."""

    def __init__(self, device, num_surface_points: int = 512):
        from touchgrasp.hand.model import HandModel

        self.model = HandModel.shadow(device=device, num_surface_points=num_surface_points)
        self.device = device

    def __call__(self, q: torch.Tensor, R: torch.Tensor, T: torch.Tensor) -> dict:
        st = self.model.forward(q, R, T)
        return {
            "keypoints": st.keypoints,
            "surface_points": st.surface_points,
            "sphere_centers": st.sphere_centers,
            "sphere_radii": self.model.sphere_radii,
            "sphere_pairs": self.model.self_collision_pairs,
            "contact_points": st.contact_points,
            "state": st,
        }


class GraspObjective:
    """Semantic losses of K grasps per item, [B,K] per term plus the weighted ``total``."""

    def __init__(self, dataset, loss_cfg: dict, device, stable_grasps: str | None = None,
                 functional_grasps: str | None = None):
        from touchgrasp.kernels import BatchedAreaSet, BatchedMeshSDF, LossConfig, TaskAreas

        self.device = torch.device(device)
        self.cfg = dict(loss_cfg)
        self.hand = HandAdapter(self.device)
        lo, hi = finger_limits()
        self.q_lower = torch.tensor(lo, device=self.device)
        self.q_upper = torch.tensor(hi, device=self.device)
        tasks, asked = [], []
        for bi, task in dataset.items:
            bank = dataset.banks[bi]
            t = bank.annotation.tasks[task]
            bits = touch_bits_matrix(t.codes)
            tasks.append(TaskAreas(
                bank.annotation.vertices, bank.annotation.faces, [a.faces for a in t.areas],
                bits, [not c.is_empty for c in t.codes],
            ))
            asked.append(np.asarray(bits, dtype=bool).any(0))
        # [items, 16]: the parts some area of the item's task asks for (the contact term's parts)
        self.asked = torch.tensor(np.stack(asked), device=self.device)
        self.candidates, self.has_candidates = self.hand.model.part_candidate_table()
        dev = str(self.device)
        self.areas = BatchedAreaSet(tasks, device=dev)
        self.sdf = BatchedMeshSDF([(b.annotation.vertices, b.annotation.faces) for b in dataset.banks], device=dev)
        if float(self.cfg.get("force_closure", 0.0)) > 0:
            # per object: GraspIt's torque frame (centroid, maximum radius), for that term only
            frames = [object_center_and_radius(b.annotation.vertices, b.annotation.faces) for b in dataset.banks]
            self.object_center = torch.tensor(np.stack([c for c, _ in frames]), dtype=torch.float32,
                                              device=self.device)
            self.object_radius = torch.tensor([r for _, r in frames], dtype=torch.float32, device=self.device)
        self.loss_config = LossConfig(
            beta=float(self.cfg.get("repulsion_margin", 0.01)),
            penetration_approximate_beyond=float(self.cfg.get("penetration_approximate_beyond", 0.0)) or None,
            lambda_attraction=1.0, lambda_repulsion=1.0, lambda_angle=1.0, lambda_self=1.0,
            lambda_penetration=1.0,
        )
        if float(self.cfg.get("object_penetration", 0.0)) > 0:
            from touchgrasp.hand.solid import HandSolid
            from touchgrasp.quality.metrics import LOSS_SAMPLE_SEED, object_surface_samples

            # per object: surface samples of a seed of their own (the metric's are seed 0), so
            # training does not hide depth between the points the evaluation measures
            n = int(self.cfg.get("object_penetration_samples", 512))
            self.solid = HandSolid(self.hand.model)
            self.object_points = torch.stack([
                object_surface_samples(b.annotation.vertices, b.annotation.faces, n, seed=LOSS_SAMPLE_SEED)
                for b in dataset.banks]).to(self.device)  # fmt: skip
        self.bank = (GraspBank(dataset, self.device, stable_grasps, functional_grasps)
                     if (stable_grasps or functional_grasps) else None)
        self.stage = 2

    def predict(self, model, batch: dict) -> dict:
        return model(batch["points"], batch["normals"], batch["touch"])

    def __call__(self, out: dict, batch: dict) -> dict[str, torch.Tensor]:
        from touchgrasp.kernels import semantic_losses

        q, R, T = out["q"].float(), out["R"].float(), out["T"].float()
        B, K = q.shape[:2]
        Rm, Tm = to_mesh_frame(R, T, batch["rotation_z"], batch["centre"])
        h = self.hand(q.reshape(B * K, -1), Rm.reshape(B * K, 3, 3), Tm.reshape(B * K, 3))
        rep = lambda x: x.repeat_interleave(K)  # noqa: E731
        terms = semantic_losses(
            keypoints=h["keypoints"], areas=self.areas, task_index=rep(batch["item_index"]),
            sdf=self.sdf, object_index=rep(batch["object_index"]),
            surface_points=h["surface_points"], q=q.reshape(B * K, -1),
            q_lower=self.q_lower, q_upper=self.q_upper,
            sphere_centers=h["sphere_centers"], sphere_radii=h["sphere_radii"],
            sphere_pairs=h["sphere_pairs"], config=self.loss_config,
        )
        res = {k: terms[k].reshape(B, K) for k in _WEIGHT_KEYS}
        total = sum(float(self.cfg[k]) * res[k] for k in _WEIGHT_KEYS)
        w_obj = float(self.cfg.get("object_penetration", 0.0))
        if w_obj > 0:
            # Σ over the object's samples of their depth inside the hand past the margin (metres)
            pts = self.object_points[batch["object_index"]].repeat_interleave(K, dim=0)
            depth = self.solid.depth(h["state"], pts) - float(self.cfg.get("object_penetration_margin", 0.0))
            res["object_penetration"] = torch.relu(depth).sum(-1).reshape(B, K)
            total = total + w_obj * res["object_penetration"]
        w_contact, w_fc = float(self.cfg.get("contact", 0.0)), float(self.cfg.get("force_closure", 0.0))
        if w_contact > 0 or w_fc > 0:
            contact, fc = self.contact(h["contact_points"], batch["item_index"], batch["object_index"], K,
                                       force_closure=w_fc > 0)
            if w_contact > 0:
                res["contact"] = contact
                total = total + w_contact * contact
            if w_fc > 0:
                res["force_closure"] = fc
                total = total + w_fc * fc
        w_reg = float(self.cfg["regression"]) if self.stage == 1 else float(self.cfg.get("regression_stage2", 0.0))
        if self.bank is not None and w_reg > 0:
            res["regression"] = self.bank.distance(batch["item_index"], q, Rm, Tm)
            total = total + w_reg * res["regression"]
        if "score" in out:
            # the score head learns which hypothesis came out best by loss.score_target (the same
            # term on every one of the K, so the best-of-K weighting leaves it whole)
            target = str(self.cfg.get("score_target", "total"))
            best = (total if target == "total" else res[target]).detach().argmin(1)
            ce = F.cross_entropy(out["score"].float(), best, reduction="none")
            res["score"] = ce[:, None].expand(B, K)
            total = total + float(self.cfg["score"]) * res["score"]
        res["total"] = total
        return res

    def contact(self, contact_points: torch.Tensor, item: torch.Tensor, obj: torch.Tensor, K: int,
                force_closure: bool = False):
        """([B,K] contact term, [B,K] force-closure energy or None) of the parts the item's code
        asks for (the energy only with ``force_closure``).

        Contact: Σ over the asked parts of the distance from the part's nearest contact candidate
        to the object's surface (unsigned). Attraction pulls each part's keypoint (inside the
        phalanx) towards its area; QM takes a part's contact from its nearest candidate or keypoint
        within 5 mm of the surface, and the candidates on the skin are the ones that can get there
        without the phalanx sinking in: this term asks for the contacts force closure is measured on.

        Force closure: DexGraspNet's ‖G n‖ (touchgrasp.quality.epsilon.force_closure_energy) over
        the same contacts, each pushing into the object along the distance field's gradient at it
        (detached, as the optimiser's stable mode's normals), torques over the object's maximum
        radius about its centroid. Zero when unit pushes at the contacts balance, which is what QM's
        friction cones need to hold the object; the contact term keeps the contacts on the surface.
        """
        BK, C = contact_points.shape[:2]
        r = self.sdf.query(contact_points.reshape(-1, 3), obj.repeat_interleave(K * C), signed=False)
        d = r.distance.reshape(BK, C)
        table = self.candidates  # [16, M] candidate indices per part
        part_d, pick = d[:, table.reshape(-1)].reshape(BK, *table.shape).min(-1)  # [BK,16]
        use = self.asked[item].repeat_interleave(K, dim=0) & self.has_candidates
        contact = torch.where(use, part_d, torch.zeros_like(part_d)).sum(-1).reshape(-1, K)
        if not force_closure:
            return contact, None
        idx = torch.gather(table.expand(BK, -1, -1), 2, pick[..., None])[..., 0]  # [BK,16] candidate
        pick3 = idx[..., None].expand(-1, -1, 3)
        pts = torch.gather(contact_points, 1, pick3)
        # inward: along the distance field's gradient, from the candidate to its closest point
        # (flipped for a candidate already inside), so it stays continuous where the closest
        # point is on an edge or vertex; minus the face normal for a candidate on the surface
        n = -torch.gather(r.normal.reshape(BK, C, 3), 1, pick3).detach()
        to_foot = torch.gather(r.closest.reshape(BK, C, 3), 1, pick3).detach() - pts.detach()
        side = torch.sign((to_foot * n).sum(-1, keepdim=True))
        length = to_foot.norm(dim=-1, keepdim=True)
        inward = torch.where((length > 1e-6) & (side != 0), side * to_foot / length.clamp_min(1e-6), n)
        o = obj.repeat_interleave(K)
        fc = force_closure_energy(pts, inward, center=self.object_center[o], torque_scale=self.object_radius[o],
                                  weights=use.to(pts.dtype))
        return contact, fc.reshape(-1, K)


class GraspBank:
    """Regression targets per training item (object, task), of stage 1 and of
    ``loss.regression_stage2``: the functional bank's ``<object>__<task>.npz`` when it holds
    grasps, else the stable bank's ``<object>.npz`` (GraspSet files of
    touchgrasp.models.stable_bank). An item with neither has no target."""

    def __init__(self, dataset, device, stable: str | None = None, functional: str | None = None):
        from touchgrasp.grasps import GraspSet
        from touchgrasp.hand.description import FINGER_JOINT_NAMES
        from touchgrasp.models.stable_bank import bank_stem
        from touchgrasp.shapes import PROVENANCE_KEY, ShapeMismatchError, shape_mismatch

        cache: dict[Path, tuple] = {}

        def read(path: Path, ann):
            if path not in cache:
                gs = GraspSet.load(path) if path.is_file() else None
                # a bank of another dataset version with the same names would train towards
                # grasps of other shapes: sets that record their shape must be of this one
                signature = gs.provenance.get(PROVENANCE_KEY) if gs is not None else None
                why = shape_mismatch(signature, ann.vertices, ann.faces) if signature else None
                if why:
                    raise ShapeMismatchError(f"{path}: a bank set of another shape than the training object "
                                             f"{ann.name!r} ({why}); rebuild the bank from this data")
                if gs is None or len(gs) == 0:
                    cache[path] = None
                else:
                    cols = [gs.joint_names.index(n) for n in FINGER_JOINT_NAMES]
                    cache[path] = (gs.q[:, cols], gs.R, gs.T)
            return cache[path]

        sets = []
        self.sources = {"functional": 0, "stable": 0, "none": 0}
        for bi, task in dataset.items:
            name, ann = dataset.banks[bi].name, dataset.banks[bi].annotation
            got = read(Path(functional) / f"{bank_stem(name, task)}.npz", ann) if functional else None
            kind = "functional"
            if got is None and stable:
                got, kind = read(Path(stable) / f"{bank_stem(name, None)}.npz", ann), "stable"
            self.sources[kind if got is not None else "none"] += 1
            sets.append(got if got is not None else (np.zeros((0, 22)), np.zeros((0, 3, 3)), np.zeros((0, 3))))
        counts = [len(x[0]) for x in sets]
        S = max(1, max(counts))

        def pad(j, shape):
            out = np.zeros((len(sets), S, *shape), dtype=np.float32)
            for i, x in enumerate(sets):
                out[i, : len(x[j])] = x[j]
            return torch.tensor(out, device=device)

        self.q, self.R, self.T = pad(0, (22,)), pad(1, (3, 3)), pad(2, (3,))
        self.valid = torch.zeros(len(sets), S, dtype=torch.bool, device=device)
        for i, c in enumerate(counts):
            self.valid[i, :c] = True

    def distance(self, item: torch.Tensor, q, R, T) -> torch.Tensor:
        """[B,K]: min over the item's bank grasps of joint L2 + 10·translation + rotation."""
        qs, Rs, Ts, v = self.q[item], self.R[item], self.T[item], self.valid[item]  # [B,S,...]
        dq = (q[:, :, None] - qs[:, None]).square().mean(-1)
        dt = (T[:, :, None] - Ts[:, None]).norm(dim=-1) * 10.0
        dr = (R[:, :, None] - Rs[:, None]).square().sum((-1, -2))
        d = (dq + dt + dr).masked_fill(~v[:, None], float("inf"))
        best = d.min(-1).values
        return torch.where(torch.isfinite(best), best, torch.zeros_like(best))


class SegObjective:
    """Cross-entropy over area classes plus binary cross-entropy over the 20 code bits, per item."""

    def __init__(self, loss_cfg: dict | None = None):
        self.cfg = loss_cfg or {}
        self.stage = 2

    def predict(self, model, batch: dict) -> dict:
        cat = batch["category"] if getattr(_unwrap(model), "num_categories", 0) else None
        return model(batch["points"], batch["normals"], category=cat)

    def __call__(self, out: dict, batch: dict) -> dict[str, torch.Tensor]:
        logits = out["area_logits"].float()
        area = F.cross_entropy(logits.transpose(1, 2), batch["area"], reduction="none").mean(1)
        code = F.binary_cross_entropy_with_logits(out["code_logits"].float(), batch["codes"], reduction="none").mean((1, 2))
        return {"area": area, "code": code, "total": area + code}


def _unwrap(model):
    return getattr(model, "module", model)
