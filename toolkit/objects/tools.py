"""Hand tools held by a handle: electric_drill, nail_gun, hammer, screwdriver, spatula.

Ranges are typical retail product dimensions (cordless 12-20 V drill/drivers, pneumatic brad
and finish nailers, 12-20 oz claw hammers, slotted screwdrivers of 75-200 mm blade, kitchen
turners) cross-checked against the YCB scans of a drill, hammer, screwdrivers and spatula.
"""
from __future__ import annotations

import manifold3d as mf

from touchgrasp.objects.parts import Assembly, box, cylinder, ellipse, polygon, prism, revolve, rounded_box, rounded_rect
from touchgrasp.objects.spec import (
    WHOLE_HAND,
    AreaSpec,
    CategorySpec,
    Dimension as D,
    TaskSpec,
    code,
    phalanges,
)

# thumb, middle, ring and little fingers with the palm: the power grip around a pistol handle
# that leaves the index finger free for the trigger (seed Fig. 2, drill).
PISTOL_GRIP = code(phalanges("thumb", "middle", "ring", "little") + ("palm",), ["firmly_touch"])
INDEX_PRESS = code(["index_distal"], ["press"])
POWER_GRIP = code(WHOLE_HAND, ["firmly_touch"])


# ------------------------------------------------------------------------------------ drill
def _drill(d, rng) -> Assembly:
    br = d["body_diameter"] / 2
    bl = d["body_length"]
    bh = d["battery_height"]
    zb = bh + d["handle_height"] + 0.6 * br  # the handle's top end sits inside the motor housing
    hx = 0.35 * bl
    body = revolve([(0, 0), (0.75 * br, 0), (br, 0.012), (br, bl), (0, bl)], axis="x").translate((0, 0, zb))
    chuck_r = d["chuck_diameter"] / 2
    chuck = cylinder(chuck_r, d["chuck_length"] + 0.003, axis="x", start=bl - 0.003, radius_top=0.8 * chuck_r)
    handle = prism(rounded_rect(d["handle_width"], d["handle_thickness"], 0.01), zb - bh + 0.005, base=bh - 0.005)
    tl = d["trigger_length"]
    tw = 0.012
    trigger = box(
        (tw + 0.003, 0.5 * d["handle_thickness"], tl),
        (hx + d["handle_width"] / 2 + tw / 2 - 0.0015, 0, zb - br - 0.004 - tl / 2),
    )
    battery = rounded_box((d["battery_length"], d["battery_width"], bh), 0.006, (hx, 0, bh / 2), segments=12)
    return (
        Assembly()
        .add("body", body)
        .add("chuck", chuck.translate((0, 0, zb)))
        .add("handle", handle.translate((hx, 0, 0)))
        .add("trigger", trigger)
        .add("battery", battery)
    )


ELECTRIC_DRILL = CategorySpec(
    name="electric_drill",
    summary="pistol-grip cordless drill: motor housing along +X, chuck in front, handle down to a battery pack",
    sources="cordless drill/driver spec sheets (12-20 V class), YCB 035_power_drill",
    dimensions=(
        D("body_length", 0.15, 0.21, "motor housing length (rear to chuck)"),
        D("body_diameter", 0.050, 0.066, "motor housing diameter"),
        D("chuck_length", 0.040, 0.060, "keyless chuck length"),
        D("chuck_diameter", 0.030, 0.044, "chuck diameter at its rear"),
        D("handle_height", 0.090, 0.120, "handle from battery to housing"),
        D("handle_width", 0.034, 0.044, "handle depth along the barrel"),
        D("handle_thickness", 0.028, 0.036, "handle thickness across the palm"),
        D("trigger_length", 0.016, 0.026, "trigger height"),
        D("battery_height", 0.040, 0.060, "battery pack height"),
        D("battery_length", 0.080, 0.110, "battery pack length"),
        D("battery_width", 0.060, 0.080, "battery pack width"),
    ),
    parts=("body", "chuck", "handle", "trigger", "battery"),
    tasks=(
        TaskSpec(
            "use",
            (AreaSpec("trigger", INDEX_PRESS, ("trigger",)), AreaSpec("handle", PISTOL_GRIP, ("handle",))),
            "drill: index finger presses the trigger, the rest of the hand grips the handle (seed Fig. 2)",
        ),
    ),
    build=_drill,
    extent=(0.15, 0.30),
    pose="upright as held: barrel along +X, handle down (-Z)",
)


