"""Batch evaluation of a grasp set: a crash-tolerant process pool, the report and its files.

Owns :func:`evaluate_grasps` (one scene per worker process; the object's convex parts computed
once, before the workers start, and shared through the CoACD cache), :func:`evaluate_grasp_sets`
(several sets through one pool, each task bringing its set's scene), the report's shape
(:data:`REPORT_SCHEMA`, JSON and CSV writers) and its summary.

Robustness: each worker runs one grasp at a time. When a worker dies (SAPIEN can segfault on
bad meshes) or exceeds ``grasp_timeout`` seconds, only the grasp it was running is lost: it is
recorded with an ``error`` and a fresh worker takes its place. Workers are started with the
``spawn`` method, so a crash can never leave a forked copy of the parent's state behind.

Determinism: every grasp starts from an explicitly reset state (SAPIEN's CPU PhysX with
enhanced determinism gives the same result whatever ran before in the scene), the CoACD seed
is ``seed``, and the report holds no timings, paths of this machine or dates: the same inputs
and ``seed`` give the same report, byte for byte, with any number of workers.
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import signal
import sys
import time
import types
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from touchgrasp.codes import SemanticCode
from touchgrasp.grasps import GraspSet
from touchgrasp.io import atomic_path, check_writable
from touchgrasp.sim.protocol import DIRECTIONS
from touchgrasp.sim.scene import SimConfig, SimulationError

REPORT_SCHEMA = "touchgrasp.sim.report/1"
DEFAULT_GRASP_TIMEOUT = 300.0  # s: a grasp that takes longer than this is recorded as an error


# --- the pool --------------------------------------------------------------------------------

def _grasp_task(grasps: GraspSet, i: int, closing: np.ndarray | None) -> dict:
    return {
        "index": int(i),
        "q": grasps.q[i], "R": grasps.R[i], "T": grasps.T[i],
        "q_pregrasp": None if grasps.q_pregrasp is None else grasps.q_pregrasp[i],
        "q_squeeze": None if grasps.q_squeeze is None else grasps.q_squeeze[i],
        "closing": None if closing is None else closing[i],
    }


def _closing(grasps: GraspSet, index_list: list[int]) -> np.ndarray | None:
    """Default pre-grasp/squeeze directions of every grasp, computed here in one batch so that
    the workers never load the hand model (and torch); None when the set brings its own."""
    if grasps.q_pregrasp is not None and grasps.q_squeeze is not None:
        return None
    from touchgrasp.sim.protocol import default_closing

    out = np.zeros_like(np.asarray(grasps.q, dtype=np.float64))
    if index_list:
        out[index_list] = default_closing(list(grasps.joint_names), np.asarray(grasps.q, np.float64)[index_list])
    return out


@contextlib.contextmanager
def _bare_main():
    """Start a spawned process without re-running the parent's ``__main__`` in it.

    ``spawn`` imports the parent's main script in every child (for the ``touchgrasp`` command,
    the whole CLI; under pytest, pytest). The worker's target and arguments live in library
    modules, so the child needs none of it: while the process starts, ``__main__`` is a bare
    module, as under ``python -c``. (So objects of classes defined in a ``__main__`` script
    cannot be sent to workers; the library's own types are all that travel.)
    """
    main = sys.modules.get("__main__")
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        if main is not None:
            sys.modules["__main__"] = main


class _Worker:
    def __init__(self, ctx, init: dict, crash_indices: frozenset) -> None:
        parent, child = ctx.Pipe(duplex=True)
        self.conn = parent
        from touchgrasp.sim.worker import worker_main

        self.proc = ctx.Process(target=worker_main, args=(child, init, crash_indices), daemon=True)
        with _bare_main():
            self.proc.start()
        child.close()
        self.task: dict | None = None
        self.started = 0.0
        self.ready = False

    def send(self, task: dict) -> None:
        self.task = task
        self.started = time.monotonic()
        self.conn.send(task)

    def stop(self) -> None:
        try:
            self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=5)
        self.conn.close()

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(timeout=5)
        self.conn.close()


def _death_message(proc) -> str:
    code = proc.exitcode
    if code is not None and code < 0:
        try:
            return f"worker crashed ({signal.Signals(-code).name})"
        except ValueError:
            return f"worker crashed (signal {-code})"
    return f"worker exited unexpectedly (exit code {code})"


def _run_pool(tasks: list[dict], init: dict, workers: int, crash_indices: frozenset,
              grasp_timeout: float, on_result: Callable[[dict], None],
              stop: Callable[[], bool] | None = None) -> None:
    """Run ``tasks`` in their order, ``on_result`` for each; once ``stop()`` is true (asked after
    each result) nothing more is sent and the grasps still running are abandoned."""
    import multiprocessing as mp
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    pending = list(reversed(tasks))
    pool = [_Worker(ctx, init, crash_indices) for _ in range(min(workers, len(tasks)))]
    consecutive_deaths = 0
    try:
        while pool and (pending or any(w.task is not None for w in pool)):
            if stop is not None and stop():
                break
            for w in pool:
                if w.ready and w.task is None and pending:
                    w.send(pending.pop())
            ready = wait([w.conn for w in pool], timeout=1.0)
            now = time.monotonic()
            for w in list(pool):
                died = False
                if w.conn in ready:
                    try:
                        kind, payload = w.conn.recv()
                    except (EOFError, OSError):
                        died = True
                    else:
                        if kind == "init_error":
                            raise SimulationError(f"the simulation scene cannot be built: {payload}")
                        if kind == "ready":
                            w.ready = True
                        else:
                            consecutive_deaths = 0
                            w.task = None
                            on_result(payload)
                elif w.task is not None and now - w.started > grasp_timeout:
                    w.kill()
                    on_result({"index": w.task["index"], "success": False,
                               "error": f"timed out after {grasp_timeout:g} s"})
                    w.task = None
                    _replace(pool, w, ctx, init, crash_indices, stop)
                    continue
                elif not w.proc.is_alive():
                    died = True
                if died:
                    w.proc.join(timeout=5)
                    message = _death_message(w.proc)
                    if w.task is not None:
                        on_result({"index": w.task["index"], "success": False, "error": message})
                    elif not w.ready:
                        consecutive_deaths += 1
                    w.kill()
                    if consecutive_deaths > 3:
                        raise SimulationError(f"simulation workers keep dying at start-up ({message})")
                    _replace(pool, w, ctx, init, crash_indices, stop)
    finally:
        for w in pool:
            # a worker running an abandoned grasp, or still starting, is not waited for
            w.kill() if w.task is not None or not w.ready else w.stop()


def _replace(pool: list, w: _Worker, ctx, init: dict, crash_indices: frozenset, stop) -> None:
    """A fresh worker in ``w``'s place, or none once ``stop()`` is true (it would only be killed)."""
    if stop is not None and stop():
        pool.remove(w)
    else:
        pool[pool.index(w)] = _Worker(ctx, init, crash_indices)


# --- the evaluation ---------------------------------------------------------------------------

def evaluate_grasps(
    grasps: GraspSet,
    sim_object,
    config: SimConfig | None = None,
    workers: int = 1,
    seed: int = 0,
    hand_urdf: str | os.PathLike | None = None,
    directions: Iterable[str] | None = None,
    progress: bool = False,
    grasp_timeout: float = DEFAULT_GRASP_TIMEOUT,
    indices: Iterable[int] | None = None,
    _crash_indices: Iterable[int] = (),
) -> dict:
    """Execute every grasp of ``grasps`` on ``sim_object`` (touchgrasp.sim.object.SimObject).

    ``workers=0`` runs in this process (no crash isolation; for debugging and profiling).
    ``directions``: a subset of the six force directions (default: all six, the protocol).
    ``indices``: evaluate only these grasps. ``_crash_indices``: grasps whose worker kills
    itself (fault injection for tests). Returns the report dict (:data:`REPORT_SCHEMA`).
    """
    index_list = list(range(len(grasps))) if indices is None else [int(i) for i in indices]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(index_list), unit="grasp", desc=f"evaluate {grasps.object}")
    try:
        return evaluate_grasp_sets([(grasps, sim_object)], config, workers, seed, hand_urdf, directions, grasp_timeout,
                                   _indices=[index_list], _crash=[(0, int(i)) for i in _crash_indices],
                                   _on_grasp=None if bar is None else (lambda: bar.update(1)))[0]
    finally:
        if bar is not None:
            bar.close()


