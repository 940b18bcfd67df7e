"""Reactive whole-body velocity QP of one robot: the problem (solved by :mod:`hclm_lerobot.wbc.qp_solver`).

Decision variable: the generalised velocity ``ν = [v_b, ω_b, q̇]`` (12,) — world-frame linear
velocity of the base origin [m/s], world-frame angular velocity of the trunk [rad/s], arm joint
rates [rad/s] (the convention of :mod:`hclm_lerobot.wbc.casadi_model`).

Problem (``build_qp``)::

    minimise_ν   ½ Σ_i w_i ‖J_i ν − e_i‖² + λ ‖ν‖²
    subject to   lb <= ν <= ub                       (box: velocity limits ∩ joint-position limits)
                 l  <= C ν <= u                      (optional rows: heading-frame base speed, barriers)

which is the proxsuite form ``½ νᵀ H ν + gᵀ ν`` with::

    H = Σ_i w_i J_iᵀ J_i + 2 λ I          # (12, 12), positive definite for λ > 0
    g = −Σ_i w_i J_iᵀ e_i                  # (12,)

so with no active bound the solution is the damped least squares
``ν* = (Σ_i w_i J_iᵀ J_i + 2 λ I)⁻¹ Σ_i w_i J_iᵀ e_i``.

Tasks are :class:`Task` NamedTuples ``(name, J (k, 12), target_velocity e (k,), weight w)``;
typical ones (paper §III): the EE twist ``J = J_ee`` (6, 12) with
``e = ẋ_des + Δẋ_adm + K_p · pose_error``, the base twist toward the MPC reference
(:func:`base_velocity_task`) and the nominal arm posture (:func:`posture_task`).

Joint-position limits enter as velocity bounds over one tick (:func:`velocity_bounds`)::

    clip((q_min − q)/Δt, −q̇_max, q̇_max) <= q̇ <= clip((q_max − q)/Δt, −q̇_max, q̇_max)

Clipping both sides into the same interval keeps ``lower <= upper`` for any ``q`` (also when
``q`` is already outside its range: then the bounds exclude 0 and push the joint back).

Base speed limits of a legged base are body-frame figures (forward 0.6 m/s, lateral 0.4 m/s):
they are imposed as two rows ``|Rz(ψ)ᵀ v_xy| <= (v_fwd, v_lat)`` in the heading frame of yaw
``ψ`` (:func:`heading_velocity_constraint`), so the limits turn with the robot. The world-frame
box on ``v_x, v_y`` is the rectangle's circumscribed radius ``hypot(v_fwd, v_lat)``, redundant
with the rows; pass the rows to :func:`build_qp` to get the real limit.

Obstacles enter as one-tick DCBF rows on the base velocity (:func:`barrier_constraint`, the
barriers of :mod:`hclm_lerobot.wbc.barriers`): ``2 (p − c)ᵀ v_xy Δt >= −γ h(p)`` per keep-out circle.

The solver, :class:`hclm_lerobot.wbc.qp_solver.VelocityQP`, raises :class:`~hclm_lerobot.errors.SolverError`
on a failed solve; the caller (the 100 Hz controller) either holds for that tick (zero base twist,
arm hold) or, with ``WBCConfig.qp_fallback = "relax"``, solves ``VelocityQP.solve_relaxed``: the
rows softened by slacks of weight ρ (:func:`relax_rows`), which is always feasible.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from hclm_lerobot.errors import ConfigError, GeometryError
from hclm_lerobot.sim.arx5_params import N_ARM, Q_LOWER, Q_UPPER, QD_LIMIT
from hclm_lerobot.wbc.barriers import circle_dcbf_rows
from hclm_lerobot.wbc.casadi_model import N_V

# Base velocity limits of the Go2 as used by the WBC (the locomotion policy's tracked range).
BASE_LINEAR_SPEED_LIMIT_M_S = (0.6, 0.4, 0.1)  # heading-frame forward, lateral; world vertical
BASE_ANGULAR_RATE_LIMIT_RAD_S = (0.3, 0.3, 1.0)  # world roll-axis, pitch-axis, yaw rate
# proxsuite takes finite bounds; larger magnitudes stand for "unbounded".
_INFINITE_BOUND = 1e20
BARRIER_ROW_BOUND = 1e9  # the open side (and the cap of the lower side) of a barrier row


class Task(NamedTuple):
    """One least-squares task ``w ‖J ν − e‖²`` (``J`` (k, 12), ``e`` (k,), ``w`` >= 0 scalar)."""

    name: str
    J: np.ndarray  # (k, 12)
    target_velocity: np.ndarray  # (k,)
    weight: float


class Bounds(NamedTuple):
    """Box ``lower <= ν <= upper`` (each (12,)); ``±inf`` means unbounded."""

    lower: np.ndarray  # (12,)
    upper: np.ndarray  # (12,)


class Constraint(NamedTuple):
    """Rows ``lower <= C ν <= upper`` (``C`` (m, 12), ``lower``/``upper`` (m,))."""

    C: np.ndarray  # (m, 12)
    lower: np.ndarray  # (m,)
    upper: np.ndarray  # (m,)


class QPProblem(NamedTuple):
    """``min ½ νᵀHν + gᵀν`` s.t. ``lb <= ν <= ub``, ``l <= C ν <= u`` (``C`` may have 0 rows)."""

    H: np.ndarray  # (12, 12)
    g: np.ndarray  # (12,)
    lb: np.ndarray  # (12,)
    ub: np.ndarray  # (12,)
    C: np.ndarray  # (m, 12)
    l: np.ndarray  # (m,)  # noqa: E741
    u: np.ndarray  # (m,)


def _positive_tuple(name: str, value: tuple[float, ...], size: int) -> None:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(f"{name}={value!r} must be {size} finite values > 0")


def _read_only(values) -> np.ndarray:
    arr = np.array(values, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class VelocityLimits:
    """Velocity and joint-position limits shared by the QP and the MPC (one source of truth).

    Defaults: the Go2 figures above and the ARX5 table
    (:data:`hclm_lerobot.sim.arx5_params.QD_LIMIT`, ``Q_LOWER``/``Q_UPPER``). Base linear limits
    are heading-frame forward/lateral and world vertical [m/s]; angular ones world roll-axis,
    pitch-axis and yaw rates [rad/s] (the MPC applies them to Euler rates).
    """

    base_linear_speed_limit_m_s: tuple[float, float, float] = BASE_LINEAR_SPEED_LIMIT_M_S
    base_angular_rate_limit_rad_s: tuple[float, float, float] = BASE_ANGULAR_RATE_LIMIT_RAD_S
    arm_velocity_limit_rad_s: tuple[float, ...] = field(default_factory=lambda: tuple(QD_LIMIT.tolist()))
    q_lower_rad: tuple[float, ...] = field(default_factory=lambda: tuple(Q_LOWER.tolist()))
    q_upper_rad: tuple[float, ...] = field(default_factory=lambda: tuple(Q_UPPER.tolist()))

    def __post_init__(self) -> None:
        _positive_tuple("base_linear_speed_limit_m_s", self.base_linear_speed_limit_m_s, 3)
        _positive_tuple("base_angular_rate_limit_rad_s", self.base_angular_rate_limit_rad_s, 3)
        _positive_tuple("arm_velocity_limit_rad_s", self.arm_velocity_limit_rad_s, N_ARM)
        lo, hi = np.asarray(self.q_lower_rad, dtype=float), np.asarray(self.q_upper_rad, dtype=float)
        if lo.shape != (N_ARM,) or hi.shape != (N_ARM,) or not np.all(np.isfinite(lo) & np.isfinite(hi)):
            raise ConfigError(f"{self.q_lower_rad=} and {self.q_upper_rad=} must be {N_ARM} finite values each")
        if np.any(lo > hi):
            raise ConfigError(f"{self.q_lower_rad=} must be <= {self.q_upper_rad=} element-wise")

    # The arrays below are computed once per (frozen) instance and are read-only: copy to modify.
    @functools.cached_property
    def velocity_limit(self) -> np.ndarray:
        """Symmetric world-frame box ``|ν| <= velocity_limit`` (12,), read-only.

        ``[hypot(v_fwd, v_lat)] * 2, v_z, ω_x, ω_y, ω_z, q̇_max (6)``; the planar entries are the
        circumscribed radius of the heading-frame rectangle (see :func:`heading_velocity_constraint`).
        """
        v_fwd, v_lat, v_z = self.base_linear_speed_limit_m_s
        v_xy = math.hypot(v_fwd, v_lat)
        return _read_only(
            [v_xy, v_xy, v_z, *self.base_angular_rate_limit_rad_s, *self.arm_velocity_limit_rad_s]
        )

    @functools.cached_property
    def q_lower(self) -> np.ndarray:
        """Arm joint lower limits (6,) [rad], read-only."""
        return _read_only(self.q_lower_rad)

    @functools.cached_property
    def q_upper(self) -> np.ndarray:
        """Arm joint upper limits (6,) [rad], read-only."""
        return _read_only(self.q_upper_rad)


@dataclass(frozen=True)
class VelocityQPConfig:
    """Settings of :class:`~hclm_lerobot.wbc.qp_solver.VelocityQP` and of the bound helpers.

    ``damping`` is λ in ``λ‖ν‖²``; ``dt_s`` [s] the tick over which joint-position limits are
    turned into velocity bounds (the WBC period, 10 ms); ``limits`` the velocity/joint limits;
    ``eps_abs`` and ``max_iter`` proxsuite's absolute tolerance and iteration cap;
    ``relax_penalty`` the slack weight ρ of the relaxed fallback.
    """

    damping: float = 1e-4
    dt_s: float = 0.01
    limits: VelocityLimits = field(default_factory=VelocityLimits)
    eps_abs: float = 1e-9
    max_iter: int = 200
    # ρ of the row slacks in the relaxed fallback (:func:`relax_rows`, ``VelocityQP.solve_relaxed``)
    relax_penalty: float = 1e6

    def __post_init__(self) -> None:
        if not (math.isfinite(self.damping) and self.damping > 0):
            raise ConfigError(f"{self.damping=} must be finite and > 0 (it makes H positive definite)")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ConfigError(f"{self.dt_s=} must be finite and > 0")
        if not isinstance(self.limits, VelocityLimits):
            raise ConfigError(f"{self.limits=} must be a VelocityLimits")
        if not (math.isfinite(self.eps_abs) and self.eps_abs > 0):
            raise ConfigError(f"{self.eps_abs=} must be finite and > 0")
        if self.max_iter < 1:
            raise ConfigError(f"{self.max_iter=} must be >= 1")
        if not (math.isfinite(self.relax_penalty) and self.relax_penalty > 0):
            raise ConfigError(f"{self.relax_penalty=} must be finite and > 0")


def _finite_vector(name: str, value: np.ndarray, size: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise GeometryError(f"{name} has shape {arr.shape}, expected ({size},)")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} contains non-finite values: {arr}")
    return arr


def velocity_bounds(q: np.ndarray, cfg: VelocityQPConfig) -> Bounds:
    """Velocity box ∩ joint-position limits over one tick (module doc), always ``lower <= upper``.

    ``q`` (6,) [rad] the current arm joints. Base entries are ``±cfg.limits.velocity_limit``.
    """
    q = _finite_vector("q", q, N_ARM)
    limit = cfg.limits.velocity_limit
    lower, upper = -limit, limit.copy()
    qd_max = limit[6:]
    qd_min = lower[6:].copy()
    # clip(x, −q̇_max, q̇_max) written as minimum(maximum(·)), which is what np.clip computes
    lower[6:] = np.minimum(np.maximum((cfg.limits.q_lower - q) / cfg.dt_s, qd_min), qd_max)
    upper[6:] = np.minimum(np.maximum((cfg.limits.q_upper - q) / cfg.dt_s, qd_min), qd_max)
    return Bounds(lower, upper)


def heading_velocity_constraint(yaw_rad: float, cfg: VelocityQPConfig) -> Constraint:
    """Heading-frame base speed rows ``|Rz(ψ)ᵀ [v_x, v_y]| <= (v_fwd, v_lat)`` (2 rows of ν)."""
    if not math.isfinite(yaw_rad):
        raise GeometryError(f"{yaw_rad=} must be finite")
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    C = np.zeros((2, N_V))
    C[0, :2] = (c, s)  # forward component
    C[1, :2] = (-s, c)  # lateral component
    v = np.asarray(cfg.limits.base_linear_speed_limit_m_s[:2], dtype=float)
    return Constraint(C, -v, v.copy())


def barrier_constraint(
    p_xy: np.ndarray, circles: Sequence[tuple[np.ndarray, float]], dt_s: float, gamma: float
) -> Constraint:
    """One-tick DCBF rows ``2 (p − c)ᵀ v_xy Δt >= −γ h`` of the keep-out circles ``(c, r)`` at base
    position ``p_xy`` (2,) [m] (:func:`hclm_lerobot.wbc.barriers.circle_dcbf_rows`)."""
    return Constraint(*circle_dcbf_rows(p_xy, circles, dt_s, gamma, BARRIER_ROW_BOUND))


def base_velocity_task(target_twist: np.ndarray, weight: float, name: str = "base") -> Task:
    """Base twist task: ``J = [I₆ 0]`` (6, 12), ``e = [v_b,ref; ω_b,ref]`` (world frame)."""
    J = np.zeros((6, N_V))
    J[:, :6] = np.eye(6)
    return Task(name, J, np.asarray(target_twist, dtype=float), weight)


def posture_task(q: np.ndarray, q_nominal: np.ndarray, gain_1_s: float, weight: float, name: str = "posture") -> Task:
    """Arm posture task: ``J = [0 I₆]`` (6, 12), ``e = K (q_nom − q)`` with ``K = gain_1_s`` [1/s]."""
    J = np.zeros((N_ARM, N_V))
    J[:, 6:] = np.eye(N_ARM)
    return Task(name, J, gain_1_s * (np.asarray(q_nominal, dtype=float) - np.asarray(q, dtype=float)), weight)


def _check_task(task: Task) -> tuple[np.ndarray, np.ndarray, float]:
    J = np.asarray(task.J, dtype=float)
    e = np.asarray(task.target_velocity, dtype=float)
    if J.ndim != 2 or J.shape[1] != N_V:
        raise GeometryError(f"task {task.name!r}: J has shape {J.shape}, expected (k, {N_V})")
    if e.shape != (J.shape[0],):
        raise GeometryError(f"task {task.name!r}: target_velocity has shape {e.shape}, expected ({J.shape[0]},)")
    if not (np.isfinite(J).all() and np.isfinite(e).all()):
        raise GeometryError(f"task {task.name!r}: J or target_velocity contains non-finite values")
    w = float(task.weight)
    if not (math.isfinite(w) and w >= 0):
        raise GeometryError(f"task {task.name!r}: {w=} must be finite and >= 0")
    return J, e, w


def _check_interval(name: str, lower: np.ndarray, upper: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    if lo.shape != (size,) or hi.shape != (size,):
        raise GeometryError(f"{name}: lower {lo.shape} / upper {hi.shape} must both have shape ({size},)")
    if not (lo <= hi).all():  # False for NaN too; say which
        if np.isnan(lo).any() or np.isnan(hi).any():
            raise GeometryError(f"{name}: bounds contain NaN")
        raise GeometryError(f"{name}: lower > upper at {np.flatnonzero(lo > hi).tolist()}")
    return _clip_bound(lo), _clip_bound(hi)


def _clip_bound(x: np.ndarray) -> np.ndarray:
    """``clip(x, ±_INFINITE_BOUND)`` as a new array (two ufunc calls; ``np.clip`` costs more)."""
    out = np.maximum(x, -_INFINITE_BOUND)
    return np.minimum(out, _INFINITE_BOUND, out=out)


def _stack_constraints(constraints: Sequence[Constraint]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(C, l, u)`` of all constraint rows, checked in one pass; None if any check fails.

    The checks are those of the per-constraint loop in :func:`build_qp` (shapes, finite ``C``,
    no NaN bound, ``lower <= upper``), done on the stacked arrays; a failure returns None so
    that the loop names the offending constraint. Bounds are clipped to ``±_INFINITE_BOUND``.
    """
    if not constraints:
        return np.zeros((0, N_V)), np.zeros(0), np.zeros(0)
    rows, lows, ups = [], [], []
    for con in constraints:
        C = np.asarray(con.C, dtype=float)
        lo, hi = np.asarray(con.lower, dtype=float), np.asarray(con.upper, dtype=float)
        if C.ndim != 2 or C.shape[1] != N_V or lo.shape != (C.shape[0],) or hi.shape != (C.shape[0],):
            return None
        rows.append(C)
        lows.append(lo)
        ups.append(hi)
    C_all = np.concatenate(rows)
    l_all = np.concatenate(lows)
    u_all = np.concatenate(ups)
    # NaN bounds make `l <= u` False, so this one comparison also rejects them
    if not (np.isfinite(C_all).all() and (l_all <= u_all).all()):
        return None
    return C_all, _clip_bound(l_all), _clip_bound(u_all)


