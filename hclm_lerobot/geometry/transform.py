"""Rigid transforms: the cross-product matrix and 4x4 homogeneous poses (numpy, vectorised).

Conventions as in :mod:`hclm_lerobot.geometry.se3`: ``T_a_b = [[R_a_b, p_a_b], [0, 1]]`` is the
pose of frame ``b`` in frame ``a``, quaternions ``(w, x, y, z)``; invalid input raises
:class:`~hclm_lerobot.errors.GeometryError`.
"""

from __future__ import annotations

import numpy as np

from hclm_lerobot.geometry.se3 import _broadcast_lead, as_finite_array, check_quat, check_transform, matrix_to_quat, quat_to_matrix


def skew(v) -> np.ndarray:
    """Cross-product matrix ``S(v)`` (..., 3, 3) with ``S(v) u = v × u``; v (..., 3)."""
    a = as_finite_array(v, "v", (3,))
    S = np.zeros(a.shape[:-1] + (3, 3))
    S[..., 0, 1] = -a[..., 2]
    S[..., 0, 2] = a[..., 1]
    S[..., 1, 0] = a[..., 2]
    S[..., 1, 2] = -a[..., 0]
    S[..., 2, 0] = -a[..., 1]
    S[..., 2, 1] = a[..., 0]
    return S


def pose_to_matrix(pos, quat) -> np.ndarray:
    """``T = [[R(quat), pos], [0, 1]]`` (..., 4, 4); pos (..., 3) [m], unit quat (..., 4)."""
    p = as_finite_array(pos, "pos", (3,))
    R = quat_to_matrix(check_quat(quat, name="quat"))
    lead = _broadcast_lead(p.shape[:-1], R.shape[:-2], what="pose_to_matrix")
    T = np.zeros(lead + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T) -> tuple[np.ndarray, np.ndarray]:
    """Rigid ``T`` (..., 4, 4) -> ``(pos (..., 3) [m], quat (..., 4) with w >= 0)``."""
    a = check_transform(T)
    return a[..., :3, 3].copy(), matrix_to_quat(a[..., :3, :3])


def invert_transform(T) -> np.ndarray:
    """``T⁻¹ = [[Rᵀ, -Rᵀ p], [0, 1]]`` (..., 4, 4) of rigid transforms (``T_b_a`` from ``T_a_b``)."""
    a = check_transform(T)
    Rt = np.swapaxes(a[..., :3, :3], -1, -2)
    out = np.zeros_like(a)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ a[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out
