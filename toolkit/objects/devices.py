"""Small devices with a button or a glass: flashlight, camera, light_bulb.

Ranges are typical product dimensions: AA/18650 LED torches, compact and mirrorless cameras,
and A-series / globe household bulbs with E26/E27 Edison screw bases (26-27 mm thread, 3.6 mm
pitch, IEC 60061-1).
"""
from __future__ import annotations

import numpy as np

from touchgrasp.objects.parts import Assembly, cylinder, revolve, rounded_box
from touchgrasp.objects.spec import AreaSpec, CategorySpec, Dimension as D, TaskSpec, code, phalanges, WHOLE_HAND


# ------------------------------------------------------------------------------------ flashlight
def _flashlight(d, rng) -> Assembly:
    L, br = d["length"], d["body_diameter"] / 2
    hr, hl = d["head_diameter"] / 2, d["head_length"]
    z_head = L - hl
    body = revolve([(0, 0), (br - 0.002, 0), (br, 0.002), (br, z_head + 0.003), (0, z_head + 0.003)], segments=36)
    head = revolve([(0, z_head), (br - 0.0005, z_head), (hr, z_head + 0.6 * hl), (hr, L - 0.001), (hr - 0.001, L), (0, L)], segments=36)
    sw = d["switch_diameter"] / 2
    zs = d["switch_position"] * z_head
    switch = cylinder(sw, 0.0045, axis="x", start=br - 0.002, center=(0, 0, zs), segments=16)
    return Assembly().add("body", body).add("head", head).add("switch", switch)


FLASHLIGHT = CategorySpec(
    name="flashlight",
    summary="LED torch standing on its tail: body tube, flared head on top, side push switch (+X)",
    sources="AA / 18650 LED torch spec sheets",
    dimensions=(
        D("length", 0.120, 0.250, "overall length"),
        D("body_diameter", 0.022, 0.034, "body tube diameter"),
        D("head_diameter", 0.032, 0.050, "head (bezel) diameter"),
        D("head_length", 0.025, 0.045, "head length"),
        D("switch_diameter", 0.008, 0.012, "side switch diameter"),
        D("switch_position", 0.60, 0.85, "switch height as a fraction of the body tube", unit="1"),
    ),
    parts=("body", "head", "switch"),
    tasks=(
        TaskSpec(
            "use",
            (
                AreaSpec("switch", code(["thumb_distal"], ["press"]), ("switch",)),
                AreaSpec("body", code(phalanges("index", "middle", "ring", "little") + ("palm",)), ("body",)),
            ),
            "the thumb presses the switch, the fingers and palm hold the body (seed Fig. 2)",
        ),
    ),
    build=_flashlight,
    extent=(0.12, 0.25),
    pose="standing on its tail, Z up, switch towards +X",
)


# ------------------------------------------------------------------------------------ camera
def _camera(d, rng) -> Assembly:
    w, h, dp = d["width"], d["height"], d["depth"]
    body = rounded_box((w, dp, h), 0.006, (0, 0, h / 2), segments=12)
    gw, gd = d["grip_width"], d["grip_depth"]
    x_grip = -w / 2 + gw / 2 + 0.004  # the right hand's side seen from behind (the camera faces -Y)
    grip = rounded_box((gw, gd + 0.006, 0.92 * h), 0.007, (x_grip, -dp / 2 - gd / 2 + 0.003, 0.46 * h + 0.002), segments=12)
    lr, ll = d["lens_diameter"] / 2, d["lens_length"]
    x_lens = min(max(0.08 * w, x_grip + gw / 2 + lr + 0.003), w / 2 - lr - 0.002)
    lens = cylinder(lr, ll + 0.003, axis="y", start=-ll - 0.003, radius_top=lr, center=(x_lens, -dp / 2 + 0.003, 0.5 * h), segments=36)
    sr = d["shutter_diameter"] / 2
    shutter = cylinder(sr, 0.0055, start=h - 0.002, center=(x_grip, -0.15 * dp, 0), segments=16)
    return Assembly().add("body", body).add("grip", grip).add("lens", lens).add("shutter", shutter)


