"""banana: a tapered tube bent along an arc, lying flat (Z up), with its stalk at one end.

Ranges are those of retail Cavendish bananas (whole fruit 150-230 mm along the outer curve,
30-40 mm thick), cross-checked against YCB 011_banana.
"""
from __future__ import annotations

import numpy as np

from touchgrasp.objects.parts import Assembly, sweep
from touchgrasp.objects.spec import WHOLE_HAND, AreaSpec, CategorySpec, Dimension as D, TaskSpec, code, phalanges


def _arc(chord: float, bend_deg: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Points along a circular arc in the XY plane (chord along X) and their unit tangents."""
    phi = np.radians(bend_deg)
    rc = chord / (2.0 * np.sin(phi / 2.0))
    a = np.linspace(-phi / 2.0, phi / 2.0, n)
    pts = np.stack([rc * np.sin(a), rc * np.cos(a) - rc * np.cos(phi / 2.0), np.zeros(n)], axis=1)
    tan = np.stack([np.cos(a), -np.sin(a), np.zeros(n)], axis=1)
    return pts, tan


def _banana(d, rng) -> Assembly:
    L, r = d["length"], d["diameter"] / 2
    pts, tan = _arc(L, d["bend"], 24)
    s = np.linspace(0.0, 1.0, len(pts))
    # fat in the middle, narrowing to a blunt tip (s=0) and to the stalk (s=1)
    radius = r * np.maximum(np.sin(np.pi * s) ** 0.6, 0.22)
    body = sweep(pts, radius, 0.9 * radius, segments=18)
    sl = d["stem_length"]
    t = np.linspace(-0.004, sl, 5)[:, None]
    stem = sweep(pts[-1] + t * tan[-1], 0.0045, 0.004, segments=12)
    return Assembly().add("body", body).add("stem", stem)


BANANA = CategorySpec(
    name="banana",
    summary="banana lying on its side: curved, tapered body in the XY plane, stalk at one end",
    sources="Cavendish banana grading sizes, YCB 011_banana",
    dimensions=(
        D("length", 0.140, 0.200, "chord length of the body (tip to stalk base)"),
        D("diameter", 0.030, 0.040, "largest body diameter"),
        D("bend", 35.0, 70.0, "angle the body turns through from tip to stalk", unit="deg"),
        D("stem_length", 0.015, 0.030, "stalk length"),
    ),
    parts=("body", "stem"),
    tasks=(
        TaskSpec("hold", (AreaSpec("body", code(WHOLE_HAND), ("body",)),), "the whole hand wraps the body"),
        TaskSpec(
            "peel",
            (
                AreaSpec("stem", code(phalanges("thumb", "index", which=("distal",)), ["firmly_touch"]), ("stem",)),
                AreaSpec("body", code(phalanges("middle", "ring", "little") + ("palm",)), ("body",)),
            ),
            "thumb and index fingertips pinch and pull the stalk; the other fingers and palm hold the body",
        ),
    ),
    build=_banana,
    extent=(0.15, 0.24),
    pose="lying on its side, bent in the XY plane",
)

SPECS = (BANANA,)