def build_qp(
    tasks: Sequence[Task],
    bounds: Bounds,
    cfg: VelocityQPConfig,
    constraints: Sequence[Constraint] = (),
) -> QPProblem:
    """Assemble ``H = Σ w_i J_iᵀJ_i + 2λI``, ``g = −Σ w_i J_iᵀe_i`` and the limits (module doc).

    Raises :class:`GeometryError` on a task or bound of the wrong shape or with non-finite values.
    """
    H = 2.0 * cfg.damping * np.eye(N_V)
    g = np.zeros(N_V)
    for task in tasks:
        J, e, w = _check_task(task)
        wjt = w * J.T
        H += wjt @ J
        g -= wjt @ e
    lb, ub = _check_interval("bounds", bounds.lower, bounds.upper, N_V)
    stacked = _stack_constraints(constraints)
    if stacked is not None:
        return QPProblem(H, g, lb, ub, *stacked)
    # something is wrong with the constraints: check them one by one for the precise error
    rows, lows, ups = [], [], []
    for k, con in enumerate(constraints):
        C = np.asarray(con.C, dtype=float)
        if C.ndim != 2 or C.shape[1] != N_V or not np.all(np.isfinite(C)):
            raise GeometryError(f"constraint {k}: C has shape {C.shape} (expected (m, {N_V})) or non-finite values")
        lo, hi = _check_interval(f"constraint {k}", con.lower, con.upper, C.shape[0])
        rows.append(C)
        lows.append(lo)
        ups.append(hi)
    C_all = np.vstack(rows) if rows else np.zeros((0, N_V))
    l_all = np.concatenate(lows) if lows else np.zeros(0)
    u_all = np.concatenate(ups) if ups else np.zeros(0)
    return QPProblem(H, g, lb, ub, C_all, l_all, u_all)


