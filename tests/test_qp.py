"""The reactive velocity QP: closed form, limits, warm start and input checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hclm_lerobot.errors import ConfigError, GeometryError, SolverError
from hclm_lerobot.sim.arx5_params import Q_LOWER, Q_NOMINAL, Q_UPPER, QD_LIMIT
from hclm_lerobot.wbc.qp import (
    Bounds,
    Constraint,
    Task,
    VelocityLimits,
    VelocityQPConfig,
    base_velocity_task,
    build_qp,
    heading_velocity_constraint,
    posture_task,
    relax_rows,
    row_violation,
    velocity_bounds,
)
from hclm_lerobot.wbc.qp_solver import VelocityQP, polish_active_set

CFG = VelocityQPConfig()
FREE = Bounds(np.full(12, -np.inf), np.full(12, np.inf))


def _random_tasks(rng: np.random.Generator, scale: float) -> list[Task]:
    q = rng.uniform(Q_LOWER, Q_UPPER)
    return [
        Task("ee", rng.normal(size=(6, 12)), scale * rng.normal(size=6), float(rng.uniform(0.5, 2.0))),
        base_velocity_task(scale * rng.normal(size=6), float(rng.uniform(0.01, 1.0))),
        posture_task(q, Q_NOMINAL, 2.0, float(rng.uniform(0.0, 0.1))),
    ]


def _damped_least_squares(tasks: list[Task], damping: float) -> np.ndarray:
    """Independent closed form of ``min ½Σ w‖Jν − e‖² + λ‖ν‖²``: ``(Σ wJᵀJ + 2λI)⁻¹ Σ wJᵀe``."""
    J = np.vstack([math.sqrt(t.weight) * t.J for t in tasks])
    e = np.concatenate([math.sqrt(t.weight) * t.target_velocity for t in tasks])
    return np.linalg.solve(J.T @ J + 2 * damping * np.eye(12), J.T @ e)


def test_fulfilled_tasks_give_zero_velocity() -> None:
    """Invariant: velocity is zero when every task is already fulfilled (zero targets)."""
    rng = np.random.default_rng(1)
    tasks = [Task("ee", rng.normal(size=(6, 12)), np.zeros(6), 1.0), posture_task(Q_NOMINAL, Q_NOMINAL, 2.0, 0.1)]
    problem = build_qp(tasks, velocity_bounds(Q_NOMINAL, CFG), CFG, [heading_velocity_constraint(0.7, CFG)])
    np.testing.assert_allclose(VelocityQP(CFG).solve(problem), np.zeros(12), atol=1e-9)


@pytest.mark.parametrize("seed", range(20))
def test_inactive_bounds_give_damped_least_squares(seed: int) -> None:
    """Invariant: without active limits, ν = (Σ w JᵀJ + 2λI)⁻¹ Σ w Jᵀe (λ = cfg.damping) to 1e-6."""
    rng = np.random.default_rng(seed)
    tasks = _random_tasks(rng, 0.05)
    cfg = VelocityQPConfig(damping=float(rng.uniform(1e-4, 1e-1)))
    nu = VelocityQP(cfg).solve(build_qp(tasks, FREE, cfg))
    np.testing.assert_allclose(nu, _damped_least_squares(tasks, cfg.damping), atol=1e-6)


def test_bounds_are_never_violated() -> None:
    """Invariant: lb <= ν <= ub and the heading-frame speed rows hold (1e-6), over 200 random problems.

    Targets are large so that limits are active; ``q`` is drawn slightly beyond the joint range.
    """
    solver = VelocityQP(CFG)
    n_active = 0
    for seed in range(200):
        rng = np.random.default_rng(1000 + seed)
        q = rng.uniform(Q_LOWER - 0.02, Q_UPPER + 0.02)
        yaw = float(rng.uniform(-np.pi, np.pi))
        bounds = velocity_bounds(q, CFG)
        assert np.all(bounds.lower <= bounds.upper)
        heading = heading_velocity_constraint(yaw, CFG)
        nu = solver.solve(build_qp(_random_tasks(rng, 5.0), bounds, CFG, [heading]))
        assert np.all(nu >= bounds.lower - 1e-6) and np.all(nu <= bounds.upper + 1e-6)
        rows = heading.C @ nu
        assert np.all(rows >= heading.lower - 1e-6) and np.all(rows <= heading.upper + 1e-6)
        n_active += int(np.any(np.isclose(nu, bounds.upper) | np.isclose(nu, bounds.lower)))
    assert n_active > 100  # the limits were actually exercised


def test_joint_limit_bounds_formula() -> None:
    """Invariant: arm bounds are clip((q_lim − q)/Δt, ±q̇_max), lower <= upper, even for q out of range."""
    cfg = VelocityQPConfig(dt_s=0.01)
    q = np.array([0.0, -0.01, 3.2, 1.0, 1.6, -1.6])  # joint 2 below, joint 3 above its range
    b = velocity_bounds(q, cfg)
    expect_lo = np.maximum((Q_LOWER - q) / 0.01, -QD_LIMIT)
    expect_hi = np.minimum((Q_UPPER - q) / 0.01, QD_LIMIT)
    expect_lo, expect_hi = np.minimum(expect_lo, QD_LIMIT), np.maximum(expect_hi, -QD_LIMIT)
    np.testing.assert_allclose(b.lower[6:], expect_lo)
    np.testing.assert_allclose(b.upper[6:], expect_hi)
    assert np.all(b.lower <= b.upper)
    assert b.lower[7] > 0 and b.upper[8] < 0  # out-of-range joints are pushed back
    np.testing.assert_allclose(b.upper[:6], CFG.limits.velocity_limit[:6])
    # an arm tick inside the box keeps an in-range joint inside its range
    nu = np.clip(np.full(12, 1e3), b.lower, b.upper)
    q_next = q + cfg.dt_s * nu[6:]
    inside = (q >= Q_LOWER) & (q <= Q_UPPER)
    assert np.all(q_next[inside] <= Q_UPPER[inside] + 1e-12)


def test_heading_limits_turn_with_the_robot() -> None:
    """Invariant: rotating the base yaw and the base target by ψ rotates the planar solution by ψ."""
    target = np.array([2.0, 1.0, 0.0, 0.0, 0.0, 0.0])  # beyond the 0.6/0.4 m/s rectangle
    solver = VelocityQP(CFG)

    def planar(yaw: float) -> np.ndarray:
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s], [s, c]])
        t = target.copy()
        t[:2] = rot @ target[:2]
        problem = build_qp([base_velocity_task(t, 1.0)], velocity_bounds(Q_NOMINAL, CFG), CFG,
                           [heading_velocity_constraint(yaw, CFG)])
        return rot.T @ solver.solve(problem)[:2]

    ref = planar(0.0)
    np.testing.assert_allclose(ref, [0.6, 0.4], atol=1e-6)
    for yaw in (0.4, 1.3, -2.5):
        np.testing.assert_allclose(planar(yaw), ref, atol=1e-6)


def test_warm_start_equals_cold_solve() -> None:
    """Invariant: a warm-started sequence of slowly changing problems gives the cold solutions."""
    rng = np.random.default_rng(7)
    warm = VelocityQP(CFG)
    J = rng.normal(size=(6, 12))
    e = 3.0 * rng.normal(size=6)
    q = Q_NOMINAL.copy()
    for k in range(30):
        J = J + 0.01 * rng.normal(size=J.shape)
        tasks = [Task("ee", J, e * math.cos(0.1 * k), 1.0), posture_task(q, Q_NOMINAL, 2.0, 0.05)]
        problem = build_qp(tasks, velocity_bounds(q, CFG), CFG, [heading_velocity_constraint(0.1 * k, CFG)])
        nu_warm = warm.solve(problem)
        nu_cold = VelocityQP(CFG).solve(problem)
        np.testing.assert_allclose(nu_warm, nu_cold, atol=1e-6)
        q = q + CFG.dt_s * nu_warm[6:]


def _kkt_residuals(problem, nu: np.ndarray) -> tuple[float, float]:
    """Independent optimality check of ``nu``: the stationarity residual of a non-negative least
    squares fit of the multipliers (upper-active bounds λ >= 0, lower-active <= 0; rows and box
    entries within 1e-7 of a bound), and the largest bound violation."""
    from scipy.optimize import lsq_linear

    rows = np.vstack([problem.C, np.eye(12)])
    lo, hi = np.concatenate([problem.l, problem.lb]), np.concatenate([problem.u, problem.ub])
    val = rows @ nu
    at_up, at_lo = val >= hi - 1e-7, val <= lo + 1e-7
    grad = problem.H @ nu + problem.g
    act = at_up | at_lo
    if not act.any():
        return float(np.abs(grad).max()), float(max(0.0, (lo - val).max(), (val - hi).max()))
    A = rows[act].T
    lb_l = np.where(at_up[act], 0.0, -np.inf)
    ub_l = np.where(at_lo[act] & ~at_up[act], 0.0, np.inf)
    fit = lsq_linear(A, -grad, bounds=(lb_l, ub_l), tol=1e-14)
    return float(np.abs(A @ fit.x + grad).max()), float(max(0.0, (lo - val).max(), (val - hi).max()))


def test_polish_is_the_kkt_point_on_random_active_sets() -> None:
    """Invariant: the polished ν satisfies the KKT conditions to 1e-9 (scipy's bounded least squares
    fits the multipliers independently), while proxsuite's own ν is within its 1e-9 tolerance;
    exercised with box and row constraints active (large targets, heading rows)."""
    solver = VelocityQP(CFG)
    n_rows_active = n_polished = 0
    for seed in range(60):
        rng = np.random.default_rng(500 + seed)
        q = rng.uniform(Q_LOWER, Q_UPPER)
        problem = build_qp(_random_tasks(rng, 3.0), velocity_bounds(q, CFG), CFG,
                           [heading_velocity_constraint(float(rng.uniform(-3, 3)), CFG)])
        solver.solve(problem)
        x, z = np.array(solver._qp.results.x), np.array(solver._qp.results.z)
        nu = polish_active_set(problem, x, z, CFG.eps_abs)
        if nu is None:
            continue
        n_polished += 1
        n_rows_active += int((np.abs(z[:problem.C.shape[0]]) > 0).any())
        stat, viol = _kkt_residuals(problem, nu)
        assert stat < 1e-9 and viol < 1e-9, (seed, stat, viol)
        np.testing.assert_allclose(nu, x, atol=1e-6)
    assert n_polished >= 55 and n_rows_active >= 5  # both paths of the polish were exercised


def test_polish_rejects_a_wrong_active_set() -> None:
    """Invariant: duals naming a bound that is not active at the optimum give None (the caller then
    keeps the solver's own snapped ν), and so does a singular system."""
    tasks = _random_tasks(np.random.default_rng(3), 0.05)
    problem = build_qp(tasks, velocity_bounds(Q_NOMINAL, CFG), CFG)
    nu = VelocityQP(CFG).solve(problem)
    z = np.zeros(12)  # nothing active: the polish is the damped least squares
    np.testing.assert_allclose(polish_active_set(problem, nu, z, CFG.eps_abs), _damped_least_squares(tasks, CFG.damping),
                               atol=1e-12)
    z[6] = 1.0  # "joint 0 at its upper rate bound": far from it here
    assert polish_active_set(problem, nu, z, CFG.eps_abs) is None
    singular = problem._replace(H=np.zeros((12, 12)))
    assert polish_active_set(singular, nu, np.zeros(12), CFG.eps_abs) is None


def test_solve_is_a_deterministic_function_of_the_problem() -> None:
    """Invariant: fresh solvers (other heap layouts) return bit-identical ν for the same problems, and
    the polished ν is used (proxsuite alone differs in the last bits from one solver object to the next)."""
    problems = []
    for seed in range(40):
        rng = np.random.default_rng(900 + seed)
        problems.append(build_qp(_random_tasks(rng, 2.0), velocity_bounds(rng.uniform(Q_LOWER, Q_UPPER), CFG), CFG,
                                 [heading_velocity_constraint(float(rng.uniform(-3, 3)), CFG)]))
    runs, polished, keep = [], 0, []
    for r in range(4):
        solver = VelocityQP(CFG)
        out = []
        for p in problems:
            keep.append(np.empty(1 + 7 * r))  # shift the allocations between runs
            out.append(solver.solve(p))
            polished += solver.polished
        runs.append(np.array(out))
    for other in runs[1:]:
        np.testing.assert_array_equal(other, runs[0])
    assert polished >= 0.9 * 4 * len(problems)


def test_dimension_mismatch_raises() -> None:
    """Invariant: a task whose J is not (k, 12), or whose target is not (k,), is rejected."""
    with pytest.raises(GeometryError, match="J has shape"):
        build_qp([Task("ee", np.zeros((6, 11)), np.zeros(6), 1.0)], FREE, CFG)
    with pytest.raises(GeometryError, match="target_velocity"):
        build_qp([Task("ee", np.zeros((6, 12)), np.zeros(5), 1.0)], FREE, CFG)
    with pytest.raises(GeometryError):
        build_qp([], Bounds(np.zeros(11), np.zeros(11)), CFG)
    with pytest.raises(GeometryError):
        build_qp([], FREE, CFG, [Constraint(np.zeros((2, 12)), np.zeros(3), np.zeros(3))])
    with pytest.raises(GeometryError):
        velocity_bounds(np.zeros(5), CFG)


def test_non_finite_inputs_raise() -> None:
    """Invariant: NaN/inf in J, targets, weights, bounds or q is rejected before solving."""
    J = np.eye(6, 12)
    bad_J = J.copy()
    bad_J[0, 0] = np.nan
    with pytest.raises(GeometryError):
        build_qp([Task("ee", bad_J, np.zeros(6), 1.0)], FREE, CFG)
    with pytest.raises(GeometryError):
        build_qp([Task("ee", J, np.array([0, 0, np.inf, 0, 0, 0]), 1.0)], FREE, CFG)
    with pytest.raises(GeometryError):
        build_qp([Task("ee", J, np.zeros(6), float("nan"))], FREE, CFG)
    with pytest.raises(GeometryError):
        build_qp([], Bounds(np.full(12, np.nan), np.zeros(12)), CFG)
    with pytest.raises(GeometryError):
        velocity_bounds(np.array([0.0, np.nan, 0, 0, 0, 0]), CFG)
    with pytest.raises(GeometryError):
        heading_velocity_constraint(float("inf"), CFG)
    with pytest.raises(GeometryError, match="lower > upper"):
        build_qp([], Bounds(np.ones(12), np.zeros(12)), CFG)


def test_infeasible_problem_raises_solver_error() -> None:
    """Invariant: contradictory limits raise SolverError, and the solver recovers on the next problem."""
    solver = VelocityQP(CFG)
    row = Constraint(np.eye(1, 12), np.array([1.0]), np.array([2.0]))  # v_x >= 1 but the box says v_x <= 0.72
    problem = build_qp([base_velocity_task(np.zeros(6), 1.0)], velocity_bounds(Q_NOMINAL, CFG), CFG, [row])
    with pytest.raises(SolverError):
        solver.solve(problem)
    ok = build_qp([base_velocity_task(np.full(6, 0.05), 1.0)], velocity_bounds(Q_NOMINAL, CFG), CFG)
    np.testing.assert_allclose(solver.solve(ok)[:6], np.full(6, 0.05 / (1 + 2 * CFG.damping)), atol=1e-6)


def test_config_validation() -> None:
    """Invariant: non-positive damping, tick or limits and inverted joint ranges are ConfigErrors."""
    with pytest.raises(ConfigError, match="damping"):
        VelocityQPConfig(damping=0.0)
    with pytest.raises(ConfigError, match="dt_s"):
        VelocityQPConfig(dt_s=-0.01)
    with pytest.raises(ConfigError, match="max_iter"):
        VelocityQPConfig(max_iter=0)
    with pytest.raises(ConfigError):
        VelocityLimits(base_linear_speed_limit_m_s=(0.6, 0.0, 0.1))
    with pytest.raises(ConfigError):
        VelocityLimits(arm_velocity_limit_rad_s=(1.0,) * 5)
    with pytest.raises(ConfigError):
        VelocityLimits(q_lower_rad=tuple(Q_UPPER), q_upper_rad=tuple(Q_LOWER))
    limit = CFG.limits.velocity_limit
    np.testing.assert_allclose(limit[6:], QD_LIMIT)
    np.testing.assert_allclose(limit[:6], [math.hypot(0.6, 0.4), math.hypot(0.6, 0.4), 0.1, 0.3, 0.3, 1.0])


def _infeasible_row_problem() -> tuple:
    """``v_x >= 1`` (a row) against the box's ``v_x <= hypot(0.6, 0.4)``; the base task asks for 0."""
    row = Constraint(np.eye(1, 12), np.array([1.0]), np.array([2.0]))
    bounds = velocity_bounds(Q_NOMINAL, CFG)
    return build_qp([base_velocity_task(np.zeros(6), 1.0)], bounds, CFG, [row]), bounds


def test_relaxed_fallback_keeps_the_box_and_violates_the_rows_least() -> None:
    """Invariant: on an infeasible problem the relaxed ν sits on the box edge nearest the row (the
    least violation, 1 − 0.7211 m/s here, with ρ = 1e6 against a base-task weight of 1), the
    other entries at the task's 0; the same bits from fresh solvers."""
    problem, bounds = _infeasible_row_problem()
    solver = VelocityQP(CFG)
    with pytest.raises(SolverError):
        solver.solve(problem)
    nu, violation = solver.solve_relaxed(problem)
    assert nu.shape == (12,)
    assert nu[0] == bounds.upper[0]
    np.testing.assert_allclose(nu[1:], 0.0, atol=1e-9)
    assert violation == pytest.approx(1.0 - math.hypot(0.6, 0.4), abs=1e-9)
    assert violation == pytest.approx(row_violation(problem, nu))
    for _ in range(3):
        np.testing.assert_array_equal(VelocityQP(CFG).solve_relaxed(problem)[0], nu)


def test_relaxed_qp_is_the_penalised_minimiser() -> None:
    """Invariant: ν of :func:`relax_rows` minimises ``f(ν) + ρ Σ_k dist(C_k ν, [l_k, u_k])²`` over the
    box; checked against scipy's L-BFGS-B on that function of ν alone (no slacks), ρ = 50 so that
    it is well conditioned, on random problems whose rows (a speed limit and a barrier-like row
    ``a·v_xy >= b`` out of reach) cannot all hold."""
    from scipy.optimize import minimize

    cfg = VelocityQPConfig(relax_penalty=50.0)
    checked = 0
    for seed in range(12):
        rng = np.random.default_rng(1300 + seed)
        q = rng.uniform(Q_LOWER, Q_UPPER)
        a = rng.normal(size=2)
        a /= np.linalg.norm(a)
        barrier = Constraint(np.concatenate([a, np.zeros(10)])[None], np.array([rng.uniform(0.8, 1.5)]), np.array([1e9]))
        problem = build_qp(_random_tasks(rng, 1.0), velocity_bounds(q, cfg), cfg,
                           [heading_velocity_constraint(float(rng.uniform(-3, 3)), cfg), barrier])
        nu, violation = VelocityQP(cfg).solve_relaxed(problem)
        rho = cfg.relax_penalty

        def cost(x, p=problem):
            cx = p.C @ x
            d = np.maximum(p.l - cx, 0.0) - np.maximum(cx - p.u, 0.0)  # signed distance outside the row
            return 0.5 * x @ p.H @ x + p.g @ x + rho * d @ d, p.H @ x + p.g - 2.0 * rho * p.C.T @ d

        ref = minimize(cost, np.clip(np.zeros(12), problem.lb, problem.ub), jac=True, method="L-BFGS-B",
                       bounds=list(zip(problem.lb, problem.ub, strict=True)),
                       options={"ftol": 1e-15, "gtol": 1e-11, "maxiter": 20000, "maxcor": 30})
        assert cost(nu)[0] <= ref.fun + 1e-9, (seed, cost(nu)[0], ref.fun)
        np.testing.assert_allclose(nu, ref.x, atol=1e-4)
        assert violation > 0.05  # the rows really could not hold
        assert np.all(nu >= problem.lb) and np.all(nu <= problem.ub)
        checked += 1
    assert checked == 12


def test_relaxed_equals_the_hard_solution_when_the_rows_can_hold() -> None:
    """Invariant: on feasible problems with active rows the relaxed ν is the exact one to within the
    penalty's slack ``λ/(2ρ)`` (1e-5 here), and it violates the rows by no more."""
    for seed in range(20):
        rng = np.random.default_rng(1400 + seed)
        problem = build_qp(_random_tasks(rng, 3.0), velocity_bounds(rng.uniform(Q_LOWER, Q_UPPER), CFG), CFG,
                           [heading_velocity_constraint(float(rng.uniform(-3, 3)), CFG)])
        hard = VelocityQP(CFG).solve(problem)
        nu, violation = VelocityQP(CFG).solve_relaxed(problem)
        np.testing.assert_allclose(nu, hard, atol=1e-5)
        assert violation < 1e-5


def test_relax_rows_layout() -> None:
    """Invariant: [ν, s] with H' = diag(H, 2ρI), one-sided rows keep their finite side only."""
    barrier = Constraint(np.eye(1, 12, 1), np.array([0.3]), np.array([np.inf]))
    problem = build_qp([base_velocity_task(np.zeros(6), 1.0)], FREE, CFG,
                       [Constraint(np.eye(1, 12), np.array([1.0]), np.array([2.0])), barrier])
    r = relax_rows(problem, 7.0)
    assert r.H.shape == (14, 14) and r.C.shape == (3, 14)  # rows: 2 lower sides + 1 upper side
    np.testing.assert_array_equal(r.H[12:, 12:], 14.0 * np.eye(2))
    np.testing.assert_array_equal(r.lb[12:], 0.0)
    np.testing.assert_array_equal(r.C[:, 12:], [[1, 0], [0, 1], [-1, 0]])
    np.testing.assert_array_equal(r.l[:2], [1.0, 0.3])
    assert r.u[2] == 2.0
    with pytest.raises(ConfigError):
        relax_rows(problem, 0.0)
    with pytest.raises(ConfigError, match="relax_penalty"):
        VelocityQPConfig(relax_penalty=float("nan"))


def test_reactive_qp_builds_the_problem_of_build_qp_to_the_bit() -> None:
    """Invariant: the controller's preassembled tick QP equals ``build_qp`` on the task list
    ``[ee (weight 1), base, posture]``, the banded box and the heading + barrier rows, bit for bit."""
    from hclm_lerobot.wbc.barriers import circle_dcbf_rows
    from hclm_lerobot.wbc.reactive import ReactiveQP

    band = (0.05, 0.05, 0.1)
    w_ee, w_rot, w_b, w_q, k_q, gamma = 10.0, 2.0, 1.0, 0.02, 1.0, 0.05
    reactive = ReactiveQP(CFG, w_ee, w_rot, w_b, w_q, k_q, Q_NOMINAL, band, gamma)
    for seed in range(30):
        rng = np.random.default_rng(1300 + seed)
        jac, e_ee = rng.normal(size=(6, 12)), rng.normal(size=6)
        base_ref = rng.normal(scale=0.3, size=3)
        q, yaw, p = rng.uniform(Q_LOWER, Q_UPPER), float(rng.uniform(-3, 3)), rng.normal(size=2)
        circles = [(rng.normal(size=2), float(rng.uniform(0.3, 1.5))) for _ in range(int(rng.integers(0, 4)))]
        problem, unbanded = reactive.problem(jac, e_ee, base_ref, q, yaw, p, circles)
        sqrt_w = np.sqrt(np.array([w_ee] * 3 + [w_rot] * 3))
        tasks = [Task("ee", sqrt_w[:, None] * jac, sqrt_w * e_ee, 1.0),
                 base_velocity_task(np.array([base_ref[0], base_ref[1], 0, 0, 0, base_ref[2]]), w_b),
                 posture_task(q, Q_NOMINAL, k_q, w_q)]
        box = velocity_bounds(q, CFG)
        lb, ub = box.lower.copy(), box.upper.copy()
        lb[[2, 3, 4]] = ub[[2, 3, 4]] = 0.0
        np.testing.assert_array_equal(unbanded.lower, lb)
        np.testing.assert_array_equal(unbanded.upper, ub)
        for axis, ref, width in zip((0, 1, 5), base_ref, band, strict=True):
            lb[axis], ub[axis] = max(lb[axis], ref - width), min(ub[axis], ref + width)
            if lb[axis] > ub[axis]:
                lb[axis] = ub[axis] = float(np.clip(ref, lb[axis], ub[axis]))
        rows = [heading_velocity_constraint(yaw, CFG)]
        if circles:
            rows.append(Constraint(*circle_dcbf_rows(p, circles, CFG.dt_s, gamma, 1e9)))
        expected = build_qp(tasks, Bounds(lb, ub), CFG, rows)
        for name in expected._fields:
            np.testing.assert_array_equal(getattr(problem, name), getattr(expected, name), err_msg=f"{seed=} {name}")


def test_reused_active_set_gives_the_polished_solution() -> None:
    """Invariant: where the previous solve's active set is reused, the result is the one a cold
    solver (proxsuite + polish) returns for the same problem, bit for bit; a set that does not
    hold (a bound named active that is not) is refused."""
    from hclm_lerobot.wbc.qp_solver import active_set_solution

    warm, reused = VelocityQP(CFG), 0
    rng = np.random.default_rng(77)
    tasks = _random_tasks(rng, 0.5)
    for k in range(40):  # a slowly changing problem, as from tick to tick, with bounds active
        tasks[0] = tasks[0]._replace(target_velocity=tasks[0].target_velocity + 0.05 * rng.normal(size=6))
        problem = build_qp(tasks, velocity_bounds(Q_NOMINAL + 0.01 * k, CFG), CFG,
                           [heading_velocity_constraint(0.05 * k, CFG)])
        nu = warm.solve(problem)
        reused += warm.reused_active_set
        np.testing.assert_array_equal(nu, VelocityQP(CFG).solve(problem), err_msg=f"{k=}")
    assert reused >= 10
    problem = build_qp(_random_tasks(np.random.default_rng(3), 0.05), velocity_bounds(Q_NOMINAL, CFG), CFG)
    assert active_set_solution(problem, (), 1e-6) is not None  # nothing active: the damped least squares
    assert active_set_solution(problem, ((6, True),), 1e-6) is None  # joint 0 is far from its rate bound


def test_barrier_rows_are_the_linearised_one_tick_dcbf() -> None:
    """Invariant: row k of ``barrier_constraint`` is ``2 (p − c_k)ᵀ v_xy Δt >= −γ (‖p − c_k‖² − r_k²)``,
    checked against ``h(p + Δt v) − (1 − γ) h(p)`` to first order in Δt."""
    from hclm_lerobot.wbc.qp import barrier_constraint

    rng = np.random.default_rng(5)
    p = rng.normal(size=2)
    circles = [(rng.normal(size=2), float(rng.uniform(0.2, 1.0))) for _ in range(3)]
    dt, gamma = 1e-4, 0.05
    con = barrier_constraint(p, circles, dt, gamma)
    assert con.C.shape == (3, 12) and np.all(con.C[:, 2:] == 0.0) and np.all(con.upper == 1e9)
    v = rng.normal(size=2)
    nu = np.concatenate([v, np.zeros(10)])
    for k, (c, r) in enumerate(circles):
        h = lambda x: float((x - c) @ (x - c) - r * r)  # noqa: E731
        np.testing.assert_allclose(con.C[k] @ nu - con.lower[k], h(p + dt * v) - (1 - gamma) * h(p), atol=1e-7)