def _prepare(grasps: GraspSet, sim_object, config: SimConfig, hand_urdf, directions, indices):
    """(index list, one task per grasp, the worker's scene init) of one grasp set."""
    directions = list(directions) if directions is not None else list(DIRECTIONS)
    bad = [d for d in directions if d not in DIRECTIONS]
    if bad:
        raise SimulationError(f"unknown force directions {bad}; known: {', '.join(DIRECTIONS)}")
    if hand_urdf is None:
        from touchgrasp.sim.scene import default_hand_urdf

        wrist = [j for j, n in enumerate(grasps.joint_names) if n.upper().endswith(("WRJ1", "WRJ2"))]
        moves_wrist = bool(wrist) and bool(np.any(np.abs(grasps.q[:, wrist]) > 1e-6))
        hand_urdf = default_hand_urdf(wrist=moves_wrist)
    index_list = list(range(len(grasps))) if indices is None else [int(i) for i in indices]
    closing = _closing(grasps, index_list)
    tasks = [_grasp_task(grasps, i, closing) for i in index_list]
    from touchgrasp.sim.scene import link_parts, urdf_link_names

    init = {
        "config": config, "hand_urdf": str(hand_urdf),
        "part_of_link": link_parts(urdf_link_names(hand_urdf)), "sim_object": sim_object,
        "joint_names": list(grasps.joint_names), "code": int(grasps.code),
        "task": grasps.task or None, "directions": directions,
    }
    return index_list, tasks, init


