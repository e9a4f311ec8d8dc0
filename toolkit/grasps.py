"""GraspSet: the grasp-set file every stage exchanges (synthesis → evaluate / export / review).

Schema version 1, an ``.npz`` readable with ``np.load(path, allow_pickle=False)``:

=====================  ==========  =====================================================
key                    shape/type  meaning
=====================  ==========  =====================================================
``schema_version``     int ()      1
``object``             str ()      object name
``annotation``         str ()      path of the object's annotation USD ("" if unknown)
``task``               str ()      task name in that annotation
``code``               int64 ()    the task's driving 20-bit code (0 for stable grasps)
``code_text``          str ()      its canonical text
``method``             str ()      e.g. ``optimise/functional``, ``optimise/stable``, ``network``
``seed``               int64 ()    the seed that produced the set
``joint_names``        str [J]     joint order of ``q`` (22 or 24 Shadow Hand joints)
``q``                  f4 [N,J]    joint angles, radians
``R``                  f4 [N,3,3]  palm rotation in the object frame
``T``                  f4 [N,3]    palm position in the object frame, metres
``q_pregrasp``         f4 [N,J]    optional: opened fingers for the approach
``q_squeeze``          f4 [N,J]    optional: the planner's finger targets after contact
``metric/<name>``      f8 [N]      optional per-grasp metrics (names in quality.metrics)
``provenance/<name>``  str ()      optional: what made the set (e.g. ``observation``,
                                   ``network_sha256``), for consumers that must refuse others
=====================  ==========  =====================================================
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from touchgrasp.codes import SemanticCode
from touchgrasp.errors import GraspFileError
from touchgrasp.io import atomic_path

SCHEMA_VERSION = 1
_METRIC_PREFIX = "metric/"
_PROVENANCE_PREFIX = "provenance/"
ROTATION_TOLERANCE = 1e-3  # float32 files and 6D-to-matrix conversions stay far below it


@dataclass
class GraspSet:
    object: str
    task: str
    code: SemanticCode
    joint_names: list[str]
    q: np.ndarray  # [N,J]
    R: np.ndarray  # [N,3,3]
    T: np.ndarray  # [N,3]
    annotation: str = ""
    method: str = ""
    seed: int = 0
    q_pregrasp: np.ndarray | None = None
    q_squeeze: np.ndarray | None = None
    metrics: dict[str, np.ndarray] = field(default_factory=dict)
    # what made the set, beyond ``method``: text values by name (the network planner writes
    # ``observation``, ``network_sha256``, ``input_jitter_mm``, ``codes``)
    provenance: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.code = SemanticCode.coerce(self.code)
        self.q = np.asarray(self.q, dtype=np.float32)
        self.R = np.asarray(self.R, dtype=np.float32)
        self.T = np.asarray(self.T, dtype=np.float32)
        self.joint_names = [str(j) for j in self.joint_names]
        for name in ("q_pregrasp", "q_squeeze"):
            v = getattr(self, name)
            if v is not None:
                setattr(self, name, np.asarray(v, dtype=np.float32))
        self.metrics = {k: np.asarray(v, dtype=np.float64) for k, v in self.metrics.items()}
        self.provenance = {str(k): str(v) for k, v in self.provenance.items()}
        problems = self.problems()
        if problems:
            raise GraspFileError("invalid grasp set: " + "; ".join(problems))

    def __len__(self) -> int:
        return int(self.q.shape[0])

    def problems(self) -> list[str]:
        errs = []
        n = self.q.shape[0] if self.q.ndim == 2 else -1
        if self.q.ndim != 2 or self.q.shape[1] != len(self.joint_names):
            errs.append(f"q must be [N,{len(self.joint_names)}] (one column per joint name), found {self.q.shape}")
        if self.R.shape != (n, 3, 3):
            errs.append(f"R must be [N,3,3] with N={n}, found {self.R.shape}")
        if self.T.shape != (n, 3):
            errs.append(f"T must be [N,3] with N={n}, found {self.T.shape}")
        for name in ("q_pregrasp", "q_squeeze"):
            v = getattr(self, name)
            if v is not None and v.shape != self.q.shape:
                errs.append(f"{name} must match q's shape {self.q.shape}, found {v.shape}")
        for k, v in self.metrics.items():
            if v.shape != (n,):
                errs.append(f"metric {k!r} must be [N]={n}, found {v.shape}")
        for k in self.provenance:
            if not k or "/" in k:
                errs.append(f"provenance name {k!r} must be non-empty and without '/'")
        for name in ("q", "R", "T"):
            if not np.all(np.isfinite(getattr(self, name))):
                errs.append(f"{name} has NaN or infinite values")
        if not errs and n > 0:
            # a scaled or reflected R would silently skew the hand in every consumer
            R = self.R.astype(np.float64)
            off = np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)).max(axis=(1, 2))
            bad = np.flatnonzero((off > ROTATION_TOLERANCE) | (np.linalg.det(R) <= 0))
            if len(bad):
                errs.append(f"R[{int(bad[0])}] is not a rotation (R^T R != I or det <= 0; {len(bad)} such grasps)")
        return errs

    def subset(self, index) -> "GraspSet":
        idx = np.asarray(index)
        if idx.size == 0:  # np.asarray([]) is float: an empty selection must still index
            idx = idx.astype(np.int64)
        return GraspSet(
            object=self.object, task=self.task, code=self.code, joint_names=self.joint_names,
            q=self.q[idx], R=self.R[idx], T=self.T[idx], annotation=self.annotation,
            method=self.method, seed=self.seed,
            q_pregrasp=None if self.q_pregrasp is None else self.q_pregrasp[idx],
            q_squeeze=None if self.q_squeeze is None else self.q_squeeze[idx],
            metrics={k: v[idx] for k, v in self.metrics.items()}, provenance=dict(self.provenance),
        )

    # files --------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        arrays: dict[str, np.ndarray] = {
            "schema_version": np.array(SCHEMA_VERSION, dtype=np.int64),
            "object": np.array(self.object),
            "annotation": np.array(str(self.annotation)),
            "task": np.array(self.task),
            "code": np.array(int(self.code), dtype=np.int64),
            "code_text": np.array(str(self.code)),
            "method": np.array(self.method),
            "seed": np.array(int(self.seed), dtype=np.int64),
            "joint_names": np.array(self.joint_names),
            "q": self.q,
            "R": self.R,
            "T": self.T,
        }
        if self.q_pregrasp is not None:
            arrays["q_pregrasp"] = self.q_pregrasp
        if self.q_squeeze is not None:
            arrays["q_squeeze"] = self.q_squeeze
        for k, v in self.metrics.items():
            arrays[_METRIC_PREFIX + k] = v
        for k, v in self.provenance.items():
            arrays[_PROVENANCE_PREFIX + k] = np.array(v)
        path = Path(path)
        if path.suffix != ".npz":
            raise GraspFileError(f"{path}: a grasp set is written as .npz")
        with atomic_path(path, overwrite=overwrite) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "GraspSet":
        path = Path(path)
        if not path.is_file():
            raise GraspFileError(f"{path}: no such grasp file")
        try:
            with open(path, "rb") as f:  # numpy reads other files as pickles and advises unpickling them
                magic = f.read(4)
        except OSError as e:
            raise GraspFileError(f"{path}: cannot read ({e.strerror or e})") from None
        if magic not in (b"PK\x03\x04", b"PK\x05\x06"):  # a zip archive (an empty one: its end record)
            raise GraspFileError(f"{path}: not an .npz grasp file (a grasp set is a numpy .npz archive)")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as e:  # zipfile/pickle errors: not a grasp file
            raise GraspFileError(f"{path}: not a readable .npz grasp file ({e})") from None
        version = int(data.get("schema_version", -1))
        if version != SCHEMA_VERSION:
            raise GraspFileError(
                f"{path}: grasp-set schema version {version}, this touchgrasp reads {SCHEMA_VERSION}"
            )
        missing = [k for k in ("object", "task", "code", "joint_names", "q", "R", "T") if k not in data]
        if missing:
            raise GraspFileError(f"{path}: missing keys {missing}")
        try:
            return cls(
                object=str(data["object"]),
                task=str(data["task"]),
                code=int(data["code"]),
                joint_names=[str(j) for j in data["joint_names"]],
                q=data["q"], R=data["R"], T=data["T"],
                annotation=str(data.get("annotation", "")),
                method=str(data.get("method", "")),
                seed=int(data.get("seed", 0)),
                q_pregrasp=data.get("q_pregrasp"),
                q_squeeze=data.get("q_squeeze"),
                metrics={k[len(_METRIC_PREFIX):]: v for k, v in data.items() if k.startswith(_METRIC_PREFIX)},
                provenance={k[len(_PROVENANCE_PREFIX):]: _text(k, v) for k, v in data.items()
                            if k.startswith(_PROVENANCE_PREFIX)},
            )
        except GraspFileError as e:
            raise GraspFileError(f"{path}: {e}") from None


def _text(key: str, value: np.ndarray) -> str:
    """A provenance entry read back: one string, else the file is refused (load names the file)."""
    if value.shape != () or value.dtype.kind != "U":
        raise GraspFileError(f"{key} must be one string, found {value.dtype} {value.shape}")
    return str(value)
