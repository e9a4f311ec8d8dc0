"""The Shadow Hand description: the one table every hand file and model is generated from.

Kinematic figures (joint origins, axes, limits, masses) are those of the real right Shadow Hand
(E-series, as published by Shadow Robot and dex-urdf). The collision geometry is touchgrasp's
own: boxes, capsules and cylinders sized to the real palm and phalanges. Frames follow the
hand's URDF convention: in every finger link z runs along the phalanx towards the tip, x is the
flexion axis and the palmar (inner) side faces -y; the palm's palmar side faces -y as well.

Change figures here, then regenerate the shipped files with ``touchgrasp hand write-urdf``
(``touchgrasp.hand.urdf.write_shipped_urdfs``); tests check that the shipped files match.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from touchgrasp.codes import PARTS

JOINT_NAMES: tuple[str, ...] = (
    "WRJ2", "WRJ1",
    "FFJ4", "FFJ3", "FFJ2", "FFJ1",
    "MFJ4", "MFJ3", "MFJ2", "MFJ1",
    "RFJ4", "RFJ3", "RFJ2", "RFJ1",
    "LFJ5", "LFJ4", "LFJ3", "LFJ2", "LFJ1",
    "THJ5", "THJ4", "THJ3", "THJ2", "THJ1",
)  # fmt: skip
"""The 24 joints of the right Shadow Hand, in touchgrasp's order."""

WRIST_JOINT_NAMES: tuple[str, ...] = JOINT_NAMES[:2]
FINGER_JOINT_NAMES: tuple[str, ...] = JOINT_NAMES[2:]
"""The 22 finger joints: the default joint vector (wrist held at 0)."""

COUPLED_JOINTS: tuple[tuple[str, str], ...] = (
    ("FFJ1", "FFJ2"), ("MFJ1", "MFJ2"), ("RFJ1", "RFJ2"), ("LFJ1", "LFJ2"),
)  # fmt: skip
"""(follower, leader): on the real hand J1 and J2 share one tendon; the coupled model sets J1 = J2."""

BASE_LINK = "palm"
"""The link whose pose (R, T) places the hand."""

PI = math.pi


@dataclass(frozen=True)
class Primitive:
    """One collision shape in its link's frame.

    kind ``box``: size = full extents (x, y, z); ``sphere``: (radius,); ``capsule``: (radius,
    segment length), the segment along local z centred on the origin; ``cylinder``: (radius,
    length) along local z, centred. ``xyz``/``rpy``: origin in the link frame (URDF order).
    """

    kind: str
    size: tuple[float, ...]
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LinkSpec:
    name: str
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float]  # ixx, iyy, izz about the centre of mass
    collision: tuple[Primitive, ...] = ()


@dataclass(frozen=True)
class JointSpec:
    name: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] | None = None  # None: fixed joint
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 0.0
    velocity: float = 0.0
    damping: float = 0.0

    @property
    def fixed(self) -> bool:
        return self.axis is None


@dataclass(frozen=True)
class Keypoint:
    """The palmar keypoint of one part: a point on its link's collision surface and the outward
    palmar normal there (link frame)."""

    part: str
    link: str
    xyz: tuple[float, float, float]
    normal: tuple[float, float, float] = (0.0, -1.0, 0.0)


@dataclass(frozen=True)
class HandDescription:
    name: str
    links: tuple[LinkSpec, ...]
    joints: tuple[JointSpec, ...]
    part_links: dict[str, tuple[str, ...]] = field(default_factory=dict)
    keypoints: tuple[Keypoint, ...] = ()

    def link(self, name: str) -> LinkSpec:
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(name)

    def joint(self, name: str) -> JointSpec:
        for joint in self.joints:
            if joint.name == name:
                return joint
        raise KeyError(name)


def _capsule(radius: float, z0: float, z1: float) -> Primitive:
    """A capsule whose segment runs along the link's z axis from z0 to z1."""
    return Primitive("capsule", (radius, z1 - z0), (0.0, 0.0, 0.5 * (z0 + z1)))


# Phalanx geometry (radius, segment start, segment end along z), sized to the real hand's
# meshes: radii follow the phalanx cross-section, segments end at the next joint so that
# neighbouring capsules meet at the joint centre.
_PROXIMAL = (0.0095, 0.0, 0.045)
_MIDDLE = (0.0085, 0.0, 0.025)
_DISTAL = (0.0078, 0.006, 0.024)
_TH_PROXIMAL = (0.011, 0.0, 0.038)
_TH_MIDDLE = (0.0105, 0.0, 0.032)
_TH_DISTAL = (0.0095, 0.006, 0.0255)

# Little-finger metacarpal: a box aligned with the palm, on the palm's ulnar edge; the link
# frame is turned by -0.9599 rad about y (LFJ5's axis runs along the metacarpal), so the box
# carries the opposite turn.
_LF_META_BOX_IN_PALM = ((-0.032, 0.0, 0.0555), (0.020, 0.022, 0.069))
_LF_META_ORIGIN = (-0.033, 0.0, 0.02071)
_LF_META_ANGLE = 0.9599


