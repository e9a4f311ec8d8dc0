"""The execution protocol of one grasp (docs/evaluation.md, "Simulation").

0. The PhysX scene is rebuilt (SimScene.reset), so nothing from earlier grasps carries over.
1. Placement: the palm at the grasp pose (R, T in the object frame; the object at the origin),
   the fingers at ``q``, the object held still for one step: the deepest hand-object
   penetration there is the grasp's ``penetration_mm``.
2. Pre-grasp -> grasp -> squeeze: fingers start at ``q_pregrasp``; joint targets move linearly
   to ``q`` over ``close_time`` and on to ``q_squeeze`` over ``squeeze_time``; then the targets
   hold while the object settles (speed below ``settle_speed``/``settle_angular_speed``, at
   most ``settle_max_time``). The object's pose then is its *grasped pose*; the contacts then
   are the grasp's simulated contacts (parts, forces, ε, code satisfaction, rest penetration).
3. Six directions: for each of +x, -x, +y, -y, +z, -z (object frame) the scene restarts from
   the settled state and a force of ``force_per_kg`` x mass (N) pulls the object's centre of
   mass for ``force_time``. The direction holds when the object stays within ``max_drift`` and
   ``max_rotation_deg`` of its grasped pose for the whole time (a direction stops early once
   it is lost). With ``rest_exit`` (the default) a held direction also stops early once the
   object has been at rest under the load over the last ``rest_window`` (moved slower than
   ``rest_speed`` / ``rest_angular_speed`` across it; tested after every step) and could not
   leave the bounds by the end even creeping on at that rate; its result records
   ``rest_exit_s``. Sound because a body held by static friction under a constant load stays
   put: on 148 varied grasps (888 directions, friction 0.3-0.5) every outcome matched the
   full 2 s, and the drift after the stop stayed below 0.6 mm (docs/evaluation.md).
4. Success: all six directions hold and the placement penetration is at most
   ``max_penetration_mm``.

Defaults when a grasp set has no ``q_pregrasp`` / ``q_squeeze``: each finger moved along its
closing direction at ``q`` (touchgrasp.sim.closing: the joint motion that moves the finger's
part keypoints fastest along their palmar normals, scaled so the finger's most-moving joint
moves by 1 rad per unit), back by ``pregrasp_open`` (clamped to the joint limits) and on by
``squeeze`` past ``q`` (the drive pushes against the object; the joint limit still holds).
"""
from __future__ import annotations

import math
import time

import numpy as np

from touchgrasp.codes import PARTS, SemanticCode
from touchgrasp.sim.contacts import code_satisfaction, part_forces, read_contacts, simulated_epsilon
from touchgrasp.sim.scene import SimScene

DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
}


def _steps(seconds: float, dt: float) -> int:
    return max(1, int(round(seconds / dt)))


def _rotation_deg(q0: np.ndarray, q1: np.ndarray) -> float:
    """Angle (degrees) between two unit quaternions (wxyz)."""
    d = abs(float(np.dot(q0, q1)))
    return math.degrees(2.0 * math.acos(min(1.0, d)))


def _r6(x: float) -> float:
    # Six decimals: reports compare equal across runs and stay readable.
    return float(round(float(x), 6)) if math.isfinite(float(x)) else None


def joint_targets(sim: SimScene, joint_names, q, q_pregrasp=None, q_squeeze=None, closing=None):
    """(pre-grasp, grasp, squeeze) joint vectors in the simulated joint order.

    ``closing``: the closing direction of the defaults, in the columns of ``joint_names``
    (touchgrasp.sim.closing.closing_directions of ``q``, computed here when not given).
    """
    hand, cfg = sim.hand, sim.config
    index = hand.index_of(list(joint_names))
    grasp = np.clip(hand.full_q(q, index), hand.lower, hand.upper)
    if q_pregrasp is None or q_squeeze is None:
        if closing is None:
            closing = default_closing(joint_names, q)
        direction = hand.full_q(closing, index)
    if q_pregrasp is not None:
        pre = hand.full_q(q_pregrasp, index)
    else:
        pre = grasp - cfg.pregrasp_open * direction
    pre = np.clip(pre, hand.lower, hand.upper)
    if q_squeeze is not None:
        squeeze = hand.full_q(q_squeeze, index)
    else:
        squeeze = grasp + cfg.squeeze * direction
    return pre, grasp, squeeze


def default_closing(joint_names, q) -> np.ndarray:
    """The closing direction of one grasp (touchgrasp.sim.closing), in ``joint_names`` columns.

    Without the hand package (and torch), every closing joint (scene.CLOSING_JOINTS) moves by
    the same amount, as a rough stand-in.
    """
    try:
        from touchgrasp.sim.closing import closing_directions
    except ImportError:  # pragma: no cover - the hand package is part of the distribution
        from touchgrasp.sim.scene import CLOSING_JOINTS, _closing_name

        return np.array([1.0 if _closing_name(n) in CLOSING_JOINTS else 0.0 for n in joint_names])
    return closing_directions(list(joint_names), np.asarray(q, dtype=np.float64))


