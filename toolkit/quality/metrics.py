"""The grasp metrics every stage reports (docs/evaluation.md, "Force closure and metrics").

Per grasp (``METRICS``, the keys of ``GraspSet.metrics`` and of a ``GraspReport``):

- ``doc_cm``: Mean DoC, mean over the parts the task's codes assign of the distance from the
  part's keypoint to the nearest area that assigns it (the seed's Table 1), centimetres.
- ``qm``: Ferrari–Canny ε (L1, μ = 0.5, 8 edges, torque / object radius) of the contacts within
  5 mm (``touchgrasp.quality.contacts``, the nearest candidate of each part); −1 without force
  closure.
- ``penetration_mm``: deepest hand surface sample inside the object.
- ``object_penetration_mm``: the other side, deepest of OBJECT_SAMPLES object surface samples
  inside the hand's collision primitives (``touchgrasp.hand.solid.HandSolid``, the solid the
  simulator collides): a part thinner than a finger can lie inside it with every hand sample
  outside the object, where ``penetration_mm`` reads ~0 and the simulation the finger's
  half-thickness (docs/evaluation.md).
- ``self_penetration_mm``: deepest overlap of the hand's self-collision sphere pairs.
- ``joint_violation_rad``: sum over joints of the distance outside the joint limits.
- ``code_satisfaction``: fraction of the code bits (area, part) whose part lies within 5 mm of
  its area; a part's distance is that of the nearest of its keypoint and contact candidates.
- ``wrong_contact``: number of parts within 5 mm of a functional area (one with touch bits) whose
  code does not include them.
- ``num_contacts``: contacts used for ``qm``.

Over a set: the mean of each, the QM>0 rate, the wrong-contact rate, and ``diversity`` (the
cumulative explained variance of the first principal components of the joint vectors, as
DexGraspBench reports it: lower is more diverse).
"""
from __future__ import annotations

import numpy as np
import torch

from touchgrasp.codes import NUM_TOUCH_BITS, touch_bits_matrix
from touchgrasp.quality.contacts import CONTACT_THRESHOLD, hand_contacts, object_sdf
from touchgrasp.quality.epsilon import epsilon, object_center_and_radius

METRICS: tuple[str, ...] = (
    "doc_cm",
    "qm",
    "penetration_mm",
    "object_penetration_mm",
    "self_penetration_mm",
    "joint_violation_rad",
    "code_satisfaction",
    "wrong_contact",
    "num_contacts",
)
DIVERSITY_COMPONENTS = (1, 2, 3)
OBJECT_SAMPLES = 2048  # object surface samples of object_penetration_mm (seed 0: the same every call)
# Seed of the object samples the losses and the optimiser push out of the hand: not the metric's,
# so that optimising does not hide depth between the very points the metric measures.
LOSS_SAMPLE_SEED = 11
DEFAULT_MU = 0.5
DEFAULT_EDGES = 8


def diversity(q, components=DIVERSITY_COMPONENTS) -> dict[str, float]:
    """Cumulative explained variance ratio of the first k principal components of q [N,J].

    NaN for fewer than two grasps or identical joint vectors (no variance to explain).
    """
    q = np.asarray(q, dtype=np.float64)
    out = {}
    if q.ndim != 2 or q.shape[0] < 2:
        return {f"diversity_pc{k}": float("nan") for k in components}
    s = np.linalg.svd(q - q.mean(axis=0), compute_uv=False)
    var = s**2
    total = var.sum()
    for k in components:
        out[f"diversity_pc{k}"] = float(var[:k].sum() / total) if total > 0 else float("nan")
    return out


