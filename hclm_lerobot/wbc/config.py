"""Settings of the whole-body controller (:class:`WBCConfig`), used by :mod:`hclm_lerobot.wbc.controller`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.sim import arx5_params as arx
from hclm_lerobot.wbc.admittance import AdmittanceConfig
from hclm_lerobot.wbc.locomotion import LocomotionConfig, LocomotionMode
from hclm_lerobot.wbc.mpc_model import MPCConfig
from hclm_lerobot.wbc.qp import VelocityQPConfig

QP_FALLBACKS: tuple[str, ...] = ("hold", "relax")  # WBCConfig.qp_fallback
# Barrier tube on the legs [m]: the bundled walking policy's base stays within this of the
# commanded path while detouring (docs/RESULTS.md §5: 1.4 cm measured into a 5 cm margin without it).
LEGGED_TRACKING_MARGIN_M = 0.03


@dataclass(frozen=True)
class WBCConfig:
    """Gains and rates of the whole-body controller."""

    tick_dt_s: float = 0.01
    waypoint_dt_s: float = 0.05
    mpc_period_ticks: int = 2
    use_mpc: bool = True
    ee_pos_gain_1_s: float = 4.0
    ee_rot_gain_1_s: float = 3.0
    ee_weight: float = 10.0
    ee_rot_weight: float = 2.0
    base_weight: float = 1.0
    posture_weight: float = 0.02
    posture_gain_1_s: float = 1.0
    q_nominal_rad: tuple[float, ...] = field(default_factory=lambda: tuple(arx.Q_NOMINAL.tolist()))
    arm_leash_rad: float = 0.15
    # Feed the measured base twist, less the commanded one, forward through J_q⁺ (base_motion_correction).
    compensate_base_motion: bool = True
    # Lead the position servos by their damping lag: target = q_cmd + (k_v / k_p) q̇_cmd. While both
    # grippers hold the shared object the lead is off: through the closed chain it turns every
    # force-driven rate (admittance yield, feedback) into an immediate position step that the
    # partner feels as force (measured with unit servo scales: ‖f_int‖ oscillating at 20–90 N in carrying).
    servo_velocity_lead: bool = True
    # Joint impedance while both grippers hold the shared object: the arm servos' k_p and k_v are
    # scaled by these (1: the nominal stiff servos). The two trunks vibrate at the trot's footfall
    # rate (~4.7 Hz, 1–2 mm) and the stiff chain turns that into internal force through the
    # servos' dynamic stiffness |k_p + i ω k_v| (k_v ω > k_p there: the damping scale matters as
    # much as the stiffness). Both scaled together keep the chain's damping ratio; the EE task's
    # feedback still integrates the static error away (q_cmd is an integrator, so the rod's weight
    # is held). docs/RESULTS.md §6: legged carrying 30–44 N -> 9–12 N peak with the admittance
    # below, EE tracking as with the stiff chain (× 0.03 gives 7–9 N but 1.5 cm median tracking error).
    closed_chain_servo_kp_scale: float = 0.2
    closed_chain_servo_kv_scale: float = 0.2
    qp_dcbf_gamma_per_tick: float = 0.05
    # The MPC's base reference is low-passed [Hz]; the twist sent to the legs has a deadband
    # (vx, vy [m/s], ωz [rad/s]) so a robot doing fine manipulation stands instead of stepping.
    base_cmd_cutoff_hz: float = 2.0
    base_cmd_deadband: tuple[float, float, float] = (0.03, 0.03, 0.05)
    # Half-width of the band (vx, vy [m/s], ωz [rad/s]) around the filtered MPC reference in which
    # the QP may choose the base twist; None lets the QP move the base freely.
    base_freedom: tuple[float, float, float] | None = (0.05, 0.05, 0.1)
    # A tick whose velocity QP with the base band is infeasible is first solved again without the
    # band (velocity limits, heading and barrier rows kept): the band is a tracking preference, the
    # barrier a safety row, and where they conflict the barrier wins. They conflict when the base is
    # inside a keep-out circle (h < 0, the legs lag the commanded base): the QP's one-tick DCBF asks
    # for ḣ >= γ_qp|h|/Δt = 5|h| /s, the MPC (same circle) plans the slower exit γ|h|/dt_mpc = 3|h| /s,
    # low-passed at base_cmd_cutoff_hz, and a ±0.05 m/s band cannot cover the difference.
    # Only if that fails too does ``qp_fallback`` apply.
    # What a tick whose velocity QP is not solved (infeasible rows) executes: "hold" (zero base
    # twist, arm targets kept) or "relax" (the QP with its rows softened by slacks, always feasible:
    # VelocityQP.solve_relaxed; a hold only if that fails too).
    qp_fallback: str = "hold"
    qp: VelocityQPConfig = field(default_factory=VelocityQPConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    # Yield 1/D = 1/30 m/(N·s) beyond a 1 N deadband: with the soft chain the faster yield does not
    # ring (with unit servo scales it does: D = 30 peaked at 35 N, D = 100 at 30 N).
    admittance: AdmittanceConfig = field(default_factory=lambda: AdmittanceConfig(damping_n_s_per_m=30.0, deadband_n=1.0))
    admittance_return_s: float = 5.0  # time constant of the yield offsets' return [s]
    locomotion: LocomotionConfig = field(default_factory=LocomotionConfig)
    # Tube of the obstacle barriers [m]: the MPC and the QP plan the *commanded* base motion, which
    # the legs follow only within a tracking error e (walking-policy lag, gait sway). Inflating each
    # obstacle's keep-out circle by δ >= sup‖e‖ keeps the true base outside the nominal circle
    # (‖p − c‖ >= ‖p_cmd − c‖ − ‖e‖ >= r + δ − ‖e‖ >= r). None: LEGGED_TRACKING_MARGIN_M on the
    # legs, 0 with ideal bases (which follow the twist exactly).
    base_tracking_margin_m: float | None = None

    def __post_init__(self) -> None:
        ratio = self.waypoint_dt_s / self.tick_dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(f"{self.waypoint_dt_s=} must be a whole multiple of {self.tick_dt_s=}")
        if self.mpc_period_ticks < 1:
            raise ConfigError(f"{self.mpc_period_ticks=} must be >= 1")
        if abs(self.qp.dt_s - self.tick_dt_s) > 1e-12:
            raise ConfigError(f"{self.qp.dt_s=} must equal {self.tick_dt_s=}")
        if not 0 < self.qp_dcbf_gamma_per_tick <= 1:
            raise ConfigError(f"{self.qp_dcbf_gamma_per_tick=} must be in (0, 1]")
        if self.base_tracking_margin_m is not None and not (
            math.isfinite(self.base_tracking_margin_m) and self.base_tracking_margin_m >= 0
        ):
            raise ConfigError(f"{self.base_tracking_margin_m=} must be finite and >= 0 (or None)")
        if self.qp_fallback not in QP_FALLBACKS:
            raise ConfigError(f"{self.qp_fallback=} must be one of {QP_FALLBACKS}")
        for name in ("closed_chain_servo_kp_scale", "closed_chain_servo_kv_scale"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ConfigError(f"{name}={getattr(self, name)!r} must lie in (0, 1]")
        for name in ("ee_pos_gain_1_s", "ee_rot_gain_1_s", "ee_weight", "base_weight", "arm_leash_rad"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name}={getattr(self, name)!r} must be > 0")

    @property
    def ticks_per_waypoint(self) -> int:
        return round(self.waypoint_dt_s / self.tick_dt_s)

    @property
    def tracking_margin_m(self) -> float:
        """The barrier tube δ in use [m] (``base_tracking_margin_m`` resolved for the locomotion mode)."""
        if self.base_tracking_margin_m is not None:
            return float(self.base_tracking_margin_m)
        return LEGGED_TRACKING_MARGIN_M if self.locomotion.mode is LocomotionMode.LEGGED else 0.0

    @property
    def barrier_mpc(self) -> MPCConfig:
        """``mpc`` with the obstacles' safety margin widened by the tube: what the MPC and the QP
        barriers use. The partner's keep-out distance stays ``robot + partner + margin`` (the
        partner radius gives the tube back): both bases are measured, and the handover needs their
        reach (with the tube on it too, the exchange's peak internal force rose from 9.7 to 19.6 N)."""
        tube = self.tracking_margin_m
        return replace(self.mpc, margin_m=self.mpc.margin_m + tube,
                       partner_radius_m=max(self.mpc.partner_radius_m - tube, 0.0))
