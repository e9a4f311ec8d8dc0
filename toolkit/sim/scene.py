"""The SAPIEN scene of one evaluation: physics parameters, the Shadow Hand articulation, an object.

Owns :class:`SimConfig` (every number the protocol and the physics use; results carry it),
:class:`HandSim` (the hand loaded from a URDF, its drives and the link -> code-part map) and
:class:`SimScene` (a physics-only ``sapien.Scene`` holding one hand and one object).

Physics choices, and why:

- CPU PhysX only (``sapien.Scene([PhysxCpuSystem()])``): it needs no rendering device, and one
  scene per process is the unit the batch pool parallelises.
- The hand's root link is fixed ("kinematic root"): the palm is placed at the grasp pose by
  moving the root, and nothing can push the palm away. This matches the field's protocols,
  where the hand is held in place and the object is loaded.
- The hand does not collide with itself: synthesised grasps are checked for self-penetration
  elsewhere (quality), and hand self-contacts cost most of the stepping time (30x here).
- No gravity at all: the six external forces of the protocol replace it.
- Joint PD drives in force mode with ``stiffness`` / ``damping`` and a force limit per joint
  of ``min(force_limit, URDF effort)``; the URDF's joint limits stay in force.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from touchgrasp.codes import PARTS
from touchgrasp.errors import TouchgraspError


class SimulationError(TouchgraspError, ValueError):
    """Input the simulation cannot run: a hand URDF, joint names, an object mesh."""


@dataclass(frozen=True)
class SimConfig:
    """Every parameter of the simulated execution; ``to_dict()`` goes into each report."""

    # physics
    timestep: float = 1.0 / 120.0  # s
    solver_position_iterations: int = 20
    solver_velocity_iterations: int = 1
    static_friction: float = 0.5  # hand and object share one material (PhysX averages pairs)
    dynamic_friction: float = 0.5
    restitution: float = 0.0
    contact_offset: float = 0.002  # m: shapes closer than this generate contacts
    # m/s at most that the solver pushes the object out of an overlap with the hand (None:
    # PhysX's default, unbounded). The convex parts bulge a few mm out of concave regions, so
    # fingers closing on a handle overlap them; unbounded, the solver fires the object away.
    max_depenetration_velocity: float | None = 1.0
    # hand drives (per joint, force mode)
    stiffness: float = 20.0  # N m / rad
    damping: float = 1.0  # N m s / rad
    force_limit: float = 5.0  # N m, capped by the URDF effort of each joint
    wrist_stiffness: float = 500.0  # N m / rad: WRJ1/WRJ2 hold the palm on the forearm
    wrist_damping: float = 10.0
    # object
    density: float = 500.0  # kg / m^3 when the annotation states no mass
    coacd_threshold: float = 0.02  # CoACD concavity threshold (at 0.05 parts stood up to 4 mm proud of the drill)
    coacd_max_convex_hull: int = 32
    coacd_max_ch_vertex: int = 64
    coacd_preprocess: str = "auto"
    coacd_resolution: int = 2000
    coacd_mcts_iterations: int = 150
    # protocol (touchgrasp.sim.protocol)
    pregrasp_open: float = 0.2  # rad on a finger's most-moving joint along its closing direction
    squeeze: float = 0.15  # rad past q, likewise (no q_squeeze); see touchgrasp.sim.closing
    close_time: float = 0.3  # s: targets q_pregrasp -> q
    squeeze_time: float = 0.2  # s: targets q -> q_squeeze
    settle_max_time: float = 0.5  # s: wait at most this long for the object to come to rest
    settle_speed: float = 0.005  # m/s: "at rest" below this linear speed ...
    settle_angular_speed: float = 0.05  # rad/s: ... and this angular speed
    force_per_kg: float = 10.0  # N per kg of object mass (10 x mass)
    force_time: float = 2.0  # s per direction
    max_drift: float = 0.02  # m: success when the object stays within this ...
    max_rotation_deg: float = 15.0  # ... and this of its grasped pose in every direction
    rest_exit: bool = True  # stop a held direction once at rest and unable to leave (see protocol)
    rest_window: float = 0.25  # s
    rest_speed: float = 0.001  # m/s
    rest_angular_speed: float = 0.01  # rad/s
    max_penetration_mm: float = 5.0  # a grasp penetrating deeper at placement is not a success
    contact_distance: float = 0.005  # m: simulated contacts with separation below this count
    mu: float = 0.5  # friction coefficient of epsilon on simulated contacts (quality protocol)

    def __post_init__(self) -> None:
        v = self.max_depenetration_velocity
        if v is not None and not (isinstance(v, (int, float)) and v > 0):
            raise ValueError(f"SimConfig.max_depenetration_velocity must be None or > 0 (m/s), got {v!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **changes) -> "SimConfig":
        return dataclasses.replace(self, **changes)

    @property
    def coacd_params(self) -> dict:
        return {
            "threshold": float(self.coacd_threshold),
            "max_convex_hull": int(self.coacd_max_convex_hull),
            "max_ch_vertex": int(self.coacd_max_ch_vertex),
            "preprocess_mode": str(self.coacd_preprocess),
            "resolution": int(self.coacd_resolution),
            "mcts_iterations": int(self.coacd_mcts_iterations),
        }


# Link name -> code part (touchgrasp.codes.PARTS) for the Shadow Hand URDFs' link names. The
# hand package's mapping is used when it provides one (see link_parts); this is the fallback.
_FINGER_PREFIX = {"th": "thumb", "ff": "index", "mf": "middle", "rf": "ring", "lf": "little"}
_PHALANX = {"distal": "distal", "middle": "middle", "proximal": "proximal"}


def default_link_part(link_name: str) -> str | None:
    """Code part of a Shadow Hand link name (``ffdistal`` -> ``index_distal``), or None.

    The palm part covers the palm and the little finger's metacarpal (both lie in the palm);
    knuckles, the thumb base/hub, wrist and forearm map to no part.
    """
    name = link_name.lower()
    for prefix in ("rh_", "lh_"):
        if name.startswith(prefix):
            name = name[len(prefix):]
    if name in ("palm", "lfmetacarpal"):
        return "palm"
    finger = _FINGER_PREFIX.get(name[:2])
    phalanx = _PHALANX.get(name[2:])
    if finger is None or phalanx is None:
        return None
    return f"{finger}_{phalanx}"


def urdf_link_names(urdf: str | os.PathLike) -> list[str]:
    """The link names of a URDF file (read with ElementTree, no SAPIEN)."""
    import xml.etree.ElementTree as ET

    try:
        return [link.get("name", "") for link in ET.parse(urdf).getroot().iter("link")]
    except (ET.ParseError, OSError) as e:
        raise SimulationError(f"{urdf}: not a readable URDF ({e})") from None


def link_parts(link_names: list[str]) -> dict[str, str]:
    """Link name -> part for every link that belongs to a code part.

    The hand package's table (``SHADOW_HAND.part_links``) is the source of truth; link names
    it does not know (another URDF's prefixes) fall back to :func:`default_link_part`.
    """
    mapping: dict[str, str] = {}
    try:
        from touchgrasp.hand import SHADOW_HAND

        mapping = {link: part for part, links in SHADOW_HAND.part_links.items() for link in links}
    except ImportError:  # pragma: no cover - the hand package is part of the distribution
        pass
    out: dict[str, str] = {}
    for name in link_names:
        part = mapping.get(name) or default_link_part(name)
        if part is not None and part in PARTS:
            out[name] = part
    return out


def default_hand_urdf(wrist: bool = False) -> Path:
    """The Shadow Hand URDF used when none is given: the hand package's shipped file.

    ``wrist=True`` picks the variant with movable WRJ2/WRJ1 (rooted at the forearm), needed
    only by grasps that set the wrist joints. Without the hand package's files,
    ``$TOUCHGRASP_SHADOW_ROOT`` or the reference assets' URDF is used.
    """
    try:
        from touchgrasp.hand import shadow_urdf_path

        path = Path(shadow_urdf_path(wrist=wrist))
        if path.is_file():
            return path
    except ImportError:  # pragma: no cover - the hand package is part of the distribution
        pass
    from touchgrasp.paths import shared_assets_root

    candidates = []
    env = os.environ.get("TOUCHGRASP_SHADOW_ROOT")
    if env:
        candidates += [Path(env) / "shadow_hand_right_novisual.urdf", Path(env) / "shadow_hand_right.urdf"]
    root = shared_assets_root()
    if root is not None:
        candidates.append(root / "shadow_hand_urdf" / "shadow_hand_right_novisual.urdf")
    for c in candidates:
        if c.is_file():
            return c
    raise SimulationError(
        "no Shadow Hand URDF found: pass one (CLI: --hand-urdf) or set $TOUCHGRASP_SHADOW_ROOT"
    )


_PHYSICS_URDF_MEMO: dict[tuple[str, int], Path] = {}


def physics_only_urdf(urdf: str | os.PathLike) -> Path:
    """``urdf`` itself when it has no ``<visual>``; else a copy without visuals in the cache.

    SAPIEN builds render materials for visuals, which fails where there is no rendering
    device; the physics never needs them. Mesh paths in the copy are made absolute so it can
    live in the cache, never beside the (possibly read-only) original.
    """
    import hashlib
    import xml.etree.ElementTree as ET

    from touchgrasp.io import atomic_path
    from touchgrasp.paths import cache_dir

    urdf = Path(urdf)
    if not urdf.is_file():
        raise SimulationError(f"{urdf}: no such hand URDF")
    memo_key = (str(urdf.resolve()), urdf.stat().st_mtime_ns)
    if memo_key in _PHYSICS_URDF_MEMO and _PHYSICS_URDF_MEMO[memo_key].is_file():
        return _PHYSICS_URDF_MEMO[memo_key]
    data = urdf.read_bytes()
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise SimulationError(f"{urdf}: not a readable URDF ({e})") from None
    visuals = [(link, v) for link in root.iter("link") for v in link.findall("visual")]
    if not visuals:
        _PHYSICS_URDF_MEMO[memo_key] = urdf
        return urdf
    for link, v in visuals:
        link.remove(v)
    base = urdf.resolve().parent
    for mesh in root.iter("mesh"):
        fn = mesh.get("filename", "")
        if fn and not fn.startswith(("package://", "/")):
            mesh.set("filename", str(base / fn))
    digest = hashlib.sha256(data + str(base).encode()).hexdigest()[:16]
    out = cache_dir("sim", "urdf") / f"{urdf.stem}-{digest}.urdf"
    if not out.is_file():
        with atomic_path(out, overwrite=True) as tmp:
            tmp.write_bytes(ET.tostring(root, encoding="utf-8"))
    _PHYSICS_URDF_MEMO[memo_key] = out
    return out


PALM_LINK = "palm"  # the link whose pose a grasp's (R, T) gives (touchgrasp.hand BASE_LINK)


# Joints that close the hand when they increase. The default pre-grasp and squeeze follow the
# closing directions of touchgrasp.sim.closing (from the hand's kinematics); this list is
# their stand-in only where the hand package cannot be imported.
CLOSING_JOINTS = tuple(
    f"{f}J{k}" for f in ("FF", "MF", "RF", "LF") for k in (3, 2, 1)
) + ("THJ4", "THJ2", "THJ1")


def _closing_name(name: str) -> str:
    n = name.upper()
    for prefix in ("RH_", "LH_"):
        if n.startswith(prefix):
            n = n[len(prefix):]
    return n


def _import_sapien():
    try:
        import sapien  # noqa: F401
        import sapien.physx  # noqa: F401
    except ImportError as e:  # pragma: no cover - sapien is in the [sim] extra
        raise SimulationError(
            f"simulation needs SAPIEN 3 (pip install 'touchgrasp[sim]'): {e}"
        ) from None
    return sapien


# Bit 2 of collision group word 2: PhysX skips pairs that share a bit there, so hand links
# never collide with each other while still colliding with the object.
_HAND_NO_SELF_COLLISION_BIT = 1 << 30


_BUILDERS: dict[tuple, object] = {}


class HandSim:
    """The Shadow Hand articulation in a scene: joints by name, drives, link -> part."""

    def __init__(self, scene, urdf: str | os.PathLike, config: SimConfig, material,
                 part_of_link: dict[str, str] | None = None) -> None:
        sapien = _import_sapien()
        urdf = Path(urdf)
        loadable = physics_only_urdf(urdf)
        # Parsing the URDF is ~90% of a hand's build time (25 ms against 2.6 ms): the parsed
        # builder is kept per file and friction, and only built into each new scene.
        key = (str(loadable), float(config.static_friction), float(config.dynamic_friction),
               float(config.restitution))
        builder = _BUILDERS.get(key)
        if builder is None:
            loader = scene.create_urdf_loader()
            loader.fix_root_link = True
            loader.set_material(
                float(config.static_friction), float(config.dynamic_friction), float(config.restitution)
            )
            try:
                builder = loader.load_file_as_articulation_builder(str(loadable))
            except Exception as e:  # SAPIEN raises RuntimeError with the parser's message
                raise SimulationError(f"{urdf}: SAPIEN could not load this URDF ({e})") from None
            if builder is None:
                raise SimulationError(f"{urdf}: no articulation in this URDF")
            _BUILDERS[key] = builder
        builder.set_scene(scene)
        robot = builder.build(fix_root_link=True)
        self.robot = robot
        self.urdf = urdf
        self.config = config
        self._sapien = sapien
        # SAPIEN orders joints breadth-first, not as the URDF lists them: always map by name.
        self.joints = list(robot.active_joints)
        self.joint_names = [j.name for j in self.joints]
        self._index = {n: i for i, n in enumerate(self.joint_names)}
        limits = np.asarray(robot.get_qlimits(), dtype=np.float64).reshape(-1, 2)
        self.lower, self.upper = limits[:, 0], limits[:, 1]
        self.closing = np.array(
            [1.0 if _closing_name(n) in CLOSING_JOINTS else 0.0 for n in self.joint_names]
        )
        for j in self.joints:
            effort = _urdf_efforts(urdf).get(j.name, config.force_limit)
            if _closing_name(j.name).startswith("WRJ"):
                j.set_drive_properties(
                    float(config.wrist_stiffness), float(config.wrist_damping), float(effort), "force"
                )
            else:
                j.set_drive_properties(
                    float(config.stiffness), float(config.damping),
                    float(min(config.force_limit, effort)), "force",
                )
        self.links = list(robot.links)
        # Given by the caller in worker processes: the hand package (and torch) stays unloaded.
        self.part_of_link = dict(part_of_link) if part_of_link is not None else link_parts(
            [l.name for l in self.links]
        )
        self._link_entities = {l.entity: l for l in self.links}
        for link in self.links:
            link.disable_gravity = True
            for shape in link.collision_shapes:
                g = list(shape.get_collision_groups())
                shape.set_collision_groups([g[0], g[1], g[2] | _HAND_NO_SELF_COLLISION_BIT, g[3]])
                shape.set_contact_offset(float(config.contact_offset))
                shape.set_rest_offset(0.0)
        robot.set_solver_position_iterations(int(config.solver_position_iterations))
        robot.set_solver_velocity_iterations(int(config.solver_velocity_iterations))
        # Grasps give the palm's pose with the wrist at 0; the root may be another link (the
        # forearm, a "world" link): root pose = palm target x (palm in root frame at q = 0)^-1.
        names = {l.name: l for l in self.links}
        palm = names.get(PALM_LINK)
        if palm is None:
            raise SimulationError(f"{urdf}: no link named {PALM_LINK!r} (the palm a grasp places)")
        robot.set_root_pose(sapien.Pose())
        robot.set_qpos(np.zeros(len(self.joints), dtype=np.float32))
        self._root_from_palm = palm.entity_pose.inv()

    def index_of(self, joint_names: list[str]) -> np.ndarray:
        """Column -> simulated joint index for a grasp's joint names (-1: a wrist joint this
        URDF keeps fixed); SimulationError for names the hand does not have."""
        unknown = [
            n for n in joint_names if n not in self._index and not _closing_name(n).startswith("WRJ")
        ]
        if unknown:
            raise SimulationError(
                f"joints {unknown} are not in the hand URDF {self.urdf.name} "
                f"(it has {', '.join(self.joint_names)})"
            )
        return np.array([self._index.get(n, -1) for n in joint_names], dtype=np.int64)

    def full_q(self, q: np.ndarray, index: np.ndarray) -> np.ndarray:
        """A grasp's joint vector in simulated joint order; joints it does not name stay at 0."""
        q = np.asarray(q, dtype=np.float64)
        fixed = index < 0
        if np.any(fixed) and np.any(np.abs(q[fixed]) > 1e-6):
            raise SimulationError(
                f"the grasp moves the wrist but the hand URDF {self.urdf.name} keeps it fixed: "
                "use the wrist variant (touchgrasp.hand.shadow_urdf_path(wrist=True), CLI --hand-urdf)"
            )
        out = np.zeros(len(self.joint_names), dtype=np.float64)
        out[index[~fixed]] = q[~fixed]
        return out

    def set_root_pose(self, rotation: np.ndarray, translation: np.ndarray) -> None:
        """Place the palm (at zero wrist) at (rotation, translation) in the object frame."""
        palm = pose_from_rt(self._sapien, rotation, translation)
        self.robot.set_root_pose(palm * self._root_from_palm)

    def set_qpos(self, q: np.ndarray, qvel: np.ndarray | None = None) -> None:
        self.robot.set_qpos(np.asarray(q, dtype=np.float32))
        v = np.zeros(len(self.joints)) if qvel is None else np.asarray(qvel)
        self.robot.set_qvel(v.astype(np.float32))

    def set_targets(self, q: np.ndarray) -> None:
        for j, v in zip(self.joints, np.asarray(q, dtype=np.float64)):
            j.set_drive_target(float(v))

    def qpos(self) -> np.ndarray:
        return np.asarray(self.robot.get_qpos(), dtype=np.float64)

    def part_of_entity(self, entity) -> str | None:
        link = self._link_entities.get(entity)
        return None if link is None else self.part_of_link.get(link.name)

    def is_hand_entity(self, entity) -> bool:
        return entity in self._link_entities


