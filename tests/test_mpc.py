"""The kinematic RTI MPC with DCBFs: closed-loop safety and tracking, QP model, inputs, config."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hclm_lerobot.errors import ConfigError, GeometryError
from hclm_lerobot.sim.arx5_params import MOUNT_POS_M, Q_LOWER, Q_NOMINAL, Q_UPPER, arm_fk
from hclm_lerobot.wbc.barriers import Barriers, BoxObstacle, CircleObstacle, barrier_values
from hclm_lerobot.wbc.mpc import KinematicMPC, MPCConfig

CFG = MPCConfig()
N = CFG.horizon
DT = CFG.dt_s
BASE_Z_M = 0.3


def _ee_pose(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Independent numpy FK: ``T_w_b(p, ZYX Euler) · Trans(MOUNT_POS_M) · arm_fk(q)``."""
    R_w_b = Rotation.from_euler("ZYX", [x[5], x[4], x[3]]).as_matrix()
    T_arm = arm_fk(x[6:])
    return x[:3] + R_w_b @ (np.asarray(MOUNT_POS_M) + T_arm[:3, 3]), R_w_b @ T_arm[:3, :3]


def _start_state(xy: tuple[float, float] = (0.0, 0.0), yaw: float = 0.0) -> np.ndarray:
    x = np.zeros(12)
    x[:2] = xy
    x[2] = BASE_Z_M
    x[5] = yaw
    x[6:] = Q_NOMINAL
    return x


def _static_ref(p: np.ndarray, rot: np.ndarray) -> np.ndarray:
    quat = Rotation.from_matrix(rot).as_quat(scalar_first=True)
    return np.tile(np.concatenate([p, quat]), (N + 1, 1))


def _circle_h(p_xy: np.ndarray, center: np.ndarray, radius: float) -> float:
    """Independent circle barrier ``‖p − c‖² − R²``."""
    return float(np.sum((p_xy - center) ** 2) - radius**2)


def _true_cost(mpc: KinematicMPC, x0: np.ndarray, u: np.ndarray, ref: np.ndarray, hold: np.ndarray) -> float:
    """The nonlinear MPC cost of an input trajectory (module doc), with the numpy FK."""
    c = mpc.cfg
    cost = float(np.sum(u * u * np.asarray(c.effort_weight)))
    x = x0.copy()
    for k in range(N):
        x = x + DT * u[k]
        p, rot = _ee_pose(x)
        r_ref = Rotation.from_quat(ref[k + 1, 3:], scalar_first=True).as_matrix()
        cost += float(np.sum((np.asarray(c.ee_position_weight) * (p - ref[k + 1, :3])) ** 2))
        cost += c.ee_orientation_weight / 2.0 * float(np.sum((rot - r_ref) ** 2))
        cost += float(np.sum(np.asarray(c.posture_weight) * (x[6:] - np.asarray(c.q_nominal_rad)) ** 2))
        cost += float(np.sum(np.asarray(c.base_hold_weight) * (x[2:5] - hold) ** 2))
    return cost


HOLD = np.array([BASE_Z_M, 0.0, 0.0])  # the locomotion's standing height, roll, pitch


def _closed_loop(mpc, x, ref, steps, partner_start=None, partner_vel=np.zeros(2), obstacles=()):
    """Integrate ``x ← x + Δt u0``; the partner moves at constant velocity, predicted exactly.

    The held base height/roll/pitch are the standing values (integrating the MPC's own z, roll
    and pitch commands, which a legged base does not execute, would otherwise let them drift).
    """
    xs, partners, results = [x.copy()], [], []
    partner = None if partner_start is None else np.asarray(partner_start, dtype=float)
    for _ in range(steps):
        traj = None if partner is None else partner + np.arange(N + 1)[:, None] * DT * partner_vel
        res = mpc.solve(x, ref, traj, obstacles, HOLD)
        results.append(res)
        partners.append(None if partner is None else partner.copy())
        x = x + DT * res.u0
        xs.append(x.copy())
        if partner is not None:
            partner = partner + DT * partner_vel
    partners.append(partner)
    return np.array(xs), partners, results


