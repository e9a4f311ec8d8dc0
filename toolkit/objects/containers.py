"""Containers standing on their base (Z up): bottle, spray_can, spray_bottle, pitcher.

Ranges are typical product dimensions: PET drink bottles of 0.33-1.5 l (28 mm PCO neck
finishes), aerosol cans of 45-66 mm diameter with the standard 1-inch valve cup, 500-750 ml
trigger-sprayer bottles, 1-2 l jugs/pitchers; cross-checked against YCB's bottles, spray bottle
and pitcher base.
"""
from __future__ import annotations

import numpy as np

from touchgrasp.objects.parts import Assembly, box, cylinder, polygon, prism, revolve, rounded_box, rounded_polyline, sweep
from touchgrasp.objects.spec import (
    ALL_FINGERS,
    WHOLE_HAND,
    AreaSpec,
    CategorySpec,
    Dimension as D,
    TaskSpec,
    code,
    phalanges,
)

HOLD = code(WHOLE_HAND)


def _shoulder(r0: float, z0: float, r1: float, z1: float, n: int = 6) -> list[tuple[float, float]]:
    """A smooth (cosine) transition from radius r0 at z0 to r1 at z1, end points excluded."""
    s = np.linspace(0.0, 1.0, n + 2)[1:-1]
    w = 0.5 - 0.5 * np.cos(np.pi * s)
    return [(r0 + (r1 - r0) * wi, z0 + (z1 - z0) * si) for wi, si in zip(w, s)]


# ------------------------------------------------------------------------------------ bottle
def _bottle(d, rng) -> Assembly:
    H, R = d["height"], d["diameter"] / 2
    nr = d["neck_diameter"] / 2
    ch, nh, sh = d["cap_height"], d["neck_height"], d["shoulder_height"]
    z_neck = H - ch - nh
    z_sh = z_neck - sh
    profile = [(0, 0), (R - 0.005, 0), (R, 0.005), (R, z_sh), *_shoulder(R, z_sh, nr, z_neck), (nr, z_neck), (nr, H - 0.002), (0, H - 0.002)]
    body = revolve(profile, segments=40)
    cap = cylinder(nr + 0.0015, ch, start=H - ch, segments=40)
    return Assembly().add("body", body).add("cap", cap)


BOTTLE = CategorySpec(
    name="bottle",
    summary="screw-cap drink bottle standing upright: body, shoulder and neck, cap on top",
    sources="PET drink bottles 0.33-1.5 l (28 mm PCO 1881 neck), YCB 006/021/022 bottles",
    dimensions=(
        D("height", 0.150, 0.300, "overall height with the cap"),
        D("diameter", 0.055, 0.090, "body diameter"),
        D("neck_diameter", 0.025, 0.030, "neck (thread) diameter"),
        D("neck_height", 0.010, 0.025, "visible neck below the cap"),
        D("shoulder_height", 0.020, 0.060, "shoulder height (body to neck)"),
        D("cap_height", 0.012, 0.022, "cap height"),
    ),
    parts=("body", "cap"),
    tasks=(
        TaskSpec("hold", (AreaSpec("body", HOLD, ("body",)),), "the whole hand wraps the body"),
        TaskSpec(
            "open",
            (
                AreaSpec("cap", code(phalanges("thumb", "index", "middle", which=("distal",))), ("cap",)),
                AreaSpec("body", code(phalanges("ring", "little") + ("palm",), ["firmly_touch"]), ("body",)),
            ),
            "thumb, index and middle fingertips turn the cap; palm, ring and little fingers hold the body (seed Fig. 3)",
        ),
    ),
    build=_bottle,
    extent=(0.15, 0.30),
    pose="standing, Z up",
)


# ------------------------------------------------------------------------------------ spray can
VALVE_CUP_RADIUS = 0.0127  # the standard 1-inch aerosol valve cup


