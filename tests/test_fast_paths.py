"""The control path's fast paths compute what the general paths compute.

* geometry: a single quaternion / matrix (scalar kernels on Python floats) gives the same result
  as a batch of one (the vectorised numpy code), and is rejected by the same rules;
* QP: constraints checked and stacked in one pass give the same rows as one by one, and a bad
  constraint is still named by its index;
* kinematics: writing PlaCo's configuration vector directly equals ``set_T_world_fbase`` plus
  ``set_joint`` per joint.
"""

from __future__ import annotations

import numpy as np
import placo
import pytest

from hclm_lerobot.errors import GeometryError
from hclm_lerobot.geometry import (
    check_quat,
    matrix_to_quat,
    pose_to_matrix,
    quat_error_rotvec,
    quat_normalize,
    quat_to_matrix,
    quat_to_rotvec,
    quat_to_rpy,
    slerp,
)
from hclm_lerobot.sim import arx5_params as arx
from hclm_lerobot.sim.urdf import EE_FRAME, arm_urdf_path
from hclm_lerobot.wbc.kinematics import RobotKinematics
from hclm_lerobot.wbc.qp import Bounds, Constraint, VelocityLimits, VelocityQPConfig, build_qp

ULP_ATOL = 4e-15  # scalar libm vs numpy's vectorised transcendental functions: a few ulp


def _quat_pairs(rng: np.random.Generator, n: int):
    """Random unit quaternion pairs, including the edge cases of each kernel's branches."""
    for k in range(n):
        q = quat_normalize(rng.normal(size=4))
        p = quat_normalize(rng.normal(size=4))
        if k % 5 == 1:
            p = quat_normalize(q + 1e-9 * rng.normal(size=4))  # tiny relative angle: series branch
        elif k % 5 == 2:
            p = -q  # same rotation, opposite sign
        elif k % 5 == 3:
            axis = rng.normal(size=3)
            q = np.concatenate([[0.0], axis / np.linalg.norm(axis)])  # 180°, w = 0
        yield q, p


def test_single_quaternion_paths_equal_batch_of_one():
    """f(q) (scalar path) equals f(q[None])[0] (vectorised path) for every fast-pathed function."""
    rng = np.random.default_rng(0)
    for q, p in _quat_pairs(rng, 400):
        t = float(rng.uniform(-0.5, 1.5))
        R = quat_to_matrix(q[None])[0]
        pairs = [
            (check_quat(q), check_quat(q[None])[0]),
            (quat_to_rotvec(q), quat_to_rotvec(q[None])[0]),
            (quat_error_rotvec(q, p), quat_error_rotvec(q[None], p[None])[0]),
            (slerp(q, p, t), slerp(q[None], p[None], np.array([t]))[0]),
            (quat_to_rpy(q), quat_to_rpy(q[None])[0]),
            (quat_to_matrix(q), R),
            (matrix_to_quat(R), matrix_to_quat(R[None])[0]),
        ]
        for single, batch in pairs:
            assert single.shape == batch.shape and single.dtype == batch.dtype
            np.testing.assert_allclose(single, batch, rtol=0, atol=ULP_ATOL)


def test_matrix_to_quat_single_takes_every_pivot():
    """Rotations by ~180° about x, y, z (pivots x, y, z) and small ones (pivot w) round-trip."""
    for axis in np.eye(3):
        for angle in (1e-3, np.pi - 1e-3, np.pi):
            q = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])
            out = matrix_to_quat(quat_to_matrix(q))
            assert out[0] >= 0.0
            np.testing.assert_allclose(abs(out @ q), 1.0, atol=1e-12)  # same rotation (±q)
            np.testing.assert_allclose(out, matrix_to_quat(quat_to_matrix(q)[None])[0], rtol=0, atol=ULP_ATOL)


