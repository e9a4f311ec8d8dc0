"""What a category declares (dimension ranges, parts, tasks and codes) and how a seed becomes an
ObjectAnnotation from it.

A category's generator samples every dimension uniformly in its documented range from
``numpy.random.default_rng([seed, category_key])``, builds the labelled solid, centres its
bounding box on the origin (Z up), and turns the part labels into one partition per task: each
task names its functional areas by the parts they cover; every other part goes into the task's
code-0 area ``rest``.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from touchgrasp.codes import FINGERS, PHALANGES, SemanticCode
from touchgrasp.dataset.annotation import Area, ObjectAnnotation
from touchgrasp.errors import TouchgraspError
from touchgrasp.objects.parts import Assembly

REST = "rest"  # the code-0 area of every task: faces no hand part should touch
GENERATOR_VERSION = "1"  # bump when any generator's geometry changes (the manifest records it)
SOURCE = "touchgrasp.objects"
LICENSE = "Apache-2.0"


class ObjectError(TouchgraspError, ValueError):
    """A bad request to a generator: unknown category or dimension, or a value out of range."""


# ------------------------------------------------------------------------------------ codes
def phalanges(*fingers: str, which: tuple[str, ...] = PHALANGES) -> tuple[str, ...]:
    """Hand-part names of the given fingers (all three phalanges unless ``which`` says)."""
    return tuple(f"{f}_{p}" for f in fingers for p in which)


ALL_FINGERS = phalanges(*FINGERS)
WHOLE_HAND = ALL_FINGERS + ("palm",)


def code(parts=(), intentions=()) -> SemanticCode:
    return SemanticCode.from_parts(tuple(parts), tuple(intentions))


# ------------------------------------------------------------------------------------ declarations
@dataclass(frozen=True)
class Dimension:
    """A sampled dimension: metres (or degrees / a fraction where ``unit`` says so)."""

    name: str
    low: float
    high: float
    doc: str
    unit: str = "m"

    def __post_init__(self) -> None:
        if not self.low <= self.high:
            raise ValueError(f"dimension {self.name}: low {self.low} > high {self.high}")


@dataclass(frozen=True)
class AreaSpec:
    """A functional area: its stable name, its code, and the parts whose faces it holds."""

    name: str
    code: SemanticCode
    parts: tuple[str, ...]


@dataclass(frozen=True)
class TaskSpec:
    name: str
    areas: tuple[AreaSpec, ...]
    doc: str = ""


@dataclass(frozen=True)
class CategorySpec:
    """One category: its dimension ranges, the parts its builder makes, its tasks and codes.

    ``build(dims, rng)`` returns an Assembly; ``dims`` holds every dimension by name.
    ``extent`` is the documented range of the object's largest bounding-box side.
    """

    name: str
    summary: str
    sources: str
    dimensions: tuple[Dimension, ...]
    parts: tuple[str, ...]
    tasks: tuple[TaskSpec, ...]
    build: Callable[[Mapping[str, float], np.random.Generator], Assembly] = field(repr=False)
    extent: tuple[float, float] = (0.0, np.inf)
    pose: str = ""

    def dimension(self, name: str) -> Dimension:
        for d in self.dimensions:
            if d.name == name:
                return d
        raise ObjectError(
            f"{self.name}: unknown dimension {name!r}; dimensions: {', '.join(d.name for d in self.dimensions)}"
        )

    @property
    def ranges(self) -> dict[str, tuple[float, float]]:
        return {d.name: (d.low, d.high) for d in self.dimensions}

    def sample(self, seed: int, **overrides: float) -> tuple[dict[str, float], np.random.Generator]:
        """The dimensions for ``seed`` (overrides replace sampled values) and the builder's rng."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ObjectError(f"{self.name}: seed must be a non-negative integer, not {seed!r}")
        rng = np.random.default_rng([int(seed), zlib.crc32(self.name.encode())])
        # Draw every dimension even when overridden, so overriding one leaves the others as they were.
        dims = {d.name: float(rng.uniform(d.low, d.high)) for d in self.dimensions}
        for name, value in overrides.items():
            d = self.dimension(name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ObjectError(f"{self.name}: {name} must be a number ({d.unit}), not {value!r}") from None
            if not d.low <= value <= d.high:
                raise ObjectError(
                    f"{self.name}: {name}={value:g} {d.unit} is outside the documented range "
                    f"{d.low:g}..{d.high:g} {d.unit} ({d.doc})"
                )
            dims[name] = value
        return dims, rng

    def generate(self, seed: int, name: str | None = None, **overrides: float) -> ObjectAnnotation:
        dims, rng = self.sample(seed, **overrides)
        mesh = self.build(dims, rng).build()
        if tuple(sorted(mesh.part_names)) != tuple(sorted(self.parts)):
            raise ObjectError(f"{self.name}: builder made parts {mesh.part_names}, declared {self.parts}")
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        vertices = mesh.vertices - 0.5 * (lo + hi)
        metadata = {
            "generator": f"{SOURCE}.{self.name}",
            "generator_version": GENERATOR_VERSION,
            "seed": str(int(seed)),
        }
        # repr of a float round-trips exactly, so the dimensions can be read back bit for bit
        metadata.update({f"dim:{k}": repr(v) for k, v in dims.items()})
        ann = ObjectAnnotation(
            name=name or f"{self.name}_{int(seed):03d}",
            category=self.name,
            vertices=vertices,
            faces=mesh.faces,
            source=f"{SOURCE}.{self.name} seed={int(seed)}",
            license=LICENSE,
            metadata=metadata,
        )
        part_faces = {p: mesh.part_faces(p) for p in mesh.part_names}
        for task in self.tasks:
            used = {p for a in task.areas for p in a.parts}
            areas = [Area(a.name, a.code, np.concatenate([part_faces[p] for p in a.parts])) for a in task.areas]
            rest = [part_faces[p] for p in mesh.part_names if p not in used]
            if rest:
                areas.append(Area(REST, SemanticCode(0), np.concatenate(rest)))
            ann.add_task(task.name, areas)
        return ann


def dims_of(ann: ObjectAnnotation) -> dict[str, float]:
    """The dimensions a generated object was built with (from its metadata)."""
    return {k[4:]: float(v) for k, v in ann.metadata.items() if k.startswith("dim:")}
