"""Cooperative admittance: grasp matrix, internal wrench, yield direction, gravity compensation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hclm_lerobot.errors import ConfigError, GeometryError
from hclm_lerobot.wbc.admittance import (
    AdmittanceConfig,
    CooperativeAdmittance,
    grasp_matrix,
    gravity_compensated_wrench,
    internal_projector,
    internal_wrench,
    shift_wrench_reference,
)


def _rand_grasps(seed: int, k: int = 2) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, size=(k, 3))


def test_grasp_matrix_maps_contact_wrenches_to_net_object_wrench():
    """G [f_i; τ_i] = [Σ f_i; Σ (τ_i + r_i × f_i)], computed independently with np.cross."""
    for k in (1, 2, 3):
        r = _rand_grasps(k, k)
        w = np.random.default_rng(10 + k).normal(size=(k, 6))
        G = grasp_matrix(r)
        assert G.shape == (6, 6 * k)
        net_f = w[:, :3].sum(axis=0)
        net_tau = (w[:, 3:] + np.cross(r, w[:, :3])).sum(axis=0)
        np.testing.assert_allclose(G @ w.reshape(-1), np.concatenate([net_f, net_tau]), atol=1e-14)


@pytest.mark.parametrize("seed", range(5))
def test_internal_projector_is_null_space_of_G(seed):
    """G (I - G⁺G) = 0, P is a symmetric idempotent of rank 6k - 6, and rank G = 6."""
    for k in (2, 3):
        G = grasp_matrix(_rand_grasps(seed, k))
        P = internal_projector(G)
        np.testing.assert_allclose(G @ P, 0.0, atol=1e-12)
        np.testing.assert_allclose(P @ P, P, atol=1e-12)
        np.testing.assert_allclose(P, P.T, atol=1e-12)
        assert np.linalg.matrix_rank(G) == 6
        assert np.linalg.matrix_rank(P, tol=1e-9) == 6 * k - 6


def test_object_accelerating_wrenches_have_no_internal_part():
    """f_c = G⁺ w (any w) only moves the object: f_int ≈ 0, and G f_c = w."""
    G = grasp_matrix(_rand_grasps(20))
    w = np.random.default_rng(21).normal(size=(50, 6)) * 30.0
    f_c = w @ np.linalg.pinv(G).T  # (50, 12)
    np.testing.assert_allclose(internal_wrench(G, f_c), 0.0, atol=1e-11)
    np.testing.assert_allclose(f_c @ G.T, w, atol=1e-11)


def test_squeeze_along_grasp_line_is_entirely_internal():
    """Equal and opposite forces along the line joining the grasps are internal, wherever the object frame is."""
    p1, p2 = np.array([0.2, -0.4, 0.5]), np.array([0.9, 0.3, 0.7])
    d = (p2 - p1) / np.linalg.norm(p2 - p1)
    f = np.concatenate([-25.0 * d, np.zeros(3), 25.0 * d, np.zeros(3)])
    for obj in (0.5 * (p1 + p2), np.array([0.1, 2.0, -1.0])):
        G = grasp_matrix(np.stack([p1 - obj, p2 - obj]))
        np.testing.assert_allclose(G @ f, 0.0, atol=1e-12)
        np.testing.assert_allclose(internal_wrench(G, f), f, atol=1e-12)


def _rod_wrenches(p1, p2, rest_length_m, stiffness_n_per_m):
    """Wrenches a compressed (or stretched) rod spring exerts on the two grippers (object on gripper)."""
    d = p2 - p1
    length = np.linalg.norm(d)
    d = d / length
    push = stiffness_n_per_m * (rest_length_m - length)  # > 0: compressed, pushes the grippers apart
    return np.stack([np.concatenate([-push * d, np.zeros(3)]), np.concatenate([push * d, np.zeros(3)])])


def test_yield_moves_each_arm_away_from_a_squeezed_object():
    """Squeezing a rod: each arm's yield velocity points away from the object; stretching: toward it."""
    adm = CooperativeAdmittance(AdmittanceConfig(damping_n_s_per_m=200.0, max_speed_m_s=10.0))
    ee = np.array([[-0.3, 0.1, 0.6], [0.4, 0.2, 0.6]])
    obj = ee.mean(axis=0)
    squeeze = _rod_wrenches(ee[0], ee[1], rest_length_m=0.75, stiffness_n_per_m=1000.0)
    twist = adm.update(ee, obj, squeeze, both_grasping=True)
    for i in range(2):
        outward = (ee[i] - obj) / np.linalg.norm(ee[i] - obj)
        assert twist[i, :3] @ outward > 0.0
        np.testing.assert_allclose(twist[i, :3], squeeze[i, :3] / 200.0, atol=1e-12)  # Δẋ = K_d⁻¹ f_int
    np.testing.assert_allclose(twist[:, 3:], 0.0, atol=1e-12)
    np.testing.assert_allclose(adm.last_internal_wrench, squeeze, atol=1e-12)
    stretch = _rod_wrenches(ee[0], ee[1], rest_length_m=0.6, stiffness_n_per_m=1000.0)
    twist = adm.update(ee, obj, stretch, both_grasping=True)
    for i in range(2):
        assert twist[i, :3] @ (ee[i] - obj) < 0.0