def evaluate_grasp_sets(
    jobs: list[tuple[GraspSet, object]],
    config: SimConfig | None = None,
    workers: int = 1,
    seed: int = 0,
    hand_urdf: str | os.PathLike | None = None,
    directions: Iterable[str] | None = None,
    grasp_timeout: float = DEFAULT_GRASP_TIMEOUT,
    on_report: Callable[[int, dict], None] | None = None,
    _indices: list[list[int] | None] | None = None,
    _crash: Iterable[tuple[int, int]] = (),
    _on_grasp: Callable[[], None] | None = None,
) -> list[dict]:
    """Several (grasp set, SimObject) pairs through one pool of workers: the report of each, as
    :func:`evaluate_grasps` would give it, with no worker start-up per set (~1.4 s each: most of
    the time of a set of one grasp). Each task carries its set's scene; a worker rebuilds only
    when the set changes. ``on_report(j, report)`` is called as set ``j``'s last grasp comes in.
    (:func:`evaluate_grasps` is the one-set case: ``_indices`` per set, ``_crash`` (set, grasp)
    pairs for its fault injection, ``_on_grasp`` for its progress bar.)"""
    config = config or SimConfig()
    subsets = _indices if _indices is not None else [None] * len(jobs)
    prepared = [_prepare(gs, obj, config, hand_urdf, directions, ix) for (gs, obj), ix in zip(jobs, subsets)]
    crash = set(_crash)
    tasks, owner = [], []  # one global index per grasp; owner: (set, index in the set)
    for j, (index_list, set_tasks, init) in enumerate(prepared):
        for i, t in zip(index_list, set_tasks):
            owner.append((j, i))
            # one set needs no scene per task: every worker starts with it
            tasks.append({**t, "index": len(owner) - 1, **({"scene": (j, init)} if len(jobs) > 1 else {})})
    results: list[dict[int, dict]] = [{} for _ in jobs]
    reports: list[dict | None] = [None] * len(jobs)

    def finish(j: int) -> None:
        index_list, _, init = prepared[j]
        per = [_normalise(results[j].get(i, {"index": i, "success": False, "error": "not evaluated"})) for i in index_list]
        gs, obj = jobs[j]
        reports[j] = build_report(gs, obj, config, seed, Path(init["hand_urdf"]).name, init["directions"], per)
        if on_report is not None:
            on_report(j, reports[j])

    def on_result(r: dict) -> None:
        j, i = owner[int(r["index"])]
        results[j][i] = {**r, "index": i}
        if _on_grasp is not None:
            _on_grasp()
        if len(results[j]) == len(prepared[j][0]):
            finish(j)

    if tasks:
        if workers <= 0:
            from touchgrasp.sim.worker import Runner

            current, runner = None, None
            for t, (j, _) in zip(tasks, owner):
                t.pop("scene", None)
                if j != current:
                    runner, current = Runner(**prepared[j][2]), j
                on_result(runner.run(t))
        else:
            first = {**prepared[owner[0][0]][2], "scene_key": owner[0][0]}
            crash_global = frozenset(g for g, pair in enumerate(owner) if pair in crash)
            _run_pool(tasks, first, int(workers), crash_global, float(grasp_timeout), on_result)
    for j in range(len(jobs)):
        if reports[j] is None:  # a set without grasps, or one whose grasps never all came back
            finish(j)
    return reports  # type: ignore[return-value]