def _reset_object(sim: SimScene) -> None:
    import sapien

    body = sim.body
    body.entity.set_pose(sapien.Pose())
    body.set_linear_velocity(np.zeros(3, dtype=np.float32))
    body.set_angular_velocity(np.zeros(3, dtype=np.float32))


def execute_grasp(
    sim: SimScene, joint_names, q, R, T, q_pregrasp=None, q_squeeze=None,
    code: SemanticCode | int = 0, task: str | None = None, directions=None,
    timings: dict | None = None, closing=None,
) -> dict:
    """Run the protocol for one grasp in ``sim`` (which holds the object); a JSON-ready dict.

    ``directions``: the subset of DIRECTIONS to test (all six by default; tests use fewer).
    ``closing``: the default pre-grasp/squeeze direction in ``joint_names`` columns (see
    :func:`joint_targets`; the batch computes it for all grasps at once, in the parent).
    ``timings``: a dict that receives the seconds spent per phase (``reset``, ``close``,
    ``forces``, ``contacts``), summed over calls; for benchmarks, never part of the result.
    """
    clock = _Clock(timings)
    cfg = sim.config
    dt = float(cfg.timestep)
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T = np.asarray(T, dtype=np.float64).reshape(3)
    # The physics is rebuilt first: PhysX results depend on the order in which bodies and
    # contact pairs were created, so only a fresh build makes a grasp's result independent of
    # the grasps run before it.
    sim.reset()
    hand, body, obj = sim.hand, sim.body, sim.object
    pre, grasp, squeeze = joint_targets(sim, joint_names, q, q_pregrasp, q_squeeze, closing)
    clock.lap("reset")

    # 1. placement: the object locked in place for one step with the fingers at q.
    body.set_locked_motion_axes([True] * 6)
    hand.set_root_pose(R, T)
    hand.set_qpos(grasp)
    hand.set_targets(grasp)
    sim.step()
    placed = read_contacts(sim)
    penetration_mm = 1000.0 * placed.penetration
    body.set_locked_motion_axes([False] * 6)

    # 2. pre-grasp -> grasp -> squeeze -> settle.
    _reset_object(sim)
    hand.set_root_pose(R, T)
    hand.set_qpos(pre)
    hand.set_targets(pre)
    n_close = _steps(cfg.close_time, dt)
    for k in range(1, n_close + 1):
        hand.set_targets(pre + (grasp - pre) * (k / n_close))
        sim.step()
    n_squeeze = _steps(cfg.squeeze_time, dt)
    for k in range(1, n_squeeze + 1):
        hand.set_targets(grasp + (squeeze - grasp) * (k / n_squeeze))
        sim.step()
    # At rest judged from the pose change over one step: PhysX's reported velocity of a body
    # pressed between fingers carries the solver's penetration-recovery term and never drops.
    settle_time = None
    n_settle = _steps(cfg.settle_max_time, dt)
    last = body.entity.get_pose()
    for k in range(1, n_settle + 1):
        sim.step()
        pose = body.entity.get_pose()
        v = float(np.linalg.norm(np.asarray(pose.p, np.float64) - np.asarray(last.p, np.float64))) / dt
        w = math.radians(_rotation_deg(np.asarray(last.q, np.float64), np.asarray(pose.q, np.float64))) / dt
        last = pose
        if v < cfg.settle_speed and w < cfg.settle_angular_speed:
            settle_time = k * dt
            break
    grasped = body.entity.get_pose()
    p0, q0 = np.asarray(grasped.p, np.float64), np.asarray(grasped.q, np.float64)
    rest = read_contacts(sim).within(cfg.contact_distance)
    q_rest = hand.qpos()
    state = sim.system.pack()

    clock.lap("close")

    # 3. six directions, each from the settled state.
    force_mag = float(cfg.force_per_kg) * float(obj.mass)
    n_force = _steps(cfg.force_time, dt)
    zero = np.zeros(3, dtype=np.float32)
    n_window = _steps(cfg.rest_window, dt)
    window = n_window * dt
    per_direction = {}
    for name in (directions or DIRECTIONS):
        # Each direction starts again from the settled state (poses and velocities).
        sim.system.unpack(state)
        hand.set_targets(squeeze)
        force = (force_mag * np.asarray(DIRECTIONS[name])).astype(np.float32)
        max_drift, max_rot, held_steps = 0.0, 0.0, 0
        rest_exit = None
        # Poses since the start of the direction: the rest test looks back one window.
        hist_p = np.empty((n_force + 1, 3))
        hist_q = np.empty((n_force + 1, 4))
        hist_p[0], hist_q[0] = p0, q0
        for k in range(n_force):
            body.add_force_torque(force, zero)
            sim.step()
            pose = body.entity.get_pose()
            p, qq = np.asarray(pose.p, np.float64), np.asarray(pose.q, np.float64)
            drift = float(np.linalg.norm(p - p0))
            rot = _rotation_deg(q0, qq)
            max_drift, max_rot = max(max_drift, drift), max(max_rot, rot)
            if drift > cfg.max_drift or rot > cfg.max_rotation_deg:
                break
            held_steps = k + 1
            hist_p[held_steps], hist_q[held_steps] = p, qq
            if cfg.rest_exit and held_steps >= n_window:
                back = held_steps - n_window
                v = float(np.linalg.norm(p - hist_p[back])) / window
                w = _rotation_deg(hist_q[back], qq) / window
                left = (n_force - held_steps) * dt
                # At rest under the load over the last window, and even creeping on at the
                # allowed rate the object could not leave the bounds before the end: it holds.
                if (v < cfg.rest_speed and w < math.degrees(cfg.rest_angular_speed)
                        and max_drift + cfg.rest_speed * left < cfg.max_drift
                        and max_rot + math.degrees(cfg.rest_angular_speed) * left < cfg.max_rotation_deg):
                    rest_exit = held_steps * dt
                    held_steps = n_force
                    break
        ok = held_steps == n_force
        per_direction[name] = {
            "success": bool(ok), "drift_m": _r6(max_drift), "rotation_deg": _r6(max_rot),
            "held_s": _r6(held_steps * dt),
        }
        if rest_exit is not None:
            per_direction[name]["rest_exit_s"] = _r6(rest_exit)

    clock.lap("forces")

    # 4. what the contacts say.
    center, radius = _object_center_radius(obj)
    eps = simulated_epsilon(rest, center, radius, cfg.mu)
    annotation = getattr(obj, "annotation", None)
    sat = code_satisfaction(rest, SemanticCode.coerce(code), annotation, task if annotation is not None else None)
    penetration_ok = penetration_mm <= cfg.max_penetration_mm
    held_all = all(d["success"] for d in per_direction.values())
    clock.lap("contacts")
    return {
        "success": bool(held_all and penetration_ok),
        "held_all_directions": bool(held_all),
        "directions": per_direction,
        "drift_m": _r6(max(d["drift_m"] for d in per_direction.values())),
        "rotation_deg": _r6(max(d["rotation_deg"] for d in per_direction.values())),
        "settle_time_s": None if settle_time is None else _r6(settle_time),
        "grasped_displacement_m": _r6(float(np.linalg.norm(p0))),
        "penetration_mm": _r6(penetration_mm),
        "penetration_ok": bool(penetration_ok),
        "penetration_rest_mm": _r6(1000.0 * rest.penetration),
        "num_contacts": int(len(rest)),
        "contacts": _contacts_in_object_frame(rest, p0, q0),
        "contact_forces_N": part_forces(rest, dt),
        "epsilon_sim": _r6(eps),
        **sat,
        "q_rest": [_r6(x) for x in q_rest],
    }