@pytest.mark.parametrize("rest_length_m", [0.80, 0.65])
def test_closed_loop_yield_relieves_the_internal_force(rest_length_m):
    """Integrating the yield twist on a rod spring drives the internal force monotonically to zero."""
    cfg = AdmittanceConfig(damping_n_s_per_m=200.0, max_speed_m_s=0.2)
    adm = CooperativeAdmittance(cfg)
    ee = np.array([[-0.35, 0.0, 0.6], [0.35, 0.0, 0.6]])
    dt_s = 0.01
    forces = []
    for _ in range(300):
        w = _rod_wrenches(ee[0], ee[1], rest_length_m, stiffness_n_per_m=2000.0)
        forces.append(abs(w[0, :3] @ (ee[1] - ee[0])) / np.linalg.norm(ee[1] - ee[0]))
        ee = ee + dt_s * adm.update(ee, ee.mean(axis=0), w, both_grasping=True)[:, :3]
    forces = np.array(forces)
    assert forces[0] > 50.0
    assert np.all(np.diff(forces) <= 1e-9)
    assert forces[-1] < 1e-3 * forces[0]
    np.testing.assert_allclose(np.linalg.norm(ee[1] - ee[0]), rest_length_m, atol=1e-5)


def test_closed_loop_converges_to_the_desired_squeeze():
    """With f_int,des a 10 N squeeze, the loop settles where the rod pushes each gripper with 10 N."""
    d = np.array([1.0, 0.0, 0.0])
    f_des = np.concatenate([-10.0 * d, np.zeros(3), 10.0 * d, np.zeros(3)])  # object on gripper
    adm = CooperativeAdmittance(AdmittanceConfig(f_int_des=f_des))
    ee = np.array([[-0.3, 0.0, 0.6], [0.3, 0.0, 0.6]])
    for _ in range(500):
        w = _rod_wrenches(ee[0], ee[1], rest_length_m=0.7, stiffness_n_per_m=1000.0)
        ee = ee + 0.01 * adm.update(ee, ee.mean(axis=0), w, both_grasping=True)[:, :3]
    np.testing.assert_allclose(w[:, :3], f_des.reshape(2, 6)[:, :3], atol=1e-3)


