"""Object annotations and the dataset toolkit: the USD store (store), recipes and selectors,
train/test splits (split) and surface point sampling (sampling). ``AnnotationDataset``, the
torch Dataset, is imported on first use because torch is heavy."""
from __future__ import annotations

from touchgrasp.dataset.annotation import Area, ObjectAnnotation, Task
from touchgrasp.dataset.recipes import annotate, read_recipe
from touchgrasp.dataset.sampling import PointSample, sample_area_points, sample_points
from touchgrasp.dataset.split import Split, load_split, split
from touchgrasp.dataset.store import check, find_annotations, load, save

__all__ = [
    "AnnotationDataset",
    "Area",
    "ObjectAnnotation",
    "PointSample",
    "Split",
    "Task",
    "annotate",
    "check",
    "find_annotations",
    "load",
    "load_split",
    "read_recipe",
    "sample_area_points",
    "sample_points",
    "save",
    "split",
]


def __getattr__(name: str):
    if name == "AnnotationDataset":
        from touchgrasp.dataset.torch_data import AnnotationDataset

        return AnnotationDataset
    raise AttributeError(f"module 'touchgrasp.dataset' has no attribute {name!r}")