def test_closed_loop_reaches_target_behind_cylinder_safely() -> None:
    """Invariants along a 60-step closed loop past a cylinder and a crossing partner:

    the EE ends within 5 cm of a target behind the cylinder; for the cylinder and the partner
    h(x_{k+1}) >= (1 − γ) h(x_k) − 1e-6 and h >= 0 at every step (independent h); the partner's
    footprint is never penetrated; inputs stay in their box and q in its range.
    """
    mpc = KinematicMPC(CFG)
    x0 = _start_state()
    p0, rot0 = _ee_pose(x0)
    target = np.array([2.6, 0.0, p0[2]])
    ref = _static_ref(target, rot0)
    cylinder = CircleObstacle((1.3, 0.1), 0.25)
    partner_start, partner_vel = np.array([1.9, -1.2]), np.array([0.0, 0.25])  # crosses the path
    xs, partners, results = _closed_loop(mpc, x0, ref, 60, partner_start, partner_vel, [cylinder])

    assert all(r.success for r in results)
    p_end, _ = _ee_pose(xs[-1])
    assert np.linalg.norm(p_end - target) < 0.05
    rho = CFG.robot_radius_m + CFG.margin_m
    r_cyl = cylinder.radius_m + rho
    r_partner = CFG.robot_radius_m + CFG.partner_radius_m + CFG.margin_m
    gamma = CFG.gamma
    for k in range(len(xs) - 1):
        for center, radius in ((np.asarray(cylinder.center_xy_m), r_cyl), (None, r_partner)):
            c0 = partners[k] if center is None else center
            c1 = partners[k + 1] if center is None else center
            h0, h1 = _circle_h(xs[k, :2], c0, radius), _circle_h(xs[k + 1, :2], c1, radius)
            assert h1 >= (1 - gamma) * h0 - 1e-6
            assert h1 >= -1e-6
        gap = np.linalg.norm(xs[k + 1, :2] - partners[k + 1]) - CFG.robot_radius_m - CFG.partner_radius_m
        assert gap > 0
    # both barriers were reached (the loop exercised them): closest approach within 1 cm of R
    partner_dist = min(np.linalg.norm(x[:2] - p) for x, p in zip(xs, partners, strict=True))
    cylinder_dist = np.min(np.linalg.norm(xs[:, :2] - np.asarray(cylinder.center_xy_m), axis=1))
    assert partner_dist < r_partner + 0.01 and cylinder_dist < r_cyl + 0.01
    limit = CFG.limits.velocity_limit
    u0s = np.array([r.u0 for r in results])
    assert np.all(np.abs(u0s) <= limit + 1e-9)
    assert np.all(xs[:, 6:] >= Q_LOWER - 1e-9) and np.all(xs[:, 6:] <= Q_UPPER + 1e-9)
    # heading-frame speed at the applied stage (exact yaw): |v_fwd| <= 0.6, |v_lat| <= 0.4
    for x, u in zip(xs[:-1], u0s, strict=True):
        c, s = math.cos(x[5]), math.sin(x[5])
        assert abs(c * u[0] + s * u[1]) <= 0.6 + 1e-6 and abs(-s * u[0] + c * u[1]) <= 0.4 + 1e-6
    assert min(r.h_min for r in results) >= -1e-6


def test_box_obstacle_is_never_entered() -> None:
    """Invariant: the base footprint (radius r_robot) never touches an axis-aligned box in its way,
    and the superellipse barrier keeps h(x_{k+1}) >= (1 − γ) h(x_k) − 1e-6 in closed loop."""
    cfg = MPCConfig()
    mpc = KinematicMPC(cfg)
    x0 = _start_state()
    p0, rot0 = _ee_pose(x0)
    target = np.array([2.4, 0.2, p0[2]])
    box = BoxObstacle((1.2, -0.1), (0.2, 0.3))
    xs, _, results = _closed_loop(mpc, x0, _static_ref(target, rot0), 70, obstacles=[box])
    assert all(r.success for r in results)
    center, half = np.asarray(box.center_xy_m), np.asarray(box.half_extents_m)
    for x in xs:
        nearest = np.clip(x[:2], center - half, center + half)
        assert np.linalg.norm(x[:2] - nearest) > cfg.robot_radius_m
    barriers = mpc.build_problem(xs[-1], _static_ref(target, rot0), None, [box])[1].barriers
    h = barrier_values(xs[:, :2], Barriers(barriers.active, barriers.is_box,
                                           np.repeat(barriers.centers[:1], len(xs), axis=0), barriers.scale),
                       cfg.box_norm_order)[0][:, 1]
    assert np.all(h[1:] >= (1 - cfg.gamma) * h[:-1] - 1e-6)
    assert np.min(h) >= -1e-6 and np.min(h) < 1e-2  # the box barrier was reached
    p_end, _ = _ee_pose(xs[-1])
    assert np.linalg.norm(p_end - target) < 0.05