def test_twist_about_the_rod_is_internal_and_yielded():
    """Opposite torques about the rod axis are internal; each arm rotates along the torque it feels."""
    cfg = AdmittanceConfig(damping_nm_s_per_rad=20.0, max_rate_rad_s=10.0)
    ee = np.array([[-0.3, 0.0, 0.6], [0.3, 0.0, 0.6]])
    axis = np.array([1.0, 0.0, 0.0])
    w = np.stack([np.concatenate([np.zeros(3), 3.0 * axis]), np.concatenate([np.zeros(3), -3.0 * axis])])
    twist = CooperativeAdmittance(cfg).update(ee, ee.mean(axis=0), w, both_grasping=True)
    np.testing.assert_allclose(twist[:, 3:], w[:, 3:] / 20.0, atol=1e-12)
    np.testing.assert_allclose(twist[:, :3], 0.0, atol=1e-12)


def test_wrenches_that_only_carry_the_object_cause_no_yield():
    """Wrenches with no internal part (object being accelerated/lifted) give a zero yield twist."""
    ee = np.array([[-0.3, 0.1, 0.6], [0.4, 0.2, 0.7]])
    obj = np.array([0.05, 0.1, 0.62])
    G = grasp_matrix(ee - obj)
    w_obj = np.array([3.0, -1.0, 20.0, 0.5, 0.2, -0.1])
    wrenches = (np.linalg.pinv(G) @ w_obj).reshape(2, 6)
    twist = CooperativeAdmittance().update(ee, obj, wrenches, both_grasping=True)
    np.testing.assert_allclose(twist, 0.0, atol=1e-12)


def test_speed_limits_clip_norm_and_keep_direction():
    """A huge internal force saturates |v| at max_speed_m_s and |ω| at max_rate_rad_s, direction kept."""
    cfg = AdmittanceConfig(max_speed_m_s=0.1, max_rate_rad_s=0.3)
    ee = np.array([[-0.3, 0.0, 0.6], [0.3, 0.0, 0.6]])
    f = np.array([[-500.0, 0, 0, 50.0, 0, 0], [500.0, 0, 0, -50.0, 0, 0]])
    twist = CooperativeAdmittance(cfg).update(ee, ee.mean(axis=0), f, both_grasping=True)
    np.testing.assert_allclose(np.linalg.norm(twist[:, :3], axis=1), 0.1)
    np.testing.assert_allclose(np.linalg.norm(twist[:, 3:], axis=1), 0.3)
    np.testing.assert_allclose(twist[:, 0], [-0.1, 0.1])
    np.testing.assert_allclose(twist[:, 3], [0.3, -0.3])


def test_disabled_or_not_both_grasping_gives_zero():
    """Disabled, or fewer than two grippers on the object: zero twist and zero reported f_int."""
    ee = np.array([[-0.3, 0.0, 0.6], [0.3, 0.0, 0.6]])
    f = np.array([[-50.0, 0, 0, 0, 0, 0], [50.0, 0, 0, 0, 0, 0]])
    on = CooperativeAdmittance()
    assert np.any(on.update(ee, ee.mean(0), f, both_grasping=True) != 0.0)
    np.testing.assert_array_equal(on.update(ee, ee.mean(0), f, both_grasping=False), 0.0)
    np.testing.assert_array_equal(on.last_internal_wrench, 0.0)
    off = CooperativeAdmittance(AdmittanceConfig(enabled=False))
    np.testing.assert_array_equal(off.update(ee, ee.mean(0), f, both_grasping=True), 0.0)


