"""The 100 Hz whole-body controller of both robots: MPC → admittance → QP → locomotion + arm.

Per tick (``tick_dt_s`` = 10 ms), for each robot ``i``:

1. **Waypoint interpolation.** 20 Hz EE targets are interpolated over one policy period:
   linear in position, slerp in orientation; the feed-forward twist is the waypoint's rate.
2. **Proactive MPC** (every ``mpc_period_ticks``): from ``x0 = [p_b, Θ_b, q]`` toward the
   current target, with the partner's base (constant-velocity prediction) and the obstacles as
   DCBFs; its first input gives the base velocity reference ``(v_xy, ψ̇)``. On the legs every
   obstacle's keep-out circle (MPC and QP) is widened by the tube ``δ`` of the walking policy's
   tracking error (``WBCConfig.tracking_margin_m``), so the true base, not only the command, keeps
   ``h >= 0``; the partner's keep-out distance is left as it is.
3. **Cooperative admittance** (only while both grippers hold the shared object): the internal
   part of the measured wrist wrenches yields ``Δẋ_adm,i``, integrated into the EE reference.
4. **Reactive QP**: ``min ½ Σ w ‖J ν − e‖² + λ‖ν‖²`` with the EE task
   ``e = ẋ_ff + Δẋ_adm + K_p [p* − p; log(R* Rᵀ)]``, the base task toward the MPC reference and
   the posture task, under velocity/joint limits, heading-frame speed limits, ``v_z = ω_x =
   ω_y = 0`` (a legged base does not track them) and the DCBFs linearised over one tick.
5. **Execution**: the arm rates are integrated into the position servos' targets (with the
   measured base motion that the QP did not command compensated through ``J_q⁺``), led by the
   servos' damping lag ``(k_v/k_p) q̇`` (a position servo ``τ = k_p (q* − q) − k_v q̇`` trails a
   ramp by exactly that; not while both grippers hold the shared object, where the lead would
   feed force back as position steps); the base twist goes to the locomotion layer in the
   heading frame, grippers get their commands.

A QP failure (:class:`SolverError`) is first retried without the base band around the MPC
reference (limits, heading and barrier rows kept, so safety outranks tracking);
if that fails too it is turned into a safe hold for that tick (zero base twist, arm targets kept),
or with ``qp_fallback="relax"`` into the solution of the QP whose rows (barriers, heading speed
limits) are softened by penalised slacks; all are counted in :attr:`WholeBodyController.stats`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from hclm_lerobot.errors import ActionError, ConfigError, SolverError
from hclm_lerobot.geometry import (
    OnlineLowPass,
    quat_error_rotvec,
    quat_normalize,
    quat_to_matrix,
    quat_to_rpy,
    slerp,
)
from hclm_lerobot.sim import arx5_params as arx
from hclm_lerobot.sim.scene import DualRobotScene
from hclm_lerobot.wbc.admittance import CooperativeAdmittance, gravity_compensated_wrench
from hclm_lerobot.wbc.barriers import Obstacle, keep_out_circle
from hclm_lerobot.wbc.config import LEGGED_TRACKING_MARGIN_M, QP_FALLBACKS, WBCConfig
from hclm_lerobot.wbc.kinematics import RobotKinematics
from hclm_lerobot.wbc.locomotion import make_locomotions
from hclm_lerobot.wbc.mpc import KinematicMPC
from hclm_lerobot.wbc.qp_solver import VelocityQP
from hclm_lerobot.wbc.reactive import UNCONTROLLED_BASE_AXES, ReactiveQP

N_ROBOTS = 2
__all__ = ["LEGGED_TRACKING_MARGIN_M", "QP_FALLBACKS", "UNCONTROLLED_BASE_AXES", "WBCConfig", "WholeBodyController"]
class EETargets(NamedTuple):
    """Both robots' world-frame EE targets and gripper commands."""

    pos: np.ndarray  # (2, 3) [m]
    quat: np.ndarray  # (2, 4) (w, x, y, z), unit
    gripper: np.ndarray  # (2,) 0 open .. 1 closed