@pytest.mark.parametrize(
    "call",
    [
        lambda: check_quat(np.array([1.0 + 1e-5, 0.0, 0.0, 0.0])),
        lambda: quat_to_rpy(np.array([np.nan, 0.0, 0.0, 0.0])),
        lambda: quat_error_rotvec(np.array([0.9, 0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0])),
        lambda: slerp(np.array([1.0, 0.0, 0.0, 0.0]), np.array([np.inf, 0.0, 0.0, 0.0]), 0.5),
        lambda: slerp(np.array([1.0, 0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]), float("nan")),
        lambda: matrix_to_quat(np.diag([1.0, 1.0, -1.0])),
        lambda: matrix_to_quat(np.eye(3) * 1.01),
        lambda: matrix_to_quat(np.full((3, 3), np.nan)),
        lambda: quat_to_matrix(np.array([2.0, 0.0, 0.0, 0.0])),
    ],
)
def test_single_inputs_rejected_like_batches(call):
    """Non-unit, non-finite or non-rotation single inputs still raise GeometryError."""
    with pytest.raises(GeometryError):
        call()


def test_velocity_limit_arrays_are_cached_and_read_only():
    """The limit arrays are computed once per config and cannot be modified in place by a caller."""
    limits = VelocityLimits()
    assert limits.velocity_limit is limits.velocity_limit
    for arr in (limits.velocity_limit, limits.q_lower, limits.q_upper):
        with pytest.raises(ValueError):
            arr[0] = 0.0


def test_stacked_constraints_equal_row_by_row_and_name_the_bad_one():
    """build_qp's one-pass stacking gives the concatenated, clipped rows; errors name constraint k."""
    rng = np.random.default_rng(1)
    cfg = VelocityQPConfig()
    free = Bounds(np.full(12, -1.0), np.full(12, 1.0))
    cons = [Constraint(rng.normal(size=(m, 12)), -rng.uniform(size=m), rng.uniform(size=m)) for m in (2, 1, 3)]
    cons.append(Constraint(rng.normal(size=(1, 12)), np.array([-np.inf]), np.array([np.inf])))
    p = build_qp([], free, cfg, cons)
    np.testing.assert_array_equal(p.C, np.vstack([c.C for c in cons]))
    np.testing.assert_array_equal(p.l, np.clip(np.concatenate([c.lower for c in cons]), -1e20, 1e20))
    np.testing.assert_array_equal(p.u, np.clip(np.concatenate([c.upper for c in cons]), -1e20, 1e20))
    bad_c = cons[:2] + [Constraint(np.full((1, 12), np.nan), np.zeros(1), np.zeros(1))]
    with pytest.raises(GeometryError, match="constraint 2: C has shape"):
        build_qp([], free, cfg, bad_c)
    bad_order = [cons[0], Constraint(np.zeros((1, 12)), np.ones(1), np.zeros(1))]
    with pytest.raises(GeometryError, match="constraint 1: lower > upper"):
        build_qp([], free, cfg, bad_order)
    bad_nan = [Constraint(np.zeros((1, 12)), np.array([np.nan]), np.zeros(1))]
    with pytest.raises(GeometryError, match="constraint 0: bounds contain NaN"):
        build_qp([], free, cfg, bad_nan)


def test_kinematics_configuration_write_equals_placo_setters():
    """RobotKinematics (one write of PlaCo's q) equals set_T_world_fbase + set_joint, to 1e-14."""
    rng = np.random.default_rng(2)
    kin = RobotKinematics()
    ref = placo.RobotWrapper(str(arm_urdf_path()))
    for _ in range(50):
        pos = rng.uniform(-3, 3, size=3)
        quat = quat_normalize(rng.normal(size=4))
        q = rng.uniform(arx.Q_LOWER, arx.Q_UPPER)
        kin.update(pos, quat, q)
        T = pose_to_matrix(pos, quat)
        ref.set_T_world_fbase(T)
        for name, value in zip(arx.ARM_JOINT_NAMES, q, strict=True):
            ref.set_joint(name, float(value))
        ref.update_kinematics()
        T_ee = ref.get_T_world_frame(EE_FRAME)
        jac = np.array(ref.frame_jacobian(EE_FRAME, "local_world_aligned"))
        jac[:, 0:3] = jac[:, 0:3] @ T[:3, :3].T
        jac[:, 3:6] = jac[:, 3:6] @ T[:3, :3].T
        np.testing.assert_allclose(kin.ee_pose().pos, T_ee[:3, 3], rtol=0, atol=1e-14)
        np.testing.assert_allclose(kin.ee_pose().rot, T_ee[:3, :3], rtol=0, atol=1e-14)
        np.testing.assert_allclose(kin.ee_jacobian(), jac, rtol=0, atol=1e-13)
