"""The learned pick: which of the network planner's cleared hypotheses to execute, from the cloud alone.

The hand-written rules of touchgrasp.models.pick each read one value off the input cloud, and none
of them closes much of the gap between the score head's pick and the best hypothesis in simulation
(docs/benchmarks.md, "The evaluation's input noise": once cleared, some hypothesis holds for 87 %
of items, the score head's for 71 %). This rule learns the pick instead: gradient-boosted trees
over eight mesh-free values of each cleared hypothesis (FEATURES), fitted on the SAPIEN outcomes
of development objects (``python -m touchgrasp.models.ranker_fit fit``).

- ``success``: a classifier of the hypothesis's simulated success (the protocol of touchgrasp.sim);
- ``code`` (optional): a regressor of its code satisfaction (the share of the parts the touch
  code asks for that touch their area, measured on the mesh when fitting); the rule's utility is
  then the product, P(success) x predicted code satisfaction, so that a hold that ignores the code
  ranks below one that keeps it.

Every value is computed from what the network was fed (the input cloud with its touch bits) and
the network's own output, so the rule runs where no mesh exists. It was fitted on hypotheses
cleared at the planner's 1 mm (touchgrasp.models.clearance) from clean clouds: it is meant for
those, and the evaluation and predict refuse it without clearing.

Stored model: a safetensors file (``format`` = ``touchgrasp-pick/1``) of each ensemble's node
arrays (``<model>.feature``, ``.threshold``, ``.left``, ``.right``, ``.leaf``, ``.missing_left``,
``.value``, ``.tree_start``, ``.baseline``) with JSON metadata (``features``, ``models``,
``links``, ``training``). The trees are evaluated here in numpy: scikit-learn fits them, and is
not needed to use them. The shipped files are ``toolkit/models/weights/pick.safetensors`` (full
clouds) and ``pick_partial.safetensors`` (single views), each fitted on its observation and used
on it only (``training["observations"]``, SHIPPED_FILES).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch

from touchgrasp.errors import TouchgraspError

FORMAT = "touchgrasp-pick/1"
# the values of one hypothesis, in the stored model's column order (all from the input cloud):
FEATURES = (
    "score",  # the score head's negated log-softmax over the input's K hypotheses (lower: preferred)
    "attraction",  # pick.cloud_attraction (m)
    "qm",  # −ε of pick.cloud_qm (+1 without force closure)
    "penetration",  # pick.cloud_penetration: the deepest hand sample behind the cloud (mm)
    "inside_hand",  # quality.contacts.depth_inside_hand: the deepest cloud point inside the hand's skin (mm)
    "inside_solid",  # the deepest cloud point inside the hand's collision primitives (HandSolid, mm)
    "palm_distance",  # the palm's distance from the cloud's centroid (mm)
    "flexion",  # the mean joint angle of the 22 finger joints (rad)
)
LINKS = ("logistic", "identity")
MODEL_LINKS = {"success": "logistic", "code": "identity"}  # a probability, a predicted share


class RankerError(TouchgraspError, ValueError):
    """A learned pick model that is missing, malformed, or given values it was not fitted on."""


OBSERVATIONS = ("full", "partial")
# the shipped model of each observation where one was confirmed (docs/benchmarks.md, "The learned
# pick" and "The learned pick of single views"); an observation without one has no learned default
SHIPPED_FILES = {"full": "pick.safetensors", "partial": "pick_partial.safetensors"}


def shipped_path(observation: str = "full") -> Path:
    """The shipped model file for clouds of ``observation``; RankerError where none is shipped."""
    from touchgrasp.models.weights import WEIGHTS_DIR

    if observation not in OBSERVATIONS:
        raise RankerError(_other_observation(observation))
    if observation not in SHIPPED_FILES:  # every observation ships one today; kept for a new one
        raise RankerError(f"no learned pick is shipped for {observation!r} clouds (shipped: "
                          f"{', '.join(SHIPPED_FILES)}); fit one with `python -m touchgrasp.models.ranker_fit fit "
                          f"--observation {observation}` and name it")
    return WEIGHTS_DIR / SHIPPED_FILES[observation]


def _other_observation(observation) -> str:
    return (f"{observation!r} clouds: a learned pick is fitted on and used for one of "
            f"{', '.join(OBSERVATIONS)} only (a 'mixed' evaluation has no learned pick)")


def hypothesis_features(q, R, T, score, points, normals, touch, hand=None, solid=None) -> np.ndarray:
    """[B,K,F] FEATURES of grasps q [B,K,22], R [B,K,3,3], T [B,K,3] on their input clouds points,
    normals [B,N,3] (outward) with touch bits [B,N,16], all in one frame; ``score`` [B,K] the score
    rule's values (pick.score_values). ``hand``/``solid``: a HandModel and its HandSolid to reuse
    (default: the shadow hand's, with its 1,024 surface samples, as the model was fitted)."""
    from touchgrasp.hand.solid import HandSolid
    from touchgrasp.models.pick import cloud_attraction, cloud_penetration, cloud_qm
    from touchgrasp.quality.contacts import candidate_points, depth_inside_hand

    if hand is None:
        from touchgrasp.hand.model import HandModel

        hand = HandModel.shadow(device=q.device)
    solid = solid if solid is not None else HandSolid(hand)
    B, K = q.shape[:2]
    if R.shape[:2] != (B, K) or T.shape[:2] != (B, K) or tuple(score.shape) != (B, K) or points.shape[0] != B:
        raise RankerError(f"hypothesis_features: q {tuple(q.shape)}, R {tuple(R.shape)}, T {tuple(T.shape)}, "
                          f"score {tuple(score.shape)} and points {tuple(points.shape)} disagree on [B,K]")
    with torch.no_grad():
        q, R, T = q.float(), R.float(), T.float()
        points, normals, touch = points.float(), normals.float(), touch.float()
        st = hand.forward(q.reshape(B * K, -1), R.reshape(B * K, 3, 3), T.reshape(B * K, 3))
        surf = st.surface_points.reshape(B, K, -1, 3)
        cand, part = candidate_points(hand, st)
        cols = {
            "score": score.float(),
            "attraction": cloud_attraction(st.keypoints.reshape(B, K, -1, 3), points, touch),
            "qm": -torch.as_tensor(cloud_qm(cand.reshape(B, K, -1, 3), part, points, normals), dtype=torch.float32),
            "penetration": cloud_penetration(surf, points, normals) * 1000.0,
            "inside_hand": depth_inside_hand(surf, st.surface_normals.reshape(B, K, -1, 3), points) * 1000.0,
            "inside_solid": solid.depth(st, points.repeat_interleave(K, dim=0)).amax(-1).reshape(B, K) * 1000.0,
            "palm_distance": (T - points.mean(1, keepdim=True)).norm(dim=-1) * 1000.0,
            "flexion": q.mean(-1),
        }
    X = np.stack([cols[f].detach().cpu().double().numpy() for f in FEATURES], -1)
    return sanitise(X)


def batch_features(batch: dict, touch, q, R, T, score, hand=None, solid=None) -> np.ndarray:
    """[B,K,F] FEATURES of grasps q [B,K,22], R, T in the mesh frame (as the evaluation and
    predict clear them) on the input clouds of a collated ``batch`` (one row per input), with the
    touch bits the network was fed (None: the batch's)."""
    from touchgrasp.models.clearance import mesh_frame_cloud

    points, normals = mesh_frame_cloud(batch)
    return hypothesis_features(q, R, T, score, points, normals, batch["touch"] if touch is None else touch, hand, solid)


def fitted_conditions(clear_mm, refine_steps: int, seg_checkpoint) -> bool:
    """Whether hypotheses are of the kind the shipped models were fitted on and confirmed for, as
    far as the evaluation and predict share it: unrefined, cleared at the planner's margin, with
    the annotation's codes (each caller adds its own: clean input, no optimiser, observation)."""
    from touchgrasp.models.clearance import PLANNER_CLEAR_MM

    return clear_mm is not None and float(clear_mm) == PLANNER_CLEAR_MM and not refine_steps and seg_checkpoint is None


def network_fingerprint(model) -> str:
    """sha256 of a network's state (every tensor's name, dtype, shape and bytes, in name order): the
    same weights give the same value whatever file or device they were loaded from. Wrappers and
    precision do not make another network: the names are read without DataParallel's and
    DistributedDataParallel's ``module.`` and torch.compile's ``_orig_mod.`` prefixes, and floating
    tensors as float32, so the same values held in another precision read alike (a network rounded
    to half precision holds other values, and reads as another network)."""
    import hashlib

    h = hashlib.sha256()
    for name, t in sorted((_plain_name(k), v) for k, v in model.state_dict().items()):
        if not isinstance(t, torch.Tensor):  # a module's extra state: by its text
            h.update(f"{name}|{t!r}|".encode())
            continue
        t = t.detach().cpu()
        if t.is_floating_point():
            t = t.float()
        t = t.contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


_WRAPPER_PREFIXES = ("module.", "_orig_mod.")


def _plain_name(name: str) -> str:
    """A state-dict name without the prefixes wrappers add (any number, in any order)."""
    while name.startswith(_WRAPPER_PREFIXES):
        name = name.split(".", 1)[1]
    return name


def sanitise(X: np.ndarray) -> np.ndarray:
    """The features as the model was fitted on them: cloud QM can be NaN on degenerate contacts,
    and the trees are fitted and read on finite numbers only."""
    return np.nan_to_num(np.asarray(X, dtype=np.float64), nan=0.0, posinf=1e3, neginf=-1e3)


class TreeEnsemble:
    """A fitted gradient-boosted tree ensemble of one output, as node arrays: the raw value of a
    row is ``baseline`` plus the leaf value it reaches in each tree (a row goes left where its
    feature is <= the node's threshold, or is NaN and the node sends missing values left); the
    ``link`` maps it to the output (``logistic``: a probability)."""

    def __init__(self, feature, threshold, left, right, leaf, missing_left, value, tree_start, baseline: float,
                 link: str = "logistic"):
        if link not in LINKS:
            raise RankerError(f"tree ensemble link {link!r}: one of {', '.join(LINKS)}")
        self.feature = np.asarray(feature, dtype=np.int64)
        self.threshold = np.asarray(threshold, dtype=np.float64)
        self.left = np.asarray(left, dtype=np.int64)
        self.right = np.asarray(right, dtype=np.int64)
        self.leaf = np.asarray(leaf, dtype=bool)
        self.missing_left = np.asarray(missing_left, dtype=bool)
        self.value = np.asarray(value, dtype=np.float64)
        self.tree_start = np.asarray(tree_start, dtype=np.int64)
        self.baseline = float(baseline)
        self.link = link
        n = len(self.value)
        if not all(len(a) == n for a in (self.feature, self.threshold, self.left, self.right, self.leaf,
                                         self.missing_left)):
            raise RankerError("tree ensemble: node arrays of different lengths")
        inner = ~self.leaf
        if np.any(self.feature[inner] < 0):
            raise RankerError("tree ensemble: a split on a negative feature index")
        if self.tree_start.ndim != 1 or np.any(self.tree_start < 0) or np.any(self.tree_start >= max(n, 1)):
            raise RankerError("tree ensemble: tree starts outside the node arrays")
        if np.any((self.left[inner] < 0) | (self.left[inner] >= n) | (self.right[inner] < 0) | (self.right[inner] >= n)):
            raise RankerError("tree ensemble: a node's child outside the node arrays")

    @property
    def num_features(self) -> int:
        return int(self.feature[~self.leaf].max()) + 1 if (~self.leaf).any() else 0

    @classmethod
    def from_sklearn(cls, est) -> "TreeEnsemble":
        """The trees of a fitted scikit-learn HistGradientBoostingClassifier (binary) or
        HistGradientBoostingRegressor (squared error), numerical features only."""
        from sklearn.ensemble import HistGradientBoostingClassifier

        if isinstance(est, HistGradientBoostingClassifier):
            if len(est.classes_) != 2:
                raise RankerError(f"a binary classifier is needed, found {len(est.classes_)} classes")
            link = "logistic"
        elif getattr(est, "loss", None) == "squared_error":
            link = "identity"
        else:  # other losses have other links (log for Poisson and gamma)
            raise RankerError(f"a binary classifier or a squared-error regressor is needed, found {type(est).__name__} "
                              f"with loss {getattr(est, 'loss', None)!r}")
        parts, starts, offset = [], [], 0
        for trees in est._predictors:  # one tree per iteration for one output
            (tree,) = trees
            nodes = tree.nodes
            if np.any(nodes["is_categorical"]):
                raise RankerError("categorical splits are not supported")
            leaf = nodes["is_leaf"].astype(bool)
            # children are indices within the tree: shift them to the concatenated arrays
            left = np.where(leaf, -1, nodes["left"].astype(np.int64) + offset)
            right = np.where(leaf, -1, nodes["right"].astype(np.int64) + offset)
            parts.append((nodes["feature_idx"], nodes["num_threshold"], left, right, leaf, nodes["missing_go_to_left"],
                          nodes["value"]))
            starts.append(offset)
            offset += len(nodes)
        cols = [np.concatenate([p[i] for p in parts]) for i in range(7)]
        return cls(*cols, np.array(starts), float(np.ravel(est._baseline_prediction)[0]), link)

    def raw(self, X: np.ndarray) -> np.ndarray:
        """[n] the raw value (log-odds for ``logistic``) of rows X [n,F]."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] < self.num_features:
            raise RankerError(f"tree ensemble needs [n, >= {self.num_features}] features, found {X.shape}")
        rows = np.arange(len(X))
        total = np.full(len(X), self.baseline)
        for start in self.tree_start:  # each tree walks all rows down together
            node = np.full(len(X), start)
            for _ in range(len(self.value) + 1):  # a path longer than the nodes is a cycle
                inner = ~self.leaf[node]
                if not inner.any():
                    break
                x = X[rows, np.where(inner, self.feature[node], 0)]
                go_left = np.where(np.isnan(x), self.missing_left[node], x <= self.threshold[node])
                node = np.where(inner, np.where(go_left, self.left[node], self.right[node]), node)
            else:
                raise RankerError("tree ensemble: a tree whose children form a cycle")
            total += self.value[node]
        return total

    def predict(self, X: np.ndarray) -> np.ndarray:
        r = self.raw(X)
        return 1.0 / (1.0 + np.exp(-r)) if self.link == "logistic" else r

    def tensors(self, prefix: str) -> dict[str, np.ndarray]:
        return {f"{prefix}.feature": self.feature.astype(np.int32), f"{prefix}.threshold": self.threshold,
                f"{prefix}.left": self.left.astype(np.int32), f"{prefix}.right": self.right.astype(np.int32),
                f"{prefix}.leaf": self.leaf.astype(np.uint8), f"{prefix}.missing_left": self.missing_left.astype(np.uint8),
                f"{prefix}.value": self.value, f"{prefix}.tree_start": self.tree_start,
                f"{prefix}.baseline": np.array([self.baseline])}

    @classmethod
    def from_tensors(cls, t: dict, prefix: str, link: str) -> "TreeEnsemble":
        keys = ("feature", "threshold", "left", "right", "leaf", "missing_left", "value", "tree_start")
        missing = [k for k in (*keys, "baseline") if f"{prefix}.{k}" not in t]
        if missing:
            raise RankerError(f"model {prefix!r}: no {', '.join(missing)}")
        return cls(*(t[f"{prefix}.{k}"] for k in keys), float(t[f"{prefix}.baseline"][0]), link)


class LearnedPick:
    """The learned pick's models ({"success": classifier, optionally "code": regressor}, each a
    TreeEnsemble over FEATURES) and what they were fitted on (``training``, free-form JSON)."""

    def __init__(self, models: dict[str, TreeEnsemble], features=FEATURES, training: dict | None = None,
                 source: str = ""):
        if "success" not in models or set(models) - {"success", "code"}:
            raise RankerError(f"{source or 'learned pick'}: models must be 'success' and optionally 'code', "
                              f"found {sorted(models)}")
        if tuple(features) != FEATURES:
            raise RankerError(f"{source or 'learned pick'}: fitted on features {list(features)}, this version "
                              f"computes {list(FEATURES)}")
        for name, m in models.items():
            if m.link != MODEL_LINKS[name]:
                raise RankerError(f"{source or 'learned pick'}: model {name!r} has link {m.link!r}, "
                                  f"expected {MODEL_LINKS[name]!r}")
            if m.num_features > len(FEATURES):
                raise RankerError(f"{source or 'learned pick'}: model {name!r} reads feature {m.num_features - 1}, "
                                  f"beyond the {len(FEATURES)} there are")
        self.models, self.features, self.training, self.source = models, tuple(features), training or {}, source
        obs = self.training.get("observations", ["full"])
        if not isinstance(obs, list) or not obs or any(o not in OBSERVATIONS for o in obs):
            raise RankerError(f"{source or 'learned pick'}: observations {obs!r}: a non-empty list, each one of "
                              f"{', '.join(OBSERVATIONS)}")

    @property
    def observations(self) -> tuple[str, ...]:
        """The clouds it is meant for (``training["observations"]``, those of its training data);
        files written before that key were all fitted on full clouds."""
        return tuple(self.training.get("observations", ["full"]))

    def check_observation(self, observation: str) -> None:
        """Refuses clouds of another observation than the model's: a single view hides the far side,
        so the values of its hypotheses are distributed otherwise than on full clouds."""
        if observation not in OBSERVATIONS:
            raise RankerError(f"{self.source or 'learned pick'}: {_other_observation(observation)}")
        if observation not in self.observations:
            hint = (f"leave the model out for the shipped one of them, {SHIPPED_FILES[observation]}, or fit one"
                    if observation in SHIPPED_FILES else "fit one on them")
            raise RankerError(f"{self.source or 'learned pick'}: fitted on {', '.join(self.observations)} clouds, "
                              f"given {observation!r} ones ({hint}: ranker_fit fit --observation {observation})")

    def check(self, network, observation: str) -> "LearnedPick":
        """Itself, after check_observation and check_network: what every use of a model asks."""
        self.check_observation(observation)
        self.check_network(network)
        return self

    def check_network(self, model) -> None:
        """Refuses a grasp network the values cannot describe as they did when fitting: one without
        a score head (the ``score`` value would be the hypothesis's index), with another number of
        hypotheses per input (the log-softmax is over them), or, where the model records the network
        it was fitted on (``training["network_sha256"]``, network_fingerprint), another network:
        another network's hypotheses succeed and fail otherwise for the same values."""
        if getattr(model, "scorer", None) is None:
            raise RankerError(f"{self.source or 'learned pick'}: the grasp network has no score head, whose "
                              "value the learned pick reads")
        K = self.training.get("hypotheses_per_input")
        if K is not None and int(K) != int(model.K):
            raise RankerError(f"{self.source or 'learned pick'}: fitted on {K} hypotheses per input, the grasp "
                              f"network gives {model.K}")
        want = self.training.get("network_sha256")
        got = network_fingerprint(model) if want is not None else None
        if want is not None and got != want:
            raise RankerError(f"{self.source or 'learned pick'}: fitted on the hypotheses of another grasp network "
                              f"({self.training.get('network', '?')}, fingerprint {want[:12]}; this one is {got[:12]}); "
                              "fit one on this network's (python -m touchgrasp.models.ranker_fit fit --network WEIGHTS)")

    def utility(self, X: np.ndarray) -> np.ndarray:
        """[...] the rule's value of feature rows X [..., F], higher first: P(success), times the
        predicted code satisfaction (clipped to [0, 1]) with a ``code`` model."""
        X = np.asarray(X, dtype=np.float64)
        if X.shape[-1] != len(FEATURES):
            raise RankerError(f"{self.source or 'learned pick'}: {X.shape[-1]} features given, {len(FEATURES)} needed")
        flat = sanitise(X.reshape(-1, X.shape[-1]))
        u = self.models["success"].predict(flat)
        if "code" in self.models:
            u = u * np.clip(self.models["code"].predict(flat), 0.0, 1.0)
        return u.reshape(X.shape[:-1])

    def save(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        from safetensors.numpy import save_file

        from touchgrasp.io import atomic_path

        tensors = {}
        for name, m in self.models.items():
            tensors.update(m.tensors(name))
        meta = {"format": FORMAT, "features": json.dumps(list(self.features)), "models": json.dumps(sorted(self.models)),
                "links": json.dumps({k: m.link for k, m in self.models.items()}), "training": json.dumps(self.training)}
        path = Path(path)
        with atomic_path(path, overwrite=overwrite) as tmp:
            save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, str(tmp), metadata=meta)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike | None = None) -> "LearnedPick":
        """A stored learned pick (default: the shipped one of full clouds)."""
        from safetensors import safe_open
        from safetensors.numpy import load_file

        path = Path(path) if path is not None else shipped_path("full")
        if not path.is_file():
            raise RankerError(f"{path}: no learned pick model (fit one with `python -m touchgrasp.models.ranker_fit fit`)")
        try:
            with safe_open(str(path), framework="np") as f:
                md = f.metadata() or {}
            tensors = load_file(str(path))
        except Exception as e:  # header errors of a foreign or truncated file
            raise RankerError(f"{path}: not a readable safetensors file ({e})") from None
        if md.get("format") != FORMAT:
            raise RankerError(f"{path}: not a learned pick model (format {md.get('format')!r}, expected {FORMAT})")
        try:
            names, links = json.loads(md["models"]), json.loads(md["links"])
            features, training = json.loads(md["features"]), json.loads(md.get("training", "{}"))
        except (KeyError, ValueError) as e:
            raise RankerError(f"{path}: malformed metadata ({e})") from None
        try:
            models = {n: TreeEnsemble.from_tensors(tensors, n, links.get(n, "")) for n in names}
        except RankerError as e:
            raise RankerError(f"{path}: {e}") from None
        return cls(models, features, training, source=str(path))


_SHIPPED: dict[str, LearnedPick] = {}


def load_pick(path=None, observation: str = "full") -> LearnedPick:
    """``LearnedPick.load`` of ``path``, or (None) the shipped model for ``observation`` clouds,
    read once per process; RankerError where none is shipped for it. A named file is not checked
    against ``observation`` here (its users call ``check`` or ``check_observation`` once the clouds are known)."""
    if path is not None:
        return LearnedPick.load(path)
    if observation not in _SHIPPED:
        _SHIPPED[observation] = LearnedPick.load(shipped_path(observation))
    return _SHIPPED[observation]