_EFFORT_CACHE: dict[Path, dict[str, float]] = {}


def _urdf_efforts(urdf: Path) -> dict[str, float]:
    """Joint name -> URDF ``<limit effort>`` (the real hand's torque limits)."""
    if urdf not in _EFFORT_CACHE:
        import xml.etree.ElementTree as ET

        out: dict[str, float] = {}
        try:
            root = ET.parse(urdf).getroot()
        except ET.ParseError as e:
            raise SimulationError(f"{urdf}: not a readable URDF ({e})") from None
        for joint in root.iter("joint"):
            lim = joint.find("limit")
            if lim is not None and lim.get("effort") is not None:
                out[joint.get("name", "")] = float(lim.get("effort"))
        _EFFORT_CACHE[urdf] = out
    return _EFFORT_CACHE[urdf]


def pose_from_rt(sapien, rotation: np.ndarray, translation: np.ndarray):
    """A sapien.Pose from a rotation matrix and a translation."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    xyzw = Rotation.from_matrix(R).as_quat()
    return sapien.Pose(
        np.asarray(translation, dtype=np.float32).reshape(3),
        np.array([xyzw[3], xyzw[0], xyzw[1], xyzw[2]], dtype=np.float32),
    )


class SimScene:
    """One physics-only SAPIEN scene with one hand and (after :meth:`set_object`) one object.

    A worker holds one and evaluates every grasp of an object in it. The object's convex parts
    are computed once; the PhysX scene itself is rebuilt for each grasp (:meth:`reset`), since
    PhysX results depend on the order in which bodies and contact pairs were created.
    """

    def __init__(self, config: SimConfig | None = None, hand_urdf: str | os.PathLike | None = None,
                 part_of_link: dict[str, str] | None = None) -> None:
        self.config = config or SimConfig()
        self.hand_urdf = Path(hand_urdf or default_hand_urdf())
        self._part_of_link = part_of_link
        self.object = None  # touchgrasp.sim.object.SimObject
        self.body = None  # its PhysxRigidDynamicComponent
        self._sapien = _import_sapien()
        self._build()

    def _build(self) -> None:
        import sapien.physx as physx

        # SAPIEN takes these from process-wide defaults when a system is created.
        scene_config = physx.PhysxSceneConfig()
        scene_config.gravity = np.zeros(3, dtype=np.float32)
        # Same inputs, same result whatever else the process did before.
        scene_config.enable_enhanced_determinism = True
        scene_config.bounce_threshold = 2.0
        physx.set_scene_config(scene_config)
        body_config = physx.PhysxBodyConfig()
        body_config.solver_position_iterations = int(self.config.solver_position_iterations)
        body_config.solver_velocity_iterations = int(self.config.solver_velocity_iterations)
        body_config.sleep_threshold = 0.0  # a held object must never fall asleep mid-test
        physx.set_body_config(body_config)
        self.system = physx.PhysxCpuSystem()
        self.scene = self._sapien.Scene([self.system])
        self.scene.set_timestep(float(self.config.timestep))
        self.material = physx.PhysxMaterial(
            float(self.config.static_friction), float(self.config.dynamic_friction),
            float(self.config.restitution),
        )
        self.hand = HandSim(self.scene, self.hand_urdf, self.config, self.material, self._part_of_link)
        self._part_of_link = self.hand.part_of_link
        self.body = None
        if self.object is not None:
            self.body = self.object.build(self.scene, self.material, self.config)

    def set_object(self, sim_object) -> None:
        """Build ``sim_object`` (touchgrasp.sim.object.SimObject) as the scene's dynamic body."""
        if self.object is not None and self.object.key == sim_object.key:
            return
        if self.body is not None:
            self.scene.remove_entity(self.body.entity)
        self.object = sim_object
        self.body = sim_object.build(self.scene, self.material, self.config)

    def reset(self) -> None:
        """Rebuild the physics (hand and object) from scratch: ~15 ms, no history left."""
        self._build()

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.scene.step()

    def contacts(self):
        return self.scene.get_contacts()
