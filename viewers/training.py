"""Training curves in rerun: what ``touchgrasp train`` logs while it runs.

    from touchgrasp.viewers.training import TrainingLog
    with TrainingLog("runs/grasp/curves.rrd", run="grasp-net") as log:
        for step in ...:
            log.scalars(step, {"loss/total": 0.3, "loss/penetration": 0.01})
            log.text(step, "checkpoint saved")

Entities: ``/train/<name>`` (Scalars, one series per name; a name may contain ``/`` to group
curves) and ``/train/log`` (TextLog), on the sequence timeline ``step`` (or ``timeline=``, e.g.
``epoch``). A blueprint shows
one time-series view per top-level group.
"""
from __future__ import annotations

import os
from pathlib import Path

from touchgrasp.errors import TouchgraspError
from touchgrasp.io import check_writable

TIMELINE = "step"


class TrainingLog:
    """Log scalar curves of a training run to a .rrd file and/or a live viewer."""

    def __init__(self, path: str | os.PathLike | None = None, *, run: str = "train",
                 spawn: bool = False, overwrite: bool = False, timeline: str = TIMELINE) -> None:
        import rerun as rr

        if path is None and not spawn:
            raise TouchgraspError("training log: give an output .rrd path or spawn a viewer")
        self._rr = rr
        self.timeline = timeline
        self.rec = rr.RecordingStream("touchgrasp", recording_id=run)
        self.path = None if path is None else Path(path)
        self._tmp = None
        self._groups: set[str] = set()
        sinks = []
        if self.path is not None:
            if self.path.suffix != ".rrd":
                raise TouchgraspError(f"{self.path}: a rerun recording is written as .rrd")
            check_writable(self.path, overwrite)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = self.path.with_name(f".{self.path.stem}.{os.getpid()}.tmp.rrd")
            sinks.append(rr.FileSink(str(self._tmp)))
        if spawn:
            rr.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        self.rec.set_sinks(*sinks)

    def scalars(self, step: int, values: dict[str, float]) -> None:
        rr = self._rr
        self.rec.set_time(self.timeline, sequence=int(step))
        for name, value in values.items():
            self._groups.add(name.split("/", 1)[0])
            self.rec.log(f"train/{name}", rr.Scalars(float(value)))

    def text(self, step: int, message: str) -> None:
        rr = self._rr
        self.rec.set_time(self.timeline, sequence=int(step))
        self.rec.log("train/log", rr.TextLog(message))

    def close(self) -> Path | None:
        """Send the blueprint, flush, and move the finished file into place."""
        import rerun.blueprint as rrb

        views = [rrb.TimeSeriesView(name=g, origin=f"/train/{g}") for g in sorted(self._groups)]
        views.append(rrb.TextLogView(name="log", origin="/train/log"))
        self.rec.send_blueprint(rrb.Blueprint(rrb.Grid(*views)))
        self.rec.flush()
        self.rec.disconnect()
        if self._tmp is not None and self._tmp.exists():
            os.replace(self._tmp, self.path)
        return self.path

    def __enter__(self) -> "TrainingLog":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.rec.disconnect()
            if self._tmp is not None and self._tmp.exists():
                self._tmp.unlink()
