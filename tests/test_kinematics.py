"""The controller's kinematics (PlaCo on the generated URDF) against MuJoCo and finite differences."""

import mujoco
import numpy as np
import pytest

from hclm_lerobot.geometry import quat_error_rotvec, quat_from_rotvec, quat_mul, quat_normalize
from hclm_lerobot.sim import arx5_params as arx
from hclm_lerobot.sim.scene import DualRobotScene
from hclm_lerobot.wbc.kinematics import RobotKinematics


@pytest.fixture(scope="module")
def scene():
    s = DualRobotScene()
    s.reset()
    yield s
    s.close()


def _random_config(rng):
    pos = rng.uniform([-3, -3, 0.2], [3, 3, 0.5])
    quat = quat_normalize(rng.normal(size=4))
    q = rng.uniform(arx.Q_LOWER, arx.Q_UPPER)
    return pos, quat, q


def test_placo_ee_pose_equals_mujoco_at_50_random_configurations(scene):
    """PlaCo's EE pose equals the MJCF ee site's to < 1e-6 m and < 1e-6 rad (same parameter table)."""
    rng = np.random.default_rng(0)
    kin = RobotKinematics()
    m, d = scene.model, scene.data
    for i in (0, 1):
        h = scene.robots[i]
        for _ in range(25):
            pos, quat, q = _random_config(rng)
            d.qpos[h.base_qpos : h.base_qpos + 3] = pos
            d.qpos[h.base_qpos + 3 : h.base_qpos + 7] = quat
            d.qpos[h.arm_qpos] = q
            mujoco.mj_kinematics(m, d)
            mj_pos, mj_quat = scene.ee_pose(i)
            kin.update(pos, quat, q)
            ee = kin.ee_pose()
            assert np.linalg.norm(ee.pos - mj_pos) < 1e-6
            assert np.linalg.norm(quat_error_rotvec(ee.quat, mj_quat)) < 1e-6


def test_table_fk_matches_placo():
    """The table's own reference FK (arm_fk, trunk at the origin) equals PlaCo's EE pose."""
    rng = np.random.default_rng(1)
    kin = RobotKinematics()
    for _ in range(20):
        q = rng.uniform(arx.Q_LOWER, arx.Q_UPPER)
        kin.update(np.zeros(3), np.array([1.0, 0, 0, 0]), q)
        t = arx.arm_fk(q)
        assert np.allclose(kin.ee_pose().pos, t[:3, 3] + np.array(arx.MOUNT_POS_M), atol=1e-9)
        assert np.allclose(kin.ee_pose().rot, t[:3, :3], atol=1e-9)


def test_ee_jacobian_matches_finite_differences():
    """J ν equals the finite-difference EE twist for ν = [v_b world, ω_b world, q̇], seeded configs."""
    rng = np.random.default_rng(2)
    kin = RobotKinematics()
    eps = 1e-6
    for _ in range(10):
        pos, quat, q = _random_config(rng)
        kin.update(pos, quat, q)
        ee0 = kin.ee_pose()
        jac = kin.ee_jacobian()
        assert jac.shape == (6, 12)
        for k in range(12):
            nu = np.zeros(12)
            nu[k] = 1.0
            p1 = pos + nu[0:3] * eps
            q1 = quat_mul(quat_from_rotvec(nu[3:6] * eps), quat)  # world-frame angular velocity
            kin.update(p1, quat_normalize(q1), q + nu[6:] * eps)
            ee1 = kin.ee_pose()
            v_fd = (ee1.pos - ee0.pos) / eps
            w_fd = quat_error_rotvec(ee1.quat, ee0.quat) / eps
            assert np.allclose(jac[:3, k], v_fd, atol=1e-5), (k, jac[:3, k], v_fd)
            assert np.allclose(jac[3:, k], w_fd, atol=1e-5), (k, jac[3:, k], w_fd)
        kin.update(pos, quat, q)


def test_kinematics_rejects_bad_input():
    """Non-unit quaternions, wrong shapes and NaN raise GeometryError."""
    from hclm_lerobot.errors import GeometryError

    kin = RobotKinematics()
    with pytest.raises(GeometryError):
        kin.update(np.zeros(3), np.array([1.0, 0.2, 0, 0]), np.zeros(6))
    with pytest.raises(GeometryError):
        kin.update(np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(5))
    with pytest.raises(GeometryError):
        kin.update(np.array([0, np.nan, 0]), np.array([1.0, 0, 0, 0]), np.zeros(6))
