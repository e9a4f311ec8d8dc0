"""Optimisation-based grasp synthesis: functional grasps from semantic codes and stable
(force-closure) grasps, N at once on CPU or CUDA, with pre-grasp and squeeze poses.

Owns ``optimiser`` (the loss, initialisation, schedule and ``synthesize``). The optimiser is
registered as planner ``optimise`` (``touchgrasp.planners``).

    from touchgrasp.synthesis import synthesize
    gs = synthesize(annotation, task="use", num=64, seed=0, mode="functional", device="cpu")
    gs.save("grasps.npz")       # touchgrasp.grasps.GraspSet, metrics included, best first
"""
from __future__ import annotations

from touchgrasp import planners
from touchgrasp.synthesis.optimiser import (
    MODES,
    SynthesisConfig,
    SynthesisError,
    init_poses,
    squeeze_and_pregrasp,
    synthesize,
)


class OptimisePlanner:
    """``synthesize`` behind the planner seam: needs the observation's annotation."""

    name = "optimise"

    def __init__(self, mode: str = "functional", device: str = "cpu", steps: int | None = None):
        self.mode, self.device, self.steps = mode, device, steps

    def plan(self, obs, num: int, seed: int = 0):
        if obs.annotation is None:
            raise SynthesisError("the optimise planner needs an annotated object (Observation.annotation)")
        return synthesize(obs.annotation, obs.task, num=num, seed=seed, mode=self.mode,
                          device=self.device, steps=self.steps)  # fmt: skip


if "optimise" not in planners.names():
    planners.register("optimise")(OptimisePlanner)

__all__ = ["MODES", "OptimisePlanner", "SynthesisConfig", "SynthesisError", "init_poses",
           "squeeze_and_pregrasp", "synthesize"]  # fmt: skip