def test_update_and_config_validation():
    """Bad shapes/values raise GeometryError; non-positive gains or a wrong f_int_des raise ConfigError."""
    adm = CooperativeAdmittance()
    ee, obj, f = np.zeros((2, 3)), np.zeros(3), np.zeros((2, 6))
    ee[1, 0] = 0.5
    for args in ((ee[:1], obj, f), (ee, obj[:2], f), (ee, obj, f[:, :3]), (ee, obj, np.full((2, 6), np.nan))):
        with pytest.raises(GeometryError):
            adm.update(*args, both_grasping=True)
    with pytest.raises(GeometryError):
        adm.update(ee, obj, f, both_grasping=1)
    for kwargs in (
        dict(damping_n_s_per_m=0.0),
        dict(damping_nm_s_per_rad=-1.0),
        dict(max_speed_m_s=float("inf")),
        dict(max_rate_rad_s=float("nan")),
        dict(f_int_des=(0.0,) * 6),
        dict(f_int_des=np.full(12, np.nan)),
        dict(enabled="yes"),
    ):
        with pytest.raises(ConfigError):
            AdmittanceConfig(**kwargs)
    assert AdmittanceConfig(f_int_des=np.ones((2, 6))).f_int_des == (1.0,) * 12
    with pytest.raises(GeometryError):
        grasp_matrix(np.zeros((0, 3)))
    with pytest.raises(GeometryError):
        internal_wrench(np.zeros((5, 12)), np.zeros(12))


def test_shift_wrench_reference():
    """τ about a new point equals Σ (x - p_new) × f for a force applied at x (direct computation)."""
    rng = np.random.default_rng(30)
    x, a, b, f = rng.normal(size=(4, 3))
    w_a = np.concatenate([f, np.cross(x - a, f)])
    np.testing.assert_allclose(shift_wrench_reference(w_a, a, b), np.concatenate([f, np.cross(x - b, f)]), atol=1e-14)


def test_gravity_compensation_hand_computed():
    """Rx(90°) sensor, 0.5 kg gripper 0.1 m below along sensor z, object wrench (1,0,0 | 0,0,0.2) recovered."""
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # Rx(+90°): sensor z -> world -y
    m, c = 0.5, np.array([0.0, 0.0, 0.1])
    # world: weight (0, 0, -4.905) N at c_world = (0, -0.1, 0) -> torque c × W = (0.4905, 0, 0) N·m
    # raw reading = object wrench + gripper weight, in sensor axes (Rᵀ applied by hand):
    raw_f = np.array([1.0, -4.905, 0.0])  # Rᵀ (1, 0, -4.905)
    raw_tau = np.array([0.4905, 0.2, 0.0])  # Rᵀ (0.4905, 0, 0.2)
    w = gravity_compensated_wrench(raw_f, raw_tau, R, m, c, gravity=9.81)
    np.testing.assert_allclose(w, [1.0, 0.0, 0.0, 0.0, 0.0, 0.2], atol=1e-12)
    # the gripper hanging alone reads as zero wrench
    np.testing.assert_allclose(
        gravity_compensated_wrench([0.0, -4.905, 0.0], [0.4905, 0.0, 0.0], R, m, c), 0.0, atol=1e-12
    )


def test_gravity_compensation_random_orientations():
    """For random sensor orientations, synthesised readings (object wrench + weight) are undone exactly."""
    rng = np.random.default_rng(31)
    for rot in Rotation.random(20, random_state=32):
        R = rot.as_matrix()
        m, c = rng.uniform(0.1, 1.0), rng.normal(scale=0.05, size=3)
        f_obj, tau_obj = rng.normal(size=3) * 10, rng.normal(size=3)
        weight = np.array([0.0, 0.0, -9.81 * m])
        raw_f = R.T @ (f_obj + weight)
        raw_tau = R.T @ (tau_obj + np.cross(R @ c, weight))
        np.testing.assert_allclose(
            gravity_compensated_wrench(raw_f, raw_tau, R, m, c), np.concatenate([f_obj, tau_obj]), atol=1e-12
        )
    for bad in (
        lambda: gravity_compensated_wrench(np.zeros(2), np.zeros(3), np.eye(3), 1.0, np.zeros(3)),
        lambda: gravity_compensated_wrench(np.zeros(3), np.zeros(3), 2 * np.eye(3), 1.0, np.zeros(3)),
        lambda: gravity_compensated_wrench(np.zeros(3), np.zeros(3), np.eye(3), -1.0, np.zeros(3)),
    ):
        with pytest.raises(GeometryError):
            bad()
