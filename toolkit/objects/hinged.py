"""Objects of two arms about a pivot or hinge: pliers, clamp (spring clamp), scissors, stapler.

All lie flat on a table (Z up). Ranges are typical retail product dimensions (combination and
slip-joint pliers of 150-250 mm, plastic spring clamps of 100-230 mm as in YCB's clamps, office
and household scissors of 130-220 mm, full-strip desktop staplers).
"""
from __future__ import annotations

import numpy as np

import manifold3d as mf

from touchgrasp.objects.parts import (
    Assembly,
    box,
    cylinder,
    ellipse,
    polygon,
    prism,
    rounded_box,
    sweep,
)
from touchgrasp.objects.spec import AreaSpec, CategorySpec, Dimension as D, TaskSpec, code, phalanges

# The squeeze of two handles: the palm and thumb back one handle, the four fingers close the
# other towards it.
PALM_HANDLE = code(phalanges("thumb") + ("palm",), ["firmly_touch"])
FINGER_HANDLE = code(phalanges("index", "middle", "ring", "little"), ["press"])


def _handle_path(x0: float, y0: float, length: float, spread_deg: float, side: float, bow: float, n: int = 12):
    """A gently bowed handle centre line from (x0, y0) towards -X, opening by ``spread_deg``."""
    s = np.linspace(0.0, 1.0, n)
    x = x0 - s * length
    y = side * (y0 + s * length * np.tan(np.radians(spread_deg)) + bow * np.sin(np.pi * s))
    return np.stack([x, y, np.zeros(n)], axis=1)


# ------------------------------------------------------------------------------------ pliers
def _pliers(d, rng) -> Assembly:
    w, t = d["handle_width"], d["thickness"]
    hl, jl = d["handle_length"], d["jaw_length"]
    asm = Assembly()
    for part, side in (("thumb_handle", 1.0), ("finger_handle", -1.0)):
        path = _handle_path(-0.008, 0.55 * w, hl - 0.008, d["spread"], side, 0.15 * w)
        asm.add(part, sweep(path, 0.5 * w, 0.48 * t, segments=16))
    jaws = polygon([(-0.01, -0.9 * w), (0.35 * jl, -0.8 * w), (jl, -0.25 * w), (jl, 0.25 * w), (0.35 * jl, 0.8 * w), (-0.01, 0.9 * w)])
    asm.add("jaws", prism(jaws, 0.85 * t, base=-0.425 * t))
    asm.add("pivot", cylinder(1.1 * w, 1.1 * t, start=-0.55 * t, segments=24))
    return asm


PLIERS = CategorySpec(
    name="pliers",
    summary="combination pliers lying flat: jaws along +X from the pivot, two handles opening towards -X",
    sources="combination / slip-joint pliers catalogues (150-250 mm)",
    dimensions=(
        D("handle_length", 0.100, 0.160, "handle length from the pivot"),
        D("jaw_length", 0.035, 0.060, "jaw length from the pivot"),
        D("handle_width", 0.012, 0.018, "handle width"),
        D("thickness", 0.009, 0.015, "handle thickness (lying flat)"),
        D("spread", 5.0, 11.0, "half-angle between the closed-jaw handles", unit="deg"),
    ),
    parts=("thumb_handle", "finger_handle", "jaws", "pivot"),
    tasks=(
        TaskSpec(
            "squeeze",
            (AreaSpec("thumb_handle", PALM_HANDLE, ("thumb_handle",)), AreaSpec("finger_handle", FINGER_HANDLE, ("finger_handle",))),
            "palm and thumb on one handle, the four fingers press the other towards it",
        ),
    ),
    build=_pliers,
    extent=(0.13, 0.23),
    pose="lying flat: jaws +X, thumb handle +Y",
)


