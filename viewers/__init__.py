"""rerun viewers: the review of a grasp set and the training curves.

Owns: ``touchgrasp review`` recordings (``review.write_review``, ``review.log_review``; entity
layout in the ``review`` module docstring) and the training-curve log ``touchgrasp train``
writes (``training.TrainingLog``). rerun is imported only when a recording is made.
"""
from __future__ import annotations

from touchgrasp.viewers.review import CRITERIA, Contacts, Criterion, PosedHand, judge, pose_hand, write_review
from touchgrasp.viewers.training import TrainingLog

__all__ = ["CRITERIA", "Contacts", "Criterion", "PosedHand", "TrainingLog", "judge", "pose_hand", "write_review"]