class TickInfo(NamedTuple):
    reactive_ms: float  # kinematics + admittance + QP, both robots
    mpc_ms: float  # both robots (0 on ticks without an MPC solve)
    mpc_success: tuple[bool, bool]
    h_min: float  # smallest barrier value seen by the MPC this tick [m²]
    internal_force_n: float  # ‖f_int‖ (forces only) while the admittance is active, else 0
    qp_failed: tuple[bool, bool]  # the tick held (QP not solved, and no relaxed fallback or it failed too)


def validate_targets(pos, quat, gripper) -> EETargets:
    """Check shapes and finiteness, normalise quaternions (non-zero norm), clip grippers to [0, 1]."""
    try:
        pos = np.asarray(pos, dtype=float)
        quat = np.asarray(quat, dtype=float)
        gripper = np.asarray(gripper, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ActionError(f"EE targets must be numeric arrays: {exc}") from exc
    if pos.shape != (N_ROBOTS, 3) or quat.shape != (N_ROBOTS, 4) or gripper.shape != (N_ROBOTS,):
        raise ActionError(
            f"EE targets need pos (2, 3), quat (2, 4), gripper (2,); got {pos.shape}, {quat.shape}, {gripper.shape}"
        )
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat)) and np.all(np.isfinite(gripper))):
        raise ActionError("EE targets contain NaN or inf; nothing was applied")
    norms = np.linalg.norm(quat, axis=1)
    if np.any(norms < 1e-6):
        raise ActionError(f"EE target quaternion with zero norm ({norms}); cannot normalise")
    return EETargets(pos.copy(), quat_normalize(quat), np.clip(gripper, 0.0, 1.0))


def base_motion_correction(jac: np.ndarray, damping: float = 1e-3) -> np.ndarray:
    """``M = J_q⁺ J_b`` (6, 6): arm rates ``−M ν_b`` cancel the EE motion a base twist ``ν_b`` causes.

    ``jac = [J_b | J_q]`` (6, 12) is the EE Jacobian over ``ν = [v_b, ω_b, q̇]``;
    ``J_q⁺ = J_qᵀ (J_q J_qᵀ + μ I)⁻¹`` is the damped pseudo-inverse (``μ = damping``). The same map
    turns a small base displacement ``δ = [δp; δθ]`` into the arm correction ``δq = −M δ``.
    """
    jq = jac[:, 6:]
    return jq.T @ np.linalg.solve(jq @ jq.T + damping * np.eye(6), jac[:, :6])


