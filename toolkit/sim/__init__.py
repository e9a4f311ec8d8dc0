"""SAPIEN execution of Shadow Hand grasps and batch evaluation (docs/evaluation.md, "Simulation").

    from touchgrasp.sim import SimConfig, load_sim_object, evaluate_grasps, write_report
    obj = load_sim_object("bottle.usda")             # CoACD parts, cached; mass 500 kg/m^3 x volume
    report = evaluate_grasps(GraspSet.load("grasps.npz"), obj, workers=4, seed=0)
    write_report(report, "report.json")               # and report.csv

Modules: ``scene`` (SimConfig, the hand, the SAPIEN scene), ``object`` (CoACD, mass, loading),
``closing`` (default pre-grasp and squeeze from the hand's kinematics), ``protocol`` (one
grasp: placement, close + squeeze, six external forces), ``contacts``
(simulated contacts by part, ε, code satisfaction, penetration), ``batch`` (the crash-tolerant
process pool, the report and its JSON/CSV files), ``folder`` (a folder of grasp sets: a report
per set and a summary, resumable), ``worker`` (the pool's worker process), ``rehearsal`` (a
set tried on a shape rebuilt from a full cloud, those that hold first).
SAPIEN is imported only when a scene is built.
"""
from __future__ import annotations

import warnings

# SAPIEN warns on import that it falls back to its own Vulkan loader; only its renderer uses
# Vulkan, the physics here never does, and the note came once per worker process
warnings.filterwarnings("ignore", message="Failed to find system libvulkan", category=UserWarning)

from touchgrasp.sim.batch import REPORT_SCHEMA, evaluate_grasps, report_csv, write_report
from touchgrasp.sim.folder import FOLDER_SCHEMA, evaluate_folder
from touchgrasp.sim.object import SimObject, convex_decomposition, find_object, load_sim_object, sim_object
from touchgrasp.sim.protocol import DIRECTIONS, execute_grasp
from touchgrasp.sim.scene import SimConfig, SimScene, SimulationError, default_hand_urdf

__all__ = [
    "DIRECTIONS", "FOLDER_SCHEMA", "REPORT_SCHEMA", "SimConfig", "SimObject", "SimScene", "SimulationError",
    "convex_decomposition", "default_hand_urdf", "evaluate_folder", "evaluate_grasps", "execute_grasp", "find_object",
    "load_sim_object", "report_csv", "sim_object", "write_report",
]
