"""Named hand poses: starting points for grasp optimisation (radians, finger joints only).

The grasp poses were found by minimising pad-to-pad distances of the part keypoints under the
joint limits and without self-collision, then rounded.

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
        **_fingers(0.9, 0.8, ("FF", "MF")),
        **_fingers(0.8, 0.77, ("RF",)),
        **_fingers(0.98, 0.81, ("LF",)),
        "LFJ5": 0.33,
        "THJ5": 0.6, "THJ4": 1.2, "THJ3": 0.1, "THJ2": 0.4, "THJ1": 0.6,
    },
    # index and thumb pads facing each other about 6 mm apart; other fingers curled away
    "pinch": {
        **_fingers(1.30, 0.39, ("FF",)),
        **_fingers(1.3, 1.2, ("MF", "RF", "LF")),
        "FFJ4": 0.33, "MFJ4": 0.06,
        "THJ5": 0.69, "THJ4": 1.05, "THJ3": 0.05, "THJ2": -0.4, "THJ1": -0.25,
    },
    # thumb pad against the index and middle pads (about 1 cm from each)
    "tripod": {
        **_fingers(1.28, 0.41, ("FF",)),
        **_fingers(1.43, 0.38, ("MF",)),
        **_fingers(1.3, 1.2, ("RF", "LF")),
        "FFJ4": 0.27, "MFJ4": 0.29,
        "THJ5": 0.88, "THJ4": 1.13, "THJ3": 0.06, "THJ2": -0.6, "THJ1": -0.25,
    },
    # thumb pad on the radial side of the curled index finger (key grip)
    "lateral": {
        **_fingers(1.41, 1.18, ("FF",)),
        **_fingers(1.2, 1.0, ("MF", "RF", "LF")),
        "FFJ4": 0.09,
        "THJ5": 0.01, "THJ4": 0.76, "THJ3": -0.18, "THJ2": 0.58, "THJ1": 0.37,
    },
}  # fmt: skip