def run_in_order(
    grasps: GraspSet,
    sim_object,
    enough: Callable[[dict[int, dict]], bool],
    config: SimConfig | None = None,
    workers: int = 1,
    hand_urdf: str | os.PathLike | None = None,
    directions: Iterable[str] | None = None,
    grasp_timeout: float = DEFAULT_GRASP_TIMEOUT,
) -> dict[int, dict]:
    """Execute the grasps of ``grasps`` in their order through one pool of ``workers`` (0: in this
    process) until ``enough(records)`` is true, ``records`` being {index: record} of the grasps
    finished so far (the records of :func:`evaluate_grasps`' report; ``directions`` as there).
    Returns those records.
    Once it is true nothing more starts and the grasps still running are abandoned (their
    workers killed), so which grasps finished beyond the ones ``enough`` needed depends on the
    timing: a caller that must not depend on ``workers`` reads only the ones it needed. One pool
    start for the whole run, where a pool per batch of ``workers`` grasps pays ~1.4 s each."""
    config = config or SimConfig()
    _, tasks, init = _prepare(grasps, sim_object, config, hand_urdf, directions, None)
    records: dict[int, dict] = {}

    def on_result(r: dict) -> None:
        records[int(r["index"])] = _normalise(r)

    if not tasks or enough(records):
        return records
    if workers <= 0:
        from touchgrasp.sim.worker import Runner

        runner = Runner(**init)
        for t in tasks:
            on_result(runner.run(t))
            if enough(records):
                break
        return records
    _run_pool(tasks, init, int(workers), frozenset(), float(grasp_timeout), on_result, stop=lambda: enough(records))
    return records


def _normalise(r: dict) -> dict:
    out = {"index": int(r["index"]), "success": bool(r.get("success", False)), "error": r.get("error")}
    out.update({k: v for k, v in r.items() if k not in out})
    return out


# The grasp set's analytic ε, by the metric names of touchgrasp.quality.metrics.
_ANALYTIC_QM_KEYS = ("qm", "epsilon")