def _contacts_in_object_frame(contacts, p: np.ndarray, q_wxyz: np.ndarray) -> dict:
    """The grasped-pose contacts in the object's own frame (the annotation's), for review and
    export: the object starts at the world origin and has moved to (p, q) when they are read."""
    w, x, y, z = (float(v) for v in q_wxyz)
    # rotation matrix of the unit quaternion (SAPIEN's order: w, x, y, z)
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    pts = (np.asarray(contacts.points, np.float64) - p) @ R
    nrm = np.asarray(contacts.normals, np.float64) @ R
    return {
        "frame": "object",
        "points": [[_r6(v) for v in row] for row in pts],
        "normals": [[_r6(v) for v in row] for row in nrm],
        "links": list(contacts.links),
        "parts": [PARTS[int(i)] if int(i) >= 0 else "" for i in contacts.parts],
    }


class _Clock:
    def __init__(self, out: dict | None) -> None:
        self.out = out
        self.t = time.perf_counter() if out is not None else 0.0

    def lap(self, name: str) -> None:
        if self.out is not None:
            now = time.perf_counter()
            self.out[name] = self.out.get(name, 0.0) + now - self.t
            self.t = now


def _object_center_radius(obj) -> tuple[np.ndarray, float]:
    cached = getattr(obj, "_center_radius", None)
    if cached is None:
        from touchgrasp.sim.contacts import epsilon_module

        cached = epsilon_module().object_center_and_radius(obj.vertices, obj.faces)
        obj._center_radius = cached
    return cached
