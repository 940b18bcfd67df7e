"""The velocity QP of one robot's 100 Hz tick, assembled from constant blocks.

Per tick the controller's reactive QP (:mod:`hclm_lerobot.wbc.qp`, :func:`~hclm_lerobot.wbc.qp.build_qp`)
has three tasks, the velocity box, the base band and the rows of the heading-frame speed limits
and the barriers::

    H = 2λI + J̃ᵀJ̃ + w_b S_bᵀS_b + w_q S_qᵀS_q,      J̃ = W^{1/2} J_ee (6, 12), S_b = [I₆ 0], S_q = [0 I₆]
    g = −J̃ᵀ ẽ − w_b S_bᵀ e_b − w_q S_qᵀ e_q,        ẽ = W^{1/2} e_ee, e_b = [v_x, v_y, 0, 0, 0, ψ̇]_ref,
                                                       e_q = K_q (q_nom − q)
    lb <= ν <= ub   velocity limits ∩ joint-position limits over one tick, v_z = ω_x = ω_y = 0,
                    (v_x, v_y, ψ̇) within ``base_freedom`` of the filtered MPC reference
    rows            |Rz(ψ)ᵀ v_xy| <= (v_fwd, v_lat);   2 (p − c)ᵀ v_xy Δt >= −γ h(p) per keep-out circle

with ``W = diag(w_ee, w_ee, w_ee, w_rot, w_rot, w_rot)``. :class:`ReactiveQP` keeps the constant
parts (``2λI``, ``w S_bᵀS_b``, ``w S_qᵀS_q``, ``w S_bᵀ``, ``w S_qᵀ``, the box without the joint
terms) and evaluates the rest with the same floating-point operations, in the same order, as
:func:`~hclm_lerobot.wbc.qp.build_qp` on the :class:`~hclm_lerobot.wbc.qp.Task` list
``[ee (weight 1), base, posture]``, so its problems are the same to the last bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from hclm_lerobot.errors import GeometryError
from hclm_lerobot.wbc.barriers import circle_dcbf_rows
from hclm_lerobot.wbc.casadi_model import N_V
from hclm_lerobot.wbc.qp import (
    BARRIER_ROW_BOUND,
    Bounds,
    QPProblem,
    VelocityQPConfig,
    base_velocity_task,
    posture_task,
)

UNCONTROLLED_BASE_AXES = (2, 3, 4)  # v_z, ω_x, ω_y: held by the legs, not commanded
_BAND_AXES = (0, 1, 5)  # v_x, v_y, ω_z: the axes of the base band


class ReactiveQP:
    """Builds one robot's tick QP (module doc) into :class:`~hclm_lerobot.wbc.qp.QPProblem` s.

    ``ee_weight`` / ``ee_rot_weight``: ``w_ee``, ``w_rot`` of the EE task; ``base_weight`` and
    ``posture_weight`` the other two tasks' weights, ``posture_gain_1_s`` ``K_q`` [1/s];
    ``base_freedom`` the band half-widths (vx, vy [m/s], ωz [rad/s]) or None (no band);
    ``dcbf_gamma_per_tick`` γ of the barrier rows.
    """

    def __init__(
        self,
        qp: VelocityQPConfig,
        ee_weight: float,
        ee_rot_weight: float,
        base_weight: float,
        posture_weight: float,
        posture_gain_1_s: float,
        q_nominal_rad: Sequence[float],
        base_freedom: tuple[float, float, float] | None,
        dcbf_gamma_per_tick: float,
    ) -> None:
        self.cfg = qp
        self._sqrt_w_ee = np.sqrt(np.array([ee_weight] * 3 + [ee_rot_weight] * 3))
        self._sqrt_w_ee_col = self._sqrt_w_ee[:, None]
        self._h0 = 2.0 * qp.damping * np.eye(N_V)
        base = base_velocity_task(np.zeros(6), base_weight)
        posture = posture_task(np.zeros(6), np.zeros(6), 1.0, posture_weight)
        self._wjt_base = float(base.weight) * base.J.T  # (12, 6), as build_qp forms w Jᵀ
        self._h_base = self._wjt_base @ base.J
        self._wjt_posture = float(posture.weight) * posture.J.T
        self._h_posture = self._wjt_posture @ posture.J
        self._q_nom = np.asarray(q_nominal_rad, dtype=float)
        self._posture_gain = posture_gain_1_s
        limit = qp.limits.velocity_limit
        self._lb0, self._ub0 = -limit, limit.copy()
        self._qd_min, self._qd_max = self._lb0[6:].copy(), limit[6:]
        for box in (self._lb0, self._ub0):
            box[list(UNCONTROLLED_BASE_AXES)] = 0.0
        self._q_lower, self._q_upper = qp.limits.q_lower, qp.limits.q_upper
        self._band = None if base_freedom is None else np.asarray(base_freedom).tolist()
        v = np.asarray(qp.limits.base_linear_speed_limit_m_s[:2], dtype=float)
        self._heading_lower, self._heading_upper = -v, v.copy()
        self._gamma = dcbf_gamma_per_tick

    def problem(
        self,
        jac: np.ndarray,
        e_ee: np.ndarray,
        base_ref: np.ndarray,
        q_arm: np.ndarray,
        yaw_rad: float,
        p_xy: np.ndarray,
        circles: Sequence[tuple[np.ndarray, float]],
    ) -> tuple[QPProblem, Bounds | None]:
        """The banded problem and the box without the band (None without a band).

        ``jac`` (6, 12) the EE Jacobian, ``e_ee`` (6,) the EE task's target twist, ``base_ref``
        (3,) the filtered MPC reference (vx, vy, ψ̇), ``q_arm`` (6,) [rad], ``yaw_rad`` the base
        heading, ``p_xy`` (2,) the base position [m], ``circles`` the keep-out circles ``(c, r)``.
        Raises :class:`GeometryError` on non-finite inputs.
        """
        cfg = self.cfg
        j_ee = self._sqrt_w_ee_col * jac
        e = self._sqrt_w_ee * e_ee
        jt = 1.0 * j_ee.T  # its own buffer, as build_qp's w Jᵀ: with a view of j_ee, matmul takes syrk
        H = self._h0 + jt @ j_ee
        g = np.zeros(N_V)
        g -= jt @ e
        H += self._h_base
        bx, by, bz = base_ref.tolist()
        g -= self._wjt_base @ np.array([bx, by, 0.0, 0.0, 0.0, bz])
        H += self._h_posture
        g -= self._wjt_posture @ (self._posture_gain * (self._q_nom - q_arm))

        lb, ub = self._lb0.copy(), self._ub0.copy()
        lb[6:] = np.minimum(np.maximum((self._q_lower - q_arm) / cfg.dt_s, self._qd_min), self._qd_max)
        ub[6:] = np.minimum(np.maximum((self._q_upper - q_arm) / cfg.dt_s, self._qd_min), self._qd_max)
        unbanded = None
        if self._band is not None:
            unbanded = Bounds(lb.copy(), ub.copy())
            # The base follows the (filtered) MPC reference within a small band: the arm, not
            # the legs, absorbs fast EE errors, and the QP plans with the base motion it will get.
            for axis, ref, width in zip(_BAND_AXES, (bx, by, bz), self._band, strict=True):
                lo = max(float(lb[axis]), ref - width)
                hi = min(float(ub[axis]), ref + width)
                if lo > hi:
                    lo = hi = float(np.clip(ref, lo, hi))
                lb[axis], ub[axis] = lo, hi

        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        c_bar, l_bar, u_bar = circle_dcbf_rows(p_xy, circles, cfg.dt_s, self._gamma, BARRIER_ROW_BOUND)
        C = np.concatenate((np.array([[c, s, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                                      [-s, c, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]), c_bar))
        lower = np.concatenate((self._heading_lower, l_bar))
        upper = np.concatenate((self._heading_upper, u_bar))
        if not math.isfinite(H.sum() + g.sum() + C.sum() + lower.sum() + lb.sum() + ub.sum()):
            raise GeometryError("reactive QP inputs contain non-finite values (Jacobian, targets, state)")
        return QPProblem(H, g, lb, ub, C, lower, upper), unbanded