def _lf_metacarpal_box() -> Primitive:
    (cx, cy, cz), size = _LF_META_BOX_IN_PALM
    dx, dz = cx - _LF_META_ORIGIN[0], cz - _LF_META_ORIGIN[2]
    c, s = math.cos(_LF_META_ANGLE), math.sin(_LF_META_ANGLE)
    # p_meta = Ry(+angle) @ (p_palm - origin)
    return Primitive("box", size, (c * dx + s * dz, cy, -s * dx + c * dz), (0.0, _LF_META_ANGLE, 0.0))


_KNUCKLE = ("knuckle", 0.008, (0.0, 0.0, 0.0), (2.6e-7, 2.6e-7, 3.2e-7))
_FINGER_LINKS = {
    "proximal": (0.030, (0.0, 0.0, 0.0225), (9.8e-6, 1.0e-5, 1.8e-6), _PROXIMAL),
    "middle": (0.017, (0.0, 0.0, 0.0125), (2.6e-6, 2.7e-6, 8.7e-7), _MIDDLE),
    # Distal masses are the enlarged ones PhysX needs for a stable position drive.
    "distal": (0.12, (0.0, 0.0, 0.012), (9.4e-6, 1.1e-5, 5.3e-6), _DISTAL),
}
_TIP = (0.001, (0.0, 0.0, 0.0), (1e-9, 1e-9, 1e-9))


def _finger(prefix: str, knuckle_xyz, j4_axis, parent: str = "palm", knuckle_rpy=(0.0, 0.0, 0.0)):
    up = prefix.upper()
    links = [LinkSpec(f"{prefix}knuckle", _KNUCKLE[1], _KNUCKLE[2], _KNUCKLE[3])]
    for seg in ("proximal", "middle", "distal"):
        mass, com, inertia, (r, z0, z1) = _FINGER_LINKS[seg]
        links.append(LinkSpec(f"{prefix}{seg}", mass, com, inertia, (_capsule(r, z0, z1),)))
    links.append(LinkSpec(f"{prefix}tip", *_TIP))
    j = [
        JointSpec(f"{up}J4", parent, f"{prefix}knuckle", knuckle_xyz, knuckle_rpy, j4_axis,
                  -0.349065850399, 0.349065850399, 2.0, 2.0, 0.1),
        JointSpec(f"{up}J3", f"{prefix}knuckle", f"{prefix}proximal", (0.0, 0.0, 0.0), axis=(1, 0, 0),
                  lower=-0.261799387799, upper=1.57079632679, effort=2.0, velocity=2.0, damping=0.1),
        JointSpec(f"{up}J2", f"{prefix}proximal", f"{prefix}middle", (0.0, 0.0, 0.045), axis=(1, 0, 0),
                  lower=0.0, upper=1.57079632679, effort=2.0, velocity=2.0, damping=0.1),
        JointSpec(f"{up}J1", f"{prefix}middle", f"{prefix}distal", (0.0, 0.0, 0.025), axis=(1, 0, 0),
                  lower=0.0, upper=1.57079632679, effort=2.0, velocity=2.0, damping=0.1),
        JointSpec(f"{up}tip", f"{prefix}distal", f"{prefix}tip", (0.0, 0.0, 0.026)),
    ]  # fmt: skip
    return links, j