def _spray_can(d, rng) -> Assembly:
    H, R = d["height"], d["diameter"] / 2
    dome = 0.4 * R
    z_dome = H - dome - 0.006
    profile = [(0, 0), (R - 0.003, 0), (R, 0.003), (R, z_dome), *_shoulder(R, z_dome, VALVE_CUP_RADIUS + 0.002, H - 0.006)]
    profile += [(VALVE_CUP_RADIUS + 0.002, H - 0.006), (VALVE_CUP_RADIUS, H), (0, H)]
    body = revolve(profile, segments=40)
    ar = d["actuator_diameter"] / 2
    ah = d["actuator_height"]
    actuator = cylinder(ar, ah + 0.002, start=H - 0.002, radius_top=0.92 * ar, segments=32)
    return Assembly().add("body", body).add("actuator", actuator)


SPRAY_CAN = CategorySpec(
    name="spray_can",
    summary="aerosol can standing upright: cylindrical body, domed top with valve cup, push actuator",
    sources="aerosol can sizes (45-66 mm diameter, 1-inch valve cup) of paint, deodorant and lubricant cans",
    dimensions=(
        D("height", 0.120, 0.240, "can height without the actuator"),
        D("diameter", 0.045, 0.066, "can diameter"),
        D("actuator_diameter", 0.016, 0.024, "spray actuator (button) diameter"),
        D("actuator_height", 0.010, 0.018, "actuator height above the valve cup"),
    ),
    parts=("body", "actuator"),
    tasks=(
        TaskSpec(
            "spray",
            (
                AreaSpec("actuator", code(["index_distal"], ["press"]), ("actuator",)),
                AreaSpec("body", code(phalanges("thumb", "middle", "ring", "little") + ("palm",)), ("body",)),
            ),
            "the index fingertip presses the actuator; the rest of the hand holds the can",
        ),
        TaskSpec("hold", (AreaSpec("body", HOLD, ("body",)),), "the whole hand wraps the can"),
    ),
    build=_spray_can,
    extent=(0.13, 0.26),
    pose="standing, Z up",
)


# ------------------------------------------------------------------------------------ spray bottle
def _spray_bottle(d, rng) -> Assembly:
    bh, W, Dp = d["body_height"], d["body_width"], d["body_depth"]
    R = W / 2
    nr = d["neck_diameter"] / 2
    sh = 0.3 * R
    profile = [(0, 0), (R - 0.006, 0), (R, 0.006), (R, bh - sh), *_shoulder(R, bh - sh, 1.25 * nr, bh), (1.25 * nr, bh), (0, bh)]
    body = revolve(profile, segments=40).scale((1.0, Dp / W, 1.0))
    tl = d["trigger_length"]
    nh = tl + d["trigger_clearance"]
    neck = cylinder(nr, nh + 0.006, start=bh - 0.003, segments=32)
    hl, hh = d["head_length"], d["head_height"]
    z_head = bh + nh
    head = rounded_box((hl, 2.3 * nr, hh), 0.006, (hl / 2 - 1.6 * nr, 0, z_head + hh / 2 - 0.002), segments=12)
    x_front = hl - 1.6 * nr
    nozzle = cylinder(0.0055, 0.012, axis="x", start=x_front - 0.003, center=(0, 0, z_head + 0.55 * hh), segments=16)
    tx = nr + 0.012
    trigger = box((0.009, d["trigger_width"], tl + 0.003), (tx + 0.0045, 0, z_head - tl / 2 + 0.0015 - 0.002))
    return (
        Assembly()
        .add("body", body)
        .add("neck", neck)
        .add("head", head)
        .add("nozzle", nozzle)
        .add("trigger", trigger)
    )


