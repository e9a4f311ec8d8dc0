"""touchgrasp: functional grasping for the Shadow Hand from semantic touch codes.

Layers (data flows one way): codes → dataset/objects → hand → kernels → quality → synthesis /
models → sim → usd / viewers. Lower layers never import higher ones.
"""
from touchgrasp.codes import INTENTIONS, PARTS, CodeError, SemanticCode
from touchgrasp.errors import AnnotationError, GraspFileError, TouchgraspError

__version__ = "0.1.0"
__all__ = [
    "PARTS",
    "INTENTIONS",
    "SemanticCode",
    "CodeError",
    "TouchgraspError",
    "AnnotationError",
    "GraspFileError",
]
