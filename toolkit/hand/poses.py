"""Named hand poses: starting points for grasp optimisation (radians, finger joints only).

Joints not listed are 0. Wrist joints are always 0. Values respect the joint limits of the real
hand and the J1 = J2 coupling of the four fingers, so every pose is reachable on the real hand.
"""
from __future__ import annotations

POSE_NAMES: tuple[str, ...] = ("open", "pregrasp", "power", "pinch", "tripod", "lateral")


def _fingers(j3: float, j2: float, fingers=("FF", "MF", "RF", "LF"), j4: dict | None = None) -> dict:
    out = {}
    for f in fingers:
        out[f"{f}J3"] = j3
        out[f"{f}J2"] = j2
        out[f"{f}J1"] = j2
        if j4 and f in j4:
            out[f"{f}J4"] = j4[f]
    return out


NAMED_POSES: dict[str, dict[str, float]] = {
    # flat hand, thumb alongside the palm
    "open": {},
    # fingers slightly curled, thumb turned in front of the palm: the usual approach pose
    "pregrasp": {
        **_fingers(0.2, 0.15),
        "THJ5": 0.5, "THJ4": 1.0, "THJ3": 0.0, "THJ2": 0.0, "THJ1": 0.1,
    },
    # all fingers wrapped as around a 4-5 cm cylinder, thumb closing over them
    "power": {
        **_fingers(0.9, 0.8),
        "LFJ5": 0.3,
        "THJ5": 0.6, "THJ4": 1.2, "THJ3": 0.1, "THJ2": 0.4, "THJ1": 0.6,
    },
    # index and thumb tips meeting; other fingers curled out of the way
    "pinch": {
        **_fingers(0.8, 0.4, ("FF",)),
        **_fingers(1.3, 1.2, ("MF", "RF", "LF")),
        "THJ5": 0.3, "THJ4": 1.1, "THJ3": 0.1, "THJ2": 0.35, "THJ1": 0.4,
    },
    # thumb, index and middle tips meeting
    "tripod": {
        **_fingers(0.8, 0.45, ("FF", "MF")),
        **_fingers(1.3, 1.2, ("RF", "LF")),
        "FFJ4": -0.1, "MFJ4": 0.1,
        "THJ5": 0.4, "THJ4": 1.15, "THJ3": 0.1, "THJ2": 0.3, "THJ1": 0.35,
    },
    # thumb pad pressing on the side of the curled index finger (key grip)
    "lateral": {
        **_fingers(1.2, 1.0),
        "THJ5": -0.2, "THJ4": 0.6, "THJ3": 0.0, "THJ2": 0.2, "THJ1": 0.4,
    },
}  # fmt: skip
