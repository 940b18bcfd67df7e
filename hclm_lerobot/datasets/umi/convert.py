"""The maths of a UMI import: TCP convention, gripper width, gravity, T_ref without a base, resampling.

Frames (``T_a_b``: pose of ``b`` in ``a``; quaternions w, x, y, z):

* ``map``: the frame UMI's poses are in (its SLAM map, re-anchored on the table tag), not
  necessarily gravity-aligned;
* ``W``: the *levelled* map, ``T_W_map = (R_level, 0)`` with ``R_level`` the smallest rotation that
  takes the map's gravity direction ``g`` onto ``-z`` (:func:`levelling_rotation`). The dataset's
  world-frame copies are in ``W``;
* ``tcp``: UMI's tool frame, the GoPro's optical frame (x right, y down, z along the optical axis)
  moved to the fingertips;
* ``ee``: this project's end-effector frame (ARX5 ``eef_link``: x along the fingers, y across the
  finger opening, z towards the wrist camera), :data:`~hclm_lerobot.sim.robot.FINGERTIP_BEYOND_EE_M`
  behind the fingertips.

``T_ee_tcp = (R_EE_TCP, (FINGERTIP_BEYOND_EE_M, 0, 0))`` with ``R_EE_TCP`` whose columns are the TCP
axes in the EE frame: ``x_tcp = -y_ee``, ``y_tcp = -z_ee``, ``z_tcp = x_ee``. Hence
``T_map_ee = T_map_tcp · T_ee_tcp⁻¹``.

**T_ref without a robot base.** The canonical frame is ``T_ref = T_W_b1(0)``, robot 1's base at the
first frame. Handheld data has no base, so it is *implied* from robot 1's first gripper pose
``T_W_e(0)`` through the nominal gripper-in-base transform ``T_b_e`` (:func:`nominal_gripper_in_base`:
the arm's nominal posture ``Q_NOMINAL`` on the trunk mount) and kept gravity-aligned:

    ψ     = heading of the x axis of R_W_e(0) · R_b_eᵀ        (the implied base's yaw)
    R_ref = Rz(ψ),   p_ref = p_W_e(0) − Rz(ψ) p_b_e

so at the first frame robot 1's gripper sits exactly at the nominal position ``p_b_e`` in ``ref``
(its orientation is ``Rz(−ψ) R_W_e(0)``, the nominal one up to how the person held it), and ``ref``
is level: yaw only about the gravity axis, as a base standing on the floor would be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from hclm_lerobot.errors import ConfigError, DatasetError
from hclm_lerobot.geometry import (
    matrix_to_quat,
    quat_conj,
    quat_from_yaw,
    quat_mul,
    quat_rotate,
    quat_sign_continuous,
    quat_to_matrix,
    quat_to_rotvec,
    slerp,
)
from hclm_lerobot.sim import arx5_params as arx
from hclm_lerobot.sim.robot import FINGERTIP_BEYOND_EE_M

__all__ = [
    "GripperWidthMap",
    "R_EE_TCP",
    "Resampling",
    "ee_to_tcp",
    "implied_base_pose",
    "levelling_rotation",
    "nominal_gripper_in_base",
    "resample_linear",
    "resample_poses",
    "resampling",
    "tcp_to_ee",
]

# Columns: UMI's TCP axes (x right, y down, z forward) in this project's EE frame.
R_EE_TCP = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
P_EE_TCP_M = np.array([FINGERTIP_BEYOND_EE_M, 0.0, 0.0])  # the fingertips, in the EE frame [m]
_Q_EE_TCP = matrix_to_quat(R_EE_TCP)
_MIN_HEADING_NORM = 0.1  # |horizontal part| of the implied base's x axis below this: no heading
_GRAVITY_DOWN = np.array([0.0, 0.0, -1.0])


def tcp_to_ee(pos, quat) -> tuple[np.ndarray, np.ndarray]:
    """UMI TCP poses (pos (..., 3) [m], quat (..., 4) w x y z) -> EE poses (pos, quat).

    ``T_map_ee = T_map_tcp · T_ee_tcp⁻¹``: ``q_ee = q_tcp ⊗ q_ee_tcp*``, ``p_ee = p_tcp − R_ee p_ee_tcp``.
    (UMI stores rotation vectors: ``quat = quat_from_rotvec(rotvec)``.)
    """
    q_ee = quat_mul(np.asarray(quat, dtype=np.float64), quat_conj(_Q_EE_TCP))
    p_ee = np.asarray(pos, dtype=np.float64) - quat_rotate(q_ee, np.broadcast_to(P_EE_TCP_M, q_ee.shape[:-1] + (3,)))
    return p_ee, q_ee


def ee_to_tcp(pos, quat) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`tcp_to_ee`: EE poses -> UMI TCP pos (..., 3) and rotation vectors (..., 3)."""
    q = np.asarray(quat, dtype=np.float64)
    p_tcp = np.asarray(pos, dtype=np.float64) + quat_rotate(q, np.broadcast_to(P_EE_TCP_M, q.shape[:-1] + (3,)))
    return p_tcp, quat_to_rotvec(quat_mul(q, _Q_EE_TCP))