# ------------------------------------------------------------------------------------ nail gun
def _nail_gun(d, rng) -> Assembly:
    r = d["body_diameter"] / 2
    nl = d["nose_length"]
    top = nl + d["body_height"]
    hr = d["handle_diameter"] / 2
    hl = d["handle_length"]
    zh = top - 0.6 * r
    body = revolve([(0, nl), (r, nl), (r, top - 0.3 * r), (0.7 * r, top), (0, top)])
    nose = cylinder(d["nose_diameter"] / 2, nl + 0.006)
    handle = revolve([(0, 0), (hr, 0.004), (hr, hl - 0.004), (0.8 * hr, hl), (0, hl)], axis="x")
    handle = handle.rotate((0, 0, 180)).translate((0, 0, zh))  # it runs from the body towards -X
    tl = d["trigger_length"]
    tx = -(r + 0.008)
    trigger = box((0.010, 0.010, tl + 0.003), (tx - 0.005, 0, zh - hr - tl / 2 + 0.0015))
    ml = d["magazine_length"]
    mh = d["magazine_height"]
    mz = 0.3 * nl
    magazine = box((ml, 0.024, mh), (0.01 - ml / 2, 0, mz + mh / 2))
    strut_x = -hl + hr
    strut = cylinder(0.6 * hr, zh - (mz + mh) + 0.006, start=mz + mh - 0.003, center=(strut_x, 0, 0))
    return (
        Assembly()
        .add("body", body)
        .add("nose", nose)
        .add("handle", handle)
        .add("trigger", trigger)
        .add("magazine", magazine)
        .add("strut", strut)
    )


NAIL_GUN = CategorySpec(
    name="nail_gun",
    summary="pneumatic nailer: vertical cylinder housing, nose down, handle to the rear with a trigger under it, magazine below",
    sources="brad / finish nailer spec sheets (16-18 gauge)",
    dimensions=(
        D("body_height", 0.170, 0.240, "cylinder housing height"),
        D("body_diameter", 0.060, 0.080, "cylinder housing diameter"),
        D("nose_length", 0.035, 0.055, "nose (contact tip) length below the housing"),
        D("nose_diameter", 0.016, 0.024, "nose diameter"),
        D("handle_length", 0.120, 0.150, "handle length from the housing"),
        D("handle_diameter", 0.032, 0.040, "handle diameter"),
        D("trigger_length", 0.018, 0.028, "trigger height below the handle"),
        D("magazine_length", 0.150, 0.220, "nail magazine length"),
        D("magazine_height", 0.030, 0.048, "nail magazine height"),
    ),
    parts=("body", "nose", "handle", "trigger", "magazine", "strut"),
    tasks=(
        TaskSpec(
            "shoot",
            (AreaSpec("trigger", INDEX_PRESS, ("trigger",)), AreaSpec("handle", PISTOL_GRIP, ("handle",))),
            "index finger pulls the trigger, thumb, middle, ring, little and palm hold the handle",
        ),
    ),
    build=_nail_gun,
    extent=(0.20, 0.33),
    pose="upright as held: nose down (-Z), handle towards -X",
)


# ------------------------------------------------------------------------------------ hammer
def _hammer(d, rng) -> Assembly:
    hl = d["handle_length"]
    gl = d["grip_fraction"] * hl
    ry, rz = d["handle_width"] / 2, d["handle_thickness"] / 2
    hr = d["head_diameter"] / 2
    hlen = d["head_length"]
    # rubber grip 1.5 mm proud of the shaft, so the two surfaces never coincide
    grip = prism(polygon(ellipse(ry + 0.0015, rz + 0.0015)), gl, axis="x")
    shaft = prism(polygon(ellipse(ry, rz)), hl - gl + 0.01 + 0.3 * hr, axis="x", base=gl - 0.01)
    face = cylinder(hr, 0.45 * hlen, axis="y", start=-0.4 * hlen, center=(hl, 0, 0))
    claw = cylinder(0.85 * hr, 0.6 * hlen, axis="y", start=0.04 * hlen, radius_top=0.3 * hr)
    claw = claw.scale((1.0, 1.0, 0.55)).translate((hl, 0, 0))
    return Assembly().add("grip", grip).add("shaft", shaft).add("head", face).add("head", claw)


