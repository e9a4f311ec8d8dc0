"""Errors a user can act on. The CLI prints them without a traceback and exits non-zero."""
from __future__ import annotations


class TouchgraspError(Exception):
    """Base of every error caused by input (a file, a flag, a recipe), not by a bug."""


class AnnotationError(TouchgraspError, ValueError):
    """An object annotation (USD file or recipe) that is missing, malformed or inconsistent."""


class GraspFileError(TouchgraspError, ValueError):
    """A grasp-set file that is missing, malformed or of an unknown schema version."""