class _TaskGeometry:
    """Per-area unsigned distance fields of one (object, task), built once per evaluation."""

    def __init__(self, ann, task_name, device):
        task = ann.task(task_name)
        self.task = task
        masks = touch_bits_matrix(task.codes).astype(bool)  # [A,16]
        self.masks = masks
        self.functional = masks.any(axis=1)
        from touchgrasp.kernels import MeshSDF

        self.fields = {}
        for a, area in enumerate(task.areas):
            if self.functional[a]:
                self.fields[a] = MeshSDF(ann.vertices, ann.faces[area.faces], device=device, sign="none")

    def part_distances(self, keypoints: torch.Tensor, candidates: torch.Tensor, cand_part: np.ndarray):
        """(keypoint distance [B,A,16], part distance [B,A,16]) to each functional area (inf
        for non-functional areas)."""
        b = keypoints.shape[0]
        a_count = len(self.task.areas)
        kp = np.full((b, a_count, NUM_TOUCH_BITS), np.inf)
        part = np.full((b, a_count, NUM_TOUCH_BITS), np.inf)
        for a, field in self.fields.items():
            dk = field.query(keypoints.reshape(-1, 3).float(), signed=False).distance
            kp[:, a] = dk.detach().cpu().numpy().reshape(b, -1)
            dc = field.query(candidates.reshape(-1, 3).float(), signed=False).distance
            dc = dc.detach().cpu().numpy().reshape(b, -1)
            best = kp[:, a].copy()
            for j in range(NUM_TOUCH_BITS):
                cols = cand_part == j
                if cols.any():
                    best[:, j] = np.minimum(best[:, j], dc[:, cols].min(axis=1))
            part[:, a] = best
        return kp, part


def grasp_metrics(
    q,
    R,
    T,
    annotation,
    task: str | None = None,
    model=None,
    mu: float = DEFAULT_MU,
    num_edges: int = DEFAULT_EDGES,
    threshold: float = CONTACT_THRESHOLD,
    device="cpu",
    chunk: int = 1024,
    sdf=None,
    contacts_per_part: int = 1,
    qm_for=None,
) -> dict[str, np.ndarray]:
    """Per-grasp metrics (``METRICS``) of B grasps on an ``ObjectAnnotation``'s task.

    ``task=None`` (or an object without tasks) evaluates only the code-free metrics; code
    metrics are then NaN. The hand model defaults to ``HandModel.shadow`` with as many joints
    as ``q`` has columns. ``contacts_per_part``: contacts kept per part for ``qm`` (the nearest;
    the protocol's default 1 keeps the 6-D hull small: ~0.1 s per grasp). ``qm_for``: optional
    [N] bool, the grasps whose ``qm`` to compute (the others get NaN), e.g. only those that
    pass the cheaper checks.
    """
    from touchgrasp.hand import HandModel
    from touchgrasp.hand.solid import HandSolid

    q = torch.as_tensor(np.asarray(q, np.float32))
    R = torch.as_tensor(np.asarray(R, np.float32))
    T = torch.as_tensor(np.asarray(T, np.float32))
    n = q.shape[0]
    if model is None:
        model = HandModel.shadow(device=device, wrist=q.shape[1] == 24)
    sdf = sdf or object_sdf(annotation.vertices, annotation.faces, device=model.device)
    geom = _TaskGeometry(annotation, task, model.device) if annotation.tasks else None
    center, radius = object_center_and_radius(annotation.vertices, annotation.faces)
    obj_pts = object_surface_samples(annotation.vertices, annotation.faces).to(model.device, model.dtype)
    solid = HandSolid(model)
    out = {k: np.full(n, np.nan) for k in METRICS}
    lo, hi = (x.cpu().numpy() for x in model.limits(q.shape[1]))
    for s in range(0, n, chunk):
        sl = slice(s, min(n, s + chunk))
        with torch.no_grad():
            st = model.forward(q[sl].to(model.device), R[sl].to(model.device), T[sl].to(model.device))
            depth = sdf.penetration_depth(st.surface_points.float())
            out["penetration_mm"][sl] = depth.max(dim=1).values.cpu().numpy() * 1000.0
            inside = solid.depth(st, obj_pts).max(dim=1).values
            out["object_penetration_mm"][sl] = inside.cpu().numpy() * 1000.0
            c = st.sphere_centers
            pairs = model.self_collision_pairs
            i, j = pairs[:, 0], pairs[:, 1]
            overlap = torch.relu(model.sphere_radii[i] + model.sphere_radii[j] - (c[:, i] - c[:, j]).norm(dim=-1))
            out["self_penetration_mm"][sl] = overlap.max(dim=1).values.cpu().numpy() * 1000.0 if len(pairs) else 0.0
            qs = q[sl].numpy()
            out["joint_violation_rad"][sl] = (np.maximum(lo - qs, 0) + np.maximum(qs - hi, 0)).sum(axis=1)
            contacts = hand_contacts(model, None, None, None, sdf, threshold=threshold, state=st,
                                     max_per_part=contacts_per_part)  # fmt: skip
            for k, ct in enumerate(contacts):
                out["num_contacts"][s + k] = len(ct)
                if qm_for is not None and not qm_for[s + k]:
                    continue
                out["qm"][s + k] = epsilon(ct.points, ct.normals, mu=mu, num_edges=num_edges,
                                           torque_scale=radius, center=center)  # fmt: skip
            if geom is not None:
                cand = st.contact_points
                cand_part = model.contact_part.cpu().numpy().astype(np.int64)
                kp_d, part_d = geom.part_distances(st.keypoints, cand, cand_part)
                masks = geom.masks  # [A,16]
                assigned = masks.any(axis=0)  # parts some area asks for
                if assigned.any():
                    kp_union = np.where(masks[None], kp_d, np.inf).min(axis=1)  # [b,16]
                    out["doc_cm"][sl] = kp_union[:, assigned].mean(axis=1) * 100.0
                    hit = (part_d <= threshold) & masks[None]
                    out["code_satisfaction"][sl] = hit.sum(axis=(1, 2)) / masks.sum()
                forbidden = geom.functional[:, None] & ~masks  # [A,16]
                wrong = ((part_d <= threshold) & forbidden[None]).any(axis=1)  # [b,16]
                out["wrong_contact"][sl] = wrong.sum(axis=1)
    return out


