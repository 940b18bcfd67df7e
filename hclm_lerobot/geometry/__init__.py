"""Geometry: SE(3)/quaternion helpers, the canonical frame, trajectory low-pass filters.

Conventions, stated once for the whole package:

* **Quaternions** are ``(w, x, y, z)`` (scalar first), Hamilton product; ``q`` and ``-q`` are
  the same rotation. ``R(a ⊗ b) = R(a) R(b)``; ``v' = q ⊗ v ⊗ q*`` rotates ``v``.
* **Transforms**: ``T_a_b`` (4x4 homogeneous) is the pose of frame ``b`` in frame ``a``, so
  ``p_a = T_a_b p_b`` and ``T_a_c = T_a_b @ T_b_c``; ``R_a_b`` likewise for rotations.
* **Rotation vectors** ``r = θ n`` [rad]; ``exp(r)`` is the quaternion of the rotation by θ
  about the unit axis n. Orientation errors are world-frame: ``exp(r) ⊗ q_current = q_target``.
* **Euler angles** are ZYX roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
* **Units**: SI (m, s, N, N·m), angles in radians.
* **Wrenches and twists** are ordered ``[linear; angular]``: ``[f; τ]``, ``[v; ω]``.

Bad input (wrong shape, non-finite, non-unit quaternion where a unit one is needed) raises
:class:`~hclm_lerobot.errors.GeometryError`; bad configuration raises
:class:`~hclm_lerobot.errors.ConfigError`.
"""

from hclm_lerobot.geometry.canonical import CanonicalFrame, Frame, frame_transform
from hclm_lerobot.geometry.filter import (
    LowPassConfig,
    OnlineLowPass,
    lowpass_pose_trajectory,
    lowpass_trajectory,
)
from hclm_lerobot.geometry.se3 import (
    ROTATION_ATOL,
    UNIT_QUAT_ATOL,
    as_finite_array,
    check_quat,
    check_rotation_matrix,
    check_transform,
    matrix_to_quat,
    quat_conj,
    quat_error_rotvec,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_from_yaw,
    quat_inv,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_sign_continuous,
    quat_to_matrix,
    quat_to_rotvec,
    quat_to_rpy,
    rpy_to_quat,
    slerp,
    yaw_of_quat,
)
from hclm_lerobot.geometry.transform import invert_transform, matrix_to_pose, pose_to_matrix, skew

__all__ = [
    # se3
    "ROTATION_ATOL",
    "UNIT_QUAT_ATOL",
    "as_finite_array",
    "check_quat",
    "check_rotation_matrix",
    "check_transform",
    "invert_transform",
    "matrix_to_pose",
    "matrix_to_quat",
    "pose_to_matrix",
    "quat_conj",
    "quat_error_rotvec",
    "quat_from_axis_angle",
    "quat_from_rotvec",
    "quat_from_yaw",
    "quat_inv",
    "quat_mul",
    "quat_normalize",
    "quat_rotate",
    "quat_sign_continuous",
    "quat_to_matrix",
    "quat_to_rotvec",
    "quat_to_rpy",
    "rpy_to_quat",
    "skew",
    "slerp",
    "yaw_of_quat",
    # canonical
    "CanonicalFrame",
    "Frame",
    "frame_transform",
    # filter
    "LowPassConfig",
    "OnlineLowPass",
    "lowpass_pose_trajectory",
    "lowpass_trajectory",
]