def relax_rows(problem: QPProblem, penalty: float) -> QPProblem:
    """The problem with every row softened by its own slack (the box stays hard)::

        minimise_{ν, s}  ½ νᵀHν + gᵀν + ρ ‖s‖²
        subject to       lb <= ν <= ub,   s >= 0,
                         C_k ν + s_k >= l_k,   C_k ν − s_k <= u_k     (each row k)

    in the variables ``x = [ν, s]`` (12 + m): ``H' = diag(H, 2ρ I)``, ``g' = [g, 0]``, rows
    ``[C  I] x >= l`` and ``[C −I] x <= u``. It is feasible whenever the box is (``ν`` anywhere in
    ``[lb, ub]`` with ``s`` large enough), and as ``ρ → ∞`` its ν tends to the least-squares
    minimal violation of the rows, the least cost among those. One-sided rows (a bound at
    ``±_INFINITE_BOUND``) keep only their finite side.
    """
    if not (math.isfinite(penalty) and penalty > 0):
        raise ConfigError(f"{penalty=} must be finite and > 0")
    m = problem.C.shape[0]
    n = N_V + m
    H = np.zeros((n, n))
    H[:N_V, :N_V] = problem.H
    H[N_V:, N_V:] = 2.0 * penalty * np.eye(m)
    g = np.concatenate((problem.g, np.zeros(m)))
    low_rows = problem.l > -_INFINITE_BOUND
    up_rows = problem.u < _INFINITE_BOUND
    eye = np.eye(m)
    C = np.concatenate((np.hstack((problem.C, eye))[low_rows], np.hstack((problem.C, -eye))[up_rows]))
    l = np.concatenate((problem.l[low_rows], np.full(int(up_rows.sum()), -_INFINITE_BOUND)))  # noqa: E741
    u = np.concatenate((np.full(int(low_rows.sum()), _INFINITE_BOUND), problem.u[up_rows]))
    lb = np.concatenate((problem.lb, np.zeros(m)))
    ub = np.concatenate((problem.ub, np.full(m, _INFINITE_BOUND)))
    return QPProblem(H, g, lb, ub, C, l, u)


def row_violation(problem: QPProblem, nu: np.ndarray) -> float:
    """``max(0, max_k(l_k − C_k ν), max_k(C_k ν − u_k))``: how far ν (12,) is outside the rows."""
    if not problem.C.shape[0]:
        return 0.0
    c_nu = problem.C @ nu
    return float(max(0.0, (problem.l - c_nu).max(), (c_nu - problem.u).max()))
