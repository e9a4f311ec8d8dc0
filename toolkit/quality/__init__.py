"""Grasp quality: Ferrari–Canny ε and force closure, contacts, grasp metrics and reports.

Owns: ``epsilon`` (ε, GraspIt's "QM", L1 and L∞; the force-closure LP; the differentiable
force-closure energy), ``contacts`` (hand contacts within 5 mm of an object), ``metrics`` (the
metrics every stage reports) and ``report`` (``GraspReport``: per grasp and aggregated tables,
JSON/CSV, comparison of two runs). The protocol is in docs/evaluation.md.

    from touchgrasp.quality import epsilon, force_closure, grasp_metrics, GraspReport
    eps = epsilon(points, normals, mu=0.5, num_edges=8)         # float, -1 without closure
    r = epsilon(points, normals, return_reason=True)              # EpsilonResult(value, reason)
    m = grasp_metrics(q, R, T, annotation, task)                  # dict of [N] arrays (METRICS)
    GraspReport.from_metrics(m, q, object=..., task=...).to_json("report.json")
"""
from __future__ import annotations

from touchgrasp.quality.contacts import CONTACT_THRESHOLD, Contacts, hand_contacts, object_sdf
from touchgrasp.quality.epsilon import (
    EpsilonResult,
    LinfTooLarge,
    epsilon,
    force_closure,
    force_closure_energy,
    object_center_and_radius,
    primitive_wrenches,
)
from touchgrasp.quality.metrics import METRICS, diversity, grasp_metrics, summarize, valid_mask
from touchgrasp.quality.report import GraspReport, ReportError

__all__ = [
    "CONTACT_THRESHOLD", "Contacts", "EpsilonResult", "GraspReport", "LinfTooLarge", "METRICS",
    "ReportError", "diversity", "epsilon", "force_closure", "force_closure_energy", "grasp_metrics",
    "hand_contacts", "object_center_and_radius", "object_sdf", "primitive_wrenches", "summarize",
    "valid_mask",
]  # fmt: skip
