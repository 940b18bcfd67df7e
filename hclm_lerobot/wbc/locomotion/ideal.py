"""``ideal`` locomotion: a servo moves the trunk along the commanded twist, legs in stance.

For fast data generation. A mocap target integrates the (slewed) planar command at every physics
step, ``x += R(ψ) (vx, vy) Δt``, ``ψ += ωz Δt``, at the trunk's standing height (plus a small
clearance so the stance feet do not drag), level; an equality weld (MuJoCo soft constraint)
holds the trunk on it. Being a constraint rather than a state overwrite, it keeps the dynamics
of the arm and of grasped objects consistent. The legs are PD-held in the default stance.
External pushes barely move an ideal base: use the legged mode for robustness studies.
"""

from __future__ import annotations

import numpy as np

from hclm_lerobot.sim.scene import DualRobotScene
from hclm_lerobot.wbc.locomotion.base import LocomotionConfig, clip_twist
from hclm_lerobot.wbc.locomotion.go2_policy import DEFAULT_POSE

FOOT_CLEARANCE_M = 0.005
STANCE_KP_NM_PER_RAD = 40.0
STANCE_KD_NMS_PER_RAD = 1.0


class IdealLocomotion:
    """Kinematic base servo (see the module docstring)."""

    def __init__(self, scene: DualRobotScene, robot: int, config: LocomotionConfig | None = None) -> None:
        self.config = config or LocomotionConfig(mode="ideal")
        self.scene = scene
        self.handles = scene.robots[robot]
        self._dt = scene.config.physics_dt_s
        self.reset()

    def reset(self) -> None:
        h, d = self.handles, self.scene.data
        pos = d.qpos[h.base_qpos : h.base_qpos + 3]
        w, x, y, z = d.qpos[h.base_qpos + 3 : h.base_qpos + 7]
        self._xy = pos[:2].copy()
        self._z = float(pos[2]) + FOOT_CLEARANCE_M
        self._yaw = float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
        self._twist_cmd = np.zeros(3)
        self._twist = np.zeros(3)
        self._write_target()
        d.eq_active[h.ideal_weld] = 1

    @property
    def commanded_twist(self) -> np.ndarray:
        return self._twist_cmd.copy()

    def set_twist(self, twist: np.ndarray) -> None:
        self._twist_cmd = clip_twist(twist)

    def substep(self) -> None:
        h, dt = self.handles, self._dt
        d = self.scene.data
        # Same slew as the legged mode, spread over its 20 ms tick.
        slew = np.array(self.config.command_slew) * dt / self.config.policy_dt_s
        self._twist += np.clip(self._twist_cmd - self._twist, -slew, slew)
        vx, vy, wz = self._twist
        c, s = np.cos(self._yaw), np.sin(self._yaw)
        v_world = np.array([c * vx - s * vy, s * vx + c * vy])
        self._xy += v_world * dt
        self._yaw += wz * dt
        self._write_target()
        q, qd = d.qpos[h.leg_qpos], d.qvel[h.leg_dof]
        tau = STANCE_KP_NM_PER_RAD * (DEFAULT_POSE_MJCF - q) - STANCE_KD_NMS_PER_RAD * qd
        d.ctrl[h.leg_actuators] = np.clip(tau, -h.leg_torque_limit, h.leg_torque_limit)


    def _write_target(self) -> None:
        d, h = self.scene.data, self.handles
        d.mocap_pos[h.ideal_mocap] = [self._xy[0], self._xy[1], self._z]
        d.mocap_quat[h.ideal_mocap] = [np.cos(self._yaw / 2), 0.0, 0.0, np.sin(self._yaw / 2)]


# The default pose is the same for every leg, so the MJCF order equals the policy order here.
DEFAULT_POSE_MJCF = DEFAULT_POSE
