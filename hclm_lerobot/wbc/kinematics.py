"""Per-robot kinematic model (PlaCo on the generated URDF, floating base).

Generalised velocity used by the whole WBC: ``ν = [v_b, ω_b, q̇_arm]`` (12), with ``v_b`` the
world-frame linear velocity of the trunk origin and ``ω_b`` the world-frame angular velocity.
The end-effector twist ``[v_ee; ω_ee]`` (world frame, at the EE origin) is ``J(q) ν``.

PlaCo (Pinocchio) parameterises the free flyer by body-frame velocities ``(v_local, ω_local)``;
with ``R = R_w_b``, ``v_local = Rᵀ v_b`` and ``ω_local = Rᵀ ω_b``, so
``J = J_pin,LWA · blkdiag(Rᵀ, Rᵀ, I)``.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import numpy as np

with warnings.catch_warnings():  # placo imports hppfcl, whose package warns on import that it is renamed coal
    warnings.filterwarnings("ignore", message="Please update your 'hppfcl' imports", category=DeprecationWarning)
    import placo

from hclm_lerobot.errors import GeometryError
from hclm_lerobot.geometry import check_quat, matrix_to_quat, quat_to_matrix
from hclm_lerobot.sim import arx5_params as arx
from hclm_lerobot.sim.urdf import EE_FRAME, arm_urdf_path

NV = 6 + arx.N_ARM


class EEPose(NamedTuple):
    pos: np.ndarray  # (3,) world [m]
    quat: np.ndarray  # (4,) world (w, x, y, z)
    rot: np.ndarray  # (3, 3) R_w_ee


class RobotKinematics:
    """EE pose and Jacobian of one Go2+ARX5 from its trunk pose and arm angles."""

    def __init__(self) -> None:
        self._robot = placo.RobotWrapper(str(arm_urdf_path()))
        self._rot_base = np.eye(3)
        self._arm_names = arx.ARM_JOINT_NAMES
        # Pinocchio configuration [p (3), quat (x, y, z, w), arm (6)], written in one assignment
        # (the same as set_T_world_fbase + set_joint per joint, at a fraction of the cost).
        self._q = np.array(self._robot.state.q, dtype=float)
        self._arm_index = np.array([self._robot.get_joint_offset(name) for name in self._arm_names])

    def update(self, base_pos: np.ndarray, base_quat: np.ndarray, q_arm: np.ndarray) -> None:
        """Set the configuration: trunk position [m], trunk quaternion (w, x, y, z), arm [rad]."""
        base_pos = np.asarray(base_pos, dtype=float)
        q_arm = np.asarray(q_arm, dtype=float)
        if base_pos.shape != (3,) or q_arm.shape != (arx.N_ARM,):
            raise GeometryError(f"need base_pos (3,) and q_arm ({arx.N_ARM},), got {base_pos.shape}, {q_arm.shape}")
        if not math.isfinite(base_pos.sum() + q_arm.sum()):  # inf − inf and nan sum to nan
            raise GeometryError("kinematics input must be finite")
        quat = check_quat(base_quat)
        self._rot_base = quat_to_matrix(quat)
        q = self._q
        q[0:3] = base_pos
        q[3:6] = quat[1:]
        q[6] = quat[0]
        q[self._arm_index] = q_arm
        self._robot.state.q = q
        self._robot.update_kinematics()

    def ee_pose(self) -> EEPose:
        t = self._robot.get_T_world_frame(EE_FRAME)
        return EEPose(t[:3, 3].copy(), matrix_to_quat(t[:3, :3]), t[:3, :3].copy())

    def ee_jacobian(self) -> np.ndarray:
        """``J`` (6, 12): EE twist [v; ω] (world) per ``ν = [v_b, ω_b, q̇]`` (world, world, joint)."""
        j = np.array(self._robot.frame_jacobian(EE_FRAME, "local_world_aligned"))
        rt = self._rot_base.T
        j[:, 0:3] = j[:, 0:3] @ rt
        j[:, 3:6] = j[:, 3:6] @ rt
        return j
