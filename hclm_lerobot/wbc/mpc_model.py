"""The kinematic MPC's settings and its cost model (:mod:`hclm_lerobot.wbc.mpc` solves it).

:class:`MPCConfig` holds the horizon, move blocking, DCBF rate and margins, weights and limits;
:func:`stage_residual` is the weighted stage residual ``r(x)`` whose squared norm is the stage
cost of the optimal control problem in :mod:`hclm_lerobot.wbc.mpc`, and
:func:`gauss_newton_function` its Gauss–Newton terms ``AᵀA``, ``Aᵀr`` over the horizon
(symbolic CasADi, forward kinematics from :mod:`hclm_lerobot.wbc.casadi_model`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.sim.arx5_params import N_ARM, Q_NOMINAL
from hclm_lerobot.wbc.casadi_model import N_V, ee_pose_casadi
from hclm_lerobot.wbc.qp import VelocityLimits

N_X = N_V  # state size, 12
N_U = N_V  # input size, 12
N_HOLD = 3  # z, roll, pitch, held by the locomotion controller
_DEFAULT_BLOCK_PATTERN = (1, 1, 2, 3)  # then blocks of 3 stages; N = 10 gives (1, 1, 2, 3, 3)


def _default_blocks(horizon: int) -> tuple[int, ...]:
    blocks: list[int] = []
    pattern = iter(_DEFAULT_BLOCK_PATTERN)
    while sum(blocks) < horizon:
        blocks.append(min(next(pattern, _DEFAULT_BLOCK_PATTERN[-1]), horizon - sum(blocks)))
    return tuple(blocks)


def _check_weights(name: str, value: tuple[float, ...], size: int, strictly_positive: bool = False) -> None:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name}={value!r} must be {size} finite values")
    if np.any(arr < 0) or (strictly_positive and np.any(arr == 0)):
        raise ConfigError(f"{name}={value!r} must be {'> 0' if strictly_positive else '>= 0'}")


@dataclass(frozen=True)
class MPCConfig:
    """Settings of :class:`KinematicMPC` (weights are diagonal; each cost term is dimensionless).

    ``input_blocks`` (stages per free input, summing to ``horizon``; ``None`` gives
    1, 1, 2, 3, 3, … ; ``(1,) * horizon`` disables move blocking).
    """

    horizon: int = 10
    dt_s: float = 0.1
    input_blocks: tuple[int, ...] | None = None
    gamma: float = 0.3  # DCBF decay rate, in (0, 1]
    robot_radius_m: float = 0.4  # footprint circle of this robot's base (Go2 0.70 x 0.31 m + arm)
    partner_radius_m: float = 0.4
    margin_m: float = 0.05
    max_obstacles: int = 4
    box_norm_order: int = 4
    ee_position_weight: tuple[float, float, float] = (30.0, 30.0, 30.0)  # W_p [1/m]
    ee_orientation_weight: float = 4.0  # w_R [1]
    posture_weight: tuple[float, ...] = (0.5, 0.5, 0.5, 0.5, 0.5, 0.5)  # W_q [1/rad²]
    q_nominal_rad: tuple[float, ...] = field(default_factory=lambda: tuple(Q_NOMINAL.tolist()))
    base_hold_weight: tuple[float, float, float] = (300.0, 100.0, 100.0)  # W_h on z [1/m²], roll, pitch [1/rad²]
    # R on [v_b (3) [s²/m²], Θ̇_b (3) [s²/rad²], q̇ (6) [s²/rad²]]
    effort_weight: tuple[float, ...] = (1.0, 1.0, 30.0, 10.0, 10.0, 0.5, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1)
    levenberg_marquardt: float = 1e-3  # μ in μ‖δ‖², a trust region on the RTI step
    barrier_tightening_m2: float = 1e-5  # added to every linearised DCBF row (absorbs QP tolerance)
    limits: VelocityLimits = field(default_factory=VelocityLimits)
    # accepted violation of a bound or row by the QP solution (DAQP's primal tolerance is 1e-6;
    # keep it <= barrier_tightening_m2 so that the DCBF of the applied input still holds)
    qp_feasibility_tol: float = 1e-5

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ConfigError(f"{self.horizon=} must be >= 1")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ConfigError(f"{self.dt_s=} must be finite and > 0")
        if self.input_blocks is not None and (
            len(self.input_blocks) == 0
            or any(int(b) != b or b < 1 for b in self.input_blocks)
            or sum(self.input_blocks) != self.horizon
        ):
            raise ConfigError(f"{self.input_blocks=} must be positive integers summing to {self.horizon=}")
        if not (0 < self.gamma <= 1):
            raise ConfigError(f"{self.gamma=} must be in (0, 1]")
        for name in ("robot_radius_m", "partner_radius_m", "margin_m", "levenberg_marquardt",
                     "barrier_tightening_m2", "ee_orientation_weight"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name}={value!r} must be finite and >= 0")
        if self.max_obstacles < 0:
            raise ConfigError(f"{self.max_obstacles=} must be >= 0")
        if self.box_norm_order < 2 or self.box_norm_order % 2:
            raise ConfigError(f"{self.box_norm_order=} must be an even integer >= 2")
        _check_weights("ee_position_weight", self.ee_position_weight, 3)
        _check_weights("posture_weight", self.posture_weight, N_ARM)
        q_nom = np.asarray(self.q_nominal_rad, dtype=float)
        if q_nom.shape != (N_ARM,) or not np.all(np.isfinite(q_nom)):
            raise ConfigError(f"{self.q_nominal_rad=} must be {N_ARM} finite values")
        _check_weights("base_hold_weight", self.base_hold_weight, N_HOLD)
        _check_weights("effort_weight", self.effort_weight, N_U, strictly_positive=True)
        if not isinstance(self.limits, VelocityLimits):
            raise ConfigError(f"{self.limits=} must be a VelocityLimits")
        if not (math.isfinite(self.qp_feasibility_tol) and self.qp_feasibility_tol > 0):
            raise ConfigError(f"{self.qp_feasibility_tol=} must be finite and > 0")
        if self.qp_feasibility_tol > self.barrier_tightening_m2:
            raise ConfigError(
                f"{self.qp_feasibility_tol=} must be <= {self.barrier_tightening_m2=} (else an accepted QP "
                "solution may break the DCBF of the applied input)"
            )

    @property
    def blocks(self) -> tuple[int, ...]:
        """Stages per free input (resolved ``input_blocks``)."""
        return tuple(self.input_blocks) if self.input_blocks is not None else _default_blocks(self.horizon)


def _quat_to_matrix_casadi(quat):
    """``R(q)`` (3, 3) of a unit quaternion ``(w, x, y, z)`` (symbolic)."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def stage_residual(cfg: MPCConfig, x, p_ref, quat_ref, hold):
    """Weighted stage residual ``r(x)`` (21,) whose squared norm is the stage cost (module doc).

    ``r = [W_p (p_ee − p_ref); √(w_R/2) vec(R_ee − R_ref); √W_q (q − q_nom); √W_h ([z, roll, pitch] − hold)]``
    (symbolic; ``vec`` column-major). ``p_ee, R_ee`` from :func:`~hclm_lerobot.wbc.casadi_model.ee_pose_casadi`.
    """
    pos, rot = ee_pose_casadi(x[0:3], x[3:6], x[6:12])
    w_pos = ca.DM(cfg.ee_position_weight)
    w_rot = math.sqrt(cfg.ee_orientation_weight / 2.0)
    sqrt_wq = ca.DM(np.sqrt(cfg.posture_weight))
    sqrt_wh = ca.DM(np.sqrt(cfg.base_hold_weight))
    return ca.vertcat(
        w_pos * (pos - p_ref),
        w_rot * ca.vec(rot - _quat_to_matrix_casadi(quat_ref)),
        sqrt_wq * (x[6:12] - ca.DM(cfg.q_nominal_rad)),
        sqrt_wh * (x[2:5] - hold),
    )


@functools.cache
def gauss_newton_function(cfg: MPCConfig) -> ca.Function:
    """``gauss_newton(X (12,N), P_ref (3,N), Q_ref (4,N), Hold (3,N)) -> (Q (12,12N), b (12,N))``.

    Per stage ``k`` (column ``k`` of each input): ``A = ∂r/∂x`` (21, 12) of :func:`stage_residual`
    at ``x_k``, ``Q_k = AᵀA`` and ``b_k = Aᵀr``, the terms of the Gauss–Newton model
    ``‖r + A Δx‖² = ‖r‖² + 2 b_kᵀΔx + Δxᵀ Q_k Δx`` of the stage cost. Cached per config.
    """
    x = ca.SX.sym("x", N_X)
    p_ref, quat_ref, hold = ca.SX.sym("p_ref", 3), ca.SX.sym("quat_ref", 4), ca.SX.sym("hold", N_HOLD)
    r = stage_residual(cfg, x, p_ref, quat_ref, hold)
    a = ca.jacobian(r, x)
    stage = ca.Function(
        "gauss_newton_stage", [x, p_ref, quat_ref, hold], [ca.densify(a.T @ a), ca.densify(a.T @ r)]
    )
    return stage.map(cfg.horizon, "serial")