CAMERA = CategorySpec(
    name="camera",
    summary="compact / mirrorless camera: body, hand grip and shutter button at -X, lens towards -Y",
    sources="compact and mirrorless camera spec sheets (body 110-140 mm wide)",
    dimensions=(
        D("width", 0.110, 0.140, "body width"),
        D("height", 0.065, 0.090, "body height"),
        D("depth", 0.030, 0.045, "body depth without grip and lens"),
        D("grip_width", 0.020, 0.028, "grip width"),
        D("grip_depth", 0.010, 0.020, "grip depth in front of the body"),
        D("lens_diameter", 0.040, 0.060, "lens barrel diameter"),
        D("lens_length", 0.015, 0.050, "lens barrel length"),
        D("shutter_diameter", 0.008, 0.012, "shutter button diameter"),
    ),
    parts=("body", "grip", "lens", "shutter"),
    tasks=(
        TaskSpec(
            "shoot",
            (
                AreaSpec("shutter", code(["index_distal"], ["press"]), ("shutter",)),
                AreaSpec(
                    "body",
                    code(phalanges("thumb", "middle", "ring", "little") + ("index_middle", "index_proximal", "palm")),
                    ("body", "grip"),
                ),
            ),
            "the index fingertip presses the shutter, the rest of the hand holds the body (seed Fig. 3)",
        ),
    ),
    build=_camera,
    extent=(0.11, 0.14),
    pose="upright, Z up, lens towards -Y",
)


# ------------------------------------------------------------------------------------ light bulb
THREAD_PITCH = 0.0036  # Edison screw E26/E27


def _light_bulb(d, rng) -> Assembly:
    H, gr = d["height"], d["glass_diameter"] / 2
    br, bh = d["base_diameter"] / 2, d["base_height"]
    # thread crests and roots, then the shell's top edge
    prof = [(0, 0), (0.0045, 0), (0.0045, 0.0025), (0.75 * br, 0.005)]
    z = 0.007
    while z + THREAD_PITCH < bh - 0.001:
        prof += [(br - 0.0012, z), (br, z + THREAD_PITCH / 2)]
        z += THREAD_PITCH
    prof += [(br - 0.0012, z), (br, bh), (0, bh)]
    base = revolve(prof, segments=32)
    zc = H - gr
    ang = np.radians(np.linspace(-45.0, 90.0, 10))
    sphere = [(gr * np.cos(a), zc + gr * np.sin(a)) for a in ang]
    glass = revolve([(0, bh - 0.003), (0.85 * br, bh - 0.003), (0.85 * br, bh + 0.004), *sphere[:-1], (0, H)], segments=32)
    return Assembly().add("base", base).add("glass", glass)


LIGHT_BULB = CategorySpec(
    name="light_bulb",
    summary="household bulb standing on its screw base: E26/E27 threaded base, glass bulb above",
    sources="A55-A67 and G80 bulbs with E26/E27 bases (IEC 60061-1)",
    dimensions=(
        D("height", 0.095, 0.140, "overall height"),
        D("glass_diameter", 0.050, 0.080, "glass bulb diameter"),
        D("base_diameter", 0.026, 0.027, "screw base thread diameter"),
        D("base_height", 0.020, 0.026, "screw base height"),
    ),
    parts=("base", "glass"),
    tasks=(
        TaskSpec(
            "screw_in",
            (AreaSpec("glass", code(phalanges("thumb", "index", "middle", "ring", which=("distal",))), ("glass",)),),
            "four fingertips turn the glass; the base goes into the socket",
        ),
        TaskSpec("hold", (AreaSpec("glass", code(WHOLE_HAND), ("glass",)),), "the whole hand cups the glass"),
    ),
    build=_light_bulb,
    extent=(0.095, 0.14),
    pose="standing on its base, Z up",
)

SPECS = (FLASHLIGHT, CAMERA, LIGHT_BULB)
