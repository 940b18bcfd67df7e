"""Proactive kinematic MPC of one robot with discrete control barrier functions (CasADi + DAQP).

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
``x_0``; in a purely kinematic loop that integrates the MPC's own ``v_z``, roll and pitch rates,
which a legged base does not execute, pass the standing values instead or they drift). The inputs are **move-blocked**: ``u_k`` is constant over the blocks
``cfg.input_blocks`` (default ``(1, 1, 2, 3, 3)`` stages for ``N = 10``, so 5 free inputs and the
first one, the applied one, alone in its block); costs and barriers are still evaluated at every
stage. Heading-frame speed rows use the yaw at the start of each block; the joint-position
rows sit at block ends (``q`` is linear inside a block, so this is exact).

Barriers act on the planar base position ``p = p_b,xy``: the partner's base (a circle per stage
from ``partner_traj``), :class:`~hclm_lerobot.wbc.barriers.CircleObstacle` and
:class:`~hclm_lerobot.wbc.barriers.BoxObstacle` (a superellipse around the inflated box); the
functions ``h`` and their convexity, which the scheme below relies on, are in
:mod:`hclm_lerobot.wbc.barriers`.

Solution scheme: **real-time iteration (RTI)**, one Gauss–Newton SQP iteration per tick, in the
condensed form (the blocked inputs are the only unknowns, ``12 n_blocks``). Each tick

1. the previous input trajectory is shifted one stage (last input repeated; zeros after
   :meth:`KinematicMPC.reset`), projected onto the blocks (block means) and rolled out from the
   new ``x_0``: this is the linearisation point ``(X̄, V̄)`` and the warm start (the QP's unknown
   is ``δ = V − V̄``, started at 0);
2. CasADi evaluates the Gauss–Newton terms ``AᵀA``, ``Aᵀr`` of every stage residual
   (:func:`~hclm_lerobot.wbc.mpc_model.gauss_newton_function`, symbolic FK generated from the table in
   :mod:`~hclm_lerobot.wbc.casadi_model`, compiled to C by :mod:`~hclm_lerobot.wbc.casadi_jit`
   where a compiler is available); condensed, they give the QP cost ``½ δᵀHδ + gᵀδ``
   plus a Levenberg–Marquardt term ``μ‖δ‖²``;
3. each barrier is linearised at ``X̄``: ``h(p) ≈ h(p̄) + ∇h(p̄)ᵀ(p − p̄)``;
4. the dense QP (:class:`MPCProblem`, built by :meth:`KinematicMPC.build_problem`) is solved by
   DAQP, a dual active-set solver, through CasADi's ``conic`` interface (built once, evaluated
   through bound buffers), and ``U = T(V̄ + δ)``; ``u0 = U[0]`` is the output.

DAQP is 2–3× faster than proxsuite on this QP while the base speeds and joint rates saturate,
and exact; proxsuite remains the solver of the reactive QP (:mod:`hclm_lerobot.wbc.qp`).

Safety of the applied input: ``x_0`` is known, so ``h(x_0)`` is exact, and because ``h`` is
convex its linearisation is a lower bound, ``h(x_1) >= h(p̄_1) + ∇h(p̄_1)ᵀ(p_1 − p̄_1)``. The
linearised stage-0 row therefore implies the true DCBF condition ``h(x_1) >= (1 − γ) h(x_0)``
for the applied input (up to the QP tolerance, covered by ``barrier_tightening_m2``). Rows of
later stages are approximations, re-solved every tick.

Failure: if the QP is not solved (DAQP's exit flag, a non-finite result, or a solution that
violates a bound or row by more than ``qp_feasibility_tol`` — an infeasible DCBF, e.g. when the
robot already overlaps a barrier too deeply to leave it within one step), the shifted previous
solution is returned with ``success=False`` and the status; it is *not* certified safe, and the
controller should decide (e.g. hold). Unused obstacle slots are rows with zero coefficients and
infinite bounds: they add no constraint.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import NamedTuple

import casadi as ca
import numpy as np

from hclm_lerobot.errors import ConfigError, GeometryError
from hclm_lerobot.geometry.se3 import as_finite_array
from hclm_lerobot.sim.arx5_params import N_ARM
from hclm_lerobot.wbc.barriers import Barriers, BoxObstacle, CircleObstacle, Obstacle, barrier_values
from hclm_lerobot.wbc.casadi_jit import compiled
from hclm_lerobot.wbc.mpc_model import N_HOLD, N_U, N_X, MPCConfig, gauss_newton_function, stage_residual

__all__ = ["KinematicMPC", "MPCConfig", "MPCProblem", "MPCResult", "gauss_newton_function", "stage_residual"]

_HOLD_INDEX = np.array([2, 3, 4])
_INFINITE_BOUND = 1e20  # stands for "unbounded" in the QP
# DAQP exit flags (daqp/include/constants.h)
_DAQP_EXIT = {1: "OPTIMAL", 2: "SOFT_OPTIMAL", -1: "INFEASIBLE", -2: "CYCLING", -3: "UNBOUNDED",
              -4: "ITERLIMIT", -5: "NONCONVEX", -6: "OVERDETERMINED_INITIAL"}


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


class Linearisation(NamedTuple):
    """The RTI linearisation point: blocked inputs ``V̄`` (n_blocks, 12), ``Ū = T V̄`` (N, 12), ``X̄`` (N+1, 12)."""

    v_bar: np.ndarray
    u_bar: np.ndarray
    x_bar: np.ndarray
    barriers: Barriers


class KinematicMPC:
    """RTI kinematic MPC of one robot (module doc). Build once, :meth:`solve` every MPC tick."""

    def __init__(self, cfg: MPCConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else MPCConfig()
        c = self.cfg
        n = c.horizon
        self._n = n
        self._n_slot = 1 + c.max_obstacles  # slot 0 = partner
        # Evaluate the mapped Gauss-Newton terms through a FunctionBuffer bound to these arrays
        # (a plain call converts casadi.DM to numpy element by element, ~0.1 ms per output).
        self._gn_x = np.zeros(N_X * n)  # column-major (12, N): x_1..x_N
        self._gn_p = np.zeros(3 * n)
        self._gn_quat = np.zeros(4 * n)
        self._gn_hold = np.zeros(N_HOLD * n)
        self._gn_q = np.zeros(N_X * N_X * n)
        self._gn_b = np.zeros(N_X * n)
        self._gn_buffer, self._gn_eval = compiled(gauss_newton_function(c)).buffer()
        for i, arr in enumerate((self._gn_x, self._gn_p, self._gn_quat, self._gn_hold)):
            self._gn_buffer.set_arg(i, memoryview(arr))
        for i, arr in enumerate((self._gn_q, self._gn_b)):
            self._gn_buffer.set_res(i, memoryview(arr))
        lim = c.limits.velocity_limit
        self._u_min, self._u_max = -lim, lim.copy()
        self._v_heading = np.asarray(c.limits.base_linear_speed_limit_m_s[:2], dtype=float)
        # blocks: V (nb, 12) → U = T V (N, 12); block b covers stages [start_b, start_b + len_b)
        blocks = np.asarray(c.blocks)
        self._nb = len(blocks)
        self._block_len = blocks.astype(float)
        self._block_start = np.concatenate([[0], np.cumsum(blocks)[:-1]])
        self._stage_block = np.repeat(np.arange(self._nb), blocks)  # (N,)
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
        self._h_diag = 2.0 * (np.outer(self._block_len, self._r) + c.levenberg_marquardt).reshape(-1)
        self._g_effort = 2.0 * self._block_len[:, None] * self._r  # (nb, 12)
        # the QP solver: CasADi's conic interface to DAQP, evaluated through bound buffers
        self._qp_solver = ca.conic(
            "mpc_qp", "daqp",
            {"h": ca.Sparsity.dense(self._n_var, self._n_var), "a": ca.Sparsity.dense(self._n_in, self._n_var)},
            {"error_on_fail": True},
        )
        qp_buffer, self._qp_eval = self._qp_solver.buffer()
        self._qp_in = {k: np.zeros(self._qp_solver.nnz_in(k)) for k in self._qp_solver.name_in()}
        self._qp_out = {k: np.zeros(self._qp_solver.nnz_out(k)) for k in self._qp_solver.name_out()}
        for k, arr in self._qp_in.items():
            qp_buffer.set_arg(self._qp_solver.index_in(k), memoryview(arr))
        for k, arr in self._qp_out.items():
            qp_buffer.set_res(self._qp_solver.index_out(k), memoryview(arr))
        self._qp_buffer = qp_buffer  # keep the buffer (and the arrays it points to) alive
        # The solver's input arrays as the QP's matrices: solve() assembles the problem in place
        # (H symmetric, so its layout is immaterial; A is column-major: C is the transposed view).
        ins = self._qp_in
        self._H = ins["h"].reshape(self._n_var, self._n_var)
        self._C = ins["a"].reshape(self._n_var, self._n_in).T
        self._C[: self._n_q_rows] = self._c_q  # constant rows
        self._heading_rows = self._n_q_rows + 2 * np.arange(self._nb)
        self._heading_cols = N_U * np.arange(self._nb)
        self._xy_cols = (N_U * np.arange(self._nb)[:, None] + np.arange(2)).reshape(-1)  # v_x, v_y of each block
        self._bound_problem = MPCProblem(self._H, ins["g"], self._C, ins["lba"], ins["uba"], ins["lbx"], ins["ubx"])
        self._u_prev: np.ndarray | None = None  # (N, 12), last returned input trajectory

    @property
    def horizon(self) -> int:
        """``N``, the number of stages (inputs) in a prediction."""
        return self._n

    def reset(self) -> None:
        """Forget the previous solution (the next linearisation point is zero input)."""
        self._u_prev = None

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
            centers[:, 0] = as_finite_array(partner_traj, "partner_traj", (n + 1, 2), exact=True)
            scale[0, 0] = c.robot_radius_m + c.partner_radius_m + c.margin_m
        for i, obs in enumerate(obstacles, start=1):
            if not isinstance(obs, CircleObstacle | BoxObstacle):
                raise GeometryError(f"obstacle {i - 1} is a {type(obs).__name__}; use CircleObstacle or BoxObstacle")
            active[i] = True
            centers[:, i] = as_finite_array(obs.center_xy_m, f"obstacle {i - 1} centre", (2,), exact=True)
            if isinstance(obs, BoxObstacle):
                half = as_finite_array(obs.half_extents_m, f"obstacle {i - 1} half extents", (2,), exact=True)
                if np.any(half <= 0):
                    raise GeometryError(f"obstacle {i - 1}: half extents {half} must be > 0")
                is_box[i] = True
                scale[i] = (half + rho) * 2.0 ** (1.0 / c.box_norm_order)
            else:
                r = float(obs.radius_m)
                if not (math.isfinite(r) and r > 0):
                    raise GeometryError(f"obstacle {i - 1}: {r=} must be finite and > 0")
                scale[i, 0] = r + rho
        return Barriers(active, is_box, centers, scale)

    def _references(self, ee_ref_traj: np.ndarray) -> np.ndarray:
        """Validated stages 1..N of ``ee_ref_traj`` (N, 7), quaternions renormalised."""
        ref = as_finite_array(ee_ref_traj, "ee_ref_traj", (self._n + 1, 7), exact=True)[1:].copy()
        norm = np.sqrt(np.sum(ref[:, 3:] ** 2, axis=1))
        if np.any(np.abs(norm - 1.0) > 1e-3):
            raise GeometryError(f"ee_ref_traj quaternions (w, x, y, z) must be unit; norms {norm}")
        ref[:, 3:] /= norm[:, None]
        return ref

    def _rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``x_k = x_0 + Δt Σ_{j<k} u_j`` (N+1, 12)."""
        return x0 + self.cfg.dt_s * np.concatenate([np.zeros((1, N_X)), np.cumsum(u, axis=0)], axis=0)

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
        problem, lin = self._build(x0, ee_ref_traj, partner_traj, obstacles, base_hold)
        return MPCProblem(*(a.copy() for a in problem)), lin

    def _build(self, x0, ee_ref_traj, partner_traj, obstacles, base_hold) -> tuple[MPCProblem, Linearisation]:
        """:meth:`build_problem` into the QP solver's input arrays (valid until the next build)."""
        c = self.cfg
        n, dt, nb = self._n, c.dt_s, self._nb
        x0 = as_finite_array(x0, "x0", (N_X,), exact=True)
        hold = x0[_HOLD_INDEX] if base_hold is None else as_finite_array(base_hold, "base_hold", (N_HOLD,), exact=True)
        ref = self._references(ee_ref_traj)
        barriers = self._barriers(partner_traj, obstacles)

        # 1. linearisation point: shifted previous inputs, projected onto the blocks (block means)
        if self._u_prev is None:
            v_bar = np.zeros((nb, N_U))
        else:
            shifted = np.concatenate([self._u_prev[1:], self._u_prev[-1:]], axis=0)
            v_bar = np.add.reduceat(shifted, self._block_start, axis=0) / self._block_len[:, None]
        v_bar = np.clip(v_bar, self._u_min, self._u_max)
        u_bar = v_bar[self._stage_block]  # (N, 12)
        x_bar = self._rollout(x0, u_bar)  # (N+1, 12)

        # 2. Gauss-Newton cost. CasADi gives, per stage k = 1..N (array index m = k − 1),
        # Q_m = A_kᵀA_k and b_m = A_kᵀr_k. With x_k − x̄_k = Δt Σ_{j<k} δu_j the input Hessian block
        # (j, l) is 2Δt² Σ_{m >= max(j,l)} Q_m and the gradient 2Δt Σ_{m >= j} b_m; summed over the
        # blocks: H_bc = 2Δt² Σ_m w_h[b,c,m] Q_m, g_b = 2Δt Σ_m w_g[b,m] b_m (counting matrices).
        self._gn_x[:] = x_bar[1:].reshape(-1)
        self._gn_p[:] = ref[:, :3].reshape(-1)
        self._gn_quat[:] = ref[:, 3:].reshape(-1)
        self._gn_hold.reshape(n, N_HOLD)[:] = hold
        self._gn_eval()
        h_v = (self._w_h @ self._gn_q.reshape(n, N_U * N_U)).reshape(nb, nb, N_U, N_U)
        p = self._bound_problem
        H = p.H
        np.multiply(2.0 * dt * dt, h_v.transpose(0, 2, 1, 3).reshape(self._n_var, self._n_var), out=H)
        # effort Σ_j u_jᵀRu_j = Σ_b len_b v_bᵀ R v_b, and the trust region μ‖δ‖²
        H[self._diag] += self._h_diag
        p.g[:] = ((2.0 * dt) * (self._w_g @ self._gn_b.reshape(n, N_U)) + self._g_effort * v_bar).reshape(-1)

        # 3. constraints
        self._constraints(x0, x_bar, v_bar, barriers, p.C, p.l, p.u)
        np.subtract(self._u_min, v_bar, out=p.lb.reshape(nb, N_U))
        np.subtract(self._u_max, v_bar, out=p.ub.reshape(nb, N_U))
        return p, Linearisation(v_bar, u_bar, x_bar, barriers)

    def _constraints(
        self, x0: np.ndarray, x_bar: np.ndarray, v_bar: np.ndarray, barriers: Barriers,
        C: np.ndarray, lo: np.ndarray, hi: np.ndarray,
    ) -> None:
        """Rows ``lo <= C δ <= hi`` written into ``C`` (its constant joint rows already in place), ``lo``, ``hi``."""
        c = self.cfg
        n, dt, nb, n_slot = self._n, c.dt_s, self._nb, self._n_slot
        # joint positions at block ends ∈ [min(q_min, q0), max(q_max, q0)]
        nq = self._n_q_rows
        q_end = x_bar[self._block_end, 6:]  # (nb, 6)
        lo[:nq] = (np.minimum(c.limits.q_lower, x0[6:]) - q_end).reshape(-1)
        hi[:nq] = (np.maximum(c.limits.q_upper, x0[6:]) - q_end).reshape(-1)
        # heading-frame speed of block b at the linearised yaw of its first stage
        yaw = x_bar[self._block_start, 5]
        cy, sy = np.cos(yaw), np.sin(yaw)
        rows, cols = self._heading_rows, self._heading_cols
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
        blk = (
            self._w_strict[:, None, :, None] * coef_strict[:, :, None, :]
            + self._w_diag[:, None, :, None] * coef_diag[:, :, None, :]
        )  # (N, n_slot, nb, 2): the per-input coefficients summed over each block
        C[nb0:, self._xy_cols] = blk.reshape(n * n_slot, 2 * nb)  # the other entries of these rows stay 0
        rhs = np.full((n, n_slot), -_INFINITE_BOUND)  # inactive slots: no constraint
        act = barriers.active
        rhs[:, act] = (1.0 - c.gamma) * h_bar[:-1, act] - h_bar[1:, act] + c.barrier_tightening_m2  # (N, n_slot)
        np.minimum(np.maximum(rhs.reshape(-1), -_INFINITE_BOUND), _INFINITE_BOUND, out=lo[nb0:])  # np.clip's values
        hi[nb0:] = _INFINITE_BOUND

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

        On failure ``u_pred`` is the previous input trajectory shifted by one stage and projected
        onto the blocks (the linearisation point), ``success`` is False and ``status`` says why.
        """
        t_start = time.perf_counter()
        x0 = np.asarray(x0, dtype=float)
        problem, lin = self._build(x0, ee_ref_traj, partner_traj, obstacles, base_hold)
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
        """Solve ``p`` with DAQP (exact dual active set); ``(status, δ)`` or ``(status, None)`` on failure.

        The solution is also checked independently: finite, and within ``qp_feasibility_tol``
        of every bound and row.
        """
        if p is not self._bound_problem:  # a problem from build_problem: into the solver's arrays
            q = self._bound_problem
            q.H[:], q.g[:], q.C[:], q.l[:], q.u[:], q.lb[:], q.ub[:] = p.H, p.g, p.C, p.l, p.u, p.lb, p.ub
        try:
            self._qp_eval()
        except RuntimeError:
            return self._failure_status(p), None
        delta = self._qp_out["x"].copy()
        if not np.all(np.isfinite(delta)):
            return "NON_FINITE_SOLUTION", None
        cd = p.C @ delta
        violation = max(
            float(np.max(p.lb - delta)), float(np.max(delta - p.ub)),
            float(np.max(p.l - cd, initial=0.0)), float(np.max(cd - p.u, initial=0.0)),
        )
        if violation > self.cfg.qp_feasibility_tol:
            return f"CONSTRAINT_VIOLATION_{violation:.1e}", None
        return "SOLVED", delta

    def _failure_status(self, p: MPCProblem) -> str:
        """Re-run a failed QP through the plain (slow) call to read DAQP's exit flag."""
        try:
            self._qp_solver(h=p.H, g=p.g, a=p.C, lba=p.l, uba=p.u, lbx=p.lb, ubx=p.ub)
        except RuntimeError:
            pass
        flag = self._qp_solver.stats().get("return_status", "unknown")
        return f"DAQP_FAILED_{_DAQP_EXIT.get(flag, flag)}"
