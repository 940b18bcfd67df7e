"""Proactive kinematic MPC of one robot with discrete control barrier functions (CasADi + proxsuite).

Model. State ``x = [p_b, Θ_b, q]`` (12,): base position in the world [m], ZYX Euler angles
(roll, pitch, yaw) [rad], arm joints [rad]. Input ``u = [v_b, Θ̇_b, q̇]`` (12,): world-frame base
velocity [m/s], **Euler-angle rates** [rad/s] (not the angular velocity ω; the two agree for small
roll/pitch, and the controller maps one to the other) and arm rates [rad/s]. The kinematic model
integrates them exactly: ``x_{k+1} = x_k + Δt u_k``, so ``x_k = x_0 + Δt Σ_{j<k} u_j``.

Optimal control problem over the horizon ``N`` (stages ``k = 0..N``; ``x_0`` is measured)::

    min_U  Σ_{k=1..N} ‖W_p (p_ee(x_k) − p_ref,k)‖² + (w_R/2) ‖R_ee(x_k) − R_ref,k‖_F²
                     + ‖q_k − q_nom‖²_{W_q} + ‖[z, roll, pitch]_k − hold‖²_{W_h}
           + Σ_{k=0..N-1} ‖u_k‖²_R
    s.t.   u_min <= u_k <= u_max                          (box, :class:`~hclm_lerobot.wbc.qp.VelocityLimits`)
           |Rz(ψ_k)ᵀ v_xy,k| <= (v_fwd, v_lat)            (heading-frame base speed)
           q_min <= q_k <= q_max, k = 1..N                (widened to include q_0 if it is outside)
           h_o(x_{k+1}) >= (1 − γ) h_o(x_k), k = 0..N−1  (DCBF, each barrier o)

``hold`` is the locomotion-held base height, roll and pitch (default: their current values in
``x_0``). The inputs are **move-blocked**: ``u_k`` is constant over the blocks
``cfg.input_blocks`` (default ``(1, 1, 2, 3, 3)`` stages for ``N = 10``, so 5 free inputs and the
first one, the applied one, alone in its block); costs and barriers are still evaluated at every
stage. Heading-frame speed rows use the yaw at the start of each block; the joint-position
rows sit at block ends (``q`` is linear inside a block, so this is exact).

Barriers act on the planar base position ``p = p_b,xy`` (ρ = ``robot_radius_m + margin_m``):

* partner base (a circle per stage from ``partner_traj``):
  ``h = ‖p − c_k‖² − (r_robot + r_partner + margin)²``;
* :class:`CircleObstacle` (a vertical cylinder, or a sphere seen from above, conservatively):
  ``h = ‖p − c‖² − (r + ρ)²``;
* :class:`BoxObstacle` (axis-aligned in the plane, half extents ``a``), a smooth superellipse
  that contains the box inflated by ρ: with ``s = (a + ρ) · 2^{1/P}`` and ``d = (p − c) / s``
  (element-wise), ``h = s_x s_y (‖d‖_P² − 1)``, ``P = box_norm_order`` (even, default 4). The
  P-norm ball through the corners of the rectangle ``|p − c| <= a + ρ`` contains it (at the
  price of ``(2^{1/P} − 1)(a + ρ)`` extra clearance on the faces).

Every ``h`` is convex in ``p``, which the scheme below relies on.

Solution scheme: **real-time iteration (RTI)**, one Gauss–Newton SQP iteration per tick, in the
condensed form (the blocked inputs are the only unknowns, ``12 n_blocks``). Each tick

1. the previous input trajectory is shifted one stage (last input repeated; zeros after
   :meth:`KinematicMPC.reset`), projected onto the blocks (block means) and rolled out from the
   new ``x_0``: this is the linearisation point ``(X̄, V̄)`` and the warm start (the QP's unknown
   is ``δ = V − V̄``, started at 0);
2. the EE residuals are linearised with CasADi (:func:`ee_residual_function`, from the table's
   FK in :mod:`~hclm_lerobot.wbc.casadi_model`) and the cost becomes the Gauss–Newton QP
   ``½ δᵀHδ + gᵀδ`` plus a Levenberg–Marquardt term ``μ‖δ‖²``;
3. each barrier is linearised at ``X̄``: ``h(p) ≈ h(p̄) + ∇h(p̄)ᵀ(p − p̄)``;
4. proxsuite solves the dense QP (:class:`MPCProblem`; one ``dense.QP`` object, ``update`` after
   the first tick) and ``U = T(V̄ + δ)``; ``u0 = U[0]`` is the output.

Safety of the applied input: ``x_0`` is known, so ``h(x_0)`` is exact, and because ``h`` is
convex its linearisation is a lower bound, ``h(x_1) >= h(p̄_1) + ∇h(p̄_1)ᵀ(p_1 − p̄_1)``. The
linearised stage-0 row therefore implies the true DCBF condition ``h(x_1) >= (1 − γ) h(x_0)``
for the applied input (up to the QP tolerance, covered by ``barrier_tightening_m2``). Rows of
later stages are approximations, re-solved every tick.

Failure: if the QP is not solved (status, non-finite result — an infeasible DCBF, e.g. when the
robot already overlaps a barrier too deeply to leave it within one step), the shifted previous
solution is returned with ``success=False`` and the status; it is *not* certified safe, and the
controller should decide (e.g. hold). Unused obstacle slots are rows with zero coefficients and
infinite bounds: they add no constraint.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import casadi as ca
import numpy as np
import proxsuite

from hclm_lerobot.errors import ConfigError, GeometryError
from hclm_lerobot.sim.arx5_params import N_ARM, Q_NOMINAL
from hclm_lerobot.wbc.casadi_model import N_V, ee_pose_casadi
from hclm_lerobot.wbc.qp import VelocityLimits

N_X = N_V  # state size, 12
N_U = N_V  # input size, 12
_N_EE_RES = 12  # EE residual rows: position (3) + vec(R) (9)
_N_HOLD = 3  # z, roll, pitch, held by the locomotion controller
_HOLD_INDEX = np.array([2, 3, 4])
_INFINITE_BOUND = 1e20  # proxsuite takes finite bounds; this stands for "unbounded"
_DEFAULT_BLOCK_PATTERN = (1, 1, 2, 3)  # then blocks of 3 stages; N = 10 gives (1, 1, 2, 3, 3)


class CircleObstacle(NamedTuple):
    """A vertical cylinder (or a sphere, seen from above) at ``center_xy_m`` (2,) [m] with ``radius_m``."""

    center_xy_m: tuple[float, float] | np.ndarray
    radius_m: float


class BoxObstacle(NamedTuple):
    """An axis-aligned box in the plane: centre (2,) [m] and half extents (2,) [m]."""

    center_xy_m: tuple[float, float] | np.ndarray
    half_extents_m: tuple[float, float] | np.ndarray


Obstacle = CircleObstacle | BoxObstacle


class MPCResult(NamedTuple):
    """Output of one :meth:`KinematicMPC.solve`.

    ``u0`` (12,) the input to apply now; ``x_pred`` (N+1, 12) and ``u_pred`` (N, 12) the
    predicted trajectory; ``success`` False when the shifted previous solution was reused;
    ``solve_time_s`` the wall time of the whole call [s]; ``h_min`` the smallest barrier value
    along ``x_pred`` (true, non-linearised ``h``; ``inf`` without barriers) [m²]; ``status`` the
    QP solver's status name.
    """

    u0: np.ndarray  # (12,)
    x_pred: np.ndarray  # (N+1, 12)
    u_pred: np.ndarray  # (N, 12)
    success: bool
    solve_time_s: float
    h_min: float
    status: str


class MPCProblem(NamedTuple):
    """The RTI QP in ``δ = V − V̄`` (12 n_blocks): ``min ½δᵀHδ + gᵀδ``, ``lb <= δ <= ub``, ``l <= Cδ <= u``.

    Rows of ``C``: joint positions at block ends (6 n_blocks), heading-frame base speed
    (2 n_blocks), DCBF per stage and barrier slot (N (1 + max_obstacles), slot 0 = partner).
    """

    H: np.ndarray  # (nv, nv)
    g: np.ndarray  # (nv,)
    C: np.ndarray  # (m, nv)
    l: np.ndarray  # (m,)  # noqa: E741
    u: np.ndarray  # (m,)
    lb: np.ndarray  # (nv,)
    ub: np.ndarray  # (nv,)


class Barriers(NamedTuple):
    """Barrier slots of one solve (slot 0 = partner, then obstacles; unused slots inactive)."""

    active: np.ndarray  # (n_slot,) bool
    is_box: np.ndarray  # (n_slot,) bool
    centers: np.ndarray  # (N+1, n_slot, 2) [m], per stage
    scale: np.ndarray  # (n_slot, 2) [m]: circle radius in [:, 0]; box superellipse semi-axes s


class Linearisation(NamedTuple):
    """The RTI linearisation point: blocked inputs ``V̄`` (n_blocks, 12), ``Ū = T V̄`` (N, 12), ``X̄`` (N+1, 12)."""

    v_bar: np.ndarray
    u_bar: np.ndarray
    x_bar: np.ndarray
    barriers: Barriers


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
    barrier_tightening_m2: float = 1e-6  # added to every linearised DCBF row (absorbs QP tolerance)
    limits: VelocityLimits = field(default_factory=VelocityLimits)
    eps_abs: float = 1e-7
    max_iter: int = 300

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
        _check_weights("base_hold_weight", self.base_hold_weight, _N_HOLD)
        _check_weights("effort_weight", self.effort_weight, N_U, strictly_positive=True)
        if not isinstance(self.limits, VelocityLimits):
            raise ConfigError(f"{self.limits=} must be a VelocityLimits")
        if not (math.isfinite(self.eps_abs) and self.eps_abs > 0):
            raise ConfigError(f"{self.eps_abs=} must be finite and > 0")
        if self.max_iter < 1:
            raise ConfigError(f"{self.max_iter=} must be >= 1")

    @property
    def blocks(self) -> tuple[int, ...]:
        """Stages per free input (resolved ``input_blocks``)."""
        return tuple(self.input_blocks) if self.input_blocks is not None else _default_blocks(self.horizon)


@functools.cache
def ee_residual_function(n_stages: int) -> ca.Function:
    """``ee_residual(X (12, n)) -> (Y (12, n), J (12, 12 n))`` over ``n`` stages.

    ``Y[:, k] = [p_ee(x_k); vec(R_ee(x_k))]`` (``vec`` column-major) and ``J[:, 12k:12k+12]`` its
    Jacobian with respect to ``x_k = [p_b, Θ_b, q]`` (Euler angles, not ω).
    """
    x = ca.SX.sym("x", N_X)
    pos, rot = ee_pose_casadi(x[0:3], x[3:6], x[6:12])
    y = ca.vertcat(pos, ca.vec(rot))
    single = ca.Function("ee_residual_1", [x], [y, ca.densify(ca.jacobian(y, x))])
    return single.map(n_stages, "serial")


def _quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) of unit quaternions (n, 4) ``(w, x, y, z)``.

    ``R = I + 2 w [v]× + 2 [v]×²`` with ``v = (x, y, z)``, i.e. ``R = (w² − vᵀv) I + 2 v vᵀ + 2 w [v]×``.
    """
    w = quat_wxyz[:, 0]
    v = quat_wxyz[:, 1:]
    rot = 2.0 * v[:, :, None] * v[:, None, :]
    rot[:, [0, 1, 2], [0, 1, 2]] += (w * w - np.sum(v * v, axis=1))[:, None]
    wv = 2.0 * w[:, None] * v
    rot[:, 0, 1] -= wv[:, 2]
    rot[:, 1, 0] += wv[:, 2]
    rot[:, 0, 2] += wv[:, 1]
    rot[:, 2, 0] -= wv[:, 1]
    rot[:, 1, 2] -= wv[:, 0]
    rot[:, 2, 1] += wv[:, 0]
    return rot


