"""Evaluation of trained networks: the seed's Table 1 and the functional metrics, as markdown + JSON.

Grasp network (per (object, task) of a split, K grasps each, all K counted; ``top1_by`` adds the
one hypothesis per item that each pick rule of touchgrasp.models.pick puts first, ``top1`` that of
the rule that orders the grasps, by default the network's own score head): the per-grasp
metrics are those every stage reports, ``touchgrasp.quality.metrics.grasp_metrics`` (``METRICS``:
``doc_cm``, ``qm``, ``penetration_mm``, ``code_satisfaction``, ``wrong_contact``, ...), and the
aggregates are its ``summarize`` (``mean_doc_cm``, ``mean_qm`` with −1 counted as is,
``qm_positive_rate``, ``mean_code_satisfaction``, ``wrong_contact_rate``,
``penetration_le_1mm_rate``, ...), so a name means the same number here as in the optimiser's
grasp sets, ``GraspReport`` and the simulation report. Figures of this report only, under names
of their own:

- ``mean_qm_clipped``: mean ε with −1 (no force closure) counted as 0, as GraspIt's table does;
- ``grasps``, ``qm_pos``, ``code_satisfaction``: the earlier names of ``num_grasps``,
  ``qm_positive_rate`` and ``mean_code_satisfaction`` (same numbers);
- diversity: per (object, task), mean pairwise difference of the K grasps
  (``diversity_rot_deg`` in degrees, ``diversity_trans_cm`` in cm, ``diversity_joint_rms`` in
  radians).

Segmentation network: per-point area accuracy, area mIoU over the classes present, per-bit code
accuracy (and all-20-bits-right accuracy). End to end: the grasp network fed with the codes the
segmentation network predicts, scored against the ground-truth areas.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import torch

from touchgrasp.errors import TouchgraspError, check_count, check_non_negative
from touchgrasp.io import check_writable, write_text_atomic
from touchgrasp.models.data import collate
from touchgrasp.models.clearance import check_clear, clear_network_grasps
from touchgrasp.sim.closing import PLANNER_SQUEEZE, add_squeeze_arguments, check_squeeze, squeeze_argument, squeeze_targets



def _loader(dataset, batch_size):
    for s in range(0, len(dataset), batch_size):
        yield collate([dataset[i] for i in range(s, min(len(dataset), s + batch_size))])


def _draws(dataset, batch_size: int, draws: int, inputs: int = 1):
    """(draw, [batch per input]) over ``draws`` passes of ``dataset``: pass d's items seen as
    ``inputs`` inputs each, input j at epoch d·inputs + j (fresh rotations and samples of the same
    objects, so with one input pass d is epoch d); the dataset is left at epoch 0."""
    try:
        for d in range(draws):
            for s in range(0, len(dataset), batch_size):
                group = []
                for j in range(inputs):
                    dataset.set_epoch(d * inputs + j)
                    group.append(collate([dataset[i] for i in range(s, min(len(dataset), s + batch_size))]))
                yield d, group
    finally:
        dataset.set_epoch(0)


def check_jitter(jitter_mm: float | None) -> None:
    """Refuse an input jitter that is not a finite, non-negative number of millimetres (None:
    the training config's)."""
    check_non_negative(jitter_mm, "input jitter (--jitter, jitter_mm)", "mm")


def _eval_dataset(ck: dict, split: str, observation: str | None, seed: int, annotations, max_objects: int, views=None,
                  source=None, jitter_mm: float | None = None):
    """The evaluation dataset: ``annotations`` (with ``views``) when given, else the data
    ``source`` ("bundled", a folder or a cloud bundle), else the one the model was trained on.
    ``jitter_mm``: the std of the per-point noise on the input clouds; None keeps the training
    config's ``data.jitter``, as every table in docs/benchmarks.md was made."""
    from touchgrasp.models.train import make_dataset

    check_jitter(jitter_mm)
    cfg = json.loads(json.dumps(ck["config"]))
    if jitter_mm is not None:
        cfg["data"]["jitter"] = float(jitter_mm) / 1000.0
    if source is not None:
        cfg["data"]["source"] = str(source)
    cfg["data"]["samples_per_epoch"] = 0
    cfg["data"]["max_objects"] = int(max_objects)
    if observation:
        cfg["data"]["observation"] = observation
    elif cfg["data"]["observation"] == "mixed":
        cfg["data"]["observation"] = "full"  # a model trained on both is reported on each; full by default
    ds = make_dataset(cfg, split, seed + 1, annotations, area_vocab=ck["meta"]["area_vocab"], views=views)
    ds.set_epoch(0)
    return ds, cfg


def predict_batch(model, batch, touch=None, refine=None, pick="score"):
    """K grasps per item in the annotation's mesh frame: q [B,K,22], R [B,K,3,3], T [B,K,3],
    ordered by the ``pick`` rule (touchgrasp.models.pick: ``score``, the network's own score head,
    ``attraction``, the lowest attraction on the input cloud, or ``qm``, the highest force-closure
    ε on it), best first.

    ``batch`` may be a list of batches of the same items (several inputs of each: other rotations
    and samples); their hypotheses are pooled, K per input. ``touch``: the touch bits to feed
    instead of the batch's (one tensor, or a list with one per batch). ``refine`` = (objective,
    steps): refine the network's grasps on the semantic losses first. ``pick``: a rule name or a
    HypothesisPicker (to build its hand model once).
    """
    q, R, T, _ = predict_hypotheses(model, batch, touch, refine, pick)
    return q, R, T


def predict_hypotheses(model, batch, touch=None, refine=None, pick="score", also=()):
    """``predict_batch``'s (q, R, T) and {rule: [B,K] value} of the rule ``pick``, of the pickers
    ``also`` (HypothesisPicker) and of ``score`` (the order of ties), lower first, in the order
    returned."""
    from touchgrasp.models.losses import to_mesh_frame
    from touchgrasp.models.pick import HypothesisPicker, reorder, score_values

    batches = list(batch) if isinstance(batch, (list, tuple)) else [batch]
    touches = list(touch) if isinstance(touch, (list, tuple)) else [touch] * len(batches)
    if len(touches) != len(batches):
        raise TouchgraspError(f"{len(touches)} touch tensors for {len(batches)} input batches")
    picker = pick if isinstance(pick, HypothesisPicker) else HypothesisPicker(pick, batches[0]["points"].device)
    pooled, values = {}, {}
    for b, t in zip(batches, touches):
        t = b["touch"] if t is None else t
        with torch.no_grad():
            out = model(b["points"], b["normals"], t)
        if refine is not None and refine[1] > 0:
            from touchgrasp.models.refine import refine_grasps

            out = refine_grasps(refine[0], b, out, steps=refine[1])
        with torch.no_grad():
            v = {}
            # the combined rule last, so that it reuses the values it is made of
            for p in sorted((picker, *also), key=lambda p: p.rule == "closing"):
                v[p.rule] = p.values(out, b["points"], t, b["normals"], known=v)
            v["score"] = score_values(out)
        R, T = to_mesh_frame(out["R"].float(), out["T"].float(), b["rotation_z"], b["centre"])
        for k, x in (("q", out["q"].float()), ("R", R), ("T", T)):
            pooled.setdefault(k, []).append(x)
        for k, x in v.items():
            values.setdefault(k, []).append(x)
    out = {k: torch.cat(x, 1) for k, x in pooled.items()}
    values = {k: torch.cat(x, 1) for k, x in values.items()}
    order = picker.order(values[picker.rule], values["score"])
    out = reorder(out, order)
    values = {k: v.gather(1, order) for k, v in values.items()}
    return out["q"], out["R"], out["T"], values


class GraspScorer:
    """``quality.metrics.grasp_metrics`` of the items of one dataset (each object's distance
    field built once)."""

    def __init__(self, dataset, device="cpu", contacts_per_part: int = 1):
        from touchgrasp.hand.model import HandModel
        from touchgrasp.quality.contacts import object_sdf

        self.device = torch.device(device)
        self.hand = HandModel.shadow(device=self.device)
        self.ds = dataset
        # of the ε (grasp_metrics); 1 is the protocol's
        self.contacts_per_part = check_count(contacts_per_part, "contacts_per_part (--contacts-per-part)")
        self.sdf = {}
        for bi, _ in dataset.items:
            if bi not in self.sdf:
                ann = dataset.banks[bi].annotation
                self.sdf[bi] = object_sdf(ann.vertices, ann.faces, device=str(self.device))

    def score(self, item: int, q, R, T) -> dict[str, np.ndarray]:
        """Per-grasp ``METRICS`` of item ``item``'s grasps q [K,22], R [K,3,3], T [K,3] (mesh frame)."""
        from touchgrasp.quality.metrics import grasp_metrics

        bi, task = self.ds.items[item]
        q, R, T = (torch.as_tensor(x).detach().float().cpu().numpy() for x in (q, R, T))
        return grasp_metrics(q, R, T, self.ds.banks[bi].annotation, task, model=self.hand,
                             device=str(self.device), sdf=self.sdf[bi],
                             contacts_per_part=self.contacts_per_part)  # fmt: skip


def check_contacts(contacts_per_part, writes_sets: bool) -> int:
    """Refuse a ``contacts_per_part`` that is not a whole number >= 1, or other than the protocol's
    1 where grasp sets are written (they carry the protocol's metrics), before any work."""
    k = check_count(contacts_per_part, "contacts_per_part (--contacts-per-part)")
    if k != 1 and writes_sets:
        raise TouchgraspError(f"--contacts-per-part {k}: the grasp sets of --grasps-out carry the protocol's metrics, "
                              "one contact a part; write them from an evaluation without it")
    return k


def diversity(q, R, T) -> dict[str, float]:
    """Mean pairwise differences of K grasps of one input: q [K,22], R [K,3,3], T [K,3]."""
    K = q.shape[0]
    if K < 2:
        return {"rot_deg": 0.0, "trans_cm": 0.0, "joint_rms": 0.0}
    iu = torch.triu_indices(K, K, 1)
    Ri, Rj = R[iu[0]], R[iu[1]]
    tr = (Ri.transpose(-1, -2) @ Rj).diagonal(dim1=-2, dim2=-1).sum(-1)
    ang = torch.acos(((tr - 1) / 2).clamp(-1, 1)) * (180 / math.pi)
    dt = (T[iu[0]] - T[iu[1]]).norm(dim=-1) * 100
    dq = (q[iu[0]] - q[iu[1]]).square().mean(-1).sqrt()
    return {"rot_deg": float(ang.mean()), "trans_cm": float(dt.mean()), "joint_rms": float(dq.mean())}


def summarise(per: dict[str, list]) -> dict[str, float]:
    """``quality.metrics.summarize`` of the concatenated per-grasp metrics, plus this report's
    own figures (module docstring)."""
    from touchgrasp.quality.metrics import summarize

    cat = {k: np.concatenate([np.asarray(x, dtype=np.float64) for x in v]) for k, v in per.items()}
    out = summarize(cat)
    qm = cat["qm"]
    known = qm[~np.isnan(qm)]  # over the grasps with an ε, as summarize's rate and mean
    out["mean_qm_clipped"] = float(np.clip(known, 0, None).mean()) if known.size else float("nan")
    out["grasps"] = int(len(qm))
    out["qm_pos"] = out["qm_positive_rate"]
    out["code_satisfaction"] = out["mean_code_satisfaction"]
    return out


def evaluate_grasp(
    checkpoint,
    split: str = "test",
    *,
    observation: str | None = None,
    seg_checkpoint=None,
    device: str = "cpu",
    seed: int = 0,
    annotations=None,
    views=None,
    max_objects: int = 0,
    batch_size: int = 16,
    quiet: bool = False,
    refine_steps: int = 0,
    optimise_steps: int = 0,
    grasps_out=None,
    overwrite: bool = False,
    source=None,
    pick: str | None = None,
    draws: int = 1,
    inputs: int = 1,
    squeeze: float | None = PLANNER_SQUEEZE,
    clear_mm: float | None = None,
    jitter_mm: float | None = None,
    pick_model=None,
    contacts_per_part: int = 1,
) -> dict:
    """Table-1 metrics of a grasp checkpoint on a split (optionally with predicted codes, and
    with ``refine_steps`` of test-time refinement on the losses, or handed to the synthesis
    optimiser for ``optimise_steps`` as its starts: the planner "network+optimise", whose first
    grasp per item is then the optimiser's first, valid ones by energy). Data: ``annotations`` when
    given, else ``source`` ("bundled", a folder, a cloud bundle), else the training run's
    source. ``pick``: the rule that orders each item's K grasps (touchgrasp.models.pick; default
    None: ``learned`` where it was confirmed, unrefined hypotheses cleared at 1 mm
    (PLANNER_CLEAR_MM) of one input of clean clouds
    (``jitter_mm=0``) with the annotation's codes, of an observation with a shipped model
    (ranker.SHIPPED_FILES) and a network the model can read, as the network planner picks them;
    else ``score``; ``report["pick"]`` says which); the
    report's ``top1`` is that rule's first grasp per item, and ``top1_by`` holds the first grasp of
    every rule that applies (``score`` only with a score head). ``draws``: separate inputs per item, each
    a fresh rotation about gravity, point sample (and view) of the same object (the dataset's
    epochs 0 … draws-1; draw 0 is the single-draw evaluation), all pooled, so that the top-1
    rates rest on items x draws grasps. ``inputs``: each draw of an item is that many inputs
    (the epochs d·inputs … d·inputs + inputs-1) whose hypotheses are pooled before the pick, K
    per input (test-time augmentation: each rule picks among inputs x K). ``grasps_out``: a folder that
    receives one grasp set per item, ``<object>__<task>.npz``, for the simulation toolkit
    (``touchgrasp evaluate``) to measure SAPIEN success on; existing ones are replaced only
    with ``overwrite``; each set carries the network planner's pre-grasp and squeeze
    (``squeeze``: touchgrasp.sim.closing.squeeze_targets; None leaves them to the simulation
    protocol), as touchgrasp predict's sets do (predict also clears its grasps by default; here
    clearing is off unless asked for). ``clear_mm``: every hypothesis is first moved out
    of the item's input cloud to within that depth (touchgrasp.models.clearance, the network
    planner's step before execution), and everything reported is of the cleared grasps (the
    label ``+clear``); the order of the pick rules is the one of the network's own grasps, except
    for ``learned`` (touchgrasp.models.ranker), which is fitted on cleared hypotheses: it orders
    them after clearing, and only with ``clear_mm`` and one input; its values (``pick_<feature>``)
    are then stored with each hypothesis in the ``grasps_out`` sets, to fit it anew.
    ``pick_model``: the learned pick's model file (default: the shipped one of the observation);
    it must be fitted on the evaluation's observation.
    ``jitter_mm``: the std of the Gaussian noise added to each input point, in millimetres; None
    keeps the training config's ``data.jitter`` (2 mm for the shipped configs), as every table of
    docs/benchmarks.md was made; 0 gives the clean clouds touchgrasp predict feeds. Only the
    network's input (and what is computed on it: the cloud pick rules, clearing) sees it; the
    metrics are always on the mesh. The report records it (``input_jitter_mm``).
    ``contacts_per_part``: the contacts of each hand part kept for ε (``qm``), the nearest first;
    1, the protocol's, is what every table and target is read with. More, up to the model's 12
    candidates a part, model a link lying on the surface as several contact points, not one, and
    raise ε (its hull only grows); the hull costs ~6x the time at 4 (docs/evaluation.md).
    Recorded as ``qm_contacts_per_part``; the ``grasps_out`` sets always carry the protocol's
    metrics, so it is refused with them."""
    from tqdm import tqdm

    from touchgrasp.models.predict import network_method
    from touchgrasp.models.train import model_from_checkpoint, pick_device

    if int(draws) < 1 or int(inputs) < 1:
        raise TouchgraspError(f"draws and inputs must be at least 1, found {draws} and {inputs}")
    check_squeeze(squeeze)
    check_clear(clear_mm)
    check_jitter(jitter_mm)
    check_contacts(contacts_per_part, grasps_out is not None)
    if clear_mm is not None and optimise_steps > 0:
        raise TouchgraspError("clearing is a step of the network planner; the optimiser (--optimise) repairs its own grasps")
    from touchgrasp.models.pick import AFTER_CLEARING, PICK_RULES, HypothesisPicker

    # the learned pick reads the cleared hypotheses of one input's cloud (what it was fitted on)
    learned = clear_mm is not None and int(inputs) == 1
    if (pick in AFTER_CLEARING or pick_model is not None) and not learned:
        if optimise_steps > 0:
            raise TouchgraspError("the learned pick (pick rule 'learned', its model) orders the network's cleared "
                                  "hypotheses, not the optimiser's grasps (--optimise)")
        raise TouchgraspError(f"the learned pick (pick rule 'learned', its model) was fitted on cleared hypotheses of "
                              f"one input: give clear_mm (--clear) and one input per draw (found "
                              f"{'inputs ' + str(inputs) if clear_mm is not None else 'no clearing'})")
    from touchgrasp.models.ranker import RankerError, fitted_conditions, load_pick

    learned_model = None
    if learned and pick_model is not None:
        learned_model = load_pick(pick_model)  # a file named on purpose: its errors before the network loads
        if observation is not None:
            learned_model.check_observation(observation)
    dev = pick_device(device)
    model, ck = model_from_checkpoint(checkpoint)
    model.to(dev)
    ds, cfg = _eval_dataset(ck, split, observation, seed, annotations, max_objects, views, source,
                            jitter_mm)
    if learned:
        try:
            # the named model, or the shipped one of these clouds' observation
            learned_model = (learned_model or load_pick(None, cfg["data"]["observation"])).check(
                model, cfg["data"]["observation"])
        except RankerError:
            if pick == "learned" or pick_model is not None:
                raise
            # no model for these clouds or this network: its row is left out, its values are still
            # stored with the sets (to fit one)
            learned_model = None
    if pick is None:
        # the planner's pick: the learned one where it was confirmed (what its models were fitted
        # on, from clean clouds of the observation its model was fitted on), else the score head's
        confirmed = float(cfg["data"]["jitter"]) == 0.0 and fitted_conditions(clear_mm, refine_steps, seg_checkpoint)
        pick = "learned" if learned_model is not None and confirmed else "score"
    if grasps_out is not None:
        # refuse before the work, not after the first batch
        for bi, task in ds.items:
            check_writable(_item_grasps_path(grasps_out, ds.banks[bi].annotation.name, task), overwrite)
    seg = None
    if seg_checkpoint is not None:
        seg, _ = model_from_checkpoint(seg_checkpoint)
        seg.to(dev)
    scorer = GraspScorer(ds, dev, contacts_per_part)
    refine = None
    if refine_steps > 0:
        from touchgrasp.models.losses import GraspObjective

        refine = (GraspObjective(ds, ck["config"]["loss"], dev), int(refine_steps))
    has_score = getattr(model, "scorer", None) is not None
    if pick == "score" and not has_score:
        pick_rules = [r for r in PICK_RULES if r != "score"]  # the order stays the network's: no head
    else:
        pick_rules = [r for r in PICK_RULES if r != "score" or has_score]
    if learned_model is None:
        pick_rules = [r for r in pick_rules if r not in AFTER_CLEARING]
    # the rules of the raw hypotheses order them before clearing; the learned one after it
    picker = HypothesisPicker("score" if pick in AFTER_CLEARING else pick, dev)
    also = [HypothesisPicker(r, dev) for r in pick_rules if r != picker.rule and r not in AFTER_CLEARING]
    clearing = None
    if clear_mm is not None:
        from touchgrasp.hand.model import HandModel
        from touchgrasp.hand.solid import HandSolid

        hand = HandModel.shadow(device=dev)  # the default 1,024 samples, as the step was confirmed with
        clearing = (hand, HandSolid(hand))
    per: dict[str, list] = {}
    method = network_method(seg is not None, refine_steps, clear_mm, optimise_steps)  # of the --grasps-out sets
    provenance = None
    if grasps_out is not None:
        provenance = network_provenance(model, checkpoint, cfg["data"]["observation"], float(cfg["data"]["jitter"]) * 1000.0,
                                    seg is not None)
    if optimise_steps > 0:
        pick_rules = ["optimiser"]  # its own order (valid first, then by energy) decides
    top: dict[str, dict[str, list]] = {r: {} for r in pick_rules}  # each rule's first grasp per item
    div: list[dict] = []
    item = 0
    for draw, group in tqdm(list(_draws(ds, batch_size, int(draws), int(inputs))), desc=f"eval {split}",
                            disable=quiet, leave=False):
        group = [{k: v.to(dev) for k, v in b.items()} for b in group]
        batch = group[0]
        touch = None
        if seg is not None:
            touch = [predicted_touch(seg, b) for b in group]
        q, R, T, values = predict_hypotheses(model, group, touch, refine, picker, also)
        features = None
        if clearing is not None:
            q, T, _ = clear_network_grasps(group, q, R, T, clear_mm, *clearing)
        if learned:
            q, R, T, values, features = _pick_after_clearing(learned_model, clearing, batch,
                                                             None if touch is None else touch[0],
                                                             q, R, T, values, pick == "learned")
        if optimise_steps > 0:
            q, R, T = _optimise_batch(ds, batch, q, R, T, int(optimise_steps), seed, dev)
            values = {"optimiser": torch.arange(q.shape[1], device=q.device).expand(q.shape[:2])}
            values["score"] = values["optimiser"]
        for b in range(q.shape[0]):
            ii = int(batch["item_index"][b])
            m = scorer.score(ii, q[b], R[b], T[b])
            for k, v in m.items():
                per.setdefault(k, []).append(v)
            for r in top:
                # the rule's first, ties in the score head's order (as the order returned)
                j = int(picker.order(values[r][b : b + 1], values["score"][b : b + 1])[0, 0])
                for k, v in m.items():
                    top[r].setdefault(k, []).append(np.asarray(v)[j : j + 1])
            if grasps_out is not None and draw == 0:
                if features is not None:  # each hypothesis's learned-pick values, for fitting it anew
                    from touchgrasp.models.ranker import FEATURES

                    m = dict(m, **{f"pick_{f}": features[b, :, i] for i, f in enumerate(FEATURES)})
                _write_item_grasps(grasps_out, ds, ii, q[b], R[b], T[b], m, overwrite, method, seed,
                                   "" if annotations is not None else cfg["data"]["source"], squeeze, provenance)
            div.append(diversity(q[b].cpu(), R[b].cpu(), T[b].cpu()))
            item += 1
    summary = summarise(per)
    summary.update({f"diversity_{k}": float(np.mean([d[k] for d in div])) for k in div[0]})
    report = {
        "checkpoint": str(checkpoint), "split": split, "observation": cfg["data"]["observation"],
        "codes": ("predicted" if seg is not None else "ground truth") + (f" +refine {refine_steps}" if refine_steps else "")
        + (f" +optimise {optimise_steps}" if optimise_steps else "") + (f" +clear {clear_mm:g} mm" if clear_mm is not None else ""),
        "items": item // int(draws), "draws": int(draws), "inputs": int(inputs),
        "input_jitter_mm": float(cfg["data"]["jitter"]) * 1000.0,
        "hypotheses": int(q.shape[1]), "config": ck["config"]["name"], "metrics": summary,
        "qm_contacts_per_part": int(contacts_per_part),
    }
    # one grasp per item, as the seed's Table 1: the first hypothesis by each pick rule
    report["top1_by"] = {r: summarise(t) for r, t in top.items()}
    first = "optimiser" if optimise_steps > 0 else pick
    if first in report["top1_by"]:
        report["pick"] = first
        report["top1"] = report["top1_by"][first]
    return report


def _optimise_batch(ds, batch: dict, q, R, T, steps: int, seed: int, dev):
    """Each item's K grasps (mesh frame) after ``steps`` of the synthesis optimiser started from
    them, in the optimiser's order (valid first, then by energy), as [B,K,...] tensors."""
    from touchgrasp.synthesis import synthesize

    out = []
    for b in range(q.shape[0]):
        bi, task = ds.items[int(batch["item_index"][b])]
        init = tuple(x[b].detach().float().cpu().numpy() for x in (q, R, T))
        gs = synthesize(ds.banks[bi].annotation, task, steps=steps, seed=seed, device=str(dev), init=init)
        out.append([torch.as_tensor(x, dtype=torch.float32, device=q.device) for x in (gs.q, gs.R, gs.T)])
    return tuple(torch.stack(x) for x in zip(*out))


def _pick_after_clearing(model, clearing, batch: dict, touch, q, R, T, values: dict, first: bool):
    """The cleared hypotheses [B,K] with the learned rule's values added (``model``, a
    ranker.LearnedPick, or None for none), computed on them and on the input cloud mapped to the
    mesh frame with the touch bits the network was fed (None: the batch's), in its order when ``first`` (the
    evaluation's pick); and their FEATURES [B,K,F] in the order returned. ``clearing``: the
    clearing's (hand, solid)."""
    from touchgrasp.models.pick import reorder
    from touchgrasp.models.ranker import batch_features

    X = batch_features(batch, touch, q, R, T, values["score"], *clearing)
    if model is None:
        return q, R, T, values, X
    values = dict(values, learned=-torch.as_tensor(model.utility(X), dtype=torch.float32, device=q.device))
    if not first:
        return q, R, T, values, X
    # ties in the score head's order, as every rule's
    first_by_score = torch.sort(values["score"], dim=1, stable=True).indices
    order = first_by_score.gather(1, torch.sort(values["learned"].gather(1, first_by_score), dim=1, stable=True).indices)
    out = reorder({"q": q, "R": R, "T": T, **values}, order)
    X = np.take_along_axis(X, order.cpu().numpy()[..., None], 1)
    return out.pop("q"), out.pop("R"), out.pop("T"), out, X


def _item_grasps_path(folder, name: str, task: str) -> Path:
    return Path(folder) / f"{name}__{task}.npz"


def network_provenance(model, checkpoint, observation: str, jitter_mm: float, seg: bool) -> dict[str, str]:
    """What a network planner's grasp set records of its making (GraspSet.provenance): the clouds'
    ``observation``, the grasp network (``network``, as named, ``shipped``, or the config of a
    checkpoint passed as read, and ``network_sha256``,
    ranker.network_fingerprint), the ``input_jitter_mm`` of its input and whose ``codes`` it
    was fed (``annotation`` or ``segmentation``); what the learned pick's fit checks the sets by."""
    from touchgrasp.models.ranker import network_fingerprint

    if checkpoint is None:
        name = "shipped"
    elif isinstance(checkpoint, dict):  # read by the caller (stable_bank's network mode): its config names it
        name = f"a checkpoint of config {checkpoint.get('config', {}).get('name', '?')}"
    else:
        name = str(checkpoint)
    return {"observation": str(observation), "network": name,
            "network_sha256": network_fingerprint(model), "input_jitter_mm": f"{float(jitter_mm):g}",
            "codes": "segmentation" if seg else "annotation"}


def _write_item_grasps(folder, ds, item: int, q, R, T, metrics: dict, overwrite: bool, method: str, seed: int,
                       source="", squeeze: float | None = None, provenance: dict | None = None) -> None:
    """One item's grasps as a grasp set; it names the object's annotation file when the data
    ``source`` has one, so that ``touchgrasp evaluate`` finds the object with no flags, and
    carries the planner's pre-grasp and squeeze (touchgrasp.sim.closing.squeeze_targets) and
    ``provenance`` (network_provenance)."""
    from touchgrasp.grasps import GraspSet
    from touchgrasp.hand.description import FINGER_JOINT_NAMES
    from touchgrasp.models.data import annotation_file
    from touchgrasp.shapes import PROVENANCE_KEY, shape_signature

    bi, task = ds.items[item]
    ann = ds.banks[bi].annotation
    codes = ann.tasks[task].codes
    q_pre, q_sq = squeeze_targets(FINGER_JOINT_NAMES, q.cpu().numpy(), squeeze)
    gs = GraspSet(
        object=ann.name, task=task, code=max(codes, key=lambda c: bin(int(c)).count("1")),
        annotation=annotation_file(source, ann.name) if source else "",
        joint_names=list(FINGER_JOINT_NAMES), q=q.cpu().numpy(), R=R.cpu().numpy(), T=T.cpu().numpy(),
        q_pregrasp=q_pre, q_squeeze=q_sq,
        method=method, seed=seed, metrics={k: np.asarray(v, dtype=np.float64) for k, v in metrics.items()},
        # the shape planned on, which the executing stages check (touchgrasp.shapes)
        provenance={**(provenance or {}), PROVENANCE_KEY: shape_signature(ann.vertices, ann.faces)},
    )
    gs.save(_item_grasps_path(folder, ann.name, task), overwrite=overwrite)


@torch.no_grad()
def predicted_touch(seg, batch: dict) -> torch.Tensor:
    cat = batch["category"] if seg.num_categories else None
    out = seg(batch["points"], batch["normals"], category=cat)
    return (out["code_logits"][..., :16] > 0).float()


@torch.no_grad()
def evaluate_seg(checkpoint, split: str = "test", *, observation=None, device="cpu", seed=0, annotations=None,
                 views=None, max_objects: int = 0, batch_size: int = 16, quiet: bool = False, source=None,
                 jitter_mm: float | None = None) -> dict:
    """Per-point area and code accuracy of a segmentation checkpoint on a split; ``jitter_mm`` as
    in ``evaluate_grasp``."""
    from touchgrasp.models.train import model_from_checkpoint, pick_device

    dev = pick_device(device)
    model, ck = model_from_checkpoint(checkpoint)
    model.to(dev)
    ds, cfg = _eval_dataset(ck, split, observation, seed, annotations, max_objects, views, source, jitter_mm)
    A = len(ck["meta"]["area_vocab"])
    inter, union = np.zeros(A), np.zeros(A)
    correct = total = 0
    bit_correct = np.zeros(20)
    all_bits = 0
    for batch in _loader(ds, batch_size):
        batch = {k: v.to(dev) for k, v in batch.items()}
        cat = batch["category"] if model.num_categories else None
        out = model(batch["points"], batch["normals"], category=cat)
        pred = out["area_logits"].argmax(-1).cpu().numpy().reshape(-1)
        gt = batch["area"].cpu().numpy().reshape(-1)
        correct += int((pred == gt).sum())
        total += gt.size
        for a in range(A):
            inter[a] += np.sum((pred == a) & (gt == a))
            union[a] += np.sum((pred == a) | (gt == a))
        bits = (out["code_logits"] > 0).cpu().numpy().reshape(-1, 20)
        gbits = batch["codes"].cpu().numpy().reshape(-1, 20) > 0.5
        bit_correct += (bits == gbits).sum(0)
        all_bits += int((bits == gbits).all(1).sum())
    present = union > 0
    return {
        "checkpoint": str(checkpoint), "split": split, "observation": cfg["data"]["observation"],
        "category_input": bool(model.num_categories), "config": ck["config"]["name"],
        "input_jitter_mm": float(cfg["data"]["jitter"]) * 1000.0,
        "metrics": {
            "point_accuracy": correct / max(total, 1),
            "area_miou": float((inter[present] / union[present]).mean()) if present.any() else 0.0,
            "code_bit_accuracy": float(bit_correct.mean() / max(total, 1)),
            "code_exact_accuracy": all_bits / max(total, 1),
        },
    }


# the rows of each pick rule's first grasp per item
PICK_LABELS = {"score": "own top-1", "attraction": "top-1 by cloud attraction", "qm": "top-1 by cloud QM",
               "closing": "top-1 by cloud closure, then attraction", "learned": "top-1 by the learned pick",
               "optimiser": "optimiser's top-1"}


def report_markdown(reports: list[dict]) -> str:
    """One markdown table per kind of report (grasp: Table 1 + functional metrics; seg)."""
    lines: list[str] = []
    grasp = [r for r in reports if "mean_doc_cm" in r["metrics"]]
    seg = [r for r in reports if "point_accuracy" in r["metrics"]]
    if grasp:
        lines += [
            "| config | split | observation | codes | grasps | Mean DoC (cm) | QM>0 | mean QM | mean QM (≥ 0) | code sat. | wrong contact | penetration (mm) | pen. ≤ 1 mm | div. rot (°) | div. trans (cm) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in grasp:
            rows = [(r["codes"], r["metrics"])]
            # reports written before the pick rules have ``top1`` (the score head's) only
            for rule, m in r.get("top1_by", {"score": r["top1"]} if "top1" in r else {}).items():
                rows.append((f"{r['codes']}, {PICK_LABELS[rule]}", m))
            for codes, m in rows:
                div = (f"{m['diversity_rot_deg']:.1f} | {m['diversity_trans_cm']:.2f}"
                       if "diversity_rot_deg" in m else "— | —")
                obs = r["observation"] + (f" x{r['draws']} draws" if r.get("draws", 1) > 1 else "")
                obs += f", {r['inputs']} inputs pooled" if r.get("inputs", 1) > 1 else ""
                # reports written before the input jitter was recorded carry the config's (2 mm)
                obs += f", jitter {r['input_jitter_mm']:g} mm" if "input_jitter_mm" in r else ""
                # reports written before it was recorded: the protocol's one contact a part
                cpp = r.get("qm_contacts_per_part", 1)
                obs += f", QM of {cpp} contacts a part" if cpp != 1 else ""
                lines.append(
                    f"| {r['config']} | {r['split']} | {obs} | {codes} | {m['grasps']} | "
                    f"{m['mean_doc_cm']:.3f} | {100 * m['qm_positive_rate']:.1f}% | {m['mean_qm']:.4f} | "
                    f"{m['mean_qm_clipped']:.4f} | {100 * m['mean_code_satisfaction']:.1f}% | "
                    f"{100 * m['wrong_contact_rate']:.1f}% | "
                    f"{m['mean_penetration_mm']:.2f} | {100 * m['penetration_le_1mm_rate']:.1f}% | {div} |"
                )
    if seg:
        if lines:
            lines.append("")
        lines += [
            "| config | split | observation | category given | point acc. | area mIoU | code bit acc. | code exact |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in seg:
            m = r["metrics"]
            lines.append(
                f"| {r['config']} | {r['split']} | {r['observation']}"
                + (f", jitter {r['input_jitter_mm']:g} mm" if "input_jitter_mm" in r else "")
                + f" | {'yes' if r['category_input'] else 'no'} | "
                f"{100 * m['point_accuracy']:.1f}% | {m['area_miou']:.3f} | {100 * m['code_bit_accuracy']:.1f}% | "
                f"{100 * m['code_exact_accuracy']:.1f}% |"
            )
    return "\n".join(lines) + "\n"


def report_paths(out: str | os.PathLike, overwrite: bool = False) -> tuple[Path, Path]:
    """(``out``.md, ``out``.json) for ``out`` without suffix or with either, refused as
    check_writable refuses them: callers check before the evaluation, not after it."""
    base = Path(out)
    if base.suffix in (".md", ".json"):
        base = base.with_suffix("")
    md, js = base.with_suffix(".md"), base.with_suffix(".json")
    for p in (md, js):
        check_writable(p, overwrite)
    return md, js


def write_reports(reports: list[dict], out: str | os.PathLike, overwrite: bool = False) -> tuple[Path, Path]:
    """``out``.md and ``out``.json (``out`` without suffix, or with either suffix)."""
    md, js = report_paths(out, overwrite)
    write_text_atomic(md, report_markdown(reports), overwrite=overwrite)
    write_text_atomic(js, json.dumps(reports, indent=1) + "\n", overwrite=overwrite)
    return md, js


def main(argv: list[str] | None = None) -> None:
    """``python -m touchgrasp.models.evaluate --grasp RUN [--seg RUN] -o REPORT``: every table at once.

    Grasp network on each split x observation with ground-truth codes; with ``--seg`` also the
    segmentation network on each observation of the last split and the end-to-end rows (grasp
    network fed the predicted codes). One REPORT.md and REPORT.json.
    """
    import argparse

    from touchgrasp.models.pick import AFTER_CLEARING, PICK_RULES

    ap = argparse.ArgumentParser(description="Evaluate the grasp (and segmentation) networks; markdown + JSON.")
    ap.add_argument("--grasp", required=True, help="grasp checkpoint, run folder or weights file")
    ap.add_argument("--seg", default=None, help="segmentation checkpoint, run folder or weights file")
    ap.add_argument("--splits", default="train,test")
    ap.add_argument("--observations", default="full,partial")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--max-objects", type=int, default=0)
    ap.add_argument("--refine", type=int, default=0, help="also report the grasps after N refinement steps")
    ap.add_argument("--optimise", type=int, default=0,
                    help="also report the grasps after N steps of the synthesis optimiser (network+optimise); "
                         "with --grasps-out its sets go to GRASPS_OUT/optimiseN")
    ap.add_argument("--clear", type=float, default=None,
                    help="also report the grasps cleared out of the input cloud to within MM (the network planner's "
                         "step); with --grasps-out their sets go to GRASPS_OUT/clearMMmm")
    ap.add_argument("--grasps-out", default=None, help="write the test-split grasps (full clouds, ground-truth codes) as grasp sets here")
    ap.add_argument("--seed", type=int, default=0)
    # the rows of the raw network cannot take a rule of cleared hypotheses; the --clear rows report
    # the learned pick's top-1 whatever the order
    ap.add_argument("--pick", default=None, choices=[r for r in PICK_RULES if r not in AFTER_CLEARING],
                    help="how each item's K grasps are ordered (and --grasps-out written); every rule's top-1 row is "
                         "reported (the learned pick's in the --clear rows). Default: the learned pick in the --clear "
                         "rows with --jitter 0, on each observation with a shipped model that can read the network "
                         "(full and partial), the score head's elsewhere")
    ap.add_argument("--draws", type=int, default=1,
                    help="separate inputs per item (fresh rotation and sample each), each picked from on its own, their rates pooled: steadier top-1 rates")
    ap.add_argument("--inputs", type=int, default=1,
                    help="test-time augmentation: each draw of an item is N inputs whose hypotheses are pooled before the pick")
    ap.add_argument("--data", default=None,
                    help="data source: bundled, a folder of annotations or a cloud bundle (default: the run's own)")
    add_squeeze_arguments(ap, "the q_squeeze of the --grasps-out sets, rad along the closing direction (touchgrasp predict's)")
    ap.add_argument("--jitter", type=float, default=None,
                    help="std of the noise on each input point, mm (default: the training config's data.jitter, as "
                         "every table of docs/benchmarks.md; 0: the clean clouds touchgrasp predict feeds)")
    ap.add_argument("--contacts-per-part", type=int, default=1,
                    help="contacts of each hand part kept for QM, the nearest first (default 1, the protocol's and "
                         "every table's; more model a link lying on the surface as several points; not with --grasps-out)")
    ap.add_argument("-o", "--out", required=True)
    ap.add_argument("--force", action="store_true")
    a = ap.parse_args(argv)
    try:  # refused before the first row, not at the row that writes sets
        check_contacts(a.contacts_per_part, a.grasps_out is not None)
    except TouchgraspError as e:
        ap.error(str(e))
    squeeze = squeeze_argument(a)
    splits, obs = a.splits.split(","), a.observations.split(",")
    # what every row shares: the data, its draws and inputs, and the pick
    common = dict(device=a.device, seed=a.seed, max_objects=a.max_objects, quiet=True, source=a.data, pick=a.pick,
                  draws=a.draws, inputs=a.inputs, jitter_mm=a.jitter, contacts_per_part=a.contacts_per_part)
    reports = []
    try:
        for split in splits:
            for o in obs:
                gout = a.grasps_out if (a.grasps_out and split == splits[-1] and o == obs[0]) else None
                reports.append(evaluate_grasp(a.grasp, split, observation=o, grasps_out=gout, overwrite=a.force,
                                              squeeze=squeeze, **common))
                print(report_markdown(reports[-1:]), flush=True)
                if a.refine:
                    reports.append(evaluate_grasp(a.grasp, split, observation=o, refine_steps=a.refine, **common))
                    print(report_markdown(reports[-1:]), flush=True)
                # the planner's steps in rows of their own, their sets beside the raw network's
                steps = ([(f"clear{a.clear:g}mm", {"clear_mm": a.clear})] if a.clear is not None else []) + (
                    [(f"optimise{a.optimise}", {"optimise_steps": a.optimise})] if a.optimise > 0 else [])
                for sub, kw in steps:
                    reports.append(evaluate_grasp(a.grasp, split, observation=o, grasps_out=gout and Path(gout) / sub,
                                                  overwrite=a.force, squeeze=squeeze, **common, **kw))
                    print(report_markdown(reports[-1:]), flush=True)
        if a.seg:
            seg_common = {k: v for k, v in common.items() if k not in ("pick", "draws", "inputs", "contacts_per_part")}
            for o in obs:
                reports.append(evaluate_seg(a.seg, splits[-1], observation=o, **seg_common))
                reports.append(evaluate_grasp(a.grasp, splits[-1], observation=o, seg_checkpoint=a.seg, **common))
                print(report_markdown(reports[-2:]), flush=True)
        md, js = write_reports(reports, a.out, overwrite=a.force)
    except TouchgraspError as e:
        raise SystemExit(f"error: {e}") from None
    print(report_markdown(reports))
    print(f"wrote {md} and {js}")


if __name__ == "__main__":
    main()
