"""Batched optimisation-based grasp synthesis: N grasps {q, R, T} at once, on CPU or CUDA.

Functional mode minimises the semantic losses of ``touchgrasp.kernels`` (attraction of each
part's keypoint to the areas its code bit asks for, repulsion from functional areas that
exclude it, joint limits, self-collision) plus the penetration of the hand's surface samples.
Stable mode keeps penetration, limits and self-collision but replaces the code by a
force-closure energy (DexGraspNet) over a few chosen contact candidates per grasp plus their
distance to the surface: force-closure grasps for pre-training.

Parametrisation: the coupled joint vector (J1 = J2 for the four fingers, as on the real hand),
the 6D rotation and the palm position. Initialisation (``init_poses``): a point of the anchor
area (the one holding the palm bit, else the one with the most bits), the hand's anchor part
(palm, else the code's first part) placed a few cm off it along the outward normal, facing it,
fingers across the area's long axis, in a canonical shape for the code, with seeded jitter;
when the task touches further areas (a trigger), the wrap that starts their parts nearest them.
Schedule: Adam with Langevin noise that anneals to zero, a penetration weight that ramps up,
and restarts of the worst grasps at fixed fractions of the run (first from fresh starts, then
from jittered copies of the best), and a final contact-settling phase that pulls each missed part's
nearest contact candidate onto its area with penetration at full weight. docs/synthesis.md describes the choices and their rates.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from touchgrasp.codes import PARTS, SemanticCode, touch_bits_matrix
from touchgrasp.errors import TouchgraspError
from touchgrasp.shapes import PROVENANCE_KEY, shape_signature
from touchgrasp.sim.closing import PLANNER_SQUEEZE, check_squeeze, squeeze_targets

MODES = ("functional", "stable")
TARGETS = ("closing", "contact")  # SynthesisConfig.targets: how the set's pre-grasp and squeeze are made
PALM = PARTS.index("palm")


class SynthesisError(TouchgraspError, ValueError):
    """A synthesis request that cannot run (unknown mode, task without touch bits, ...)."""


@dataclass
class SynthesisConfig:
    """Knobs of the optimiser (defaults tuned on the procedural bottle, drill and stapler)."""

    steps: int = 200
    lr_q: float = 0.05  # radians per step (Adam)
    lr_rot: float = 0.02
    lr_T: float = 0.002  # metres per step
    init_distance: float = 0.015  # anchor keypoint this far off the surface at the start
    jitter_q: float = 0.1
    jitter_roll: float = math.radians(35)
    jitter_tilt: float = math.radians(12)
    noise_q: float = 0.01  # Langevin noise at step 0, annealed to 0 at ``anneal_end``
    noise_T: float = 0.0005
    anneal_end: float = 0.6
    # Restarts of the worst ``restart_fraction`` at these fractions of the run: the first from
    # fresh starts (exploration), the later ones from jittered copies of the best (exploitation).
    restarts: tuple[float, ...] = (0.2, 0.4, 0.6)
    restart_fraction: float = 0.5
    clone_jitter_q: float = 0.05
    clone_jitter_T: float = 0.003
    # Starts are drawn this many times over and the lowest-loss ones kept: one forward pass
    # each, far cheaper than optimising a start that began inside the object or facing away.
    oversample: int = 1
    # Geometric oversampling for tasks with secondary areas (see ``init_poses``): no forward
    # pass of the loss, only the start's keypoints against the areas' centroids.
    secondary_oversample: int = 2
    num_surface_points: int = 512
    # The hand is inflated by this much for the penetration term: sparse samples otherwise let
    # the object poke through between them (the evaluation samples the hand more densely).
    # 2 mm with the contact settling below (1 mm before it): the settling pulls pads towards
    # the surface, and the wider margin keeps the evaluated penetration under 2 mm (drill seed 0:
    # 41% -> 58% of grasps on target).
    penetration_margin: float = 0.002
    # Bound of the penetration query while optimising: deeper samples are ignored, which starts
    # at 2 cm off the surface never produce, and the query gets ~5x cheaper than unbounded.
    penetration_max_dist: float = 0.04
    # 14 rather than 10: more grasps hold their code on all three objects, at a small cost in
    # penetration (drill 30% -> 38%, stapler 79% -> 86% over seeds 0-2; docs/synthesis.md)
    w_attraction: float = 14.0
    # Per-part attraction multipliers (PARTS order). Raising the palm's and the thumb's (which
    # lose to penetration first on the drill) trades them against the other fingers: uniform
    # gave the best overall rates on the bottle, drill and stapler.
    part_weights: tuple[float, ...] = (1.0,) * 16
    w_repulsion: float = 0.02
    # Repulsion acts below this distance (the kernels' β): the metric's 5 mm, so neighbouring
    # phalanges of a part that must touch are not pushed off the area with it.
    repulsion_beta: float = 0.005
    w_penetration: float = 30.0
    # Penetration starts at this fraction of its weight and reaches it at ``ramp_end``: early on
    # the parts must be free to reach their areas through the object, later the hand is pushed
    # out while attraction holds the parts on their areas.
    penetration_start: float = 0.01
    ramp_end: float = 0.6
    # Optionally the penetration weight grows further in the last steps, to ``polish_factor``
    # times its weight; off by default: it pushed parts off their areas more than it removed
    # penetration (bottle: 97% -> 47% of grasps satisfying 90% of the code).
    polish_start: float = 0.85
    polish_factor: float = 1.0
    # Contact settling: from ``settle_start`` of the run on, each asked part's nearest contact
    # candidate (or its keypoint, whichever is nearer: what code satisfaction measures) is pulled
    # onto its area while it is more than ``settle_slack`` off, with penetration at full weight.
    # The keypoint attraction alone leaves a part whose pad already nearly touches hovering
    # just past 5 mm. ``w_settle = 0`` turns the phase off.
    w_settle: float = 30.0
    settle_start: float = 0.6
    settle_slack: float = 0.004
    # Repair phase after the main loop (``_repair``): ``repair_steps`` Adam steps on
    # ``repair_surface_points`` surface samples of its own seed (not the metrics' points),
    # pushing depth beyond ``repair_target`` out while each asked part stays within
    # max(its distance, ``repair_keep``) of its area. 0 turns it off.
    repair_steps: int = 40
    repair_surface_points: int = 4096
    repair_target: float = 0.001
    repair_keep: float = 0.004
    repair_w_keep: float = 10.0
    repair_lr_q: float = 0.005
    repair_lr_rot: float = 0.002
    repair_lr_T: float = 0.0002
    # Object surface samples inside the hand's collision primitives (touchgrasp.hand.solid), on
    # the penetration's schedule and in the repair phase: the hand's samples miss a part thinner
    # than a finger that lies inside it (scissors, staplers). 0 = off. Depth up to
    # ``object_penetration_margin`` is free: the simulator's squeeze holds through such contact.
    w_object_penetration: float = 0.0
    object_penetration_samples: int = 1024
    object_penetration_margin: float = 0.0
    w_self: float = 10.0
    w_limits: float = 10.0
    w_fc: float = 1.0  # stable mode
    w_contact: float = 1.0  # stable mode: distance of the chosen contacts to the surface
    stable_contacts: int = 4
    # the set's q_pregrasp / q_squeeze: "closing", the planners' targets along the simulation
    # protocol's closing direction (touchgrasp.sim.closing.closing_targets, closed on by
    # ``closing_squeeze`` rad); or "contact", the contacts moved ``squeeze_depth`` inward and the
    # fingers ``pregrasp_open`` of the way to the open hand (squeeze_and_pregrasp), which held
    # worse in SAPIEN than even the protocol's defaults (docs/benchmarks.md, "The planner's squeeze")
    targets: str = "closing"
    closing_squeeze: float = PLANNER_SQUEEZE
    squeeze_depth: float = 0.004
    pregrasp_open: float = 0.5


@dataclass
class SynthesisResult:
    q: torch.Tensor  # [N,22]
    R: torch.Tensor  # [N,3,3]
    T: torch.Tensor  # [N,3]
    energy: torch.Tensor  # [N]
    terms: dict[str, torch.Tensor] = field(default_factory=dict)


# seed of the repair phase's surface samples: not the metrics' (HandModel's default seed 0)
REPAIR_SAMPLE_SEED = 7
# Repulsion bound of area queries that read the attraction only: skips that search.
_ATTRACTION_ONLY = 1e-9
# Where on the schedule a run from given grasps (``synthesize(init=...)``) begins: the end of
# the noise and the restarts, full penetration weight, the settling on.
INIT_START = 0.6


class _Problem:
    """Everything about one object/task the loss needs, on one device."""

    def __init__(self, ann, task_name, mode, model, config):
        from touchgrasp.kernels import AreaSet, MeshSDF
        from touchgrasp.quality.epsilon import object_center_and_radius

        self.ann, self.mode, self.model, self.cfg = ann, mode, model, config
        dev = model.device
        self.sdf = MeshSDF(ann.vertices, ann.faces, device=dev, max_dist=1.0, sign="normal")
        c, r = object_center_and_radius(ann.vertices, ann.faces)
        self.center = torch.tensor(c, dtype=model.dtype, device=dev)
        self.radius = float(r)
        v, f = ann.vertices, ann.faces
        a, b, d = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        cross = np.cross(b - a, d - a)
        self.face_area = 0.5 * np.linalg.norm(cross, axis=1)
        self.face_normal = cross / np.maximum(2 * self.face_area[:, None], 1e-15)
        self.face_tri = (a, b, d)
        self.task = None
        self.areas = None
        if mode == "functional":
            self.task = ann.task(task_name)
            masks = touch_bits_matrix(self.task.codes)
            if not masks.any():
                raise SynthesisError(
                    f"object {ann.name!r} task {self.task.name!r}: no area has touch bits; "
                    "use --mode stable for code-free grasps"
                )
            self.masks = masks.astype(bool)
            self.areas = AreaSet(v, f, [ar.faces for ar in self.task.areas], masks, device=dev)
            counts = self.masks.sum(axis=1)
            palm_areas = np.flatnonzero(self.masks[:, PALM])
            self.anchor_area = int(palm_areas[0]) if palm_areas.size else int(np.argmax(counts))
            bits = self.masks[self.anchor_area]
            self.anchor_part = PALM if bits[PALM] else int(np.flatnonzero(bits)[0])
            self.anchor_faces = self.task.areas[self.anchor_area].faces
            self.shape = _shape_for(self.masks.any(axis=0))
            # the other touched areas (a drill's trigger) and the parts they ask for: the start's
            # roll is chosen so those parts begin next to them
            self.secondary = []
            for i, ar in enumerate(self.task.areas):
                if i != self.anchor_area and self.masks[i].any():
                    fa = self.face_area[ar.faces]
                    cen = (sum(t[ar.faces] for t in self.face_tri) / 3 * fa[:, None]).sum(0) / max(fa.sum(), 1e-15)
                    self.secondary.append((np.flatnonzero(self.masks[i]), cen))
        else:
            self.anchor_part = PALM
            self.anchor_faces = np.arange(len(f))
            self.shape = "power"
            self.secondary = []
        self.axis = _long_axis(v[f[self.anchor_faces].reshape(-1)])
        lo, hi = model.limits(22)
        self.lo, self.hi = lo, hi
        # [16, M] contact-candidate indices per part; parts without candidates are left out of
        # the settling
        self.part_candidates, self.part_has_candidates = model.part_candidate_table()
        self._dense = None
        self.solid = self.object_points = None
        if config.w_object_penetration > 0:
            from touchgrasp.hand.solid import HandSolid
            from touchgrasp.quality.metrics import LOSS_SAMPLE_SEED, object_surface_samples

            self.solid = HandSolid(model)
            self.object_points = object_surface_samples(v, f, config.object_penetration_samples,
                                                        seed=LOSS_SAMPLE_SEED).to(dev, model.dtype)

    def dense_model(self):
        """The hand sampled densely for the repair phase: same kinematics and contact
        candidates as the optimised one, ``repair_surface_points`` surface samples."""
        from touchgrasp.hand.description import SHADOW_HAND

        if self._dense is None:
            m = self.model
            # its own sample positions (another seed, 4x the metrics' count): repairing the very
            # points the metrics measure would hide depth between them instead of removing it
            self._dense = type(m)(m.description, device=m.device, dtype=m.dtype, wrist=m.wrist,
                                  geometry=SHADOW_HAND, source=m.source, fk=m.fk,
                                  num_surface_points=self.cfg.repair_surface_points, seed=REPAIR_SAMPLE_SEED)  # fmt: skip
        return self._dense


def _shape_for(parts_asked: np.ndarray) -> str:
    """A canonical hand shape for the parts a task asks for."""
    names = {PARTS[j] for j in np.flatnonzero(parts_asked)}
    if "palm" in names or len(names) > 6:
        return "power"
    fingers = {n.split("_")[0] for n in names}
    if fingers <= {"thumb", "index"}:
        return "pinch"
    if fingers <= {"thumb", "index", "middle"}:
        return "tripod"
    return "pregrasp"


def _long_axis(points: np.ndarray) -> np.ndarray:
    p = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(p, full_matrices=False)
    return vt[0]


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    """[B,3,3] rotations whose third column is the unit vector z [B,3]."""
    a = np.where(np.abs(z[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    x = np.cross(a, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """[B,3,3] rotations about unit axes [B,3] by angles [B] (Rodrigues)."""
    k = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    kx = np.zeros((len(k), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx = kx - kx.transpose(0, 2, 1)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3)[None] + s * kx + (1 - c) * kx @ kx


def init_poses(problem: _Problem, n: int, rng: np.random.Generator):
    """n starting grasps (q_reduced [n,18], R [n,3,3], T [n,3]) as numpy float64.

    With secondary areas (a trigger) ``secondary_oversample`` times n starts are drawn and the n
    whose secondary parts start nearest their areas kept: a palm point on the trigger's side of
    a handle leaves the index finger no way to reach it."""
    k = max(1, int(problem.cfg.secondary_oversample)) if problem.secondary else 1
    q_red, R, T, miss = _init_poses(problem, n * k, rng)
    if k == 1:
        return q_red, R, T
    best = np.argsort(miss, kind="stable")[:n]
    return q_red[best], R[best], T[best]


def _init_poses(problem: _Problem, n: int, rng: np.random.Generator):
    model, cfg = problem.model, problem.cfg
    # start half way between the open hand and the canonical shape: fingers clear the object
    base = model.named_pose(problem.shape).double().cpu()
    openq = model.named_pose("pregrasp").double().cpu()
    q0 = (0.5 * base + 0.5 * openq).numpy()
    q = np.tile(q0, (n, 1)) + rng.normal(scale=cfg.jitter_q, size=(n, q0.size))
    lo, hi = (x.double().cpu().numpy() for x in (problem.lo, problem.hi))
    q = np.clip(q, lo, hi)
    q_red = model.reduce_coupled(torch.as_tensor(q)).cpu().numpy()
    q_full = model.expand_coupled(torch.as_tensor(q_red)).to(model.dtype).to(model.device)
    with torch.no_grad():
        st = model.forward(q_full)  # palm frame
        kp = st.keypoints[:, problem.anchor_part].double().cpu().numpy()
        kn = st.keypoint_normals[:, problem.anchor_part].double().cpu().numpy()
        fingers = (st.keypoints[:, 4] - st.keypoints[:, PALM]).double().cpu().numpy()  # towards index middle
    # surface point and outward normal of the anchor area
    faces = problem.anchor_faces
    w = problem.face_area[faces]
    fi = faces[rng.choice(len(faces), size=n, p=w / w.sum())]
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    a, b, d = (t[fi] for t in problem.face_tri)
    p = a + u[:, None] * (b - a) + v[:, None] * (d - a)
    nrm = problem.face_normal[fi]
    # tilt the approach a little for diversity
    tilt_axis = np.cross(nrm, rng.normal(size=(n, 3)))
    nrm_t = np.einsum("bij,bj->bi", _axis_angle(tilt_axis, rng.normal(scale=cfg.jitter_tilt, size=n)), nrm)
    # R maps the anchor part's outward normal kn to -n: first kn -> z, then z -> -n
    to_z = np.transpose(_frame_with_z(kn), (0, 2, 1))  # palm frame -> frame with kn as z
    from_z = _frame_with_z(-nrm_t)
    R = from_z @ to_z
    # roll about n so the fingers run across the area's long axis (wrap), random sign + jitter
    f_world = np.einsum("bij,bj->bi", R, fingers)
    axis = problem.axis[None]
    target = np.cross(nrm_t, axis)
    target /= np.maximum(np.linalg.norm(target, axis=1, keepdims=True), 1e-9)
    sign = rng.choice([-1.0, 1.0], size=(n, 1))
    f_proj = f_world - np.einsum("bi,bi->b", f_world, nrm_t)[:, None] * nrm_t
    jitter = rng.normal(scale=cfg.jitter_roll, size=n)

    def place(sgn):
        tg = target * sgn
        cosang = np.einsum("bi,bi->b", f_proj, tg)
        sinang = np.einsum("bi,bi->b", np.cross(f_proj, tg), nrm_t)
        Rs = _axis_angle(nrm_t, np.arctan2(sinang, cosang) + jitter) @ R
        return Rs, p + cfg.init_distance * nrm_t - np.einsum("bij,bj->bi", Rs, kp)

    R_out, T_out = place(sign)
    if problem.secondary:
        # of the two wraps, the one that starts the secondary areas' parts nearer their areas
        # (the index finger towards the trigger); a random sign puts it at the wrong end half the time
        kps = st.keypoints.double().cpu().numpy()

        def miss(Rs, Ts):
            world = np.einsum("bij,bkj->bki", Rs, kps) + Ts[:, None]
            return sum(np.linalg.norm(world[:, parts] - cen, axis=-1).sum(-1) for parts, cen in problem.secondary)

        R_alt, T_alt = place(-sign)
        use_alt = miss(R_alt, T_alt) < miss(R_out, T_out)
        R_out = np.where(use_alt[:, None, None], R_alt, R_out)
        T_out = np.where(use_alt[:, None], T_alt, T_out)
        return q_red, R_out, T_out, miss(R_out, T_out)
    return q_red, R_out, T_out, None


def _ramp(cfg: SynthesisConfig, progress: float) -> float:
    t = min(1.0, progress / cfg.ramp_end) if cfg.ramp_end > 0 else 1.0
    w = cfg.penetration_start + (1.0 - cfg.penetration_start) * t
    if progress > cfg.polish_start < 1.0:
        w *= 1.0 + (cfg.polish_factor - 1.0) * (progress - cfg.polish_start) / (1.0 - cfg.polish_start)
    return w


def sample_starts(problem: _Problem, n: int, rng: np.random.Generator, contact_choice=None):
    """The ``n`` lowest-loss of ``oversample * n`` starts from :func:`init_poses`."""
    model, cfg = problem.model, problem.cfg
    k = max(1, int(cfg.oversample))
    q_red, R, T = init_poses(problem, n * k, rng)
    if k == 1:
        return q_red, R, T, contact_choice(n) if contact_choice else None
    cidx = contact_choice(n * k) if contact_choice else None
    losses = []
    chunk = 4096
    with torch.no_grad():
        for s in range(0, n * k, chunk):
            sl = slice(s, s + chunk)
            r6 = np.concatenate([R[sl, :, 0], R[sl, :, 1]], axis=1)
            args = (torch.as_tensor(x, dtype=model.dtype, device=model.device) for x in (q_red[sl], r6, T[sl]))
            ci = None if cidx is None else torch.as_tensor(cidx[sl], device=model.device)
            total, _ = _losses(problem, *args, ci, progress=0.0)
            losses.append(total.double().cpu().numpy())
    best = np.argsort(np.concatenate(losses), kind="stable")[:n]
    return q_red[best], R[best], T[best], (None if cidx is None else cidx[best])


def _losses(problem: _Problem, q_red, r6, T, contact_idx=None, progress: float = 1.0):
    """Per-grasp loss terms [B] (dict) and the total at ``progress`` (0..1) of the run."""
    from touchgrasp.kernels import LossConfig, semantic_losses
    from touchgrasp.quality.epsilon import force_closure_energy

    model, cfg = problem.model, problem.cfg
    q = model.expand_coupled(q_red)
    st = model.forward(q, r6, T)
    lc = LossConfig(alpha=list(cfg.part_weights), lambda_attraction=cfg.w_attraction, lambda_repulsion=cfg.w_repulsion,
                    lambda_angle=cfg.w_limits, lambda_self=cfg.w_self,
                    lambda_penetration=cfg.w_penetration * _ramp(cfg, progress), lambda_contact=0.0,
                    penetration_max_dist=cfg.penetration_max_dist, beta=cfg.repulsion_beta)  # fmt: skip
    terms = semantic_losses(
        keypoints=st.keypoints, areas=problem.areas, sdf=problem.sdf,
        surface_points=st.surface_points + cfg.penetration_margin * st.surface_normals, q=q, q_lower=problem.lo, q_upper=problem.hi,
        sphere_centers=st.sphere_centers, sphere_radii=model.sphere_radii,
        sphere_pairs=model.self_collision_pairs, config=lc,
    )  # fmt: skip
    total = terms["total"]
    if problem.solid is not None:
        depth = problem.solid.depth(st, problem.object_points)
        terms["object_penetration"] = torch.relu(depth - cfg.object_penetration_margin).sum(-1)
        total = total + cfg.w_object_penetration * _ramp(cfg, progress) * terms["object_penetration"]
    if problem.areas is not None and cfg.w_settle > 0 and progress >= cfg.settle_start:
        terms["settle"] = _settle_term(problem, st)
        total = total + cfg.w_settle * terms["settle"]
    if problem.mode == "stable":
        b = q.shape[0]
        pts = torch.gather(st.contact_points, 1, contact_idx[..., None].expand(-1, -1, 3))
        r = problem.sdf.query(pts.reshape(-1, 3), signed=True)
        dist = r.distance.reshape(b, -1)
        nrm = -r.normal.reshape(b, -1, 3).detach()
        fc = force_closure_energy(pts, nrm, center=problem.center, torque_scale=problem.radius)
        terms["force_closure"] = fc
        terms["contact"] = dist.abs().sum(-1)
        total = total + cfg.w_fc * fc + cfg.w_contact * 10.0 * terms["contact"]
    terms["total"] = total
    return total, terms


def _settle_term(problem: _Problem, st) -> torch.Tensor:
    """[B] sum over asked parts of how far the part (the nearer of its keypoint and its contact
    candidates) is beyond ``settle_slack`` of its area."""
    part, valid = _part_distances(problem, st)
    excess = torch.relu(part - problem.cfg.settle_slack)
    return torch.where(valid, excess, torch.zeros_like(excess)).sum(-1)


def _part_distances(problem: _Problem, st) -> tuple[torch.Tensor, torch.Tensor]:
    """([B,16] distance of each part (the nearer of its keypoint and its contact candidates: what
    code satisfaction measures) to its area, [B,16] whether the code asks for the part)."""
    b = st.keypoints.shape[0]
    table = problem.part_candidates  # [16, M]
    m = table.shape[1]
    pts = st.contact_points[:, table.reshape(-1)].reshape(b, table.shape[0], m, 3)
    d = problem.areas.query(pts.permute(0, 2, 1, 3).reshape(b * m, table.shape[0], 3),
                            repulsion_max_dist=_ATTRACTION_ONLY)  # fmt: skip
    dc = d.attraction.reshape(b, m, -1).min(dim=1).values
    dc = torch.where(problem.part_has_candidates, dc, torch.full_like(dc, float("inf")))
    dk = problem.areas.query(st.keypoints, repulsion_max_dist=_ATTRACTION_ONLY)
    return torch.minimum(dk.attraction, dc), dk.attraction_valid


def _repair(problem: _Problem, q_red, r6, T, lo_red, hi_red) -> None:
    """Last steps, in place: push out what still penetrates, measured on dense surface samples
    of their own (not the metrics' points; grasps already within ``repair_target`` on them are
    left as they are), while no asked part may move farther from its area than it is
    (or ``repair_keep``). The main loop's sparse, inflated samples leave grasps a fraction of
    a millimetre past the 2 mm mark (drill: most failures lie at 2.0-2.3 mm); a heavier
    penetration weight there instead drags parts off their areas."""
    from touchgrasp.hand.model import HandState
    from touchgrasp.kernels import self_collision_loss

    cfg, model = problem.cfg, problem.model
    if cfg.repair_steps <= 0 or problem.areas is None:
        return
    dense = problem.dense_model()
    with torch.no_grad():
        # only grasps that still penetrate take part: the terms are per grasp (and so is Adam),
        # so the others would only be nudged by self-collision; skipping them is most of the
        # phase's cost on objects that are already clear
        st = dense.forward(model.expand_coupled(q_red), r6, T)
        depth = _repair_depth(problem, st)
        todo = torch.nonzero((depth > cfg.repair_target).any(-1)).flatten()
        if todo.numel() == 0:
            return
        qs, rs, ts = (x[todo].detach().clone().requires_grad_(True) for x in (q_red, r6, T))
        part0, valid = _part_distances(problem, model.forward(model.expand_coupled(qs), rs, ts))
        keep = torch.clamp(part0, min=cfg.repair_keep)
    opt = torch.optim.Adam([
        {"params": [qs], "lr": cfg.repair_lr_q},
        {"params": [rs], "lr": cfg.repair_lr_rot},
        {"params": [ts], "lr": cfg.repair_lr_T},
    ])  # fmt: skip
    for _ in range(cfg.repair_steps):
        opt.zero_grad(set_to_none=True)
        st = dense.forward(model.expand_coupled(qs), rs, ts)
        depth = _repair_depth(problem, st)
        pen = torch.relu(depth - cfg.repair_target).square().sum(-1)
        # the same link poses carry the optimised model's contact candidates (the ones settled
        # on; the dense model's seed placed its own): one FK serves both
        part, _ = _part_distances(problem, HandState(model, st.q, st.link_rot, st.link_pos))
        off = torch.where(valid, torch.relu(part - keep), torch.zeros_like(part)).square().sum(-1)
        self_pen = self_collision_loss(st.sphere_centers, dense.sphere_radii, dense.self_collision_pairs)
        # squared metres are tiny: 1e6 puts the terms in mm^2
        loss = 1e6 * (pen + cfg.repair_w_keep * off) + cfg.w_self * self_pen
        loss.sum().backward()
        opt.step()
        with torch.no_grad():
            qs.copy_(torch.maximum(torch.minimum(qs, hi_red), lo_red))
    with torch.no_grad():
        q_red[todo], r6[todo], T[todo] = qs, rs, ts


def _repair_depth(problem: _Problem, st) -> torch.Tensor:
    """[B,S(+M)] what the repair phase pushes below ``repair_target``: the depth of the dense
    hand's samples inside the object, then (with the object-in-hand term) the object samples'
    depth inside the hand, less what their margin allows beyond that target."""
    cfg = problem.cfg
    depth = problem.sdf.penetration_depth(st.surface_points, max_dist=cfg.penetration_max_dist)
    if problem.solid is None:
        return depth
    inside = problem.solid.depth(st, problem.object_points)
    return torch.cat((depth, inside - max(0.0, cfg.object_penetration_margin - cfg.repair_target)), dim=1)


def _restart_score(problem: _Problem, q_red, r6, T, total) -> torch.Tensor:
    """Badness for choosing restarts: parts off their areas (> 5 mm) first, then the loss.

    The loss alone would rank a grasp that holds its code but still penetrates a little below one
    that floats away from the object (the penetration weight is full by then)."""
    if problem.areas is None:
        return total
    st = problem.model.forward(problem.model.expand_coupled(q_red), r6, T)
    d = problem.areas.query(st.keypoints, repulsion_max_dist=_ATTRACTION_ONLY)
    missed = (d.attraction_valid & (d.attraction > 0.005)).sum(-1).to(total.dtype)
    return missed * 1e3 + total


def _stable_contact_choice(model, n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """[n,k] contact-candidate indices: the thumb's distal pad plus k-1 other parts' candidates."""
    part = model.contact_part.cpu().numpy()
    by_part = {j: np.flatnonzero(part == j) for j in range(len(PARTS))}
    others = [PARTS.index(p) for p in ("index_distal", "middle_distal", "ring_distal", "little_distal",
                                       "index_middle", "middle_middle", "palm")]  # fmt: skip
    out = np.zeros((n, k), dtype=np.int64)
    thumb = by_part[PARTS.index("thumb_distal")]
    for i in range(n):
        chosen = rng.choice(others, size=k - 1, replace=False)
        out[i, 0] = rng.choice(thumb)
        out[i, 1:] = [rng.choice(by_part[j]) for j in chosen]
    return out


def optimise(problem: _Problem, n: int, seed: int, progress: bool = False, init=None,
             start: float = 0.0) -> SynthesisResult:
    """``n`` grasps from sampled starts, or from ``init`` = (q [n,22], R [n,3,3], T [n,3]) in
    the object frame. ``start`` (0..1): the point of the schedule the run begins at (ramps,
    noise, restarts and the settling read the schedule's progress), so a refinement of given
    grasps can run only its late part: full penetration weight, settling, no noise."""
    model, cfg = problem.model, problem.cfg
    dev, dt = model.device, model.dtype
    rng = np.random.default_rng(seed)
    gen = torch.Generator(device="cpu").manual_seed(seed)

    def tensors(qr, R, T):
        r6 = np.concatenate([R[:, :, 0], R[:, :, 1]], axis=1)
        return (torch.as_tensor(qr, dtype=dt, device=dev), torch.as_tensor(r6, dtype=dt, device=dev),
                torch.as_tensor(T, dtype=dt, device=dev))  # fmt: skip

    choice = None
    if problem.mode == "stable":
        def choice(m):
            return _stable_contact_choice(model, m, cfg.stable_contacts, rng)
    if init is None:
        q0, R0, T0, c0 = sample_starts(problem, n, rng, choice)
    else:
        q_in, R0, T0 = (np.asarray(x, dtype=np.float64) for x in init)
        if q_in.shape != (n, 22) or R0.shape != (n, 3, 3) or T0.shape != (n, 3):
            raise SynthesisError(f"init must be q [{n},22], R [{n},3,3], T [{n},3]; got "
                                 f"{q_in.shape}, {R0.shape}, {T0.shape}")  # fmt: skip
        q0 = model.reduce_coupled(torch.as_tensor(q_in, dtype=dt)).cpu().numpy()
        c0 = choice(n) if choice else None
    q_red, r6, T = (x.clone().requires_grad_(True) for x in tensors(q0, R0, T0))
    contact_idx = None if c0 is None else torch.as_tensor(c0, device=dev)
    opt = torch.optim.Adam([
        {"params": [q_red], "lr": cfg.lr_q},
        {"params": [r6], "lr": cfg.lr_rot},
        {"params": [T], "lr": cfg.lr_T},
    ])  # fmt: skip
    if not 0.0 <= start < 1.0:
        raise SynthesisError(f"start must lie in [0, 1), got {start}")
    # the restarts that fall in the part of the schedule this run covers
    restart_steps = {int((f - start) / (1.0 - start) * cfg.steps) for f in cfg.restarts if start < f < 1}
    lo_red, hi_red = (model.reduce_coupled(x[None])[0] for x in (problem.lo, problem.hi))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, desc=f"synthesize {n} ({problem.mode})", unit="step")
    total = None
    for step in range(cfg.steps):
        frac = start + (1.0 - start) * step / max(cfg.steps - 1, 1)
        opt.zero_grad(set_to_none=True)
        total, _ = _losses(problem, q_red, r6, T, contact_idx, progress=frac)
        total.sum().backward()
        opt.step()
        with torch.no_grad():
            scale = max(0.0, 1.0 - frac / cfg.anneal_end) ** 2
            if scale > 0:
                q_red.add_(torch.randn(q_red.shape, generator=gen, dtype=dt).to(dev) * cfg.noise_q * scale)
                T.add_(torch.randn(T.shape, generator=gen, dtype=dt).to(dev) * cfg.noise_T * scale)
            q_red.copy_(torch.maximum(torch.minimum(q_red, hi_red), lo_red))
            if step in restart_steps:
                k = int(cfg.restart_fraction * n)
                order = torch.argsort(_restart_score(problem, q_red, r6, T, total.detach()), descending=True)
                worst = order[:k]
                if k:
                    if step == min(restart_steps):
                        q1, R1, T1, c1 = sample_starts(problem, k, rng, choice)
                        nq, nr, nt = tensors(q1, R1, T1)
                    else:
                        best = order.flip(0)[:k]
                        nq = q_red[best] + torch.as_tensor(
                            rng.normal(scale=cfg.clone_jitter_q, size=(k, q_red.shape[1])), dtype=dt, device=dev)
                        nr = r6[best].clone()
                        nt = T[best] + torch.as_tensor(
                            rng.normal(scale=cfg.clone_jitter_T, size=(k, 3)), dtype=dt, device=dev)
                        c1 = None if contact_idx is None else contact_idx[best].cpu().numpy()
                    q_red[worst], r6[worst], T[worst] = nq, nr, nt
                    for p in (q_red, r6, T):
                        st = opt.state.get(p, {})
                        for key in ("exp_avg", "exp_avg_sq"):
                            if key in st:
                                st[key][worst] = 0
                    if contact_idx is not None:
                        contact_idx[worst] = torch.as_tensor(c1, device=dev)
        if bar is not None:
            bar.update(1)
            if step % 20 == 0:
                bar.set_postfix(loss=f"{float(total.detach().mean()):.4f}")
    if bar is not None:
        bar.close()
    _repair(problem, q_red, r6, T, lo_red, hi_red)
    with torch.no_grad():
        total, terms = _losses(problem, q_red, r6, T, contact_idx)
        q = model.clamp(model.expand_coupled(q_red))
        from touchgrasp.hand.rotations import rotation_6d_to_matrix

        R = rotation_6d_to_matrix(r6)
    return SynthesisResult(q=q.detach(), R=R.detach(), T=T.detach(), energy=total.detach(),
                           terms={k: v.detach() for k, v in terms.items()})  # fmt: skip


def squeeze_and_pregrasp(model, q, R, T, sdf, depth: float = 0.004, open_fraction: float = 0.5,
                         steps: int = 25):
    """(q_pregrasp, q_squeeze) [N,J] for grasps (q, R, T) on the object of ``sdf``.

    Pre-grasp: the fingers moved ``open_fraction`` of the way to the open pre-grasp shape.
    Squeeze: the contact candidates within 5 mm moved ``depth`` further along the inward
    normals, by a few gradient steps on q with the palm fixed, inside the joint limits.
    """
    from touchgrasp.quality.contacts import CONTACT_THRESHOLD

    openq = model.named_pose("open").to(q)
    q_pre = model.clamp(q + open_fraction * (openq - q))
    with torch.no_grad():
        st = model.forward(q, R, T)
        pts = st.contact_points
        b, c = pts.shape[:2]
        r = sdf.query(pts.reshape(-1, 3).float())
        dist = r.distance.reshape(b, c).to(q)
        normal = r.normal.reshape(b, c, 3).to(q)
        close = (dist <= CONTACT_THRESHOLD).to(q)
        target = r.closest.reshape(b, c, 3).to(q) - depth * normal
    qs = q.clone().requires_grad_(True)
    opt = torch.optim.Adam([qs], lr=0.01)
    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        p = model.forward(qs, R, T).contact_points
        loss = (((p - target) ** 2).sum(-1) * close).sum()
        loss.backward()
        opt.step()
        with torch.no_grad():
            qs.copy_(model.clamp(qs))
    # fingers without contact stay where they were
    return q_pre.detach(), qs.detach()


def synthesize(
    annotation,
    task: str | None = None,
    num: int = 64,
    seed: int = 0,
    mode: str = "functional",
    device: str = "cpu",
    steps: int | None = None,
    config: SynthesisConfig | None = None,
    progress: bool = False,
    annotation_path: str = "",
    model=None,
    with_metrics: bool = True,
    init=None,
    method: str | None = None,
):
    """Synthesise ``num`` grasps for an ``ObjectAnnotation`` and return a ``GraspSet``, best first.

    ``mode="functional"`` follows the codes of ``task`` (default: the first task);
    ``mode="stable"`` ignores codes and asks for force closure. The set carries
    ``q_pregrasp``/``q_squeeze`` and the metrics of ``touchgrasp.quality.metrics`` plus
    ``energy`` (the final loss), and is ranked valid first, then by energy.
    ``init`` = (q [N,22], R [N,3,3], T [N,3]) in the object frame (e.g. a network's grasps):
    optimise those instead of sampled starts, running only the late part of the schedule
    (from ``INIT_START``: full penetration weight, contact settling, no noise or restarts)
    and the repair; ``num`` is then N. ``method`` names the result (default: the mode's).
    """
    from touchgrasp.grasps import GraspSet
    from touchgrasp.hand import HandModel
    from touchgrasp.quality.metrics import grasp_metrics, valid_mask

    if mode not in MODES:
        raise SynthesisError(f"unknown mode {mode!r}; modes: {', '.join(MODES)}")
    if num < 1:
        raise SynthesisError(f"num must be at least 1, found {num}")
    cfg = replace(config or SynthesisConfig(), **({"steps": int(steps)} if steps else {}))
    if cfg.targets not in TARGETS:
        raise SynthesisError(f"unknown targets {cfg.targets!r}; choose one of {', '.join(TARGETS)}")
    check_squeeze(cfg.closing_squeeze)
    if model is None:
        model = HandModel.shadow(device=device, num_surface_points=cfg.num_surface_points)
    if model.wrist:
        raise SynthesisError("synthesis optimises the 22 finger joints; pass a model built with wrist=False")
    task_obj = annotation.task(task) if (mode == "functional" or annotation.tasks) else None
    problem = _Problem(annotation, task_obj.name if task_obj else None, mode, model, cfg)
    if init is not None:
        num = int(np.asarray(init[0]).shape[0])
        res = optimise(problem, num, seed, progress=progress, init=init, start=INIT_START)
    else:
        res = optimise(problem, num, seed, progress=progress)
    q, R, T = (x.double().cpu().numpy() for x in (res.q, res.R, res.T))
    if cfg.targets == "closing":
        q_pre, q_sq = squeeze_targets(model.joint_names, q, cfg.closing_squeeze)
    else:
        q_pre, q_sq = (x.double().cpu().numpy() for x in squeeze_and_pregrasp(
            model, res.q, res.R, res.T, problem.sdf, cfg.squeeze_depth, cfg.pregrasp_open))
    metrics = {"energy": res.energy.double().cpu().numpy()}
    order = np.argsort(metrics["energy"], kind="stable")
    if with_metrics:
        # the evaluation uses the full-resolution hand surface, not the optimiser's samples
        eval_model = HandModel.shadow(device=model.device)
        m = grasp_metrics(q, R, T, annotation, task_obj.name if task_obj else None, model=eval_model,
                          sdf=problem.sdf)  # fmt: skip
        if mode == "stable":
            for k in ("doc_cm", "code_satisfaction", "wrong_contact"):
                m[k] = np.full(num, np.nan)
        metrics.update(m)
        ok = valid_mask(metrics, require_force_closure=(mode == "stable"))
        order = np.lexsort((metrics["energy"], ~ok))
    code = SemanticCode(0)
    if mode == "functional":
        # the task's driving code: the functional area with the most touch bits
        codes = task_obj.codes
        code = max(codes, key=lambda c: (bin(c.touch_value).count("1"), int(c)))
    gs = GraspSet(
        object=annotation.name, task=task_obj.name if task_obj else "", code=code,
        joint_names=model.joint_names, q=q, R=R, T=T, annotation=str(annotation_path),
        method=method or f"optimise/{mode}", seed=seed,
        q_pregrasp=q_pre, q_squeeze=q_sq, metrics=metrics,
        # the shape planned on, which the executing stages check (touchgrasp.shapes)
        provenance={PROVENANCE_KEY: shape_signature(annotation.vertices, annotation.faces)},
    )  # fmt: skip
    return gs.subset(order)