SPRAY_BOTTLE = CategorySpec(
    name="spray_bottle",
    summary="trigger-sprayer bottle standing upright: oval body, neck, sprayer head pointing +X, trigger under its front",
    sources="500-750 ml trigger-sprayer bottles (28/400 closures), YCB 021 bleach cleanser and spray bottles",
    dimensions=(
        D("body_height", 0.150, 0.220, "bottle height to the shoulder"),
        D("body_width", 0.070, 0.100, "bottle width (X)"),
        D("body_depth", 0.045, 0.070, "bottle depth (Y)"),
        D("neck_diameter", 0.026, 0.032, "neck / shroud diameter"),
        D("trigger_length", 0.030, 0.045, "trigger length below the head"),
        D("trigger_width", 0.012, 0.018, "trigger width"),
        D("trigger_clearance", 0.008, 0.016, "gap between the trigger tip and the shoulder"),
        D("head_length", 0.060, 0.090, "sprayer head length"),
        D("head_height", 0.025, 0.040, "sprayer head height"),
    ),
    parts=("body", "neck", "head", "nozzle", "trigger"),
    tasks=(
        TaskSpec(
            "spray",
            (
                AreaSpec("trigger", code(phalanges("index", "middle", which=("distal",)), ["press"]), ("trigger",)),
                AreaSpec("neck", code(phalanges("thumb", "ring", "little") + ("palm",), ["firmly_touch"]), ("neck",)),
            ),
            "index and middle fingertips pull the trigger; thumb, ring, little and palm hold the neck (seed Fig. 3)",
        ),
        TaskSpec("hold", (AreaSpec("body", HOLD, ("body",)),), "the whole hand holds the bottle's body"),
    ),
    build=_spray_bottle,
    extent=(0.20, 0.34),
    pose="standing, Z up, nozzle towards +X",
)


# ------------------------------------------------------------------------------------ pitcher
def _pitcher(d, rng) -> Assembly:
    H, R = d["height"], d["diameter"] / 2
    Rt = d["taper"] * R

    def radius_at(z: float) -> float:
        return R + (Rt - R) * z / H

    body = revolve([(0, 0), (R - 0.006, 0), (R, 0.006), (Rt, H - 0.004), (Rt - 0.004, H), (0, H)], segments=48)
    span = d["handle_span"] * H
    z_top, z_bot = H - 0.03, H - 0.03 - span
    reach = d["handle_reach"]
    x_top, x_bot = -(radius_at(z_top) - 0.004), -(radius_at(z_bot) - 0.004)
    x_out = -(max(radius_at(z_top), radius_at(z_bot)) + reach)
    ht = d["handle_thickness"]
    path = rounded_polyline([(x_top, 0, z_top), (x_out, 0, z_top), (x_out, 0, z_bot), (x_bot, 0, z_bot)], 0.9 * ht, arc_points=6)
    handle = sweep(path, d["handle_width"] / 2, ht / 2, segments=16)
    sl = d["spout_length"]
    spout = prism(polygon([(Rt - 0.012, -0.022), (Rt - 0.012, 0.022), (Rt + sl, 0.0)]), 0.022, base=H - 0.02)
    return Assembly().add("body", body).add("handle", handle).add("spout", spout)


PITCHER = CategorySpec(
    name="pitcher",
    summary="lidded jug standing upright: tapered body, loop handle at -X, spout at +X",
    sources="1-2 l jugs and pitchers, YCB 019_pitcher_base",
    dimensions=(
        D("height", 0.160, 0.250, "body height"),
        D("diameter", 0.100, 0.140, "body diameter at the base"),
        D("taper", 0.82, 0.95, "top diameter as a fraction of the base", unit="1"),
        D("handle_span", 0.45, 0.65, "handle height as a fraction of the body", unit="1"),
        D("handle_reach", 0.025, 0.040, "handle's clear reach from the body"),
        D("handle_width", 0.018, 0.026, "handle width"),
        D("handle_thickness", 0.010, 0.016, "handle thickness"),
        D("spout_length", 0.015, 0.030, "spout length beyond the rim"),
    ),
    parts=("body", "handle", "spout"),
    tasks=(
        TaskSpec(
            "pour",
            (
                AreaSpec(
                    "handle",
                    code(phalanges("index", "middle", "ring", "little") + phalanges("thumb", which=("distal", "middle")) + ("palm",), ["firmly_touch"]),
                    ("handle",),
                ),
            ),
            "the fingers wrap the handle, thumb on top, to lift and tilt",
        ),
        TaskSpec("hold", (AreaSpec("body", code(ALL_FINGERS + ("palm",)), ("body",)),), "the whole hand supports the body"),
    ),
    build=_pitcher,
    extent=(0.16, 0.26),
    pose="standing, Z up, handle at -X, spout at +X",
)

SPECS = (BOTTLE, SPRAY_CAN, SPRAY_BOTTLE, PITCHER)
