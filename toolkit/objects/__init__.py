"""Procedural generators for the 18 object categories of the seed dataset, with exact parts.

Each category is a ``CategorySpec`` (touchgrasp.objects.spec): documented dimension ranges, the
parts its builder makes, its tasks and their codes. A seed (plus optional dimension overrides)
gives one ``ObjectAnnotation`` whose faces carry their functional area exactly::

    from touchgrasp import objects
    ann = objects.generate("electric_drill", seed=3)
    objects.dimension_ranges("bottle")        # {"height": (0.15, 0.30), ...}
    objects.list_categories()

The builders live in family modules: tools (drill, nail gun, hammer, screwdriver, spatula),
hinged (pliers, clamp, scissors, stapler), containers (bottle, spray can, spray bottle,
pitcher), devices (flashlight, camera, light bulb), banana and dumbbell.
"""
from __future__ import annotations

from touchgrasp.dataset.annotation import ObjectAnnotation
from touchgrasp.dataset.categories import SEED_CATEGORIES
from touchgrasp.objects import banana, containers, devices, dumbbell, hinged, tools
from touchgrasp.objects.spec import (
    GENERATOR_VERSION,
    REST,
    AreaSpec,
    CategorySpec,
    Dimension,
    ObjectError,
    TaskSpec,
    dims_of,
)

_ALL = {s.name: s for m in (tools, hinged, containers, devices, banana, dumbbell) for s in m.SPECS}
# keep the seed dataset's category order
CATEGORIES: dict[str, CategorySpec] = {name: _ALL[name] for name in SEED_CATEGORIES}
assert set(CATEGORIES) == set(_ALL), "every seed category has exactly one generator"


def list_categories() -> list[str]:
    return list(CATEGORIES)


def spec(category: str) -> CategorySpec:
    try:
        return CATEGORIES[category]
    except KeyError:
        raise ObjectError(
            f"no generator for category {category!r}; categories: {', '.join(CATEGORIES)}"
        ) from None


def generate(category: str, seed: int, name: str | None = None, **overrides: float) -> ObjectAnnotation:
    """One object of ``category`` from ``seed``; keyword overrides fix named dimensions (metres)."""
    return spec(category).generate(seed, name=name, **overrides)


def dimension_ranges(category: str) -> dict[str, tuple[float, float]]:
    """The documented (low, high) range of every sampled dimension of a category."""
    return spec(category).ranges


__all__ = [
    "CATEGORIES",
    "GENERATOR_VERSION",
    "REST",
    "AreaSpec",
    "CategorySpec",
    "Dimension",
    "ObjectError",
    "TaskSpec",
    "dimension_ranges",
    "dims_of",
    "generate",
    "list_categories",
    "spec",
]
