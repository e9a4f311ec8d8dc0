"""The approach → close motion of a grasp, as a few keyframes both exporters share.

A grasp set stores the final pose (``q``, ``R``, ``T``) and optionally an opened hand
(``q_pregrasp``) and a squeeze (``q_squeeze``). The motion shown to people is:

====  ===================  ============================================================
key   time (s)             pose
====  ===================  ============================================================
0     0                    opened fingers, palm backed off ``approach_m`` from the grasp
1     ``approach_s``       opened fingers at the grasp pose
2     + ``close_s``        the grasp joints ``q``
3     + ``squeeze_s``      ``q_squeeze`` (only when the set has it)
====  ===================  ============================================================

The palm backs off along the line from the object's centre to the palm position, so the hand
arrives from outside whatever its orientation. Between keys the joints move linearly, which is
what USD's interpolation of the exported rotations reproduces exactly for revolute joints.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from touchgrasp.grasps import GraspSet


@dataclass(frozen=True)
class Keyframe:
    """One pose of every grasp in a set at one time."""

    time_s: float
    label: str
    q: np.ndarray  # [N,J]
    R: np.ndarray  # [N,3,3]
    T: np.ndarray  # [N,3]


def opened_joints(q: np.ndarray, lower: np.ndarray | None = None, upper: np.ndarray | None = None,
                  fraction: float = 0.3) -> np.ndarray:
    """Fingers opened part of the way toward zero flexion, kept inside the joint limits.

    Used when a grasp set has no ``q_pregrasp``: zero is the flat hand of the Shadow Hand's
    description, so moving toward it opens the grasp without inventing a new posture.
    """
    out = np.asarray(q, dtype=np.float64) * fraction
    if lower is not None and upper is not None:
        out = np.clip(out, lower, upper)
    return out.astype(np.float32)


def approach_directions(T: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """[N,3] unit vectors from the object's centre to each palm position (+Z where degenerate)."""
    d = np.asarray(T, dtype=np.float64) - np.asarray(centre, dtype=np.float64).reshape(1, 3)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    up = np.array([[0.0, 0.0, 1.0]])
    return np.where(n > 1e-9, d / np.maximum(n, 1e-12), up)


def grasp_keyframes(
    grasps: GraspSet,
    centre: np.ndarray,
    *,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    approach_m: float = 0.10,
    approach_s: float = 1.0,
    close_s: float = 1.0,
    squeeze_s: float = 0.5,
) -> list[Keyframe]:
    """The keyframes of the approach → close motion for every grasp of ``grasps``."""
    q = grasps.q.astype(np.float32)
    q_open = grasps.q_pregrasp if grasps.q_pregrasp is not None else opened_joints(q, lower, upper)
    R = grasps.R.astype(np.float32)
    T = grasps.T.astype(np.float32)
    back = (T + approach_m * approach_directions(T, centre)).astype(np.float32)
    keys = [
        Keyframe(0.0, "approach", q_open, R, back),
        Keyframe(approach_s, "pregrasp", q_open, R, T),
        Keyframe(approach_s + close_s, "grasp", q, R, T),
    ]
    if grasps.q_squeeze is not None:
        keys.append(Keyframe(approach_s + close_s + squeeze_s, "squeeze", grasps.q_squeeze, R, T))
    return keys


def pose_at(keys: list[Keyframe], time_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, R, T) of every grasp at ``time_s``: linear between keys, held outside them.

    R is the same at every key of a grasp, so interpolating it entrywise keeps it a rotation.
    """
    times = [k.time_s for k in keys]
    if time_s <= times[0]:
        k = keys[0]
        return k.q, k.R, k.T
    for a, b in zip(keys[:-1], keys[1:]):
        if time_s <= b.time_s:
            w = (time_s - a.time_s) / max(b.time_s - a.time_s, 1e-12)
            return tuple((1 - w) * getattr(a, n) + w * getattr(b, n) for n in ("q", "R", "T"))
    k = keys[-1]
    return k.q, k.R, k.T
