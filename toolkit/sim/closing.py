"""The default closing motion of the fingers, from the hand's kinematics.

Owns :func:`closing_directions`: for a grasp without its own ``q_pregrasp`` / ``q_squeeze``,
the joint-space direction in which each finger closes. The protocol opens the fingers along
it for the pre-grasp and pushes them on along it for the squeeze (touchgrasp.sim.protocol).
The planners write their own targets along the same direction (:func:`closing_targets`,
:func:`squeeze_targets`, ``PLANNER_SQUEEZE``) into their grasp sets.

Derivation: each part of a finger has a palmar keypoint ``p_k(q)`` and outward palmar normal
``n_k`` (touchgrasp.hand.HandModel); the parts press on an object along their normals. The
direction that moves a finger's three keypoints fastest along their normals is the gradient
of ``sum_k n_k . p_k(q)`` over the finger's joints (``sum_k J_k^T n_k``, normals held fixed).
Each finger's direction is scaled so that its largest joint component is 1: "open by 0.2 rad"
moves the finger's most-moving joint by 0.2 rad. The direction depends on ``q`` (a bent finger
closes differently from a straight one) and not on the palm's pose; the wrist never moves.
"""
from __future__ import annotations

import functools

import numpy as np

from touchgrasp.codes import PARTS
from touchgrasp.errors import check_non_negative

FINGERS = ("thumb", "index", "middle", "ring", "little")
# The planners' own targets (closing_targets), in the direction's unit (rad of each finger's
# most-moving joint): 0.2 open before closing, 0.5 closed on after contact, where the protocol's
# default squeeze is 0.15. Chosen in SAPIEN on fresh objects, for the network's grasps and the
# optimiser's (docs/benchmarks.md, "The planner's squeeze").
PLANNER_PREGRASP_OPEN = 0.2
PLANNER_SQUEEZE = 0.5
_FINGER_PREFIX = {"thumb": "TH", "index": "FF", "middle": "MF", "ring": "RF", "little": "LF"}


def _plain(name: str) -> str:
    n = name.upper()
    for prefix in ("RH_", "LH_"):
        if n.startswith(prefix):
            n = n[len(prefix):]
    return n


@functools.lru_cache(maxsize=1)
def _model():
    import torch

    from touchgrasp.hand import HandModel

    return HandModel.shadow(dtype=torch.float64)


def closing_directions(joint_names, q) -> np.ndarray:
    """[N, J] unit-max closing direction per finger for joint vectors ``q`` [N, J] (or [J]).

    Columns follow ``joint_names`` (with or without an ``rh_`` prefix); wrist joints and names
    the hand model does not know get 0.
    """
    import torch

    from touchgrasp.hand import FINGER_JOINT_NAMES

    q = np.asarray(q, dtype=np.float64)
    single = q.ndim == 1
    Q = q.reshape(1, -1) if single else q
    names = [_plain(n) for n in joint_names]
    if Q.shape[1] != len(names):
        raise ValueError(f"q has {Q.shape[1]} columns for {len(names)} joint names")
    model_col = {n: i for i, n in enumerate(FINGER_JOINT_NAMES)}
    cols = [(j, model_col[n]) for j, n in enumerate(names) if n in model_col]
    q22 = np.zeros((len(Q), len(FINGER_JOINT_NAMES)))
    for j, m in cols:
        q22[:, m] = Q[:, j]
    model = _model()
    qt = torch.tensor(q22, dtype=torch.float64, requires_grad=True)
    finger_parts = [PARTS.index(p) for p in PARTS if p.split("_")[0] in FINGERS]
    with torch.enable_grad():
        state = model.forward(qt)
        along = (state.keypoints * state.keypoint_normals.detach()).sum(-1)[:, finger_parts].sum()
        (grad,) = torch.autograd.grad(along, qt)
    g = grad.numpy()
    out22 = np.zeros_like(g)
    for finger, prefix in _FINGER_PREFIX.items():
        idx = [m for m, n in enumerate(FINGER_JOINT_NAMES) if n.startswith(prefix)]
        block = g[:, idx]
        scale = np.abs(block).max(axis=1, keepdims=True)
        out22[:, idx] = np.divide(block, scale, out=np.zeros_like(block), where=scale > 1e-12)
    out = np.zeros_like(Q)
    for j, m in cols:
        out[:, j] = out22[:, m]
    return out[0] if single else out