# ------------------------------------------------------------------------------------ clamp
def _clamp(d, rng) -> Assembly:
    w, t = d["handle_width"], d["thickness"]
    hl, jl = d["handle_length"], d["jaw_length"]
    gap = d["jaw_opening"]
    asm = Assembly()
    for part, side in (("thumb_handle", 1.0), ("finger_handle", -1.0)):
        path = _handle_path(-0.006, 0.6 * w, hl - 0.006, d["spread"], side, 0.25 * w)
        asm.add(part, sweep(path, 0.5 * w, 0.5 * t, segments=16))
    for side in (1.0, -1.0):
        # jaw arms converge from the spring to the pads, leaving the jaw opening between pads
        y0, y1 = side * 0.7 * w, side * (gap / 2 + 0.004)
        s = np.linspace(0.0, 1.0, 8)
        path = np.stack([0.004 + s * (jl - 0.004), y0 + (y1 - y0) * s, np.zeros_like(s)], 1)
        asm.add("jaws", sweep(path, 0.35 * w, 0.4 * t, segments=14))
        asm.add("pads", box((0.016, 0.006, 0.9 * t), (jl - 0.004, side * (gap / 2 + 0.003), 0)))
    asm.add("spring", cylinder(0.85 * w, 1.15 * t, start=-0.575 * t, segments=24))
    return asm


CLAMP = CategorySpec(
    name="clamp",
    summary="spring clamp lying flat: two jaw arms with pads along +X, two handles opening towards -X",
    sources="plastic spring clamp catalogues (100-230 mm), YCB 050/051/052 clamps",
    dimensions=(
        D("handle_length", 0.060, 0.130, "handle length from the spring"),
        D("jaw_length", 0.040, 0.090, "jaw length from the spring to the pads"),
        D("handle_width", 0.014, 0.024, "handle width"),
        D("thickness", 0.012, 0.020, "handle thickness (lying flat)"),
        D("spread", 8.0, 16.0, "half-angle between the handles", unit="deg"),
        D("jaw_opening", 0.002, 0.010, "gap between the pads at rest"),
    ),
    parts=("thumb_handle", "finger_handle", "jaws", "pads", "spring"),
    tasks=(
        TaskSpec(
            "squeeze",
            (AreaSpec("thumb_handle", PALM_HANDLE, ("thumb_handle",)), AreaSpec("finger_handle", FINGER_HANDLE, ("finger_handle",))),
            "palm and thumb on one handle, the fingers press the other to open the jaws",
        ),
    ),
    build=_clamp,
    extent=(0.10, 0.23),
    pose="lying flat: jaws +X, thumb handle +Y",
)


# ------------------------------------------------------------------------------------ scissors
def _annulus(rx: float, ry: float, ring: float, segments: int = 24) -> mf.CrossSection:
    return polygon(ellipse(rx, ry, segments)) - polygon(ellipse(rx - ring, ry - ring, segments))


def _scissors(d, rng) -> Assembly:
    t = d["thickness"]
    bl, hl, bw = d["blade_length"], d["handle_length"], d["blade_width"]
    rw = d["ring_width"]
    asm = Assembly()
    blades = polygon([(-0.012, -bw / 2), (0.3 * bl, -bw / 2), (bl, -0.0008), (bl, 0.0008), (0.3 * bl, bw / 2), (-0.012, bw / 2)])
    asm.add("blades", prism(blades, 0.8 * t, base=-0.4 * t))
    rt = d["thumb_loop_diameter"] / 2 + rw
    a = d["finger_loop_length"] / 2 + rw
    b = 0.62 * d["finger_loop_length"] / 2 + rw
    loops = {
        "thumb_loop": (np.array([-hl + rt, rt + 0.002]), _annulus(rt, rt, rw), rt),
        "finger_loop": (np.array([-hl + a, -(b + 0.002)]), _annulus(a, b, rw), b),
    }
    for part, (centre, section, reach) in loops.items():
        asm.add(part, prism(section, 0.75 * t, base=-0.375 * t).translate((centre[0], centre[1], 0)))
        # the shank runs from the pivot into the middle of the ring's wall
        start = np.array([-0.004, 0.0])
        direction = (centre - start) / np.linalg.norm(centre - start)
        end = centre - direction * (reach - rw / 2) * 0.9
        s = np.linspace(0.0, 1.0, 6)[:, None]
        path = np.concatenate([start + s * (end - start), np.zeros((6, 1))], axis=1)
        asm.add("shanks", sweep(path, 0.45 * rw + 0.001, 0.42 * t, segments=12))
    asm.add("pivot", cylinder(0.006, 1.05 * t, start=-0.525 * t, segments=16))
    return asm


