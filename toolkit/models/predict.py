"""Grasps from a trained network for one annotated object: the ``network`` planner.

The object's cloud (full, or a rendered single view) is fed with its task's codes (or with the
codes a segmentation network predicts from the bare cloud) under several rotations about
gravity; each pass gives the network's K hypotheses, mapped back to the object frame (with
``refine_steps``, refined on the losses first: touchgrasp.models.refine). The grasps are ranked
by the learned pick (``rank_by="learned"``, the default where it applies, below) or by a semantic
loss on the annotation (``rank_by``: the weighted total of attraction, repulsion,
joint angle, self-collision and penetration, or one of them), best first; that loss and its
terms are stored as metrics. ``rank_by="qm"`` orders by the evaluation's force-closure ε on the
annotation's mesh instead (highest first, the grasps without closure after them by the total
loss) and stores the shared metrics of touchgrasp.quality.metrics as well. ``rank_by="learned"``
orders the cleared grasps by the learned pick (touchgrasp.models.ranker), from the cloud and the
network's own output only (no mesh, no annotation loss), and stores its utility and values
(``pick_utility``, ``pick_<feature>``). ``max_object_depth_mm``
then puts the grasps whose object surface lies deeper than that inside the hand's collision
primitives (the metric ``object_penetration_mm``, stored) after the others, each part in the
order above: a hypothesis that swallows a thin part fails in simulation at placement
(docs/benchmarks.md, "The hand as a solid": 5 mm raised the simulated success of the first of
the network's own order by 13 items of 384, losing none).

The set carries the planner's own pre-grasp and squeeze (``squeeze``, default
``PLANNER_SQUEEZE``): the fingers closed on past the predicted pose along the simulation
protocol's closing direction (touchgrasp.sim.closing.closing_targets). The network places the
fingers on the surface; how hard they then press is the planner's command, and the protocol's
default of 0.15 rad leaves heavy objects slipping (docs/benchmarks.md, "The planner's squeeze").
Before they are ranked, the predictions are cleared (``clear_mm``, default ``PLANNER_CLEAR_MM``
= 1 mm): moved out of the cloud they were predicted from, so that none is placed inside the
object (touchgrasp.models.clearance; docs/benchmarks.md, "Clearing the pick before execution").
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from touchgrasp import planners
from touchgrasp.dataset.annotation import ObjectAnnotation
from touchgrasp.errors import TouchgraspError, check_count, check_non_negative
from touchgrasp.grasps import GraspSet
from touchgrasp.models.clearance import PLANNER_CLEAR_MM, check_clear
from touchgrasp.shapes import PROVENANCE_KEY, shape_signature
from touchgrasp.sim.closing import PLANNER_SQUEEZE, check_squeeze, squeeze_targets

# what can order predict's grasps: the annotation's semantic losses and QM (config.RANK_TERMS),
# or the learned pick of the cleared grasps, which reads the cloud only (touchgrasp.models.ranker)
from touchgrasp.models.config import RANK_TERMS

PREDICT_RANKS = (*RANK_TERMS, "learned")
# the observations where predict's default ranking is the learned pick: confirmed against ``total``
# there (docs/benchmarks.md, "The learned pick"), apart from the evaluation's own confirmation; on
# single views ``total``, which reads the whole mesh, held more ("The learned pick of single views")
PREDICT_LEARNED = ("full",)


def network_method(seg: bool = False, refine_steps: int = 0, clear_mm: float | None = None,
                   optimise_steps: int = 0) -> str:
    """The ``method`` of a network planner's grasp set, naming its steps in the order they ran:
    ``network[+seg][+refineN][+clearMMmm][+optimiseN]`` (one spelling for predict and the
    evaluation's ``--grasps-out`` sets)."""
    return ("network" + ("+seg" if seg else "") + (f"+refine{int(refine_steps)}" if refine_steps else "")
            + (f"+clear{float(clear_mm):g}mm" if clear_mm is not None else "")
            + (f"+optimise{int(optimise_steps)}" if optimise_steps else ""))


def _load(checkpoint, name: str):
    from touchgrasp.models import weights
    from touchgrasp.models.train import model_from_checkpoint

    return model_from_checkpoint(checkpoint if checkpoint is not None else weights.shipped(name))


def predict_grasps(
    ann: ObjectAnnotation,
    task: str | None,
    num: int = 8,
    *,
    checkpoint=None,
    seg_checkpoint=None,
    observation: str = "full",
    device: str = "auto",
    seed: int = 0,
    annotation_path: str = "",
    rank: bool = True,
    refine_steps: int = 0,
    optimise_steps: int = 0,
    rank_by: str | None = None,
    max_object_depth_mm: float | None = None,
    squeeze: float | None = PLANNER_SQUEEZE,
    clear_mm: float | None = PLANNER_CLEAR_MM,
    pick_model=None,
    rehearse: bool = False,
    rehearse_fallback: bool = False,
    rehearse_firm_deg: float | None = None,
    rehearse_clouds: int | None = None,
    rehearse_fallback_rounds: int | None = None,
) -> GraspSet:
    """``num`` grasps for ``task`` of ``ann``, ranked (with ``rank``) by ``rank_by`` on the
    annotation (config.RANK_TERMS: ``total``, the weighted sum of the semantic losses, one of its
    terms, or ``qm``, the force-closure ε), best first, or by the learned pick (``learned``, of
    the cleared grasps only). The default (None) is ``learned`` for unrefined grasps cleared at
    the default 1 mm of full clouds (PREDICT_LEARNED) with the annotation's codes, of a network the model can read
    (where it was confirmed), else ``total``; every term is stored as the metric
    ``loss_<term>`` (with ``qm``, the shared metrics of quality.metrics too). With
    ``max_object_depth_mm``, grasps deeper than that in ``object_penetration_mm`` come last
    (in the same order among themselves). ``squeeze``: the set's q_pregrasp / q_squeeze
    (squeeze_targets; None leaves them to the simulation protocol), with ``optimise_steps`` too.
    ``clear_mm`` (default PLANNER_CLEAR_MM): each prediction is first moved out of the cloud it was
    predicted from to within that depth (touchgrasp.models.clearance), and ranked as cleared;
    None keeps them as predicted. Not with ``optimise_steps``: its repair phase clears on the mesh.
    ``pick_model``: the model file of ``rank_by="learned"`` (default: the shipped one of
    ``observation``), fitted on clouds of ``observation``. ``rehearse``: then try the ranked grasps,
    best first, in simulation on a shape rebuilt from a full cloud of the object until ``num`` hold
    there, and put those first (touchgrasp.sim.rehearsal; full clouds only, needs SAPIEN, CoACD
    and open3d); with ``optimise_steps``, among the ``num`` optimised grasps only.
    ``rehearse_fallback``: where fewer than ``num`` of the ranked candidates hold there, rehearse
    on the same shape the synthesis optimiser's grasps (FALLBACK_GRASPS, FALLBACK_OPTIMISER_STEPS),
    then, where still too few hold, the network's grasps after FALLBACK_NETWORK_STEPS optimiser steps
    (this call's network, observation and squeeze with ``optimise_steps``, ranked by ``total``);
    the set is the grasps that held, in that order, then the network's other candidates in the
    ranking's order, ``num`` in all (the metric ``rehearsal_source``: 0 the network, 1 the
    optimiser, 2 network+optimise). Confirmed for ``num`` 1 (with one cloud and no rounds, and
    again with REHEARSE_CLOUDS and FALLBACK_ROUNDS, now its defaults); not with
    ``refine_steps``, ``max_object_depth_mm``, ``seg_checkpoint`` or ``optimise_steps``.
    ``rehearse_firm_deg``: with ``rehearse``, a grasp counts as held (for ``num`` and for the
    fallback) only where it turned the rebuilt shape by no more than that under the protocol's
    forces (touchgrasp.sim.rehearsal.rehearse ``firm_rotation_deg``); where too few hold firmly,
    the grasps that held less firmly come next (the ranking's, then the fallback's).
    ``rehearse_clouds``: with ``rehearse``, a grasp counts as held only where it also holds on the
    shapes rebuilt from ``rehearse_clouds`` - 1 other full clouds of the object (cloud seeds
    ``seed`` + 1 …; touchgrasp.sim.rehearsal.rehearse ``check_shapes``); None (the default):
    REHEARSE_CLOUDS with ``rehearse_fallback``, else 1, the rehearsal's shape alone.
    ``rehearse_fallback_rounds``: with ``rehearse_fallback``, where the fallback's two steps still
    leave too few holds, that many more rounds of the optimiser (FALLBACK_ROUND_GRASPS grasps of
    FALLBACK_OPTIMISER_STEPS, seeds ``seed`` + 1, ``seed`` + 2, …) are rehearsed on the same
    shape, in turn (the metric ``rehearsal_source`` 3, 4, …); None (the default): FALLBACK_ROUNDS
    with ``rehearse_fallback``; 0 stops after the two."""
    from touchgrasp.hand.description import FINGER_JOINT_NAMES
    from touchgrasp.models.data import CloudDataset, collate
    from touchgrasp.hand.model import HandModel
    from touchgrasp.models.evaluate import predict_hypotheses, predicted_touch, network_provenance
    from touchgrasp.models.losses import GraspObjective
    from touchgrasp.models.train import pick_device

    if num < 1:
        raise TouchgraspError(f"-n must be at least 1, found {num}")
    if rank_by is not None and rank_by not in PREDICT_RANKS:
        raise TouchgraspError(f"rank_by {rank_by!r}: choose one of {', '.join(PREDICT_RANKS)}")
    if rank_by == "learned" and rank and (clear_mm is None or optimise_steps > 0):
        raise TouchgraspError("rank_by 'learned' was fitted on cleared grasps: keep the clearing (no --no-clear) "
                              "and do not --optimise")
    if pick_model is not None and (not rank or rank_by not in (None, "learned")):
        raise TouchgraspError(f"--pick-model is the model of --rank-by learned, which does not apply here "
                              f"({'no ranking' if not rank else f'ranking by {rank_by!r}'})")
    check_non_negative(max_object_depth_mm, "the object depth bound (--max-object-depth)", "mm")
    check_squeeze(squeeze)
    check_clear(clear_mm)
    if rehearse and observation != "full":
        raise TouchgraspError(f"--rehearse rebuilds the object's shape from a full cloud; a {observation} view hides "
                              f"the far side that a grasp closes on (use --observation full)")
    if rehearse_fallback:  # as it was confirmed: the network's own candidates, the annotation's codes
        why = ("it falls back after --rehearse: give --rehearse too" if not rehearse else
               "--optimise already hands the network's grasps to the optimiser" if optimise_steps > 0 else
               "the optimiser reads the annotation's codes, not --seg's" if seg_checkpoint is not None else
               "it was confirmed on unrefined candidates (no --refine)" if refine_steps > 0 else
               "it was confirmed without --max-object-depth" if max_object_depth_mm is not None else None)
        if why:
            raise TouchgraspError(f"--rehearse-fallback: {why}")
    if rehearse_fallback_rounds is None:
        rehearse_fallback_rounds = FALLBACK_ROUNDS if rehearse_fallback else 0
    rehearse_fallback_rounds = check_count(rehearse_fallback_rounds, "the fallback's rounds (--rehearse-fallback-rounds)",
                                           minimum=0)
    if rehearse_fallback_rounds and not rehearse_fallback:
        raise TouchgraspError("--rehearse-fallback-rounds lengthens the fallback: give --rehearse-fallback too")
    if rehearse_firm_deg is not None and not rehearse:
        raise TouchgraspError("--rehearse-firm bounds what holds in the rehearsal: give --rehearse too")
    if rehearse_clouds not in (None, 1) and not rehearse:
        raise TouchgraspError("--rehearse-clouds adds shapes to the rehearsal: give --rehearse too")
    # three clouds were confirmed with the fallback, which takes over where the checks turn every hold
    # away; without it such an item would fall back on the ranking's first: one cloud stays there
    rehearse_clouds = (REHEARSE_CLOUDS if rehearse_fallback else 1) if rehearse_clouds is None else rehearse_clouds
    if rehearse:
        from touchgrasp.sim.rehearsal import check_clouds, check_dependencies, check_firm

        check_dependencies()
        check_firm(rehearse_firm_deg)
        check_clouds(rehearse_clouds)
    if optimise_steps > 0:
        clear_mm = None  # the optimiser's repair phase clears its grasps on the mesh itself
    t = ann.task(task)
    if all(a.code.is_empty for a in t.areas):
        raise TouchgraspError(f"object {ann.name!r}: task {t.name!r} has no coded area to grasp")
    dev = pick_device(device)
    model, ck = _load(checkpoint, "grasp")
    if ck["config"]["model"]["kind"] != "grasp":
        raise TouchgraspError(f"{checkpoint}: a {ck['config']['model']['kind']} network, not a grasp network")
    model.to(dev)
    learned_model = None
    if rank_by is None:
        rank_by, learned_model = ("total", None) if not rank else _default_rank(
            model, clear_mm, optimise_steps, observation, seg_checkpoint, pick_model, refine_steps)
    if pick_model is not None and rank_by != "learned":
        # a model named without --rank-by must be used, or the user believes it ranked the set
        fix = ("give --rank-by learned to rank by it" if clear_mm is not None and not optimise_steps else
               "the learned pick needs the clearing and no --optimise")
        raise TouchgraspError(f"--pick-model is the model of --rank-by learned, which is not the default here "
                              f"(ranking by {rank_by!r}: the learned default is for grasps cleared at "
                              f"{PLANNER_CLEAR_MM:g} mm, unrefined, of {', '.join(PREDICT_LEARNED)} clouds without --seg "
                              f"or --optimise); {fix}")
    if rank and rank_by == "learned" and learned_model is None:
        from touchgrasp.models.ranker import load_pick

        learned_model = load_pick(pick_model, observation).check(model, observation)
    seg = None
    if seg_checkpoint is not None:
        seg, _ = _load(seg_checkpoint, "seg")
        seg.to(dev)
    d = ck["config"]["data"]
    single = ObjectAnnotation(ann.name, ann.category, ann.vertices, ann.faces, {t.name: t}, ann.source, ann.license)
    ds = CloudDataset([single], num_points=d["num_points"], observation=observation, partial_views=max(4, d["partial_views"]),
                      rotate_z=True, jitter=0.0, seed=seed, area_vocab=ck["meta"]["area_vocab"])
    K = model.K
    passes = max(1, math.ceil(num / K)) * (2 if rank else 1)
    items = []
    for p in range(passes):
        ds.set_epoch(p)
        items.append(ds[0])
    batch = {k: v.to(dev) for k, v in collate(items).items()}
    touch = predicted_touch(seg, batch) if seg is not None else None
    learned = rank and rank_by == "learned"
    # the learned pick reads the cloud only: the mesh's objective is needed for refining alone
    objective = GraspObjective(ds, ck["config"]["loss"], dev) if ((rank and not learned) or refine_steps) else None
    q, R, T, values = predict_hypotheses(model, batch, touch, (objective, int(refine_steps)) if refine_steps else None)
    metrics: dict[str, np.ndarray] = {}
    if clear_mm is not None:
        hand = HandModel.shadow(device=q.device)  # its 1,024 surface samples, as the step was confirmed with
        q, T = _clear(batch, q, R, T, float(clear_mm), hand)
        if learned:
            metrics = _learned_values(batch, touch, q, R, T, values["score"], hand, learned_model)
    q, R, T = q.reshape(-1, q.shape[-1]), R.reshape(-1, 3, 3), T.reshape(-1, 3)
    order = np.arange(q.shape[0])
    if learned:
        # ties (trees give equal values to alike hypotheses) in the score head's order, as the evaluation's
        order = np.lexsort((metrics["pick_score"], -metrics["pick_utility"]))
    elif rank:
        b = {k: v[:1].expand(q.shape[0], *v.shape[1:]) for k, v in batch.items()}
        # grasps are already in the mesh frame: score them there (identity rotation, no centre)
        b["rotation_z"] = torch.eye(3, device=dev).expand(q.shape[0], 3, 3)
        b["centre"] = torch.zeros(q.shape[0], 3, device=dev)
        with torch.no_grad():
            terms = objective({"q": q[:, None], "R": R[:, None], "T": T[:, None]}, b)
        metrics = {f"loss_{k}": v[:, 0].double().cpu().numpy() for k, v in terms.items()}
        if rank_by == "qm":
            from touchgrasp.quality.metrics import grasp_metrics

            metrics.update(grasp_metrics(q.cpu().numpy(), R.cpu().numpy(), T.cpu().numpy(), single, t.name))
            order = qm_order(metrics["qm"], metrics["loss_total"])
        else:
            order = np.argsort(metrics[f"loss_{rank_by}"], kind="stable")
    if max_object_depth_mm is not None:
        if "object_penetration_mm" not in metrics:
            hand = objective.hand.model if objective is not None else None
            metrics["object_penetration_mm"] = object_depth_mm(single, q, R, T, hand)
        deep = metrics["object_penetration_mm"][order] > float(max_object_depth_mm)
        order = np.concatenate([order[~deep], order[deep]])
    order_all, order = order, order[:num]
    method = network_method(seg is not None, refine_steps, clear_mm)
    provenance = network_provenance(model, checkpoint, observation, 0.0, seg is not None)  # predict's clouds are clean
    provenance[PROVENANCE_KEY] = shape_signature(ann.vertices, ann.faces)  # checked where the set is executed
    if optimise_steps > 0:
        # the synthesis optimiser's late schedule (settling, repair) from the network's grasps:
        # a planner of its own ("network+optimise"), reported apart from the raw network
        from touchgrasp.synthesis import SynthesisConfig, synthesize

        # the optimiser writes the planner's targets itself (None: the protocol's defaults)
        cfg = SynthesisConfig(closing_squeeze=squeeze if squeeze is not None else PLANNER_SQUEEZE)
        gs = synthesize(ann, t.name, steps=int(optimise_steps), seed=seed, device=str(dev), config=cfg,
                        init=(q.cpu().numpy()[order], R.cpu().numpy()[order], T.cpu().numpy()[order]),
                        annotation_path=annotation_path,
                        method=network_method(seg is not None, refine_steps, clear_mm, optimise_steps))
        gs = dataclasses.replace(gs, provenance=provenance)
        gs = gs if squeeze is not None else dataclasses.replace(gs, q_pregrasp=None, q_squeeze=None)
        return _rehearsed(gs, ann, num, seed, firm=rehearse_firm_deg, clouds=rehearse_clouds) if rehearse else gs
    if rehearse:
        order = order_all  # every ranked candidate may be tried, in the ranking's order
    q_out = q.cpu().numpy()[order]
    q_pre, q_sq = squeeze_targets(FINGER_JOINT_NAMES, q_out, squeeze)
    gs = GraspSet(
        object=ann.name, task=t.name, code=max(t.codes, key=lambda c: bin(int(c)).count("1")),
        joint_names=list(FINGER_JOINT_NAMES), q=q_out, R=R.cpu().numpy()[order],
        T=T.cpu().numpy()[order], annotation=annotation_path,
        method=method,
        seed=seed,
        q_pregrasp=q_pre, q_squeeze=q_sq,
        metrics={k: v[order] for k, v in metrics.items()}, provenance=provenance,
    )
    if not rehearse:
        return gs
    fallback = None
    if rehearse_fallback:
        def fallback():  # the candidates tried where the network's hold too few, in this order
            from touchgrasp.synthesis import SynthesisConfig, synthesize

            cfg = SynthesisConfig(closing_squeeze=squeeze if squeeze is not None else PLANNER_SQUEEZE)

            def optimised(num: int, s: int) -> GraspSet:
                opt = synthesize(ann, t.name, num=num, steps=FALLBACK_OPTIMISER_STEPS, seed=s, device=str(dev),
                                 config=cfg, annotation_path=annotation_path)
                return opt if squeeze is not None else dataclasses.replace(opt, q_pregrasp=None, q_squeeze=None)

            yield optimised(FALLBACK_GRASPS, seed)
            yield predict_grasps(ann, t.name, FALLBACK_GRASPS, checkpoint=checkpoint, observation=observation,
                                 device=device, seed=seed, annotation_path=annotation_path,
                                 optimise_steps=FALLBACK_NETWORK_STEPS, squeeze=squeeze)
            for r in range(1, rehearse_fallback_rounds + 1):  # other starts of the optimiser: other grasps
                yield optimised(FALLBACK_ROUND_GRASPS, seed + r)
    return _rehearsed(gs, ann, num, seed, fallback, rehearse_firm_deg, rehearse_clouds)


# the rehearsal's fallback (predict_grasps ``rehearse_fallback``), as it was confirmed
# (docs/benchmarks.md, "The rehearsal's fallback"): 8 optimiser grasps of 200 steps, then 8
# network grasps after 100 optimiser steps
FALLBACK_GRASPS = 8
FALLBACK_OPTIMISER_STEPS = 200
FALLBACK_NETWORK_STEPS = 100
# each of ``rehearse_fallback_rounds``' optimiser rounds (docs/benchmarks.md, "A longer fallback")
FALLBACK_ROUND_GRASPS = 16
# the defaults of ``rehearse_clouds`` and ``rehearse_fallback_rounds`` with ``rehearse_fallback``,
# confirmed together on fresh seeds 1024-1031: 12 items won, 0 lost against
# one cloud and no rounds (docs/benchmarks.md, "Three clouds and two more rounds, confirmed")
REHEARSE_CLOUDS = 3
FALLBACK_ROUNDS = 2


def _rehearsed(gs: GraspSet, ann: ObjectAnnotation, num: int, seed: int, fallback=None,
               firm: float | None = None, clouds: int = 1) -> GraspSet:
    """The first ``num`` of ``gs`` after its rehearsal on the shape rebuilt from a full cloud of
    ``ann`` (touchgrasp.sim.rehearsal); without a shape, the ranking's first ``num``. ``fallback``:
    a callable giving the grasp sets to rehearse on the same shape, in order, while fewer than
    ``num`` have held; those that held follow the ranking's, then the ranking's others. ``firm``:
    the rehearsal's firm-hold bound (degrees); then only firm holds count, and the grasps that
    held less firmly come after them (the ranking's, then the fallback's). ``clouds``: the shapes
    of the clouds of seeds ``seed`` + 1 … ``seed`` + ``clouds`` - 1 check every hold (rehearse's
    ``check_shapes``), the fallback's too."""
    from touchgrasp.sim.rehearsal import failed_checks, rehearsal_shapes, rehearse

    shape, checks = rehearsal_shapes((ann.name, ann.vertices, ann.faces), seed=seed, clouds=clouds,
                                     where=f"object {ann.name!r}")
    out = rehearse(gs, shape, want=num, seed=seed, firm_rotation_deg=firm, check_shapes=checks)
    held = _count(out, "rehearsal_firm")  # rehearse puts them first
    if fallback is None or shape is None or held >= num:
        out = out if fallback is None else _with_source(out, 0)  # with the flag, every set says where from
        return out.subset(np.arange(min(num, len(out))))
    first, tried = held, []
    ranked = lambda a, b: _with_source(out.subset(np.arange(a, b)), 0)  # noqa: E731  the ranking's a..b-1
    parts, loose = [ranked(0, first)], []
    for source, candidates in enumerate(fallback(), start=1):
        r = rehearse(candidates, shape, want=num - held, seed=seed, firm_rotation_deg=firm, check_shapes=checks)
        k, h = _count(r, "rehearsal_firm"), _count(r, "rehearsal_holds")
        label = candidates.method + (f" (seed {candidates.seed})" if candidates.seed != seed else "")  # the rounds
        tried.append(f"{label}: {k} of {r.provenance['rehearsal_tried']} tried held"
                     + (f" firmly ({h} at all)" if firm is not None else "")
                     + (f" ({c} more held but not on every other cloud's shape)" if (c := failed_checks(r)) else "")
                     + (f" ({r.provenance['rehearsal_errors']} simulation errors)" if r.provenance["rehearsal_errors"] != "0" else ""))
        parts.append(_with_source(r.subset(np.arange(k)), source))
        loose.append(_with_source(r.subset(np.arange(k, h)), source))  # rehearse puts them next
        held += k
        if held >= num:
            break
    # after the firm holds: the ranking's looser holds (rehearse puts them after its firm ones), the
    # fallback's, then the ranking's others in its order
    loose_end = _count(out, "rehearsal_holds")
    combined = _concat(parts + [ranked(first, loose_end)] + loose + [ranked(loose_end, len(out))], out)
    provenance = dict(combined.provenance, rehearsal_fallback="; ".join(tried))
    taken = combined.subset(np.arange(min(num, len(combined))))
    # +fallback where a grasp of the fallback is among those returned
    method = out.method + ("+fallback" if len(taken) and np.any(taken.metrics["rehearsal_source"] > 0) else "")
    return dataclasses.replace(taken, method=method, provenance=provenance)


def _count(gs: GraspSet, metric: str) -> int:
    return int(np.sum(gs.metrics[metric] == 1.0))


def _with_source(gs: GraspSet, source: int) -> GraspSet:
    return dataclasses.replace(gs, metrics=dict(gs.metrics, rehearsal_source=np.full(len(gs), float(source))))


def _concat(parts: list[GraspSet], like: GraspSet) -> GraspSet:
    """The grasps of ``parts`` (of one object, task and joint order) in one set with the object,
    task, code, method and provenance of ``like``; a metric one part lacks is NaN there."""
    keys = list(dict.fromkeys(k for p in parts if len(p) for k in p.metrics))  # of the grasps kept only
    cat = lambda f: np.concatenate([f(p) for p in parts])  # noqa: E731
    squeezed = all(p.q_pregrasp is not None and p.q_squeeze is not None for p in parts)
    return dataclasses.replace(
        like, q=cat(lambda p: p.q), R=cat(lambda p: p.R), T=cat(lambda p: p.T),
        q_pregrasp=cat(lambda p: p.q_pregrasp) if squeezed else None,
        q_squeeze=cat(lambda p: p.q_squeeze) if squeezed else None,
        metrics={k: cat(lambda p: p.metrics.get(k, np.full(len(p), np.nan))) for k in keys})


def _default_rank(model, clear_mm, optimise_steps: int, observation: str, seg_checkpoint, pick_model,
                  refine_steps: int = 0):
    """(``learned``, its LearnedPick) where it was confirmed (docs/benchmarks.md, "The learned pick"
    and "The learned pick of single views": unrefined grasps cleared at PLANNER_CLEAR_MM with the
    annotation's codes, of an observation in PREDICT_LEARNED and of a network the model can read),
    else (``total``, None)."""
    from touchgrasp.models.ranker import RankerError, fitted_conditions, load_pick

    if (not fitted_conditions(clear_mm, refine_steps, seg_checkpoint) or optimise_steps > 0
            or observation not in PREDICT_LEARNED):
        return "total", None
    try:
        learned = load_pick(pick_model, observation).check(model, observation)
    except RankerError:
        if pick_model is not None:  # a model named on purpose must be readable
            raise
        return "total", None
    return "learned", learned


def _clear(batch: dict, q, R, T, margin_mm: float, hand):
    """(q, T) [P,K,...]: each pass's predictions cleared of that pass's cloud (the batch's rows),
    with ``hand`` (the default hand model, its 1,024 surface samples, as the step was confirmed
    with; the objective's hand has 512)."""
    from touchgrasp.models.clearance import clear_network_grasps

    return clear_network_grasps([batch], q, R, T, margin_mm, hand)[:2]


def _learned_values(batch: dict, touch, q, R, T, score, hand, model) -> dict[str, np.ndarray]:
    """The metrics ``pick_utility`` (of ``model``, a ranker.LearnedPick; higher first) and
    ``pick_<feature>`` [P·K] of the cleared predictions [P,K,...] (mesh frame), each on its own
    pass's cloud."""
    from touchgrasp.hand.solid import HandSolid
    from touchgrasp.models.ranker import FEATURES, batch_features

    X = batch_features(batch, touch, q, R, T, score, hand, HandSolid(hand))
    X = X.reshape(-1, X.shape[-1])
    out = {f"pick_{f}": X[:, i] for i, f in enumerate(FEATURES)}
    out["pick_utility"] = model.utility(X)
    return out


def object_depth_mm(ann: ObjectAnnotation, q, R, T, hand=None) -> np.ndarray:
    """[N] ``object_penetration_mm`` of grasps q [N,22], R [N,3,3], T [N,3] (object frame) on
    ``ann``: the metric's own samples and hand solid (touchgrasp.quality.metrics), without the
    other metrics' cost. ``hand``: a HandModel on q's device to reuse (default: a new one)."""
    from touchgrasp.hand import HandModel
    from touchgrasp.hand.solid import HandSolid
    from touchgrasp.quality.metrics import object_surface_samples

    hand = hand if hand is not None else HandModel.shadow(device=q.device)
    pts = object_surface_samples(ann.vertices, ann.faces).to(q.device)
    with torch.no_grad():
        st = hand.forward(q.float(), R.float(), T.float())
        return HandSolid(hand).depth(st, pts).max(dim=1).values.double().cpu().numpy() * 1000.0


def qm_order(eps: np.ndarray, total: np.ndarray) -> np.ndarray:
    """Indices of ``--rank-by qm``: the closing grasps (ε > 0) by ε, highest first, then the
    others (ε −1 or NaN) by the total loss, lowest first."""
    return np.lexsort((np.asarray(total), np.where(np.asarray(eps) > 0, -np.asarray(eps), np.inf)))


@planners.register("network")
class NetworkPlanner:
    """The trained grasp network (shipped weights by default) as a planner."""

    name = "network"

    def __init__(self, checkpoint=None, seg_checkpoint=None, device: str = "auto", observation: str = "full",
                 optimise_steps: int = 0, clear_mm: float | None = PLANNER_CLEAR_MM):
        """``clear_mm``: the clearing of predict_grasps (None: the grasps as predicted)."""
        self.checkpoint, self.seg_checkpoint = checkpoint, seg_checkpoint
        self.device, self.observation = device, observation
        self.optimise_steps = int(optimise_steps)
        self.clear_mm = clear_mm

    def plan(self, obs: planners.Observation, num: int, seed: int = 0) -> GraspSet:
        if obs.annotation is None:
            raise TouchgraspError(f"the {self.name} planner needs an annotated object (Observation.annotation)")
        return predict_grasps(obs.annotation, obs.task, num, checkpoint=self.checkpoint,
                              seg_checkpoint=self.seg_checkpoint, observation=self.observation,
                              device=self.device, seed=seed, optimise_steps=self.optimise_steps,
                              clear_mm=self.clear_mm)


@planners.register("network+optimise")
class NetworkOptimisePlanner(NetworkPlanner):
    """The network's grasps as starts of the synthesis optimiser's late schedule (settling,
    repair): ``optimise_steps`` (100) steps from them (bench/network_init.py compares)."""

    name = "network+optimise"

    def __init__(self, checkpoint=None, seg_checkpoint=None, device: str = "auto", observation: str = "full",
                 optimise_steps: int = 100):
        super().__init__(checkpoint, seg_checkpoint, device, observation, optimise_steps)
