"""USD scene export: one stage with the annotated object, the hand and every grasp as a variant.

Owns: ``touchgrasp export-usd`` (``scene.export_scene``; the stage layout is in the ``scene``
module docstring), the approach → close keyframes (``keyframes``), the hand tree the exporter
walks (``hand_tree``) and the UsdPhysics schemas of ``--physics`` (``physics``).
The object part is the annotation store's own writer (touchgrasp.dataset.store), copied in.
"""
from __future__ import annotations

from touchgrasp.usd.scene import GraspContacts, build_stage, export_scene

__all__ = ["GraspContacts", "build_stage", "export_scene"]