def _num(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    return float(round(v, 6)) if math.isfinite(v) else None


def per_grasp_table(per_grasp: list[dict], directions: list[str]) -> dict[str, list]:
    """Numeric per-grasp columns (GraspReport's ``per_grasp``); None where not evaluated."""
    def col(fn):
        return [None if g.get("error") else _num(fn(g)) for g in per_grasp]

    table = {
        "success": [float(bool(g["success"])) for g in per_grasp],
        "error": [float(bool(g.get("error"))) for g in per_grasp],
        "held": col(lambda g: bool(g["held_all_directions"])),
        "drift_m": col(lambda g: g["drift_m"]),
        "rotation_deg": col(lambda g: g["rotation_deg"]),
        "settle_time_s": col(lambda g: g["settle_time_s"]),
        "sim_penetration_mm": col(lambda g: g["penetration_mm"]),
        "sim_penetration_rest_mm": col(lambda g: g["penetration_rest_mm"]),
        "sim_num_contacts": col(lambda g: g["num_contacts"]),
        "sim_qm": col(lambda g: g["epsilon_sim"]),
        "sim_code_satisfaction": col(lambda g: g["code_satisfaction"]),
    }
    for d in directions:
        table[f"success_{d}"] = col(lambda g, d=d: bool(g["directions"][d]["success"]))
        table[f"drift_m_{d}"] = col(lambda g, d=d: g["directions"][d]["drift_m"])
    return table


def _mean_of(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(round(sum(xs) / len(xs), 6)) if xs else None


def build_report(grasps: GraspSet, sim_object, config: SimConfig, seed: int, hand_name: str,
                 directions: list[str], per_grasp: list[dict]) -> dict:
    """The report: provenance, protocol, summary, per-grasp table and one record per grasp.

    ``meta``, ``summary`` (flat numbers) and ``per_grasp`` (numeric columns) are the shape of
    touchgrasp.quality.report.GraspReport, so ``GraspReport.from_json`` reads the file and
    ``compare`` sets it beside an analytic report; ``grasps`` holds the full records.
    """
    table = per_grasp_table(per_grasp, directions)
    n = len(per_grasp)
    evaluated = [i for i, g in enumerate(per_grasp) if not g.get("error")]

    def rate(key):
        vals = [table[key][i] for i in evaluated]
        return _mean_of(vals)

    summary: dict[str, float | None] = {
        "num_grasps": float(n),
        "num_evaluated": float(len(evaluated)),
        "num_errors": float(n - len(evaluated)),
        "success_rate": _mean_of(table["success"]),
        "success_rate_evaluated": rate("success"),
        "held_rate": rate("held"),
    }
    for d in directions:
        summary[f"success_rate_{d}"] = rate(f"success_{d}")
    sim_qm = [table["sim_qm"][i] for i in evaluated]
    summary["sim_qm_positive_rate"] = _mean_of([float(x > 0) for x in sim_qm if x is not None])
    summary["mean_sim_qm"] = _mean_of(sim_qm)
    for key in _ANALYTIC_QM_KEYS:
        if key in grasps.metrics:
            vals = [float(grasps.metrics[key][g["index"]]) for g in per_grasp]
            # a grasp without the planner's ε (NaN: a set combined from planners, e.g. predict's
            # rehearsal fallback) is left out of these two, not counted as a failure or a NaN mean
            vals = [v for v in vals if math.isfinite(v)]
            summary["num_qm"] = len(vals)  # the grasps these two are of
            summary["qm_positive_rate"] = _mean_of([float(v > 0) for v in vals])
            summary["mean_qm"] = _mean_of(vals)
            break
    summary["sim_code_satisfaction"] = rate("sim_code_satisfaction")
    pen = [table["sim_penetration_mm"][i] for i in evaluated]
    summary["mean_sim_penetration_mm"] = _mean_of(pen)
    summary["max_sim_penetration_mm"] = max((x for x in pen if x is not None), default=None)
    summary["sim_penetration_le_1mm_rate"] = _mean_of([float(x <= 1.0) for x in pen if x is not None])
    summary["mean_drift_m"] = rate("drift_m")
    summary["mean_settle_time_s"] = rate("settle_time_s")

    obj = {
        "name": sim_object.name,
        "mass_kg": float(round(sim_object.mass, 9)),
        "mass_source": sim_object.mass_source,
        "convex_parts": len(sim_object.hulls),
    }
    grasp_set = {
        "object": grasps.object, "task": grasps.task, "code": str(SemanticCode.coerce(grasps.code)),
        "method": grasps.method, "num_grasps": len(grasps), "joint_names": list(grasps.joint_names),
    }
    protocol = config.to_dict()
    meta = {
        "schema": REPORT_SCHEMA, "stage": "simulation", "object": sim_object.name,
        "task": grasps.task, "code": grasp_set["code"], "method": grasps.method,
        "hand_urdf": hand_name, "seed": str(int(seed)), "directions": " ".join(directions),
        "protocol": json.dumps(protocol, sort_keys=True),
    }
    return {
        "schema": REPORT_SCHEMA,
        "meta": meta,
        "summary": summary,
        "per_grasp": table,
        "object": obj,
        "grasp_set": grasp_set,
        "hand_urdf": hand_name,
        "seed": int(seed),
        "directions": list(directions),
        "protocol": protocol,
        "grasps": per_grasp,
    }


# --- files ------------------------------------------------------------------------------------

CSV_COLUMNS = (
    ["index", "success", "error", "held_all_directions", "drift_m", "rotation_deg", "settle_time_s",
     "penetration_mm", "penetration_ok", "penetration_rest_mm", "num_contacts", "epsilon_sim",
     "code_satisfaction", "parts_in_contact", "parts_missing", "wrong_contact_parts"]
    + [f"success_{d}" for d in DIRECTIONS] + [f"drift_m_{d}" for d in DIRECTIONS]
)


def report_csv(report: dict) -> str:
    """One row per grasp (CSV_COLUMNS); lists are ``;``-joined, missing values empty."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for g in report["grasps"]:
        row = []
        for col in CSV_COLUMNS:
            if col.startswith(("success_", "drift_m_")) and col.rsplit("_", 1)[-1] in DIRECTIONS:
                key, d = col.rsplit("_", 1)
                v = g.get("directions", {}).get(d, {}).get(key)
            else:
                v = g.get(col)
            if isinstance(v, list):
                v = ";".join(str(x) for x in v)
            row.append("" if v is None else v)
        w.writerow(row)
    return buf.getvalue()


def write_report(report: dict, path: str | os.PathLike, csv_path: str | os.PathLike | None = None,
                 overwrite: bool = False) -> list[Path]:
    """Write the report as JSON (and CSV beside it, or at ``csv_path``); atomic, no silent overwrite."""
    path = Path(path)
    csv_path = Path(csv_path) if csv_path is not None else path.with_suffix(".csv")
    for p in (path, csv_path):
        check_writable(p, overwrite)
    text = json.dumps(report, indent=1, sort_keys=False, allow_nan=False) + "\n"
    with atomic_path(path, overwrite=overwrite) as tmp:
        tmp.write_text(text, encoding="utf-8")
    with atomic_path(csv_path, overwrite=overwrite) as tmp:
        tmp.write_text(report_csv(report), encoding="utf-8")
    return [path, csv_path]
