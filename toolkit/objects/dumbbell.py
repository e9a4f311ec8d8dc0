"""dumbbell: a fixed-weight dumbbell lying along X, round or hexagonal heads.

Ranges are those of 2-12 kg fixed dumbbells (cast-iron / rubber hex and round heads, handles
25-34 mm thick and 90-130 mm between the heads).
"""
from __future__ import annotations

from touchgrasp.objects.parts import Assembly, cylinder
from touchgrasp.objects.spec import WHOLE_HAND, AreaSpec, CategorySpec, Dimension as D, TaskSpec, code


def _dumbbell(d, rng) -> Assembly:
    hl, hr = d["handle_length"], d["handle_diameter"] / 2
    pr, pw = d["head_diameter"] / 2, d["head_width"]
    # hex heads (6 sides, a flat face down) or round ones; the generator's one discrete choice
    sides = 6 if rng.random() < 0.5 else 40
    handle = cylinder(hr, hl + 0.01, axis="x", start=-hl / 2 - 0.005, segments=24)
    asm = Assembly().add("handle", handle)
    for sign in (1.0, -1.0):
        start = hl / 2 if sign > 0 else -hl / 2 - pw
        head = cylinder(pr, pw, axis="x", start=start, segments=sides)
        asm.add("heads", head)
    return asm


DUMBBELL = CategorySpec(
    name="dumbbell",
    summary="fixed dumbbell lying along X: a handle between two round or hexagonal heads",
    sources="2-12 kg fixed hex / round dumbbell catalogues",
    dimensions=(
        D("handle_length", 0.090, 0.130, "handle length between the heads"),
        D("handle_diameter", 0.025, 0.034, "handle diameter"),
        D("head_diameter", 0.070, 0.140, "head diameter (across corners for hex)"),
        D("head_width", 0.030, 0.070, "head width along the handle"),
    ),
    parts=("handle", "heads"),
    tasks=(
        TaskSpec("lift", (AreaSpec("handle", code(WHOLE_HAND, ["firmly_touch"]), ("handle",)),), "a power grip around the handle"),
    ),
    build=_dumbbell,
    extent=(0.15, 0.27),
    pose="lying along X",
)

SPECS = (DUMBBELL,)
