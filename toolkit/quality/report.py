"""GraspReport: the metrics of one grasp set, per grasp and aggregated; print, save, compare.

JSON holds everything (``meta``, ``summary``, ``per_grasp``); CSV holds the per-grasp table, one
row per grasp, with a header of metric names. Both are written atomically and never overwrite
without ``overwrite=True``.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from touchgrasp.errors import TouchgraspError
from touchgrasp.io import write_text_atomic


class ReportError(TouchgraspError, ValueError):
    """A grasp report file that is missing or malformed."""


# summary keys shown first, in this order, when a report is printed
_HEADLINE = (
    "num_grasps", "mean_doc_cm", "mean_qm", "qm_positive_rate", "mean_penetration_mm",
    "penetration_le_1mm_rate", "mean_self_penetration_mm", "mean_joint_violation_rad",
    "mean_code_satisfaction", "wrong_contact_rate", "diversity_pc1", "diversity_pc2", "diversity_pc3",
)  # fmt: skip


def _fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "nan"
    if float(v).is_integer() and abs(v) < 1e9:
        return str(int(v))
    return f"{v:.4g}"


@dataclass
class GraspReport:
    per_grasp: dict[str, np.ndarray]
    summary: dict[str, float] = field(default_factory=dict)
    meta: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.per_grasp = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in self.per_grasp.items()}
        sizes = {len(v) for v in self.per_grasp.values()}
        if len(sizes) > 1:
            raise ReportError(f"per-grasp metrics have different lengths: {sorted(sizes)}")
        self.summary = {k: float(v) for k, v in self.summary.items()}
        self.meta = {str(k): str(v) for k, v in self.meta.items()}

    @classmethod
    def from_metrics(cls, per_grasp: dict, q=None, **meta) -> "GraspReport":
        from touchgrasp.quality.metrics import summarize

        return cls(per_grasp=per_grasp, summary=summarize(per_grasp, q), meta=meta)

    def __len__(self) -> int:
        return len(next(iter(self.per_grasp.values()), []))

    # text -------------------------------------------------------------------------------------
    def table(self) -> str:
        keys = [k for k in _HEADLINE if k in self.summary] + sorted(k for k in self.summary if k not in _HEADLINE)
        width = max((len(k) for k in keys), default=0)
        head = ", ".join(f"{k}={v}" for k, v in self.meta.items())
        lines = [head] if head else []
        lines += [f"{k.ljust(width)}  {_fmt(self.summary[k])}" for k in keys]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.table()

    def compare(self, other: "GraspReport", names: tuple[str, str] = ("a", "b")) -> str:
        """Side-by-side summary of two runs with the difference (b − a)."""
        keys = [k for k in _HEADLINE if k in self.summary or k in other.summary]
        keys += sorted((set(self.summary) | set(other.summary)) - set(keys))
        width = max([len(k) for k in keys] + [6])
        lines = [f"{'metric'.ljust(width)}  {names[0]:>10}  {names[1]:>10}  {'b - a':>10}"]
        for k in keys:
            a, b = self.summary.get(k, float("nan")), other.summary.get(k, float("nan"))
            lines.append(f"{k.ljust(width)}  {_fmt(a):>10}  {_fmt(b):>10}  {_fmt(b - a):>10}")
        return "\n".join(lines)

    def differences(self, other: "GraspReport") -> dict[str, float]:
        """b − a for every summary key both reports have."""
        return {k: other.summary[k] - self.summary[k] for k in self.summary if k in other.summary}

    # files ------------------------------------------------------------------------------------
    def to_json(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        def clean(v):
            return None if isinstance(v, float) and not math.isfinite(v) else v

        doc = {
            "meta": self.meta,
            "summary": {k: clean(v) for k, v in self.summary.items()},
            "per_grasp": {k: [clean(float(x)) for x in v] for k, v in self.per_grasp.items()},
        }
        return write_text_atomic(path, json.dumps(doc, indent=1) + "\n", overwrite=overwrite)

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> "GraspReport":
        path = Path(path)
        try:
            doc = json.loads(path.read_text())
            per = {k: [np.nan if x is None else x for x in v] for k, v in doc["per_grasp"].items()}
            summ = {k: np.nan if v is None else v for k, v in doc["summary"].items()}
            return cls(per_grasp=per, summary=summ, meta=doc.get("meta", {}))
        except FileNotFoundError:
            raise ReportError(f"{path}: no such report") from None
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise ReportError(f"{path}: not a grasp report ({e})") from None

    def to_csv(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        buf = io.StringIO()
        keys = list(self.per_grasp)
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["grasp"] + keys)
        for i in range(len(self)):
            w.writerow([i] + [repr(float(self.per_grasp[k][i])) for k in keys])
        return write_text_atomic(path, buf.getvalue(), overwrite=overwrite)
