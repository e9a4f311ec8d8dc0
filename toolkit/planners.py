"""The seam for grasp planners: anything that takes an observation and returns ranked grasps.

The optimiser, the semantic grasp network and, later, learned-quality refinement, a
cross-entropy-method policy or a box-decomposition planner all register here by name, so the CLI
and evaluation can run any of them the same way.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from touchgrasp.errors import TouchgraspError


@dataclass
class Observation:
    """What a planner sees: an annotated object (full knowledge) and/or a point cloud."""

    annotation: object | None = None  # touchgrasp.dataset.ObjectAnnotation
    task: str | None = None
    points: np.ndarray | None = None  # [N,3] object frame, metres
    normals: np.ndarray | None = None  # [N,3]
    point_codes: np.ndarray | None = None  # [N] 20-bit codes (0 = non-functional)
    extras: dict = field(default_factory=dict)


class Planner(Protocol):
    name: str

    def plan(self, obs: Observation, num: int, seed: int = 0):  # -> touchgrasp.grasps.GraspSet
        """Return ``num`` grasps, best first (the set's metrics say how they were ranked)."""
        ...


_REGISTRY: dict[str, Callable[..., Planner]] = {}

# Modules that register the planners touchgrasp ships. They are imported on first lookup, so
# `make("network")` works without the caller importing the module first, while importing
# touchgrasp.planners stays cheap (no torch). A new planner adds its module here.
PROVIDERS: tuple[str, ...] = ("touchgrasp.synthesis", "touchgrasp.models.predict")
_providers_loaded = False


def _load_providers() -> None:
    global _providers_loaded
    if _providers_loaded:
        return
    import importlib

    for module in PROVIDERS:
        importlib.import_module(module)
    _providers_loaded = True


def register(name: str):
    """Decorator: register a planner factory under ``name``."""

    def deco(factory):
        if name in _REGISTRY:
            raise ValueError(f"planner {name!r} is registered twice")
        _REGISTRY[name] = factory
        return factory

    return deco


def make(name: str, **kwargs) -> Planner:
    _load_providers()
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise TouchgraspError(f"unknown planner {name!r}; known: {', '.join(sorted(_REGISTRY)) or 'none'}") from None
    return factory(**kwargs)


def names() -> list[str]:
    _load_providers()
    return sorted(_REGISTRY)