def object_surface_samples(vertices, faces, n: int = OBJECT_SAMPLES, seed: int = 0) -> torch.Tensor:
    """[n,3] area-uniform samples of the mesh surface, the same for the same mesh and seed (the
    metrics' are seed 0)."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    pts, _ = trimesh.sample.sample_surface(mesh, int(n), seed=int(seed))
    return torch.as_tensor(np.asarray(pts), dtype=torch.float32)


def summarize(per_grasp: dict[str, np.ndarray], q=None) -> dict[str, float]:
    """Aggregates of per-grasp metrics: means, QM>0 rate, wrong-contact rate, diversity.

    Means leave NaN out; so does the QM>0 rate, whose ``num_qm`` counts the grasps with an ε (the
    simulation report's convention, ``touchgrasp.sim.batch``)."""
    out: dict[str, float] = {"num_grasps": float(len(next(iter(per_grasp.values()), [])))}
    for k, v in per_grasp.items():
        v = np.asarray(v, dtype=np.float64)
        out[f"mean_{k}"] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
    if "qm" in per_grasp:
        qm = np.asarray(per_grasp["qm"], dtype=np.float64)
        # NaN is "no ε" (a combined set's part that lacks it, or a grasp qm_for skipped), not "no
        # force closure" (that is -1): left out of the rate as mean_qm leaves it out, and counted
        known = ~np.isnan(qm)
        out["qm_positive_rate"] = float(np.mean(qm[known] > 0)) if known.any() else float("nan")
        out["num_qm"] = float(known.sum())
    if "wrong_contact" in per_grasp:
        w = np.asarray(per_grasp["wrong_contact"], dtype=np.float64)
        out["wrong_contact_rate"] = float(np.mean(w > 0)) if np.isfinite(w).any() else float("nan")
    if "penetration_mm" in per_grasp:
        out["penetration_le_1mm_rate"] = float(np.mean(np.asarray(per_grasp["penetration_mm"]) <= 1.0))
    if q is not None:
        out.update(diversity(q))
    return out


def valid_mask(per_grasp: dict[str, np.ndarray], max_penetration_mm: float = 1.0,
               min_code_satisfaction: float = 1.0, require_force_closure: bool = True) -> np.ndarray:
    """[N] bool: the benchmark's valid grasps (penetration ≤ 1 mm, every code bit satisfied,
    QM > 0). Code satisfaction NaN (no code) counts as satisfied."""
    pen = np.asarray(per_grasp["penetration_mm"])
    sat = np.asarray(per_grasp["code_satisfaction"])
    ok = (pen <= max_penetration_mm) & (np.isnan(sat) | (sat >= min_code_satisfaction - 1e-9))
    if require_force_closure:
        ok &= np.asarray(per_grasp["qm"]) > 0
    return ok
