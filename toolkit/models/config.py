"""Training configurations: YAML files, bundled by name (toolkit/models/configs/) or given by path.

A config is a nested dict merged over DEFAULTS, so a file only states what it changes. Unknown
keys are errors (a typo must not silently train the wrong model). ``base: NAME`` lays another
config (a file beside this one, else a bundled name) under the file, so a variant states only
what it changes from its recipe: sections merge key by key, values and ``backbone_args``
replace; the loaded config is the resolved dict, without ``base``.
"""
from __future__ import annotations

import copy
import os
from pathlib import Path

import yaml

from touchgrasp.errors import TouchgraspError

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


class ConfigError(TouchgraspError, ValueError):
    """A training config that is missing, malformed or names unknown keys."""


DEFAULTS: dict = {
    "name": "unnamed",
    "model": {
        "kind": "grasp",  # grasp | seg
        "backbone": "kpconv",  # kpconv | pointnet2
        "backbone_args": {},
        "hypotheses": 8,  # K grasps per (object, code) for the best-of-K term
        "hidden": 256,
        "use_normals": True,
        "canonical_z": False,  # grasp: work in the frame that turns the coded area to +X (grasp_net)
        "score_head": False,  # grasp: also score the K hypotheses (the network's own pick first)
        "category_input": False,  # seg: category one-hot given to the network
    },
    "data": {
        "source": "bundled",  # "bundled" or a folder of annotation USD files
        "max_objects": 0,  # 0 = all objects of the split
        "num_points": 2048,
        "observation": "full",  # full | partial | mixed
        "partial_views": 6,  # rendered viewpoints per object (built once per run, or read from a bundle)
        "rotate_z": True,
        "jitter": 0.002,  # metres, std of per-point noise
        "samples_per_epoch": 0,  # 0 = one sample per (object, task)
        "workers": 0,
        "cache": True,
    },
    "train": {
        "epochs": 40,
        "batch_size": 32,
        "lr": 1.0e-3,
        "weight_decay": 1.0e-4,
        "warmup_epochs": 1,
        "grad_clip": 1.0,
        "amp": True,  # CUDA only
        "stage1_epochs": 0,  # pre-training epochs on the grasp banks (needs a bank folder below)
        "stage1_fraction": 0.0,  # > 0: stage 1 is this share of the planned epochs (after the time budget)
        "stable_grasps": "",  # folder of <object>.npz stable GraspSets for stage 1
        "functional_grasps": "",  # folder of <object>__<task>.npz functional GraspSets (before stable)
        "best_of_k_weight": 0.9,  # weight of the best hypothesis; the rest share 1 - this
        "time_budget_min": 0.0,  # > 0: plan the epochs to fit, re-planned after every epoch (and the schedule)
        # a checkpoint, run folder or weights file whose network (same model config) this run starts
        # from, with a fresh optimiser and schedule: fine-tuning; "" = random initialisation
        "init": "",
    },
    "loss": {
        "attraction": 1.0,
        "repulsion": 1.0,
        "angle": 0.1,
        "self_collision": 1.0,
        "penetration": 10.0,
        "contact": 0.0,  # asked parts: nearest contact candidate to the surface (what QM counts)
        "force_closure": 0.0,  # DexGraspNet's ||G n|| over those contacts (off: see docs/models.md)
        # object surface samples inside the hand's collision primitives: Σ depth (metres), the
        # penetration's other side (a thin part inside a finger); 0 = off (docs/models.md)
        "object_penetration": 0.0,
        "object_penetration_samples": 512,  # those samples per object
        "object_penetration_margin": 0.0,  # metres of that depth that are free (contact, not swallowing)
        "score": 0.1,  # score head: cross-entropy of its pick against the lowest-loss hypothesis
        # the loss that names that hypothesis: "total" (every weighted term, with the regression)
        # or one of the seed's terms, e.g. "attraction" (docs/models.md, "Picking a hypothesis")
        "score_target": "total",
        "regression": 1.0,  # stage 1: distance to the nearest grasp of the item's bank
        # stage 2: weight of that regression kept as an anchor to the banks' on-target grasps
        # (0 = the seed's losses only); needs train.functional_grasps or train.stable_grasps
        "regression_stage2": 0.0,
        "repulsion_margin": 0.01,  # metres: non-coded parts kept this far from coded areas
        # metres; > 0: surface samples the node grid proves deeper take its trilinear depth
        # (LossConfig.penetration_approximate_beyond, docs/kernels.md); 0: every depth exact
        "penetration_approximate_beyond": 0.0,
        "diversity": 0.0,
    },
}


# the semantic loss terms computed for every grasp in every stage (and their weighted total):
# what the score head's target (loss.score_target) and predict's ranking (--rank-by) can use
LOSS_TERMS = ("total", "attraction", "repulsion", "angle", "self_collision", "penetration")
# predict's orders (--rank-by): a loss term, or ``qm``, the force-closure ε on the annotation's mesh
RANK_TERMS = (*LOSS_TERMS, "qm")