SCISSORS = CategorySpec(
    name="scissors",
    summary="closed scissors lying flat: blades along +X from the pivot, thumb loop (+Y) and finger loop (-Y) towards -X",
    sources="office and household scissors catalogues (130-220 mm)",
    dimensions=(
        D("blade_length", 0.070, 0.120, "blade length from the pivot"),
        D("handle_length", 0.060, 0.090, "handle (loops) length from the pivot"),
        D("blade_width", 0.012, 0.020, "width of the closed blades at the pivot"),
        D("thickness", 0.005, 0.009, "overall thickness (lying flat)"),
        D("thumb_loop_diameter", 0.016, 0.022, "thumb loop inner diameter"),
        D("finger_loop_length", 0.025, 0.035, "finger loop inner length"),
        D("ring_width", 0.004, 0.006, "loop wall width"),
    ),
    parts=("blades", "thumb_loop", "finger_loop", "shanks", "pivot"),
    tasks=(
        TaskSpec(
            "cut",
            (
                AreaSpec("thumb_loop", code(phalanges("thumb", which=("distal", "middle")), ["press"]), ("thumb_loop",)),
                AreaSpec("finger_loop", code(phalanges("middle", "ring", which=("distal", "middle")), ["press"]), ("finger_loop",)),
            ),
            "thumb in its loop, middle and ring fingers in the other; they press the loops together",
        ),
    ),
    build=_scissors,
    extent=(0.13, 0.21),
    pose="lying flat: blades +X, thumb loop +Y",
)


# ------------------------------------------------------------------------------------ stapler
def _stapler(d, rng) -> Assembly:
    L, w = d["length"], d["width"]
    bh, hh, gap = d["base_height"], d["head_height"], d["gap"]
    hlen = d["head_fraction"] * L - 0.004  # from just in front of the rear edge, never past the base
    base = rounded_box((L, w, bh), 0.004, (L / 2, 0, bh / 2), segments=12)
    head = rounded_box((hlen, 0.9 * w, hh), 0.006, (0.004 + hlen / 2, 0, bh + gap + hh / 2), segments=12)
    hinge = cylinder(gap / 2 + 0.006, 0.8 * w, axis="y", start=-0.4 * w, center=(0.016, 0, bh + gap / 2), segments=20)
    return Assembly().add("base", base).add("head", head).add("hinge", hinge)


STAPLER = CategorySpec(
    name="stapler",
    summary="desktop stapler along +X: base, hinge at the rear, head above the base",
    sources="full-strip desktop stapler catalogues",
    dimensions=(
        D("length", 0.120, 0.200, "base length"),
        D("width", 0.035, 0.050, "base width"),
        D("base_height", 0.010, 0.018, "base height"),
        D("head_height", 0.022, 0.034, "head height"),
        D("gap", 0.008, 0.014, "gap between base and head"),
        D("head_fraction", 0.88, 0.98, "head length as a fraction of the base", unit="1"),
    ),
    parts=("base", "head", "hinge"),
    tasks=(
        TaskSpec(
            "staple",
            (AreaSpec("head", code(["thumb_distal"], ["press"]), ("head",)),),
            "the thumb presses the head down (seed Fig. 2)",
        ),
    ),
    build=_stapler,
    extent=(0.12, 0.20),
    pose="on its base, Z up, hinge at -X",
)

SPECS = (PLIERS, CLAMP, SCISSORS, STAPLER)