HAMMER = CategorySpec(
    name="hammer",
    summary="claw hammer lying flat: handle along +X, head across (Y) at the far end",
    sources="12-20 oz claw hammer catalogue dimensions, YCB 048_hammer",
    dimensions=(
        D("handle_length", 0.260, 0.330, "handle length from the butt to the head's axis"),
        D("handle_width", 0.026, 0.034, "handle width (across, in the head's direction)"),
        D("handle_thickness", 0.018, 0.024, "handle thickness (lying flat)"),
        D("grip_fraction", 0.38, 0.50, "grip length as a fraction of the handle", unit="1"),
        D("head_length", 0.100, 0.140, "head length, face to claw tip"),
        D("head_diameter", 0.026, 0.034, "head (face) diameter"),
    ),
    parts=("grip", "shaft", "head"),
    tasks=(
        TaskSpec(
            "hammer",
            (AreaSpec("grip", POWER_GRIP, ("grip",)),),
            "power grip of the whole hand on the grip at the butt end",
        ),
    ),
    build=_hammer,
    extent=(0.26, 0.35),
    pose="lying flat: handle along +X, head along Y",
)


# ------------------------------------------------------------------------------------ screwdriver
def _screwdriver(d, rng) -> Assembly:
    hl, hr = d["handle_length"], d["handle_diameter"] / 2
    sl, sr = d["shaft_length"], d["shaft_diameter"] / 2
    handle = revolve(
        [(0, 0), (0.8 * hr, 0), (hr, 0.1 * hl), (hr, 0.72 * hl), (0.62 * hr, 0.95 * hl), (2.2 * sr, hl), (0, hl)],
        axis="x",
    )
    shaft = cylinder(sr, sl + 0.006, axis="x", start=hl - 0.005, segments=16)
    tl = 2.5 * d["shaft_diameter"]
    x0 = hl + sl
    tip = mf.Manifold.batch_hull(
        [cylinder(sr, 0.001, axis="x", start=x0 - 0.001, segments=16), box((0.0005, 2.2 * sr, 0.5 * sr), (x0 + tl, 0, 0))]
    )
    return Assembly().add("handle", handle).add("shaft", shaft).add("tip", tip)


SCREWDRIVER = CategorySpec(
    name="screwdriver",
    summary="slotted screwdriver lying along +X: handle, round shaft, flat tip",
    sources="slotted screwdriver catalogues (75-200 mm blades), YCB 043/044 screwdrivers",
    dimensions=(
        D("handle_length", 0.080, 0.120, "handle length"),
        D("handle_diameter", 0.025, 0.038, "handle diameter"),
        D("shaft_length", 0.060, 0.200, "exposed shaft length"),
        D("shaft_diameter", 0.004, 0.008, "shaft diameter"),
    ),
    parts=("handle", "shaft", "tip"),
    tasks=(
        TaskSpec(
            "turn",
            (AreaSpec("handle", POWER_GRIP, ("handle",)),),
            "the whole hand wraps the handle and turns it firmly",
        ),
    ),
    build=_screwdriver,
    extent=(0.14, 0.35),
    pose="lying along +X, tip at +X",
)


# ------------------------------------------------------------------------------------ spatula
def _spatula(d, rng) -> Assembly:
    hl, hw, ht = d["handle_length"], d["handle_width"], d["handle_thickness"]
    nl = d["neck_length"]
    bl, bw, bt = d["blade_length"], d["blade_width"], d["blade_thickness"]
    handle = rounded_box((hl, hw, ht), 0.45 * ht, (hl / 2, 0, 0), segments=12)
    neck = box((nl + 0.016, 0.012, 0.004), (hl + nl / 2, 0, 0))
    blade = prism(rounded_rect(bl, bw, 0.012), bt, base=-bt / 2).translate((hl + nl + bl / 2 - 0.004, 0, 0))
    return Assembly().add("handle", handle).add("neck", neck).add("blade", blade)


SPATULA = CategorySpec(
    name="spatula",
    summary="kitchen turner lying flat: handle along +X, thin neck, flat blade",
    sources="kitchen turner catalogues, YCB 033_spatula",
    dimensions=(
        D("handle_length", 0.120, 0.170, "handle length"),
        D("handle_width", 0.020, 0.030, "handle width"),
        D("handle_thickness", 0.012, 0.020, "handle thickness"),
        D("neck_length", 0.030, 0.060, "neck length between handle and blade"),
        D("blade_length", 0.070, 0.100, "blade length"),
        D("blade_width", 0.060, 0.090, "blade width"),
        D("blade_thickness", 0.002, 0.004, "blade thickness"),
    ),
    parts=("handle", "neck", "blade"),
    tasks=(
        TaskSpec("flip", (AreaSpec("handle", POWER_GRIP, ("handle",)),), "the whole hand holds the handle"),
    ),
    build=_spatula,
    extent=(0.21, 0.34),
    pose="lying flat: handle along +X, blade at +X",
)

SPECS = (ELECTRIC_DRILL, NAIL_GUN, HAMMER, SCREWDRIVER, SPATULA)
