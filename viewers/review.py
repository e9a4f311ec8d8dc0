"""Review of a grasp set in rerun: one recording with the object, the hand and what was measured.

Entity layout of a review recording (``touchgrasp review`` writes it; tests read it back)::

    /object/areas/<area>      Mesh3D, static: the faces of one functional area, in its colour
    /legend                   TextDocument, static: area, colour, code text, the code in words
    /                         AnnotationContext, static: the 16 hand parts (class ids = PARTS order)
    /hand/links/<link>        Mesh3D static in the link frame + Transform3D per grasp
    /hand/keypoints           Points3D per grasp, class id = part index
    /distances                LineStrips3D per grasp: keypoint → nearest point of its area
    /contacts/points          Points3D per grasp (from the simulation report)
    /contacts/normals         Arrows3D per grasp
    /contacts/cones           LineStrips3D per grasp, only with ``friction_cones=True``
    /analytic_contacts        Points3D per grasp, when given ``analytic`` contacts: the quality
                              check's contacts (hand geometry within 5 mm of the surface,
                              touchgrasp.quality.contacts), class id = the touching part
    /metrics/<name>           Scalars per grasp (``sim/<key>`` of a report under /metrics/sim/)
    /summary                  TextDocument per grasp: the code in words, pass/fail per criterion

Everything per grasp is logged on the sequence timeline ``grasp`` (0 = first grasp of the set,
the best one for ranked sets). All positions are in the object frame, metres.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from touchgrasp.codes import PARTS
from touchgrasp.errors import TouchgraspError
from touchgrasp.grasps import GraspSet
from touchgrasp.io import check_writable
from touchgrasp.usd.inputs import NOT_SIMULATED, SIM_PREFIX
from touchgrasp.usd.scene import GraspContacts as Contacts

TIMELINE = "grasp"
APPLICATION_ID = "touchgrasp"

# Part colours by finger (thumb, index, middle, ring, little, palm), darker toward the tip.
_FINGER_RGB = np.array(
    [[230, 85, 60], [60, 130, 230], [60, 180, 90], [200, 150, 40], [150, 90, 200], [120, 120, 120]],
    dtype=np.float64,
)


def part_colors() -> np.ndarray:
    """[16,3] uint8 colour of each hand part in PARTS order (one hue per finger)."""
    out = np.empty((len(PARTS), 3))
    for k in range(len(PARTS)):
        finger, phalanx = divmod(k, 3)
        shade = 0.75 + 0.125 * phalanx if finger < 5 else 1.0
        out[k] = np.clip(_FINGER_RGB[finger] * shade, 0, 255)
    return out.astype(np.uint8)


@dataclass
class PosedHand:
    """The hand at every grasp of a set: what the viewers draw (plain arrays, object frame)."""

    link_names: list[str]
    link_poses: np.ndarray  # [N,L,4,4] link → object frame
    keypoints: np.ndarray  # [N,16,3] one palmar keypoint per part, PARTS order
    link_meshes: dict[str, tuple[np.ndarray, np.ndarray]]  # link → (V [.,3], F [.,3]) link frame


@dataclass(frozen=True)
class Criterion:
    """A pass/fail rule over one metric of the grasp set."""

    metric: str
    label: str
    op: str  # ">", ">=", "<=", "=="
    threshold: float

    def passes(self, value: float) -> bool:
        if not np.isfinite(value):
            return False
        return {
            ">": value > self.threshold,
            ">=": value >= self.threshold,
            "<=": value <= self.threshold,
            "==": value == self.threshold,
        }[self.op]

    def describe(self) -> str:
        return f"{self.metric} {self.op} {self.threshold:g}"


# The evaluation protocol's acceptance rules (docs/evaluation.md); a metric the set does not
# carry is simply not judged.
CRITERIA: tuple[Criterion, ...] = (
    # the analytic check of the grasp file (touchgrasp.quality.metrics)
    Criterion("qm", "force closure (Ferrari-Canny ε > 0)", ">", 0.0),
    Criterion("penetration_mm", "penetration ≤ 1 mm", "<=", 1.0),
    Criterion("self_penetration_mm", "self-penetration ≤ 1 mm", "<=", 1.0),
    Criterion("joint_violation_rad", "joints within their limits", "<=", 0.0),
    Criterion("code_satisfaction", "every code bit satisfied", ">=", 1.0),
    Criterion("wrong_contact", "no part touches an area whose code excludes it", "<=", 0.0),
    # the simulation report (touchgrasp evaluate), read with the prefix sim/
    Criterion("sim/success", "simulation: held under ±x, ±y, ±z forces", ">=", 1.0),
    Criterion("sim/epsilon_sim", "simulation: force closure at the contacts (ε > 0)", ">", 0.0),
    Criterion("sim/penetration_mm", "simulation: placement penetration ≤ 1 mm", "<=", 1.0),
    Criterion("sim/code_satisfaction", "simulation: every code bit satisfied", ">=", 1.0),
    Criterion("sim/num_wrong_contact_parts", "simulation: no wrong contact", "<=", 0.0),
)


def judge(metrics: dict[str, float], criteria: Sequence[Criterion] = CRITERIA) -> list[tuple[Criterion, float, bool]]:
    """(criterion, value, passed) for every criterion whose metric is in ``metrics``."""
    return [(c, float(metrics[c.metric]), c.passes(float(metrics[c.metric])))
            for c in criteria if c.metric in metrics]


class AreaDistances:
    """Nearest points of a task's functional areas to the parts their codes assign.

    One submesh per area is built once (its spatial index is cached on it), so a review of many
    grasps queries without rebuilding.
    """

    def __init__(self, annotation, task: str | None) -> None:
        import trimesh

        self.areas = []
        for area in annotation.task(task).areas:
            parts = [PARTS.index(p) for p in area.code.parts]
            if parts:
                sub = trimesh.Trimesh(annotation.vertices, annotation.faces[area.faces], process=False)
                self.areas.append((area.name, parts, sub))

    def __call__(self, keypoints: np.ndarray) -> list[tuple[int, str, np.ndarray, float]]:
        """(part index, area name, nearest point of the area, distance) per code-assigned part
        of every functional area (the seed's DoC pairs), for one grasp's [16,3] keypoints."""
        import trimesh

        out = []
        for name, parts, sub in self.areas:
            pts, dist, _ = trimesh.proximity.closest_point(sub, keypoints[parts])
            out += [(k, name, np.asarray(p, dtype=np.float64), float(d)) for k, p, d in zip(parts, pts, dist)]
        return out


def nearest_area_points(annotation, task: str | None,
                        keypoints: np.ndarray) -> list[tuple[int, str, np.ndarray, float]]:
    """:class:`AreaDistances` for one grasp."""
    return AreaDistances(annotation, task)(keypoints)


def summary_markdown(grasps: GraspSet, index: int, metrics: dict[str, float],
                     criteria: Sequence[Criterion] = CRITERIA, notes: dict[str, str] | None = None) -> str:
    """The text panel of one grasp: its code in words, the metrics and pass/fail per criterion."""
    lines = [
        f"# Grasp {index} of {len(grasps)} — {grasps.object} / {grasps.task}",
        "",
        f"**Code** `{grasps.code}`: {grasps.code.explain()}",
        "",
        f"Method: `{grasps.method or 'unknown'}`, seed {grasps.seed}",
        "",
    ]
    verdicts = judge(metrics, criteria)
    if verdicts:
        lines += ["| criterion | rule | value | result |", "|---|---|---|---|"]
        for c, v, ok in verdicts:
            lines.append(f"| {c.label} | `{c.describe()}` | {v:.4g} | {'PASS' if ok else 'FAIL'} |")
        lines.append("")
    if notes:
        lines += [f"- **{k.replace('_', ' ')}**: {v}" for k, v in notes.items()]
        lines.append("")
    others = [k for k in sorted(metrics) if k not in {c.metric for c, _, _ in verdicts}]
    if others:
        lines += ["| metric | value |", "|---|---|"]
        lines += [f"| {k} | {metrics[k]:.4g} |" for k in others]
    return "\n".join(lines)


def legend_markdown(annotation, task: str | None, colors: np.ndarray) -> str:
    lines = [f"# {annotation.name} — task `{annotation.task(task).name}`", "",
             "| area | colour | code | meaning |", "|---|---|---|---|"]
    for area, rgb in zip(annotation.task(task).areas, colors):
        hexcol = "#" + "".join(f"{int(round(c * 255)):02x}" for c in rgb)
        lines.append(f"| {area.name} | {hexcol} | `{area.code}` | {area.code.explain().split(': ', 1)[1]} |")
    return "\n".join(lines)


def friction_cone_lines(point: np.ndarray, normal: np.ndarray, mu: float, length: float,
                        edges: int = 8) -> list[np.ndarray]:
    """Line strips drawing a friction cone of half-angle atan(mu) around ``-normal`` at ``point``.

    ``normal`` points into the object, so the cone opens out of the surface toward the finger.
    """
    n = -np.asarray(normal, dtype=np.float64)
    n /= max(np.linalg.norm(n), 1e-12)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    ang = np.linspace(0, 2 * np.pi, edges, endpoint=False)
    rim = point + length * (n[None] + mu * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v))
    strips = [np.stack([point, r]) for r in rim]
    strips.append(np.concatenate([rim, rim[:1]]))
    return strips


def pose_hand(grasps: GraspSet, hand=None, meshes=None) -> PosedHand:
    """The hand of every grasp posed by ``HandModel.forward`` (default: the shipped Shadow Hand
    with the joints the set has), with its collision geometry as link-frame meshes, or the
    visual meshes of the Shadow Hand URDF ``meshes`` (a file or its folder)."""
    import torch

    from touchgrasp.usd.hand_tree import default_hand

    model = hand if hand is not None else default_hand(grasps.joint_names)
    names = list(grasps.joint_names)
    absent = [j for j in model.joint_names if j not in names]
    if absent:
        raise TouchgraspError(f"grasp set of {grasps.object!r} has no values for joints {absent}")
    q = grasps.q[:, [names.index(j) for j in model.joint_names]]
    kw = {"dtype": getattr(model, "dtype", torch.float64), "device": getattr(model, "device", "cpu")}
    with torch.no_grad():
        st = model.forward(torch.as_tensor(q, **kw), torch.as_tensor(grasps.R, **kw),
                           torch.as_tensor(grasps.T, **kw))
        poses = st.link_poses.double().cpu().numpy()
        keypoints = st.keypoints.double().cpu().numpy()
    if meshes is None:
        link_meshes = {k: (np.asarray(m.vertices), np.asarray(m.faces)) for k, m in model.link_meshes().items()}
    else:
        from touchgrasp.usd.hand_tree import hand_tree

        link_meshes = {}
        for link in hand_tree(model, meshes=meshes).links:
            Vs, Fs, off = [], [], 0
            for shape in link.shapes:
                if shape.kind != "mesh":
                    continue
                M = shape.pose
                Vs.append(shape.vertices @ M[:3, :3].T + M[:3, 3])
                Fs.append(shape.faces + off)
                off += len(shape.vertices)
            if Vs:
                link_meshes[link.name] = (np.concatenate(Vs), np.concatenate(Fs))
        for k, m in model.link_meshes().items():  # links the URDF draws nothing for
            link_meshes.setdefault(k, (np.asarray(m.vertices), np.asarray(m.faces)))
    return PosedHand(list(model.link_names), poses, keypoints, link_meshes)


def analytic_contacts(grasps: GraspSet, annotation, hand=None) -> list:
    """The evaluation protocol's contacts of every grasp (touchgrasp.quality.contacts:
    hand geometry within 5 mm of the surface): points on the object, inward normals, parts."""
    import torch

    from touchgrasp.quality.contacts import hand_contacts, object_sdf
    from touchgrasp.usd.hand_tree import default_hand

    model = hand if hand is not None else default_hand(grasps.joint_names)
    names = list(grasps.joint_names)
    q = grasps.q[:, [names.index(j) for j in model.joint_names]]
    sdf = object_sdf(annotation.vertices, annotation.faces, device=str(getattr(model, "device", "cpu")))
    with torch.no_grad():
        return hand_contacts(model, q, grasps.R, grasps.T, sdf)


# ------------------------------------------------------------------------------------ writer
def log_review(
    rec,
    grasps: GraspSet,
    annotation,
    *,
    hand: PosedHand | None = None,
    contacts: Sequence[Contacts | None] | None = None,
    metrics: dict[str, np.ndarray] | None = None,
    notes: Sequence[dict[str, str]] | None = None,
    friction_cones: bool = False,
    mu: float = 0.5,
    analytic: Sequence | None = None,
    progress: bool = False,
) -> None:
    """Log a grasp-set review into an open ``rerun.RecordingStream`` (see the module docstring).

    ``analytic``: per grasp the quality check's contacts (:func:`analytic_contacts`), drawn
    under /analytic_contacts."""
    import rerun as rr
    import rerun.blueprint as rrb

    from touchgrasp.dataset.store import area_colors

    task = annotation.task(grasps.task if grasps.task in annotation.tasks else None)
    n = len(grasps)
    if contacts is not None and len(contacts) != n:
        raise TouchgraspError(f"{len(contacts)} contact sets for {n} grasps of {grasps.object!r}")
    all_metrics = dict(grasps.metrics)
    for k, v in (metrics or {}).items():
        v = np.asarray(v, dtype=np.float64).reshape(-1)
        if v.shape != (n,):
            raise TouchgraspError(f"metric {k!r} has {v.shape[0]} values for {n} grasps")
        all_metrics[k] = v

    # static: object areas, legend, part classes, link geometry --------------------------------
    colors = area_colors(task.areas)
    for area, rgb in zip(task.areas, colors):
        tri = annotation.faces[area.faces]
        rec.log(
            f"object/areas/{rr.escape_entity_path_part(area.name)}",
            rr.Mesh3D(
                vertex_positions=annotation.vertices.astype(np.float32),
                triangle_indices=tri.astype(np.uint32),
                albedo_factor=np.append(rgb, 1.0).astype(np.float32),
            ),
            static=True,
        )
    rec.log("legend", rr.TextDocument(legend_markdown(annotation, task.name, colors),
                                      media_type=rr.MediaType.MARKDOWN), static=True)
    pcol = part_colors()
    # At the root, so both the keypoints and the distance lines take their part's colour.
    rec.log("/", rr.AnnotationContext([
        rr.ClassDescription(info=rr.AnnotationInfo(id=k, label=p, color=tuple(int(c) for c in pcol[k])))
        for k, p in enumerate(PARTS)
    ]), static=True)
    if hand is not None:
        if hand.link_poses.shape[0] != n:
            raise TouchgraspError(f"hand poses for {hand.link_poses.shape[0]} grasps, the set has {n}")
        for name in hand.link_names:
            if name in hand.link_meshes:
                V, F = hand.link_meshes[name]
                rec.log(f"hand/links/{rr.escape_entity_path_part(name)}",
                        rr.Mesh3D(vertex_positions=np.asarray(V, np.float32),
                                  triangle_indices=np.asarray(F, np.uint32),
                                  albedo_factor=[0.85, 0.80, 0.75, 1.0]),
                        static=True)

    # per grasp ----------------------------------------------------------------------------
    distances = AreaDistances(annotation, task.name) if hand is not None else None
    iterator = range(n)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="review", unit="grasp")
    for i in iterator:
        rec.set_time(TIMELINE, sequence=i)
        if hand is not None:
            for j, name in enumerate(hand.link_names):
                if name not in hand.link_meshes:
                    continue
                M = hand.link_poses[i, j]
                rec.log(f"hand/links/{rr.escape_entity_path_part(name)}",
                        rr.Transform3D(translation=M[:3, 3].astype(np.float32),
                                       mat3x3=M[:3, :3].astype(np.float32)))
            kp = np.asarray(hand.keypoints[i], dtype=np.float64)
            rec.log("hand/keypoints", rr.Points3D(kp.astype(np.float32), class_ids=np.arange(len(PARTS)),
                                                  radii=0.004))
            pairs = distances(kp)
            if pairs:
                rec.log("distances", rr.LineStrips3D(
                    [np.stack([kp[k], p]).astype(np.float32) for k, _, p, _ in pairs],
                    class_ids=[k for k, _, _, _ in pairs],
                    labels=[f"{PARTS[k]} → {a}: {d * 100:.1f} cm" for k, a, _, d in pairs],
                ))
        c = contacts[i] if contacts is not None else None
        if c is not None and len(c.points):
            P = np.asarray(c.points, np.float32).reshape(-1, 3)
            N = np.asarray(c.normals, np.float32).reshape(-1, 3)
            rec.log("contacts/points", rr.Points3D(P, radii=0.003, colors=[255, 40, 40]))
            rec.log("contacts/normals", rr.Arrows3D(origins=P, vectors=-0.02 * N, colors=[255, 200, 40]))
            if friction_cones:
                strips = [s for p, nn in zip(P, N) for s in friction_cone_lines(p, nn, mu, 0.02)]
                rec.log("contacts/cones", rr.LineStrips3D([s.astype(np.float32) for s in strips],
                                                          colors=[255, 140, 0]))
        elif contacts is not None:
            # A grasp without contacts must not show the previous grasp's.
            rec.log("contacts", rr.Clear(recursive=True))
        if analytic is not None:
            a = analytic[i]
            if len(a.points):
                rec.log("analytic_contacts", rr.Points3D(np.asarray(a.points, np.float32), radii=0.0025,
                                                         class_ids=np.asarray(a.parts, np.uint16)))
            else:
                rec.log("analytic_contacts", rr.Clear(recursive=False))
        values = {k: float(v[i]) for k, v in all_metrics.items()}
        for k, v in values.items():
            rec.log("metrics/" + "/".join(rr.escape_entity_path_part(p) for p in k.split("/")),
                    rr.Scalars(v))
        if notes is not None and notes[i].get("error") == NOT_SIMULATED:
            # a grasp the report did not run is not judged on the simulation's criteria (NaN would fail them)
            values = {k: v for k, v in values.items() if not k.startswith(SIM_PREFIX)}
        rec.log("summary", rr.TextDocument(summary_markdown(grasps, i, values,
                                                            notes=None if notes is None else notes[i]),
                                           media_type=rr.MediaType.MARKDOWN))

    rec.send_blueprint(rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="grasp", origin="/",
                              contents=["/object/**", "/hand/**", "/distances", "/contacts/**",
                                        "/analytic_contacts"]),
            rrb.Vertical(
                rrb.TextDocumentView(name="summary", origin="/summary"),
                rrb.TimeSeriesView(name="metrics", origin="/metrics"),
                rrb.TextDocumentView(name="legend", origin="/legend"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded"),
        collapse_panels=False,
    ))


def write_review(
    path: str | os.PathLike | None,
    grasps: GraspSet,
    annotation,
    *,
    spawn: bool = False,
    overwrite: bool = False,
    recording_id: str | None = None,
    **kwargs,
) -> Path | None:
    """Write a review recording to ``path`` (.rrd) and/or show it in a live viewer (``spawn``).

    The file is written beside its target and renamed into place when complete. The recording
    id defaults to a digest of the grasp set, so the same set gives the same id.
    """
    import rerun as rr

    if path is None and not spawn:
        raise TouchgraspError("review: give an output .rrd path or spawn a viewer")
    rid = recording_id or f"{grasps.object}-{grasps.task}-{grasps.seed}-{len(grasps)}"
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=rid)
    final = None
    tmp = None
    if path is not None:
        final = Path(path)
        if final.suffix != ".rrd":
            raise TouchgraspError(f"{final}: a rerun recording is written as .rrd")
        check_writable(final, overwrite)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.with_name(f".{final.stem}.{os.getpid()}.tmp.rrd")
        sinks = [rr.FileSink(str(tmp))]
        if spawn:
            rr.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        rec.set_sinks(*sinks)
    else:
        rec.spawn()
    try:
        log_review(rec, grasps, annotation, **kwargs)
        rec.flush()
        rec.disconnect()
        if tmp is not None:
            os.replace(tmp, final)
    except BaseException:
        if tmp is not None and tmp.exists():
            tmp.unlink()
        raise
    return final