def _as_array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise GeometryError(f"{name} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} contains non-finite values")
    return arr


def barrier_values(p_xy: np.ndarray, barriers: Barriers, norm_order: int) -> tuple[np.ndarray, np.ndarray]:
    """``h`` (n, n_slot) [m²] and ``∇h`` (n, n_slot, 2) [m] at planar positions ``p_xy`` (n, 2).

    Row ``k`` uses ``barriers.centers[k]`` (``n <= N + 1``); inactive slots give ``h = +inf``,
    ``∇h = 0``. Formulas in the module doc.
    """
    d = p_xy[:, None, :] - barriers.centers[: p_xy.shape[0]]  # (n, n_slot, 2)
    radius = barriers.scale[:, 0]
    h = np.sum(d * d, axis=-1) - radius**2
    grad = 2.0 * d
    if np.any(barriers.is_box):
        b = barriers.is_box
        s = barriers.scale[b]  # (nb, 2)
        e = d[:, b, :] / s  # (n, nb, 2)
        pw = np.sum(e**norm_order, axis=-1)  # Σ e_i^P
        area = s[:, 0] * s[:, 1]
        h[:, b] = area * (pw ** (2.0 / norm_order) - 1.0)  # s_x s_y (‖e‖_P² − 1)
        # ∂‖e‖_P²/∂e_i = 2 e_i^{P−1} / ‖e‖_P^{P−2}, and e = d / s
        denom = np.maximum(pw, 1e-300) ** ((norm_order - 2.0) / norm_order)
        grad[:, b, :] = area[None, :, None] * 2.0 * e ** (norm_order - 1) / denom[..., None] / s
    h[:, ~barriers.active] = np.inf
    grad[:, ~barriers.active, :] = 0.0
    return h, grad


