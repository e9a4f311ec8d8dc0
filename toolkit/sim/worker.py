"""The batch pool's worker process: its entry point, the scene it holds, and a lean import set.

Owns :func:`worker_main` (the target of each spawned worker) and :class:`Runner` (one scene
with the object built once, one grasp at a time). A spawned process starts empty and imports
only what unpickling its arguments and running grasps needs: this module, touchgrasp.sim's
modules, numpy, SAPIEN, scipy and trimesh. Neither the CLI nor the hand package is loaded, and
torch never is (see :func:`touchgrasp.sim.contacts.epsilon_module`).
"""
from __future__ import annotations

import os
import signal
import sys


class Runner:
    """What a worker holds: one scene with the object built once."""

    def __init__(self, config, hand_urdf, part_of_link, sim_object, joint_names, code, task, directions):
        from touchgrasp.sim.scene import SimScene

        self.sim = SimScene(config, hand_urdf, part_of_link)
        self.sim.set_object(sim_object)
        self.joint_names, self.code, self.task, self.directions = joint_names, code, task, directions

    def run(self, t: dict) -> dict:
        from touchgrasp.sim.protocol import execute_grasp
        from touchgrasp.sim.scene import SimulationError

        try:
            out = execute_grasp(
                self.sim, self.joint_names, t["q"], t["R"], t["T"], t["q_pregrasp"], t["q_squeeze"],
                code=self.code, task=self.task, directions=self.directions, closing=t.get("closing"),
            )
            out["error"] = None
        except SimulationError as e:
            out = {"success": False, "error": str(e)}
        except Exception as e:  # a bug or a PhysX failure on this grasp: record, go on
            out = {"success": False, "error": f"{type(e).__name__}: {e}"}
        return {"index": t["index"], **out}


def worker_main(conn, init: dict, crash_indices: frozenset) -> None:
    """Worker process: build the scene, then answer one task at a time until told to stop.

    A task may bring its own scene, ``task["scene"] = (key, init)`` (several grasp sets through
    one pool, touchgrasp.sim.batch.evaluate_grasp_sets): the worker rebuilds its Runner when the
    key differs from the one it holds. ``init["scene_key"]`` names the start-up scene's key."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    init = dict(init)
    current = init.pop("scene_key", None)
    try:
        runner = Runner(**init)
    except Exception as e:  # the scene cannot be built: every grasp would fail the same way
        conn.send(("init_error", f"{type(e).__name__}: {e}"))
        return
    # The modules this process loaded, for the pool's tests of a lean start-up.
    conn.send(("ready", sorted(sys.modules)))
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        if task["index"] in crash_indices:  # fault injection for the tests of the pool
            os.kill(os.getpid(), signal.SIGSEGV)
        scene = task.pop("scene", None)
        if scene is not None and scene[0] != current:
            try:
                runner, current = Runner(**scene[1]), scene[0]
            except Exception as e:  # this set's scene cannot be built: its grasps say so
                conn.send(("result", {"index": task["index"], "success": False,
                                      "error": f"the simulation scene cannot be built: {type(e).__name__}: {e}"}))
                current = None
                continue
        conn.send(("result", runner.run(task)))