def test_superellipse_contains_the_inflated_box() -> None:
    """Invariant: every point of the box inflated by ρ = r_robot + margin has h <= 0, and ∇h
    matches central finite differences."""
    cfg = MPCConfig()
    mpc = KinematicMPC(cfg)
    center, half = np.array([0.5, -0.2]), np.array([0.3, 0.1])
    barriers = mpc.build_problem(_start_state((5.0, 5.0)), _static_ref(np.zeros(3), np.eye(3)), None,
                                 [BoxObstacle(center, half)])[1].barriers
    barriers = Barriers(barriers.active, barriers.is_box, barriers.centers[:1], barriers.scale)
    rho = cfg.robot_radius_m + cfg.margin_m
    angles = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    corners = np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * half + center
    rim = (corners[:, None, :] + rho * np.stack([np.cos(angles), np.sin(angles)], -1)[None]).reshape(-1, 2)
    rim = np.concatenate([rim, center + np.array([[half[0] + rho, 0.0], [0.0, half[1] + rho]])])
    for p in rim:
        assert barrier_values(p[None], barriers, cfg.box_norm_order)[0][0, 1] <= 1e-12
    rng = np.random.default_rng(3)
    for p in center + rng.uniform(-2, 2, (20, 2)):
        _, grad = barrier_values(p[None], barriers, cfg.box_norm_order)
        eps = 1e-6
        fd = [(barrier_values((p + eps * e)[None], barriers, 4)[0][0, 1]
               - barrier_values((p - eps * e)[None], barriers, 4)[0][0, 1]) / (2 * eps) for e in np.eye(2)]
        np.testing.assert_allclose(grad[0, 1], fd, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("blocks", [None, (1,) * 10])
def test_qp_gradient_is_the_true_cost_gradient(blocks) -> None:
    """Invariant: the condensed Gauss–Newton gradient g equals the finite-difference gradient of the
    nonlinear cost (numpy FK) with respect to the blocked inputs, at the linearisation point."""
    cfg = MPCConfig(input_blocks=blocks, levenberg_marquardt=0.0)
    mpc = KinematicMPC(cfg)
    rng = np.random.default_rng(11)
    x0 = _start_state((0.3, -0.2), 0.4)
    x0[6:] = rng.uniform(Q_LOWER + 0.3, Q_UPPER - 0.3)
    p0, _ = _ee_pose(x0)
    ref = _static_ref(p0 + np.array([0.5, 0.2, -0.1]), Rotation.from_euler("z", 0.3).as_matrix())
    mpc.solve(x0, ref)  # create a non-zero previous solution to linearise around
    problem, lin = mpc.build_problem(x0, ref)
    hold = x0[2:5]
    blocks_used = cfg.blocks
    stage_block = np.repeat(np.arange(len(blocks_used)), blocks_used)

    def cost(v_flat: np.ndarray) -> float:
        return _true_cost(mpc, x0, v_flat.reshape(-1, 12)[stage_block], ref, hold)

    v0 = lin.v_bar.reshape(-1)
    eps = 1e-6
    fd = np.array([(cost(v0 + eps * e) - cost(v0 - eps * e)) / (2 * eps) for e in np.eye(v0.size)])
    np.testing.assert_allclose(problem.g, fd, rtol=1e-5, atol=1e-5)
    assert np.all(np.linalg.eigvalsh(problem.H) > 0)


def test_qp_hessian_is_exact_for_a_quadratic_cost() -> None:
    """Invariant: with no EE weights the cost is quadratic in the inputs, so H is its exact Hessian."""
    cfg = MPCConfig(ee_position_weight=(0.0, 0.0, 0.0), ee_orientation_weight=0.0, levenberg_marquardt=0.0)
    mpc = KinematicMPC(cfg)
    x0 = _start_state()
    ref = _static_ref(np.zeros(3), np.eye(3))
    problem, lin = mpc.build_problem(x0, ref)
    stage_block = np.repeat(np.arange(len(cfg.blocks)), cfg.blocks)
    v0 = lin.v_bar.reshape(-1)
    rng = np.random.default_rng(5)
    for _ in range(5):
        d = rng.normal(size=v0.size)
        delta_cost = _true_cost(mpc, x0, (v0 + d).reshape(-1, 12)[stage_block], ref, x0[2:5]) - _true_cost(
            mpc, x0, v0.reshape(-1, 12)[stage_block], ref, x0[2:5])
        assert delta_cost == pytest.approx(0.5 * d @ problem.H @ d + problem.g @ d, rel=1e-9, abs=1e-9)


def test_inert_obstacle_slots_add_no_constraint() -> None:
    """Invariant: unused barrier slots are zero rows with infinite bounds, and the solution with
    4 empty slots equals the one with none."""
    x0 = _start_state()
    p0, rot0 = _ee_pose(x0)
    ref = _static_ref(p0 + np.array([0.8, 0.3, 0.0]), rot0)
    obstacle = [CircleObstacle((0.9, 0.9), 0.2)]
    with_slots = KinematicMPC(MPCConfig(max_obstacles=4))
    problem, _ = with_slots.build_problem(x0, ref, None, obstacle)
    n_slot = 5
    rows = problem.C[-N * n_slot:].reshape(N, n_slot, -1)
    assert np.all(rows[:, [0, 2, 3, 4]] == 0)  # no partner, three unused obstacle slots
    lo = problem.l[-N * n_slot:].reshape(N, n_slot)
    assert np.all(lo[:, [0, 2, 3, 4]] <= -1e19) and np.all(problem.u[-N * n_slot:] >= 1e19)
    without = KinematicMPC(MPCConfig(max_obstacles=1))
    for _ in range(5):
        a, b = with_slots.solve(x0, ref, None, obstacle), without.solve(x0, ref, None, obstacle)
        np.testing.assert_allclose(a.u_pred, b.u_pred, atol=1e-9)
        x0 = x0 + DT * a.u0


def test_failed_solve_falls_back_to_shifted_solution() -> None:
    """Invariant: an infeasible DCBF (robot deep inside an obstacle) gives success=False and the
    previous inputs shifted by one stage (projected onto the blocks), rolled out from x0."""
    mpc = KinematicMPC(CFG)
    x0 = _start_state()
    p0, rot0 = _ee_pose(x0)
    ref = _static_ref(p0 + np.array([0.6, 0.0, 0.0]), rot0)
    ok = mpc.solve(x0, ref)
    assert ok.success and np.any(ok.u_pred != 0)
    inside = CircleObstacle((x0[0] + 0.01, x0[1]), 0.5)
    failed = mpc.solve(x0, ref, None, [inside])
    assert not failed.success
    assert failed.status != "SOLVED"
    shifted = np.concatenate([ok.u_pred[1:], ok.u_pred[-1:]])
    starts = np.cumsum((0,) + CFG.blocks[:-1])
    expected = np.repeat(np.add.reduceat(shifted, starts, axis=0) / np.asarray(CFG.blocks)[:, None], CFG.blocks, 0)
    np.testing.assert_allclose(failed.u_pred, expected, atol=1e-12)
    np.testing.assert_allclose(failed.u0, expected[0], atol=1e-12)
    np.testing.assert_allclose(failed.x_pred, x0 + DT * np.vstack([np.zeros(12), np.cumsum(expected, 0)]), atol=1e-12)
    assert failed.h_min < 0
    # and the MPC recovers once the obstacle is gone
    assert mpc.solve(x0, ref).success


def test_zero_error_gives_zero_input() -> None:
    """Invariant: at the nominal posture with the EE on its reference, the MPC commands nothing."""
    mpc = KinematicMPC(CFG)
    x0 = _start_state((0.4, -0.3), 0.7)
    p0, rot0 = _ee_pose(x0)
    res = mpc.solve(x0, _static_ref(p0, rot0), np.tile([3.0, 3.0], (N + 1, 1)), [CircleObstacle((-2.0, 0.0), 0.3)])
    assert res.success
    np.testing.assert_allclose(res.u_pred, 0.0, atol=1e-7)


def test_input_validation() -> None:
    """Invariant: malformed inputs raise typed errors before any solve."""
    mpc = KinematicMPC(CFG)
    x0 = _start_state()
    ref = _static_ref(np.zeros(3), np.eye(3))
    with pytest.raises(GeometryError, match="x0"):
        mpc.solve(np.zeros(11), ref)
    bad = x0.copy()
    bad[3] = np.nan
    with pytest.raises(GeometryError, match="x0"):
        mpc.solve(bad, ref)
    with pytest.raises(GeometryError, match="ee_ref_traj"):
        mpc.solve(x0, ref[:-1])
    not_unit = ref.copy()
    not_unit[2, 3:] *= 2.0
    with pytest.raises(GeometryError, match="unit"):
        mpc.solve(x0, not_unit)
    with pytest.raises(GeometryError, match="partner_traj"):
        mpc.solve(x0, ref, np.zeros((N, 2)))
    with pytest.raises(GeometryError):
        mpc.solve(x0, ref, None, [CircleObstacle((1.0, 0.0), -0.2)])
    with pytest.raises(GeometryError):
        mpc.solve(x0, ref, None, [BoxObstacle((1.0, 0.0), (0.2, 0.0))])
    with pytest.raises(GeometryError):
        mpc.solve(x0, ref, None, [("not", "an obstacle")])
    with pytest.raises(ConfigError, match="max_obstacles"):
        mpc.solve(x0, ref, None, [CircleObstacle((5.0, float(i)), 0.1) for i in range(5)])
    with pytest.raises(GeometryError, match="base_hold"):
        mpc.solve(x0, ref, base_hold=np.zeros(2))


def test_config_validation() -> None:
    """Invariant: invalid settings are ConfigErrors naming the field."""
    with pytest.raises(ConfigError, match="horizon"):
        MPCConfig(horizon=0)
    for gamma in (0.0, 1.5):
        with pytest.raises(ConfigError, match="gamma"):
            MPCConfig(gamma=gamma)
    with pytest.raises(ConfigError, match="dt_s"):
        MPCConfig(dt_s=0.0)
    with pytest.raises(ConfigError, match="input_blocks"):
        MPCConfig(input_blocks=(1, 2, 3))
    with pytest.raises(ConfigError, match="input_blocks"):
        MPCConfig(input_blocks=(0, 10))
    with pytest.raises(ConfigError, match="box_norm_order"):
        MPCConfig(box_norm_order=3)
    with pytest.raises(ConfigError, match="effort_weight"):
        MPCConfig(effort_weight=(0.0,) * 12)
    with pytest.raises(ConfigError, match="posture_weight"):
        MPCConfig(posture_weight=(-1.0,) * 6)
    with pytest.raises(ConfigError, match="margin_m"):
        MPCConfig(margin_m=-0.1)
    with pytest.raises(ConfigError, match="max_obstacles"):
        MPCConfig(max_obstacles=-1)
    assert MPCConfig().blocks == (1, 1, 2, 3, 3)
    assert MPCConfig(horizon=12).blocks == (1, 1, 2, 3, 3, 2)
    assert sum(MPCConfig(horizon=20).blocks) == 20


def test_barrier_tube_widens_the_keep_out_circles_on_the_legs() -> None:
    """``WBCConfig.barrier_mpc``: the obstacles' margin is ``margin_m + δ``, δ = the legged tube, 0 ideal;
    the partner's keep-out distance is unchanged."""
    from dataclasses import replace

    from hclm_lerobot.wbc.controller import LEGGED_TRACKING_MARGIN_M, WBCConfig
    from hclm_lerobot.wbc.locomotion import LocomotionConfig

    legged = WBCConfig()
    ideal = WBCConfig(locomotion=LocomotionConfig(mode="ideal"))
    assert legged.tracking_margin_m == LEGGED_TRACKING_MARGIN_M > 0 and ideal.tracking_margin_m == 0.0
    assert legged.barrier_mpc.margin_m == pytest.approx(legged.mpc.margin_m + LEGGED_TRACKING_MARGIN_M)
    assert ideal.barrier_mpc == ideal.mpc
    # the partner's keep-out distance (robot + partner + margin) is unchanged
    b, m = legged.barrier_mpc, legged.mpc
    assert b.robot_radius_m + b.partner_radius_m + b.margin_m == pytest.approx(m.robot_radius_m + m.partner_radius_m + m.margin_m)
    # everything but the margin and the partner radius is the MPC's own configuration
    assert replace(b, margin_m=m.margin_m, partner_radius_m=m.partner_radius_m) == m
    explicit = WBCConfig(base_tracking_margin_m=0.07, locomotion=LocomotionConfig(mode="ideal"))
    assert explicit.tracking_margin_m == 0.07
    for bad in (-0.01, math.nan, math.inf):
        with pytest.raises(ConfigError, match="base_tracking_margin_m"):
            WBCConfig(base_tracking_margin_m=bad)


def test_compiled_gauss_newton_terms_equal_the_interpreted_ones_bit_for_bit() -> None:
    """Invariant: the C-compiled Gauss–Newton function (IEEE flags) returns the bits of CasADi's
    virtual machine; where no compiler is found the interpreted function itself is used."""
    from hclm_lerobot.wbc.casadi_jit import compiled
    from hclm_lerobot.wbc.mpc import gauss_newton_function

    fn = gauss_newton_function(CFG)
    fast = compiled(fn)
    rng = np.random.default_rng(11)
    for _ in range(20):
        x = np.concatenate([rng.normal(size=(3, N)), rng.uniform(-0.5, 0.5, (3, N)), rng.uniform(Q_LOWER, Q_UPPER, (N, 6)).T])
        quat = rng.normal(size=(4, N))
        args = [x, rng.normal(size=(3, N)), quat / np.linalg.norm(quat, axis=0), rng.normal(size=(3, N))]
        for a, b in zip(fn(*args), fast(*args), strict=True):
            np.testing.assert_array_equal(np.array(a), np.array(b))