def _merge(base: dict, over: dict, where: str) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k not in base:
            raise ConfigError(f"{where}: unknown key {k!r}; known: {', '.join(base)}")
        if isinstance(base[k], dict) and k != "backbone_args":
            if not isinstance(v, dict):
                raise ConfigError(f"{where}: {k!r} must be a mapping")
            out[k] = _merge(base[k], v, f"{where}.{k}")
        elif isinstance(v, dict) and k != "backbone_args":
            raise ConfigError(f"{where}: {k!r} is a value, not a section")
        else:
            out[k] = copy.deepcopy(v)
    return out


def bundled_names() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def resolve(name_or_path: str | os.PathLike) -> Path:
    """A config file: the path itself when it exists, else the bundled config of that name."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    cand = CONFIG_DIR / (p.name if p.suffix == ".yaml" else p.name + ".yaml")
    if cand.is_file():
        return cand
    raise ConfigError(
        f"{name_or_path}: no such config file and no bundled config of that name; "
        f"bundled: {', '.join(bundled_names())}"
    )


def _read(path: Path, chain: tuple[Path, ...] = ()) -> dict:
    """A config file merged over DEFAULTS, or over its ``base`` (a config it changes: a file
    beside it or a bundled name, itself read this way), not yet validated."""
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: a config is a YAML mapping")
    base = raw.pop("base", None)
    if base is None:
        return _merge(DEFAULTS, raw, str(path))
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{path}: base must be a config name or file, found {base!r}")
    beside = path.parent / (base if base.endswith(".yaml") else base + ".yaml")
    try:
        bpath = (beside if beside.is_file() else resolve(base)).resolve()
    except ConfigError as e:
        raise ConfigError(f"{path}: base {base!r}: {e}") from None
    if bpath in chain or bpath == path.resolve():
        raise ConfigError(f"{path}: base {base!r} leads back to itself ({' -> '.join(p.name for p in (*chain, path.resolve(), bpath))})")
    return _merge(_read(bpath, (*chain, path.resolve())), raw, str(path))


def load_config(name_or_path: str | os.PathLike, overrides: dict | None = None) -> dict:
    path = resolve(name_or_path)
    cfg = _read(path)
    if overrides:
        cfg = _merge(cfg, overrides, f"{path} (overrides)")
    validate(cfg, str(path))
    return cfg


def with_defaults(cfg: dict) -> dict:
    """A stored (complete) config with the keys added since at their defaults; not validated
    again, so a stored run loads as it was made."""
    return _merge(DEFAULTS, cfg, "stored config")


def from_dict(raw: dict, where: str = "config") -> dict:
    cfg = _merge(DEFAULTS, raw, where)
    validate(cfg, where)
    return cfg


def model_differences(theirs: dict, ours: dict) -> list[str]:
    """The keys in which two configs' ``model`` sections differ (sorted): where a checkpoint's
    weights are another network than a config (or another checkpoint) describes."""
    a, b = theirs["model"], ours["model"]
    return [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def validate(cfg: dict, where: str) -> None:
    m, d, t = cfg["model"], cfg["data"], cfg["train"]
    if m["kind"] not in ("grasp", "seg"):
        raise ConfigError(f"{where}: model.kind must be grasp or seg, found {m['kind']!r}")
    if m["backbone"] not in ("kpconv", "pointnet2"):
        raise ConfigError(f"{where}: model.backbone must be kpconv or pointnet2, found {m['backbone']!r}")
    if d["observation"] not in ("full", "partial", "mixed"):
        raise ConfigError(f"{where}: data.observation must be full, partial or mixed")
    for key in ("epochs", "batch_size"):
        if int(t[key]) < 1:
            raise ConfigError(f"{where}: train.{key} must be >= 1")
    if int(m["hypotheses"]) < 1:
        raise ConfigError(f"{where}: model.hypotheses must be >= 1")
    if cfg["loss"]["score_target"] not in LOSS_TERMS:
        raise ConfigError(f"{where}: loss.score_target must be one of {', '.join(LOSS_TERMS)}, "
                          f"found {cfg['loss']['score_target']!r}")
    lo = cfg["loss"]
    if float(lo["object_penetration"]) < 0 or int(lo["object_penetration_samples"]) < 1 \
            or float(lo["object_penetration_margin"]) < 0:
        raise ConfigError(f"{where}: loss.object_penetration and loss.object_penetration_margin must be >= 0 "
                          "and loss.object_penetration_samples >= 1")
    if float(cfg["loss"]["penetration_approximate_beyond"]) < 0:
        raise ConfigError(f"{where}: loss.penetration_approximate_beyond must be >= 0 (metres; 0 = exact)")