class KinematicMPC:
    """RTI kinematic MPC of one robot (module doc). Build once, :meth:`solve` every MPC tick."""

    def __init__(self, cfg: MPCConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else MPCConfig()
        c = self.cfg
        n = c.horizon
        self._n = n
        self._n_slot = 1 + c.max_obstacles  # slot 0 = partner
        # evaluate the mapped EE residual through a FunctionBuffer bound to these arrays (a plain
        # call converts casadi.DM to numpy element by element, ~0.1 ms per output)
        self._ee_in = np.zeros(N_X * n)  # column-major (12, N): stage-major x_1..x_N
        self._ee_y = np.zeros(_N_EE_RES * n)
        self._ee_jac = np.zeros(_N_EE_RES * N_X * n)
        self._ee_buffer, self._ee_eval = ee_residual_function(n).buffer()
        self._ee_buffer.set_arg(0, memoryview(self._ee_in))
        self._ee_buffer.set_res(0, memoryview(self._ee_y))
        self._ee_buffer.set_res(1, memoryview(self._ee_jac))
        lim = c.limits.velocity_limit
        self._u_min, self._u_max = -lim, lim.copy()
        self._v_heading = np.asarray(c.limits.base_linear_speed_limit_m_s[:2], dtype=float)
        # blocks: V (nb, 12) → U = T V (N, 12); block b covers stages [start_b, start_b + len_b)
        blocks = np.asarray(c.blocks)
        self._nb = len(blocks)
        self._block_len = blocks.astype(float)
        self._block_start = np.concatenate([[0], np.cumsum(blocks)[:-1]])
        self._stage_block = np.repeat(np.arange(self._nb), blocks)  # (N,)
        # linear residual rows of every stage: √W_q (q − q_nom) and √W_h ([z, roll, pitch] − hold)
        self._sqrt_w_lin = np.sqrt(np.concatenate([c.posture_weight, c.base_hold_weight]))  # (9,)
        select = np.zeros((N_ARM + _N_HOLD, N_X))
        select[np.arange(N_ARM), 6 + np.arange(N_ARM)] = 1.0
        select[N_ARM + np.arange(_N_HOLD), _HOLD_INDEX] = 1.0
        self._a_lin = self._sqrt_w_lin[:, None] * select  # (9, 12)
        self._w_pos = np.asarray(c.ee_position_weight, dtype=float)  # W_p multiplies the residual
        self._w_rot = math.sqrt(c.ee_orientation_weight / 2.0)  # (w_R/2) ‖ΔR‖_F² = ‖√(w_R/2) vec ΔR‖²
        self._q_nom = np.asarray(c.q_nominal_rad, dtype=float)
        self._r = np.asarray(c.effort_weight, dtype=float)
        nb = self._nb
        # Counting matrices that sum stage quantities into blocks (see build_problem):
        #   w_h[b, c, m] = #{(j, l) in b x c : max(j, l) <= m},  w_g[b, m] = #{j in b : j <= m},
        #   w_strict[k, b] = #{j in b : j < k},                   w_diag[k, b] = [k in b].
        stage = np.arange(n)
        in_block = (self._stage_block[None, :] == np.arange(nb)[:, None]).astype(float)  # (nb, N)
        upto = (stage[:, None] <= stage[None, :]).astype(float)  # [j <= m], (N, N)
        w_h = np.einsum("bj,cl,jlm->bcm", in_block, in_block,
                        (np.maximum.outer(stage, stage)[:, :, None] <= stage[None, None, :]).astype(float))
        self._w_h = w_h.reshape(nb * nb, n)
        self._w_g = in_block @ upto  # (nb, N)
        self._w_strict = (stage[:, None] > stage[None, :]).astype(float) @ in_block.T  # (N, nb)
        self._w_diag = in_block.T.copy()  # (N, nb)
        self._n_var = N_U * nb
        # rows: [joint positions at block ends (6 nb) | heading speed (2 nb) | DCBF (N n_slot)]
        self._n_q_rows = N_ARM * nb
        self._n_h_rows = 2 * nb
        self._n_in = self._n_q_rows + self._n_h_rows + n * self._n_slot
        # q at the end of block b: q̄ + Δt Σ_{b' <= b} len_b' δ_b'^q
        c_q = np.zeros((nb, N_ARM, nb, N_U))
        for b in range(nb):
            for b2 in range(b + 1):
                c_q[b, :, b2, 6:] = c.dt_s * self._block_len[b2] * np.eye(N_ARM)
        self._c_q = c_q.reshape(self._n_q_rows, self._n_var)
        self._block_end = self._block_start + blocks  # stage index (1..N) at each block's end
        self._diag = np.diag_indices(self._n_var)
        self._qp: proxsuite.proxqp.dense.QP | None = None
        self._u_prev: np.ndarray | None = None  # (N, 12), last returned input trajectory

    @property
    def horizon(self) -> int:
        """``N``, the number of stages (inputs) in a prediction."""
        return self._n

    def reset(self) -> None:
        """Forget the previous solution (next linearisation point: zero input) and the QP object."""
        self._u_prev = None
        self._qp = None

    # ------------------------------------------------------------------ inputs
    def _barriers(self, partner_traj: np.ndarray | None, obstacles: Sequence[Obstacle]) -> Barriers:
        c = self.cfg
        n, n_slot = self._n, self._n_slot
        if len(obstacles) > c.max_obstacles:
            raise ConfigError(f"{len(obstacles)} obstacles given but {c.max_obstacles=}; raise MPCConfig.max_obstacles")
        active = np.zeros(n_slot, dtype=bool)
        is_box = np.zeros(n_slot, dtype=bool)
        centers = np.zeros((n + 1, n_slot, 2))
        scale = np.ones((n_slot, 2))
        rho = c.robot_radius_m + c.margin_m
        if partner_traj is not None:
            active[0] = True
            centers[:, 0] = _as_array("partner_traj", partner_traj, (n + 1, 2))
            scale[0, 0] = c.robot_radius_m + c.partner_radius_m + c.margin_m
        for i, obs in enumerate(obstacles, start=1):
            active[i] = True
            centers[:, i] = _as_array(f"obstacle {i - 1} centre", obs.center_xy_m, (2,))
            if isinstance(obs, BoxObstacle):
                half = _as_array(f"obstacle {i - 1} half extents", obs.half_extents_m, (2,))
                if np.any(half <= 0):
                    raise GeometryError(f"obstacle {i - 1}: half extents {half} must be > 0")
                is_box[i] = True
                scale[i] = (half + rho) * 2.0 ** (1.0 / c.box_norm_order)
            elif isinstance(obs, CircleObstacle):
                r = float(obs.radius_m)
                if not (math.isfinite(r) and r > 0):
                    raise GeometryError(f"obstacle {i - 1}: {r=} must be finite and > 0")
                scale[i, 0] = r + rho
            else:
                raise GeometryError(f"obstacle {i - 1} is a {type(obs).__name__}; use CircleObstacle or BoxObstacle")
        return Barriers(active, is_box, centers, scale)

    def _references(self, ee_ref_traj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ref = _as_array("ee_ref_traj", ee_ref_traj, (self._n + 1, 7))
        quat = ref[1:, 3:]
        norm = np.linalg.norm(quat, axis=1)
        if np.any(np.abs(norm - 1.0) > 1e-3):
            raise GeometryError(f"ee_ref_traj quaternions (w, x, y, z) must be unit; norms {norm}")
        rot = _quat_to_matrix(quat / norm[:, None])  # (N, 3, 3)
        return ref[1:, :3], rot.transpose(0, 2, 1).reshape(self._n, 9)  # column-major vec(R)

    def _rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``x_k = x_0 + Δt Σ_{j<k} u_j`` (N+1, 12)."""
        return x0 + self.cfg.dt_s * np.concatenate([np.zeros((1, N_X)), np.cumsum(u, axis=0)], axis=0)

    def _block_sum(self, a: np.ndarray, axis: int) -> np.ndarray:
        """Sum the stage axis ``axis`` (length N) over each input block."""
        return np.add.reduceat(a, self._block_start, axis=axis)

    # ------------------------------------------------------------------ build
    def build_problem(
        self,
        x0: np.ndarray,
        ee_ref_traj: np.ndarray,
        partner_traj: np.ndarray | None = None,
        obstacles: Sequence[Obstacle] = (),
        base_hold: np.ndarray | None = None,
    ) -> tuple[MPCProblem, Linearisation]:
        """Linearise at the shifted previous solution and assemble the RTI QP (module doc).

        Arguments as :meth:`solve`. Validation errors: :class:`GeometryError` (shapes, non-finite
        values, non-unit quaternions, bad obstacles), :class:`ConfigError` (too many obstacles).
        """
        c = self.cfg
        n, dt, nb = self._n, c.dt_s, self._nb
        x0 = _as_array("x0", x0, (N_X,))
        hold = x0[_HOLD_INDEX] if base_hold is None else _as_array("base_hold", base_hold, (_N_HOLD,))
        p_ref, r_ref = self._references(ee_ref_traj)
        barriers = self._barriers(partner_traj, obstacles)

        # 1. linearisation point: shifted previous inputs, projected onto the blocks (block means)
        if self._u_prev is None:
            v_bar = np.zeros((nb, N_U))
        else:
            shifted = np.concatenate([self._u_prev[1:], self._u_prev[-1:]], axis=0)
            v_bar = self._block_sum(shifted, 0) / self._block_len[:, None]
        v_bar = np.clip(v_bar, self._u_min, self._u_max)
        u_bar = v_bar[self._stage_block]  # (N, 12)
        x_bar = self._rollout(x0, u_bar)  # (N+1, 12)

        # 2. Gauss-Newton cost; per stage k = 1..N (array index k-1): residual r_k and Jacobian A_k
        self._ee_in[:] = x_bar[1:].reshape(-1)
        self._ee_eval()
        y = self._ee_y.reshape(n, _N_EE_RES)  # (N, 12)
        jac = self._ee_jac.reshape(n, N_X, _N_EE_RES).transpose(0, 2, 1)  # (N, 12 residuals, 12 states)
        res_ee = np.concatenate([self._w_pos * (y[:, :3] - p_ref), self._w_rot * (y[:, 3:] - r_ref)], axis=1)
        a_ee = np.concatenate([self._w_pos[None, :, None] * jac[:, :3], self._w_rot * jac[:, 3:]], axis=1)
        lin_err = np.concatenate([x_bar[1:, 6:] - self._q_nom, x_bar[1:, _HOLD_INDEX] - hold], axis=1)
        a = np.concatenate([a_ee, np.broadcast_to(self._a_lin, (n, *self._a_lin.shape))], axis=1)  # (N, 21, 12)
        r = np.concatenate([res_ee, lin_err * self._sqrt_w_lin], axis=1)  # (N, 21)
        # x_k − x̄_k = Δt Σ_{j<k} δu_j, so with S_m = Σ_{k>m} A_kᵀA_k the input Hessian block (j, l)
        # is 2Δt² S_{max(j,l)} and the gradient 2Δt Σ_{k>j} A_kᵀ r_k; then sum over the blocks.
        # Summed over the blocks: H_bc = 2Δt² Σ_m w_h[b,c,m] Q_m with Q_m = A_{m+1}ᵀA_{m+1}, and
        # g_b = 2Δt Σ_m w_g[b,m] A_{m+1}ᵀ r_{m+1}.
        at = a.transpose(0, 2, 1)  # (N, 12, 21)
        q_blk = (at @ a).reshape(n, N_U * N_U)  # (N, 144)
        h_v = (self._w_h @ q_blk).reshape(nb, nb, N_U, N_U)
        H = 2.0 * dt * dt * h_v.transpose(0, 2, 1, 3).reshape(self._n_var, self._n_var)
        # effort Σ_j u_jᵀRu_j = Σ_b len_b v_bᵀ R v_b, and the trust region μ‖δ‖²
        H[self._diag] += 2.0 * (np.outer(self._block_len, self._r) + c.levenberg_marquardt).reshape(-1)
        b_vec = (at @ r[:, :, None])[:, :, 0]  # (N, 12)
        g = (2.0 * dt * (self._w_g @ b_vec) + 2.0 * self._block_len[:, None] * self._r * v_bar).reshape(-1)

        # 3. constraints
        C, lo, hi = self._constraints(x0, x_bar, v_bar, barriers)
        lb = (self._u_min - v_bar).reshape(-1)
        ub = (self._u_max - v_bar).reshape(-1)
        return MPCProblem(H, g, C, lo, hi, lb, ub), Linearisation(v_bar, u_bar, x_bar, barriers)

    def _constraints(
        self, x0: np.ndarray, x_bar: np.ndarray, v_bar: np.ndarray, barriers: Barriers
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = self.cfg
        n, dt, nb, n_slot = self._n, c.dt_s, self._nb, self._n_slot
        C = np.zeros((self._n_in, self._n_var))
        lo = np.empty(self._n_in)
        hi = np.empty(self._n_in)
        # joint positions at block ends ∈ [min(q_min, q0), max(q_max, q0)]
        nq = self._n_q_rows
        C[:nq] = self._c_q
        q_end = x_bar[self._block_end, 6:]  # (nb, 6)
        lo[:nq] = (np.minimum(c.limits.q_lower, x0[6:]) - q_end).reshape(-1)
        hi[:nq] = (np.maximum(c.limits.q_upper, x0[6:]) - q_end).reshape(-1)
        # heading-frame speed of block b at the linearised yaw of its first stage
        yaw = x_bar[self._block_start, 5]
        cy, sy = np.cos(yaw), np.sin(yaw)
        rows = nq + 2 * np.arange(nb)
        cols = N_U * np.arange(nb)
        C[rows, cols], C[rows, cols + 1] = cy, sy
        C[rows + 1, cols], C[rows + 1, cols + 1] = -sy, cy
        v_fwd = cy * v_bar[:, 0] + sy * v_bar[:, 1]
        v_lat = -sy * v_bar[:, 0] + cy * v_bar[:, 1]
        lo[rows], hi[rows] = -self._v_heading[0] - v_fwd, self._v_heading[0] - v_fwd
        lo[rows + 1], hi[rows + 1] = -self._v_heading[1] - v_lat, self._v_heading[1] - v_lat
        # linearised DCBF, stage k = 0..N−1, with p_k − p̄_k = Δt Σ_{j<k} δu_j^xy:
        #   a_{k+1}ᵀ Δt Σ_{j<=k} δu_j − (1−γ) a_kᵀ Δt Σ_{j<k} δu_j >= (1−γ) h̄_k − h̄_{k+1} + tightening
        nb0 = nq + self._n_h_rows
        h_bar, grad = barrier_values(x_bar[:, :2], barriers, c.box_norm_order)  # (N+1, n_slot), (N+1, n_slot, 2)
        coef_strict = dt * (grad[1:] - (1.0 - c.gamma) * grad[:-1])  # (N, n_slot, 2), inputs j < k
        coef_diag = dt * grad[1:]  # input j = k
        blk = np.zeros((n, n_slot, nb, N_U))
        blk[..., :2] = (
            self._w_strict[:, None, :, None] * coef_strict[:, :, None, :]
            + self._w_diag[:, None, :, None] * coef_diag[:, :, None, :]
        )  # (N, n_slot, nb, 2): the per-input coefficients summed over each block
        C[nb0:] = blk.reshape(n * n_slot, self._n_var)
        with np.errstate(invalid="ignore"):  # inf − inf in inactive slots, replaced below
            rhs = (1.0 - c.gamma) * h_bar[:-1] - h_bar[1:] + c.barrier_tightening_m2  # (N, n_slot)
        rhs[:, ~barriers.active] = -_INFINITE_BOUND
        lo[nb0:] = np.clip(rhs.reshape(-1), -_INFINITE_BOUND, _INFINITE_BOUND)
        hi[nb0:] = _INFINITE_BOUND
        return C, lo, hi

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        x0: np.ndarray,
        ee_ref_traj: np.ndarray,
        partner_traj: np.ndarray | None = None,
        obstacles: Sequence[Obstacle] = (),
        base_hold: np.ndarray | None = None,
    ) -> MPCResult:
        """One RTI step (module doc).

        ``x0`` (12,) the measured state; ``ee_ref_traj`` (N+1, 7) world EE targets
        ``[p (3) [m], quat (w, x, y, z)]`` for stages 0..N (stage 0 is not optimised and is
        ignored); ``partner_traj`` (N+1, 2) the partner's predicted planar base positions [m]
        (``None``: no partner); ``obstacles`` up to ``cfg.max_obstacles`` static obstacles;
        ``base_hold`` (3,) the held ``[z [m], roll, pitch [rad]]`` (default: those of ``x0``).
        """
        t_start = time.perf_counter()
        x0 = np.asarray(x0, dtype=float)
        problem, lin = self.build_problem(x0, ee_ref_traj, partner_traj, obstacles, base_hold)
        status, delta = self._solve_qp(problem)
        if delta is not None:
            v = np.clip(lin.v_bar + delta.reshape(self._nb, N_U), self._u_min, self._u_max)
            u = v[self._stage_block]
        else:
            u = lin.u_bar  # the shifted previous solution
        x_pred = self._rollout(x0, u)
        self._u_prev = u
        if np.any(lin.barriers.active):
            h_min = float(np.min(barrier_values(x_pred[:, :2], lin.barriers, self.cfg.box_norm_order)[0]))
        else:
            h_min = math.inf
        return MPCResult(u[0].copy(), x_pred, u, delta is not None, time.perf_counter() - t_start, h_min, status)

    def _solve_qp(self, p: MPCProblem) -> tuple[str, np.ndarray | None]:
        if self._qp is None:
            qp = proxsuite.proxqp.dense.QP(self._n_var, 0, self._n_in, True)
            s = qp.settings
            s.eps_abs = self.cfg.eps_abs
            s.eps_rel = 0.0
            s.max_iter = self.cfg.max_iter
            s.verbose = False
            # proxsuite 0.8's infeasibility test gives false positives (see qp.py): off; an
            # infeasible problem runs into max_iter and is reported as not solved.
            s.eps_primal_inf = 0.0
            s.eps_dual_inf = 0.0
            # δ = 0 is the shifted previous solution; proxsuite's previous-result warm start
            # (the last δ, relative to another linearisation point) measured slower than this.
            s.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
            qp.init(p.H, p.g, None, None, p.C, p.l, p.u, p.lb, p.ub)
            self._qp = qp
        else:
            self._qp.update(
                H=p.H, g=p.g, C=p.C, l=p.l, u=p.u, l_box=p.lb, u_box=p.ub,
                mu_in=self._qp.settings.default_mu_in, rho=self._qp.settings.default_rho,
            )
        self._qp.solve()
        status = self._qp.results.info.status.name
        delta = np.array(self._qp.results.x, dtype=float)
        if status != "PROXQP_SOLVED" or not np.all(np.isfinite(delta)):
            self._qp = None  # start cold next tick
            return status, None
        return status, delta