def _build() -> HandDescription:
    links: list[LinkSpec] = [
        LinkSpec("forearm", 3.0, (0.0, 0.0, 0.09), (0.0138, 0.0138, 0.00744), (
            Primitive("cylinder", (0.065, 0.19), (0.0, 0.0, 0.095)),
            Primitive("box", (0.060, 0.065, 0.030), (0.0, -0.010, 0.202)),
        )),
        LinkSpec("wrist", 0.1, (0.0, 0.0, 0.029), (3.5e-5, 6.4e-5, 4.38e-5), (
            Primitive("box", (0.066, 0.031, 0.058), (0.0026, 0.0, 0.016)),
        )),
        LinkSpec("palm", 0.3, (0.0, 0.0, 0.035), (3.581e-4, 5.287e-4, 1.91e-4), (
            # main plate, from the heel to under the knuckles
            Primitive("box", (0.064, 0.022, 0.087), (0.010, 0.0, 0.0535)),
            # heel above the wrist
            Primitive("box", (0.082, 0.039, 0.035), (0.001, -0.0035, 0.0025)),
            # thenar pad below the thumb base
            Primitive("box", (0.030, 0.012, 0.036), (0.018, -0.016, 0.022)),
        )),
    ]  # fmt: skip
    joints: list[JointSpec] = [
        JointSpec("WRJ2", "forearm", "wrist", (0.0, -0.010, 0.21301), axis=(0, 1, 0),
                  lower=-0.523598775598, upper=0.174532925199, effort=10.0, velocity=2.0, damping=0.5),
        JointSpec("WRJ1", "wrist", "palm", (0.0, 0.0, 0.034), axis=(1, 0, 0),
                  lower=-0.698131700798, upper=0.488692190558, effort=30.0, velocity=2.0, damping=0.5),
    ]  # fmt: skip
    for prefix, xyz, axis in (
        ("ff", (0.033, 0.0, 0.095), (0, -1, 0)),
        ("mf", (0.011, 0.0, 0.099), (0, -1, 0)),
        ("rf", (-0.011, 0.0, 0.095), (0, 1, 0)),
    ):
        fl, fj = _finger(prefix, xyz, axis)
        links += fl
        joints += fj
    links.append(LinkSpec("lfmetacarpal", 0.030, (0.0317486764706, 0.0, 0.0223529411765),
                          (1.45e-5, 1.638e-5, 4.272e-6), (_lf_metacarpal_box(),)))  # fmt: skip
    joints.append(
        JointSpec("LFJ5", "palm", "lfmetacarpal", _LF_META_ORIGIN, (0.0, -_LF_META_ANGLE, 0.0), (1, 0, 0),
                  0.0, 0.785398163397, 2.0, 2.0, 0.1)
    )  # fmt: skip
    fl, fj = _finger("lf", (0.05397275, 0.0, 0.03779463), (0, 1, 0), "lfmetacarpal", (0.0, _LF_META_ANGLE, 0.0))
    links += fl
    joints += fj
    links += [
        LinkSpec("thbase", 0.010, (0.0, 0.0, 0.0), (1.6e-7, 1.6e-7, 1.6e-7)),
        LinkSpec("thproximal", 0.040, (0.0, 0.0, 0.019), (1.36e-5, 1.36e-5, 3.13e-6), (_capsule(*_TH_PROXIMAL),)),
        LinkSpec("thhub", 0.005, (0.0, 0.0, 0.0), (1e-6, 1e-6, 3e-7)),
        LinkSpec("thmiddle", 0.020, (0.0, 0.0, 0.016), (5.1e-6, 5.1e-6, 1.21e-6), (_capsule(*_TH_MIDDLE),)),
        LinkSpec("thdistal", 0.16, (0.0, 0.0, 0.01375), (2.1e-5, 2.2e-5, 1.0e-5), (_capsule(*_TH_DISTAL),)),
        LinkSpec("thtip", *_TIP),
    ]  # fmt: skip
    joints += [
        JointSpec("THJ5", "palm", "thbase", (0.034, -0.00858, 0.029), (-0.785398163397, 0.0, -1.57079632679),
                  (0, 0, -1), -1.0471975512, 1.0471975512, 5.0, 4.0, 0.2),
        JointSpec("THJ4", "thbase", "thproximal", (0.0, 0.0, 0.0), axis=(0, 1, 0),
                  lower=0.0, upper=1.2217304764, effort=3.0, velocity=4.0, damping=0.2),
        JointSpec("THJ3", "thproximal", "thhub", (0.0, 0.0, 0.038), axis=(0, 1, 0),
                  lower=-0.209439510239, upper=0.209439510239, effort=2.0, velocity=4.0, damping=0.2),
        JointSpec("THJ2", "thhub", "thmiddle", (0.0, 0.0, 0.0), axis=(1, 0, 0),
                  lower=-0.698131700798, upper=0.698131700798, effort=2.0, velocity=2.0, damping=0.1),
        JointSpec("THJ1", "thmiddle", "thdistal", (0.0, 0.0, 0.032), axis=(1, 0, 0),
                  lower=-0.261799387799, upper=1.57079632679, effort=1.0, velocity=4.0, damping=0.2),
        JointSpec("THtip", "thdistal", "thtip", (0.0, 0.0, 0.0275)),
    ]  # fmt: skip

    finger_prefix = {"thumb": "th", "index": "ff", "middle": "mf", "ring": "rf", "little": "lf"}
    part_links: dict[str, tuple[str, ...]] = {}
    keypoints: list[Keypoint] = []
    seg_geom = {
        "th": {"distal": _TH_DISTAL, "middle": _TH_MIDDLE, "proximal": _TH_PROXIMAL},
        "f": {"distal": _DISTAL, "middle": _MIDDLE, "proximal": _PROXIMAL},
    }
    for part in PARTS:
        if part == "palm":
            # The little finger's metacarpal is the ulnar edge of the palm.
            part_links[part] = ("palm", "lfmetacarpal")
            keypoints.append(Keypoint(part, "palm", (0.006, -0.011, 0.058)))
            continue
        finger, seg = part.split("_")
        link = f"{finger_prefix[finger]}{seg}"
        part_links[part] = (link,)
        r, z0, z1 = seg_geom["th" if finger == "thumb" else "f"][seg]
        # The pad: on the palmar side, a little past the segment's middle towards the tip for
        # the distal phalanges (where a fingertip presses), at the middle otherwise.
        z = z0 + (0.6 if seg == "distal" else 0.5) * (z1 - z0)
        keypoints.append(Keypoint(part, link, (0.0, -r, z)))
    return HandDescription("shadow_hand_right", tuple(links), tuple(joints), part_links, tuple(keypoints))


SHADOW_HAND = _build()
"""touchgrasp's right Shadow Hand."""