class WholeBodyController:
    """Runs both robots' WBC at 100 Hz on a :class:`DualRobotScene` (see the module docstring)."""

    def __init__(self, scene: DualRobotScene, config: WBCConfig | None = None) -> None:
        self.config = config or WBCConfig()
        cfg = self.config
        if abs(scene.config.control_dt_s - cfg.tick_dt_s) > 1e-12:
            raise ConfigError(f"scene control_dt_s={scene.config.control_dt_s} must equal {cfg.tick_dt_s=}")
        self.scene = scene
        self.kin = [RobotKinematics() for _ in range(N_ROBOTS)]
        self.qp = [VelocityQP(cfg.qp) for _ in range(N_ROBOTS)]
        self._reactive = [
            ReactiveQP(cfg.qp, cfg.ee_weight, cfg.ee_rot_weight, cfg.base_weight, cfg.posture_weight,
                       cfg.posture_gain_1_s, cfg.q_nominal_rad, cfg.base_freedom, cfg.qp_dcbf_gamma_per_tick)
            for _ in range(N_ROBOTS)
        ]
        self._deadband = np.asarray(cfg.base_cmd_deadband)
        self._zeros_23 = np.zeros((N_ROBOTS, 3))
        self._zeros_23.setflags(write=False)
        self._bmc_damping = 1e-3 * np.eye(6)  # base_motion_correction's μ I
        self._qd_limit = cfg.qp.limits.velocity_limit[6:]
        self._barrier_cfg = cfg.barrier_mpc  # built once: each replace() re-validates the MPCConfig
        self.mpc = [KinematicMPC(self._barrier_cfg) for _ in range(N_ROBOTS)]
        self.admittance = CooperativeAdmittance(cfg.admittance)
        scene.clear_substep_callbacks()
        self.locomotion = make_locomotions(scene, range(N_ROBOTS), cfg.locomotion)
        self._servo_lag_s = np.array([j.kv_nms_per_rad / j.kp_nm_per_rad for j in arx.ARM_JOINTS])
        self._q_nom = np.asarray(cfg.q_nominal_rad)
        self.obstacles: list[Obstacle] = []
        self.shared_object: str | None = None
        self.reset()

    # -- episode ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Hold the current EE poses; forget MPC warm starts and admittance offsets."""
        for loco in self.locomotion:
            loco.reset()
        for mpc in self.mpc:
            mpc.reset()
        for qp in self.qp:
            qp.reset()
        pos, quat = zip(*(self.scene.ee_pose(i) for i in range(N_ROBOTS)), strict=True)
        self._from = EETargets(np.array(pos), np.array(quat), np.zeros(N_ROBOTS))
        self._to = self._from
        self._ticks_since_waypoint = self.config.ticks_per_waypoint
        self._ff_v = self._ff_w = np.zeros((N_ROBOTS, 3))
        self._q_cmd = [self.scene.arm_q(i) for i in range(N_ROBOTS)]
        self._q_lead = [np.zeros(arx.N_ARM) for _ in range(N_ROBOTS)]
        self._adm_offset = np.zeros((N_ROBOTS, 6))
        self._base_ref = [np.zeros(3) for _ in range(N_ROBOTS)]  # (vx, vy, ψ̇) world
        self._nu_cmd = [np.zeros(12) for _ in range(N_ROBOTS)]
        self._tick = 0
        self._base_filters = [OnlineLowPass(self.config.base_cmd_cutoff_hz, self.config.tick_dt_s) for _ in range(N_ROBOTS)]
        self.shared_object = None
        self._soft_servos = True  # forces the restore below
        self._set_soft_servos(False)
        # qp_failures: QP solves (with the base band) that failed; qp_band_released: of those, solved
        # without the band; qp_relaxed: of the rest, rescued by the relaxed fallback (the others
        # held); qp_relax_violation_max: the largest row violation a rescue left.
        self.stats = {"qp_failures": 0, "qp_band_released": 0, "qp_relaxed": 0, "qp_relax_violation_max": 0.0, "mpc_failures": 0, "ticks": 0}
        self._last_info: TickInfo | None = None

    def set_targets(self, pos, quat, gripper) -> EETargets:
        """New 20 Hz waypoint for both robots (world frame). Returns what will be applied."""
        targets = validate_targets(pos, quat, gripper)
        self._from = EETargets(*self.current_target()[:2], self._to.gripper)
        self._to = targets
        self._ticks_since_waypoint = 0
        # feed-forward twist of the waypoint period: the waypoints' rate
        dt = self.config.waypoint_dt_s
        self._ff_v = (self._to.pos - self._from.pos) / dt
        self._ff_w = np.stack([quat_error_rotvec(self._to.quat[i], self._from.quat[i]) for i in range(N_ROBOTS)]) / dt
        return targets

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        if len(obstacles) > self.config.mpc.max_obstacles:
            raise ConfigError(f"{len(obstacles)} obstacles > {self.config.mpc.max_obstacles=}")
        self.obstacles = list(obstacles)

    def current_target(self) -> EETargets:
        """The interpolated target of this tick (positions linear, orientations slerp)."""
        n = self.config.ticks_per_waypoint
        alpha = min(1.0, (self._ticks_since_waypoint + 1) / n)
        pos = (1 - alpha) * self._from.pos + alpha * self._to.pos
        quat = np.stack([slerp(self._from.quat[i], self._to.quat[i], alpha) for i in range(N_ROBOTS)])
        return EETargets(pos, quat, self._to.gripper)

    # -- the loop ----------------------------------------------------------------------------
    def tick(self) -> TickInfo:
        """One 10 ms WBC tick, then one tick of physics (10 steps of 1 ms)."""
        cfg, scene = self.config, self.scene
        target = self.current_target()
        moving = self._ticks_since_waypoint < cfg.ticks_per_waypoint
        ff_v, ff_w = (self._ff_v, self._ff_w) if moving else (self._zeros_23, self._zeros_23)
        base = [scene.base_pose(i) for i in range(N_ROBOTS)]
        q_arm = [scene.arm_q(i) for i in range(N_ROBOTS)]

        # 2. proactive MPC
        mpc_ms, h_min, mpc_ok = 0.0, float("inf"), [True, True]
        if cfg.use_mpc and self._tick % cfg.mpc_period_ticks == 0:
            t0 = time.perf_counter()
            for i in range(N_ROBOTS):
                res = self._solve_mpc(i, base, q_arm, target)
                mpc_ok[i] = bool(res.success)
                h_min = min(h_min, float(res.h_min))
                if not res.success:
                    self.stats["mpc_failures"] += 1
                self._base_ref[i] = np.array([res.u0[0], res.u0[1], res.u0[5]])
            mpc_ms = (time.perf_counter() - t0) * 1e3
        elif not cfg.use_mpc:
            self._base_ref = [np.zeros(3) for _ in range(N_ROBOTS)]

        base_cmd = [self._base_filters[i].update(self._base_ref[i]) for i in range(N_ROBOTS)]
        t0 = time.perf_counter()
        # 3. cooperative admittance
        ee_now = [None, None]
        for i in range(N_ROBOTS):
            self.kin[i].update(base[i][0], base[i][1], q_arm[i])
            ee_now[i] = self.kin[i].ee_pose()
        adm_twist, f_int_norm = self._admittance(ee_now, target)
        # Yield offsets integrate the admittance twist and leak back with time constant tau
        # (an admittance with a spring: D x' + (D/tau) x = f), so sensor bias cannot drift the grasp.
        leak = cfg.tick_dt_s / (cfg.admittance_return_s if np.any(adm_twist) else 0.2)
        self._adm_offset += adm_twist * cfg.tick_dt_s - leak * self._adm_offset

        # 4. reactive QP and 5. execution
        closed_chain = self.shared_object is not None and bool(np.all(target.gripper > 0.5))
        self._set_soft_servos(closed_chain)
        qp_failed = [False, False]
        for i in range(N_ROBOTS):
            ee = ee_now[i]
            jac = self.kin[i].ee_jacobian()
            p_star = target.pos[i] + self._adm_offset[i, :3]
            err_p = p_star - ee.pos
            err_r = quat_error_rotvec(target.quat[i], ee.quat) + self._adm_offset[i, 3:]
            e_ee = np.concatenate(
                [ff_v[i] + adm_twist[i, :3] + cfg.ee_pos_gain_1_s * err_p, ff_w[i] + adm_twist[i, 3:] + cfg.ee_rot_gain_1_s * err_r]
            )
            yaw = float(quat_to_rpy(base[i][1])[2])
            problem, unbanded = self._reactive[i].problem(
                jac, e_ee, base_cmd[i], q_arm[i], yaw, base[i][0][:2], self._barrier_list(i, base))
            try:
                nu = self.qp[i].solve(problem)
            except SolverError:
                self.stats["qp_failures"] += 1
                unbanded_problem = None if unbanded is None else problem._replace(lb=unbanded.lower, ub=unbanded.upper)
                nu = self._qp_fallback(i, problem, unbanded_problem)
                qp_failed[i] = nu is None
                if nu is None:
                    nu = np.zeros(12)
            self._nu_cmd[i] = nu
            self._execute(i, nu, jac, base[i], q_arm[i], yaw, target.gripper[i], hold=qp_failed[i], closed_chain=closed_chain)
        reactive_ms = (time.perf_counter() - t0) * 1e3

        scene.step()
        self._ticks_since_waypoint += 1
        self._tick += 1
        self.stats["ticks"] += 1
        info = TickInfo(reactive_ms, mpc_ms, (mpc_ok[0], mpc_ok[1]), h_min, f_int_norm, (qp_failed[0], qp_failed[1]))
        self._last_info = info
        return info

    def run_waypoint(self) -> list[TickInfo]:
        """Run the ticks of one waypoint period (5 ticks = 50 ms)."""
        return [self.tick() for _ in range(self.config.ticks_per_waypoint)]

    # -- pieces ------------------------------------------------------------------------------
    def _solve_mpc(self, i: int, base, q_arm, target: EETargets):
        mpc = self.mpc[i]
        n = mpc.horizon
        pos_b, quat_b = base[i]
        x0 = np.concatenate([pos_b, quat_to_rpy(quat_b), q_arm[i]])
        ref = np.tile(np.concatenate([target.pos[i] + self._adm_offset[i, :3], target.quat[i]]), (n + 1, 1))
        j = 1 - i
        partner_p = base[j][0][:2]
        partner_v = self.scene.base_twist(j)[0][:2]
        t = np.arange(n + 1)[:, None] * self.config.mpc.dt_s
        partner = partner_p[None, :] + t * partner_v[None, :]
        return mpc.solve(x0, ref, partner, self.obstacles)

    def _qp_fallback(self, i: int, problem, unbanded_problem=None) -> np.ndarray | None:
        """ν for a tick whose banded QP ``problem`` failed (None: hold this tick).

        First ``unbanded_problem`` (the same QP without the base band; None without a band),
        then the row-relaxed ``problem`` with ``qp_fallback="relax"``.
        """
        if unbanded_problem is not None:
            try:
                nu = self.qp[i].solve(unbanded_problem)
            except SolverError:
                pass
            else:
                self.stats["qp_band_released"] += 1
                return nu
        if self.config.qp_fallback != "relax":
            return None
        try:
            nu, violation = self.qp[i].solve_relaxed(problem)
        except SolverError:
            return None
        self.stats["qp_relaxed"] += 1
        self.stats["qp_relax_violation_max"] = max(self.stats["qp_relax_violation_max"], violation)
        return nu

    def _barrier_list(self, i: int, base) -> list[tuple[np.ndarray, float]]:
        """(centre (2,), radius [m]) circles this robot's base must stay out of."""
        m = self._barrier_cfg
        rho = m.robot_radius_m + m.margin_m
        return [(base[1 - i][0][:2], m.partner_radius_m + rho), *(keep_out_circle(ob, rho) for ob in self.obstacles)]

    def wrist_wrench_world(self, i: int) -> np.ndarray:
        """Gravity-compensated wrench (6,) the held object exerts on gripper ``i`` (world, about the F/T site).

        MuJoCo's force/torque sensor reports what link 6 exerts on the gripper subtree; the
        compensation expects what the tool side exerts on the arm, hence the sign flip.
        """
        f, tau = self.scene.wrist_wrench_sensor(i)
        _, rot = self.scene.ft_frame(i)
        h = self.scene.robots[i]
        com_world = self.scene.data.subtree_com[h.gripper_body] - self.scene.data.site_xpos[h.ft_site]
        return gravity_compensated_wrench(-f, -tau, rot, self.scene.gripper_subtree_mass(i), rot.T @ com_world)

    def _admittance(self, ee_now, target: EETargets) -> tuple[np.ndarray, float]:
        both = (
            self.shared_object is not None
            and bool(np.all(target.gripper > 0.5))
            and self.config.admittance.enabled
        )
        if not both:
            return self.admittance.idle(), 0.0
        obj_pos, _ = self.scene.prop_pose(self.shared_object)
        wrenches = np.stack([self.wrist_wrench_world(i) for i in range(N_ROBOTS)])
        ft_pos = np.stack([self.scene.ft_frame(i)[0] for i in range(N_ROBOTS)])
        twist = self.admittance.update(ft_pos, obj_pos, wrenches, True)
        f_int = self.admittance.last_internal_wrench
        return twist, float(np.linalg.norm(f_int[:, :3]))

    def internal_force_now(self) -> float:
        """‖f_int‖ (forces only) for the shared object, measured even when the admittance is off."""
        if self.shared_object is None:
            return 0.0
        from hclm_lerobot.wbc.admittance import grasp_matrix, internal_wrench

        obj_pos, _ = self.scene.prop_pose(self.shared_object)
        ft_pos = np.stack([self.scene.ft_frame(i)[0] for i in range(N_ROBOTS)])
        wrenches = np.stack([self.wrist_wrench_world(i) for i in range(N_ROBOTS)])
        f_int = internal_wrench(grasp_matrix(ft_pos - obj_pos), wrenches.reshape(-1)).reshape(N_ROBOTS, 6)
        return float(np.linalg.norm(f_int[:, :3]))

    def _set_soft_servos(self, soft: bool) -> None:
        """Arm servos at the closed-chain gains (``soft``) or the nominal ones; acts on changes only."""
        cfg = self.config
        if soft == self._soft_servos or (cfg.closed_chain_servo_kp_scale == 1.0 and cfg.closed_chain_servo_kv_scale == 1.0):
            self._soft_servos = soft
            return
        kp, kv = (cfg.closed_chain_servo_kp_scale, cfg.closed_chain_servo_kv_scale) if soft else (1.0, 1.0)
        for i in range(N_ROBOTS):
            self.scene.set_arm_servo_scale(i, kp, kv)
        self._soft_servos = soft

    def _execute(self, i: int, nu: np.ndarray, jac: np.ndarray, base, q_arm: np.ndarray, yaw: float, gripper: float,
                 hold: bool, closed_chain: bool = False) -> None:
        cfg, scene = self.config, self.scene
        quat_b = base[1]
        qd = nu[6:].copy()
        if hold:
            self.locomotion[i].set_twist(np.zeros(3))
            self._q_lead[i] = np.zeros(arx.N_ARM)
        else:
            if cfg.compensate_base_motion:
                v_meas, w_body = scene.base_twist(i)
                w_meas = quat_to_matrix(quat_b) @ w_body
                d_base = np.concatenate([v_meas, w_meas]) - nu[:6]
                jq = jac[:, 6:]  # base_motion_correction(jac), with its μ I built once
                qd -= (jq.T @ np.linalg.solve(jq @ jq.T + self._bmc_damping, jac[:, :6])) @ d_base
            limit = self._qd_limit
            qd = np.minimum(np.maximum(qd, -limit), limit)  # np.clip's values, at less cost
            q_cmd = self._q_cmd[i] + qd * cfg.tick_dt_s
            self._q_cmd[i] = np.minimum(np.maximum(q_cmd, q_arm - cfg.arm_leash_rad), q_arm + cfg.arm_leash_rad)
            if cfg.servo_velocity_lead and not closed_chain:
                self._q_lead[i] = self._servo_lag_s * qd
            else:
                self._q_lead[i] = np.zeros(arx.N_ARM)
            c, s = np.cos(yaw), np.sin(yaw)
            vx, vy = nu[0], nu[1]
            twist = np.array([c * vx + s * vy, -s * vx + c * vy, nu[5]])
            twist = np.where(np.abs(twist) < self._deadband, 0.0, twist)
            self.locomotion[i].set_twist(twist)
        scene.set_arm_targets(i, self._q_cmd[i] + self._q_lead[i])
        scene.set_gripper(i, gripper)