@dataclass(frozen=True)
class GripperWidthMap:
    """Gripper width [m] (UMI) <-> gripper command / state in [0, 1] (this project: 0 open, 1 closed).

    ``c = clip((open_width_m − w) / (open_width_m − closed_width_m), 0, 1)`` and back
    ``w = open_width_m − c (open_width_m − closed_width_m)``. The default range is the ARX5
    gripper's: fingertips ``2 · FINGER_STROKE_M = 0.08 m`` apart when open, touching when closed.
    With ``closed_below_m`` set, the command is binary instead: ``c = 1`` where ``w < closed_below_m``
    (a handheld gripper's width stops at the object's size, far from closed).
    """

    open_width_m: float = 2.0 * arx.FINGER_STROKE_M
    closed_width_m: float = 0.0
    closed_below_m: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.open_width_m) and math.isfinite(self.closed_width_m)):
            raise ConfigError(f"{self.open_width_m=} and {self.closed_width_m=} must be finite [m].")
        if not self.open_width_m > self.closed_width_m >= 0.0:
            raise ConfigError(f"need open_width_m > closed_width_m >= 0, got {self.open_width_m=}, {self.closed_width_m=}.")
        if self.closed_below_m is not None and not 0.0 < self.closed_below_m < math.inf:
            raise ConfigError(f"{self.closed_below_m=} must be a positive width [m] (or None for the linear map).")

    def to_command(self, width_m) -> np.ndarray:
        w = np.asarray(width_m, dtype=np.float64)
        if self.closed_below_m is not None:
            return (w < self.closed_below_m).astype(np.float64)
        return np.clip((self.open_width_m - w) / (self.open_width_m - self.closed_width_m), 0.0, 1.0)

    def to_width(self, command) -> np.ndarray:
        c = np.clip(np.asarray(command, dtype=np.float64), 0.0, 1.0)
        return self.open_width_m - c * (self.open_width_m - self.closed_width_m)


