"""The CasADi whole-body kinematics against the numpy reference of the parameter table."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hclm_lerobot.sim.arx5_params import MOUNT_POS_M, Q_LOWER, Q_UPPER, arm_fk
from hclm_lerobot.wbc.casadi_model import ee_jacobian_function, ee_pose_function

N_CONFIGS = 50


def _random_config(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p_b = rng.uniform(-2.0, 2.0, 3)
    theta_b = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-np.pi, np.pi)])
    q = rng.uniform(Q_LOWER, Q_UPPER)
    return p_b, theta_b, q


def _reference_pose(p_b: np.ndarray, R_w_b: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``T_w_ee = T_w_b · Trans(MOUNT_POS_M) · arm_fk(q)`` in numpy (4, 4)."""
    T_w_b = np.eye(4)
    T_w_b[:3, :3] = R_w_b
    T_w_b[:3, 3] = p_b
    T_b_arm = np.eye(4)
    T_b_arm[:3, 3] = MOUNT_POS_M
    return T_w_b @ T_b_arm @ arm_fk(q)


def _zyx(theta: np.ndarray) -> np.ndarray:
    """Independent ZYX Euler matrix (scipy, intrinsic 'ZYX' with angles yaw, pitch, roll)."""
    return Rotation.from_euler("ZYX", [theta[2], theta[1], theta[0]]).as_matrix()


def test_fk_matches_numpy_reference() -> None:
    """Invariant: the symbolic FK built from the table equals T_w_b · Trans(mount) · arm_fk(q) to 1e-9."""
    rng = np.random.default_rng(0)
    f = ee_pose_function()
    for _ in range(N_CONFIGS):
        p_b, theta_b, q = _random_config(rng)
        pos, rot = f(p_b, theta_b, q)
        ref = _reference_pose(p_b, _zyx(theta_b), q)
        np.testing.assert_allclose(np.asarray(pos).ravel(), ref[:3, 3], atol=1e-9)
        np.testing.assert_allclose(np.asarray(rot), ref[:3, :3], atol=1e-9)


def test_fk_at_zero_base_is_mount_plus_arm() -> None:
    """Invariant: with the base at the origin, p_ee = MOUNT_POS_M + arm_fk(q) translation."""
    q = np.array([0.0, 1.0, 1.0, -0.3, 0.0, 0.0])
    pos, rot = ee_pose_function()(np.zeros(3), np.zeros(3), q)
    np.testing.assert_allclose(np.asarray(pos).ravel(), np.add(MOUNT_POS_M, arm_fk(q)[:3, 3]), atol=1e-12)
    np.testing.assert_allclose(np.asarray(rot), arm_fk(q)[:3, :3], atol=1e-12)


@pytest.mark.parametrize("seed", range(10))
def test_ee_jacobian_matches_finite_differences(seed: int) -> None:
    """Invariant: J ν equals the central finite difference of the world EE pose along ν.

    The base is moved by ``p_b += v ε`` and ``R_w_b ← exp(S(ω) ε) R_w_b`` (world-frame angular
    velocity), the arm by ``q += q̇ ε``; the EE twist is ``((p₊ − p₋)/2ε, log(R₊ R₋ᵀ)/2ε)``.
    """
    rng = np.random.default_rng(100 + seed)
    p_b, theta_b, q = _random_config(rng)
    nu = rng.normal(size=12)
    eps = 1e-6
    R_w_b = _zyx(theta_b)
    poses = []
    for sign in (1.0, -1.0):
        d = sign * eps
        R = Rotation.from_rotvec(nu[3:6] * d).as_matrix() @ R_w_b
        poses.append(_reference_pose(p_b + nu[:3] * d, R, q + nu[6:] * d))
    v_fd = (poses[0][:3, 3] - poses[1][:3, 3]) / (2 * eps)
    w_fd = Rotation.from_matrix(poses[0][:3, :3] @ poses[1][:3, :3].T).as_rotvec() / (2 * eps)
    J = np.asarray(ee_jacobian_function()(p_b, theta_b, q))
    assert J.shape == (6, 12)
    np.testing.assert_allclose(J @ nu, np.concatenate([v_fd, w_fd]), atol=1e-6)
