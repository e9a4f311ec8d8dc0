"""Object categories known to touchgrasp: the seed dataset's 18, plus those of the YCB objects."""
from __future__ import annotations

# The 18 categories of the seed dataset ("Toward Human-Like Grasp", ICCV 2021); each has a
# procedural generator in touchgrasp.objects.
SEED_CATEGORIES: tuple[str, ...] = (
    "electric_drill",
    "clamp",
    "hammer",
    "flashlight",
    "bottle",
    "screwdriver",
    "scissors",
    "spatula",
    "spray_can",
    "spray_bottle",
    "banana",
    "pitcher",
    "camera",
    "dumbbell",
    "light_bulb",
    "pliers",
    "nail_gun",
    "stapler",
)

# Further everyday categories met in real scans (YCB) that recipes may annotate.
EXTRA_CATEGORIES: tuple[str, ...] = (
    "mug",
    "cup",
    "knife",
    "spoon",
    "bowl",
    "can",
    "box",
    "marker",
    "padlock",
    "ball",
    "cube",
    "lid",
)

CATEGORIES: tuple[str, ...] = SEED_CATEGORIES + EXTRA_CATEGORIES


def is_known_category(name: str) -> bool:
    return name in CATEGORIES