def levelling_rotation(gravity_map) -> np.ndarray:
    """``R_W_map`` (3, 3): the smallest rotation taking the gravity direction (map frame) onto ``-z``.

    Rodrigues about ``n = ĝ × (−z)``: ``R = I + [n]× + [n]×² / (1 + ĝ·(−z))``; for ``ĝ = +z``
    (an upside-down map) the half turn about x.

    Raises:
        ConfigError: ``gravity_map`` is not a finite, non-zero 3-vector.
    """
    g = np.asarray(gravity_map, dtype=np.float64)
    if g.shape != (3,) or not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-9:
        raise ConfigError(f"gravity direction must be a finite non-zero 3-vector (map frame), got {gravity_map!r}.")
    g = g / np.linalg.norm(g)
    c = float(g @ _GRAVITY_DOWN)
    if c < -1.0 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    n = np.cross(g, _GRAVITY_DOWN)
    K = np.array([[0.0, -n[2], n[1]], [n[2], 0.0, -n[0]], [-n[1], n[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def nominal_gripper_in_base() -> tuple[np.ndarray, np.ndarray]:
    """``T_b_e`` of the nominal arm posture: ``Trans(MOUNT_POS_M) · arm_fk(Q_NOMINAL)``; pos (3,) [m], quat (4,)."""
    T = arx.arm_fk(arx.Q_NOMINAL)
    return T[:3, 3] + np.asarray(arx.MOUNT_POS_M), matrix_to_quat(T[:3, :3])


def implied_base_pose(ee_pos, ee_quat, gripper_in_base: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The level base pose (pos (3,), quat (4,)) that holds a gripper at ``ee_pos``/``ee_quat`` (W).

    ``ψ`` = heading of ``R_W_e R_b_eᵀ e_x``; ``q = Rz(ψ)``, ``p = p_W_e − Rz(ψ) p_b_e`` (module docstring).

    Raises:
        DatasetError: the implied base's x axis is within ~6° of vertical (no heading).
    """
    p_be, q_be = gripper_in_base
    R_wb = quat_to_matrix(ee_quat) @ quat_to_matrix(q_be).T
    heading = R_wb[:2, 0]
    if np.linalg.norm(heading) < _MIN_HEADING_NORM:
        raise DatasetError(
            "robot 1's first gripper pose implies a base facing straight up or down (no heading); "
            "start the demonstration with the gripper pointing forward, or pass the base poses."
        )
    q = quat_from_yaw(math.atan2(heading[1], heading[0]))
    return np.asarray(ee_pos, dtype=np.float64) - quat_rotate(q, p_be), q


class Resampling(NamedTuple):
    """Sample positions of the output frames in the input: ``s_k = k f_in / f_out``.

    ``lo``/``hi`` are the neighbouring input frames, ``frac = s_k − lo`` in [0, 1), ``nearest``
    the closest input frame (images).
    """

    lo: np.ndarray
    hi: np.ndarray
    frac: np.ndarray
    nearest: np.ndarray


def resampling(n_in: int, fps_in_hz: float, fps_out_hz: float) -> Resampling:
    """Output frames ``k = 0 .. floor((n_in − 1) f_out / f_in)`` at ``t_k = k / f_out`` [s]."""
    if n_in < 1:
        raise DatasetError("an episode has no frames.")
    if not (fps_in_hz > 0 and fps_out_hz > 0 and math.isfinite(fps_in_hz) and math.isfinite(fps_out_hz)):
        raise ConfigError(f"frame rates must be positive, got {fps_in_hz=}, {fps_out_hz=}.")
    ratio = fps_in_hz / fps_out_hz
    n_out = int(math.floor((n_in - 1) / ratio + 1e-9)) + 1
    s = np.arange(n_out) * ratio
    lo = np.minimum(np.floor(s + 1e-9).astype(np.int64), n_in - 1)
    frac = np.where(np.abs(s - lo) < 1e-9, 0.0, s - lo)
    hi = np.minimum(lo + 1, n_in - 1)
    nearest = np.minimum(np.floor(s + 0.5).astype(np.int64), n_in - 1)
    return Resampling(lo, hi, frac, nearest)


def resample_poses(pos, quat, r: Resampling) -> tuple[np.ndarray, np.ndarray]:
    """Poses at the output frames: positions linearly, orientations by slerp (shortest arc).

    pos (N, 3), quat (N, 4) -> (n_out, 3), (n_out, 4); an output frame that falls on an input
    frame (``frac = 0``) is that frame exactly. Quaternions come out sign-continuous.
    """
    p = np.asarray(pos, dtype=np.float64)
    q = quat_sign_continuous(np.asarray(quat, dtype=np.float64))
    f = r.frac[:, None]
    p_out = (1.0 - f) * p[r.lo] + f * p[r.hi]
    q_out = q[r.lo].copy()
    moving = r.frac > 0.0
    if np.any(moving):
        q_out[moving] = slerp(q[r.lo[moving]], q[r.hi[moving]], r.frac[moving])
    return p_out, q_out


def resample_linear(x, r: Resampling) -> np.ndarray:
    """A scalar signal (N,) at the output frames, linearly interpolated."""
    a = np.asarray(x, dtype=np.float64)
    return (1.0 - r.frac) * a[r.lo] + r.frac * a[r.hi]