def closing_targets(joint_names, q, squeeze: float = PLANNER_SQUEEZE,
                    pregrasp_open: float = PLANNER_PREGRASP_OPEN) -> tuple[np.ndarray, np.ndarray]:
    """(q_pregrasp, q_squeeze) [N, J] (or [J]) for grasps ``q`` along :func:`closing_directions`.

    A planner's own pre-grasp and squeeze, written into its grasp set: the fingers opened by
    ``pregrasp_open`` and closed on by ``squeeze`` (the direction's unit: the finger's
    most-moving joint, in rad). The protocol's defaults are 0.2 and 0.15; the planners squeeze
    harder (PLANNER_SQUEEZE). Both targets are clipped to the hand's joint limits: they are
    joint commands, and a command past a limit only pushes the joint into its stop. Columns the
    hand model does not know (the wrist) are left as given.
    """
    if squeeze is None or pregrasp_open is None or not (np.isfinite(squeeze) and np.isfinite(pregrasp_open)):
        raise ValueError(f"squeeze and pregrasp_open must be finite, found {squeeze} and {pregrasp_open}")
    q = np.asarray(q, dtype=np.float64)
    direction = closing_directions(joint_names, q)
    lo, hi = _limits(tuple(_plain(n) for n in joint_names))
    pre = np.clip(q - float(pregrasp_open) * direction, lo, hi)
    sq = np.clip(q + float(squeeze) * direction, lo, hi)
    return pre, sq


@functools.lru_cache(maxsize=8)
def _limits(names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper joint limits in the columns ``names`` (+-inf where the model has none)."""
    from touchgrasp.hand import FINGER_JOINT_NAMES

    model = _model()
    lower, upper = model.lower.numpy(), model.upper.numpy()
    col = {n: i for i, n in enumerate(FINGER_JOINT_NAMES)}
    lo = np.array([lower[col[n]] if n in col else -np.inf for n in names])
    hi = np.array([upper[col[n]] if n in col else np.inf for n in names])
    return lo, hi


def check_squeeze(squeeze: float | None) -> None:
    """Refuse a squeeze that is not None or a finite angle >= 0 (before any work is done)."""
    check_non_negative(squeeze, "the squeeze (--squeeze)", "rad")


def squeeze_targets(joint_names, q, squeeze: float | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(q_pregrasp, q_squeeze) a planner writes for grasps ``q`` [N, J] (:func:`closing_targets`
    with ``squeeze``), or (None, None) when ``squeeze`` is None: the simulation protocol's
    defaults then apply."""
    check_squeeze(squeeze)
    if squeeze is None:
        return None, None
    return closing_targets(list(joint_names), np.asarray(q, dtype=np.float64), float(squeeze))


def add_squeeze_arguments(parser, help_squeeze: str) -> None:
    """The argparse pair of the module commands that write planner sets: ``--squeeze RAD``
    (default PLANNER_SQUEEZE) or ``--protocol-squeeze`` (none); read back by :func:`squeeze_argument`.
    (The click commands have theirs in touchgrasp.cli._common.)"""
    sq = parser.add_mutually_exclusive_group()
    sq.add_argument("--squeeze", type=float, default=PLANNER_SQUEEZE, help=help_squeeze)
    sq.add_argument("--protocol-squeeze", action="store_true",
                    help="the sets carry no q_pregrasp / q_squeeze: the simulation protocol's defaults apply")


def squeeze_argument(args) -> float | None:
    """The squeeze that :func:`add_squeeze_arguments` parsed: None with ``--protocol-squeeze``."""
    return None if args.protocol_squeeze else args.squeeze
