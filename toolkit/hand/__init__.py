"""The Shadow Hand: touchgrasp's own description, its 16 parts and batched kinematics.

Owns: the description table (``description``: joints, limits, links, collision primitives,
part keypoints), the URDF files generated from it (``urdf``, shipped under ``data/``), the
batched differentiable model (``model.HandModel``), rotation helpers (``rotations``) and named
poses (``poses``).

    from touchgrasp.hand import HandModel, JOINT_NAMES, FINGER_JOINT_NAMES, shadow_urdf_path
    model = HandModel.shadow(device="cpu", dtype=torch.float32)   # 22 finger joints
    st = model.forward(q, R, T)   # q [B,22|24], R [B,3,3]|[B,6], T [B,3] (palm pose, object frame)
    st.link_poses [B,L,4,4]; st.keypoints [B,16,3]; st.keypoint_normals [B,16,3]
    st.surface_points [B,S,3] (model.surface_link, model.surface_part)
    st.contact_points / st.contact_normals [B,C,3] (model.contact_part)
    st.sphere_centers [B,K,3] (model.sphere_radii, model.sphere_link, model.self_collision_pairs)

Conventions are in ``touchgrasp.hand.model``'s docstring and docs/hand.md.
"""
from __future__ import annotations

from touchgrasp.hand.description import (
    BASE_LINK,
    COUPLED_JOINTS,
    FINGER_JOINT_NAMES,
    JOINT_NAMES,
    SHADOW_HAND,
    WRIST_JOINT_NAMES,
)
from touchgrasp.hand.geometry import LinkPrimitive
from touchgrasp.hand.model import HandModel, HandModelError, HandState
from touchgrasp.hand.poses import POSE_NAMES
from touchgrasp.hand.rotations import (
    as_matrix,
    axis_angle_to_matrix,
    axis_angle_to_quaternion,
    matrix_to_axis_angle,
    matrix_to_quaternion,
    matrix_to_rotation_6d,
    quaternion_to_axis_angle,
    quaternion_to_matrix,
    random_rotations,
    rotation_6d_to_matrix,
)
from touchgrasp.hand.urdf import shadow_urdf_path

__all__ = [
    "BASE_LINK", "COUPLED_JOINTS", "FINGER_JOINT_NAMES", "JOINT_NAMES", "POSE_NAMES", "SHADOW_HAND",
    "WRIST_JOINT_NAMES", "HandModel", "HandModelError", "HandState", "LinkPrimitive", "as_matrix",
    "axis_angle_to_matrix", "axis_angle_to_quaternion", "matrix_to_axis_angle", "matrix_to_quaternion",
    "matrix_to_rotation_6d", "quaternion_to_axis_angle", "quaternion_to_matrix", "random_rotations",
    "rotation_6d_to_matrix", "shadow_urdf_path",
]  # fmt: skip
