"""Arm compensation of base motion on the legged robots: the math and the measured effect."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest

from hclm_lerobot.geometry import quat_error_rotvec, quat_from_rotvec, quat_mul, quat_normalize
from hclm_lerobot.sim import arx5_params as arx
from hclm_lerobot.wbc.controller import WBCConfig, base_motion_correction
from hclm_lerobot.wbc.kinematics import RobotKinematics


def _ee_after(kin, pos, quat, q):
    kin.update(pos, quat, q)
    ee = kin.ee_pose()
    return ee.pos.copy(), ee.quat.copy()


@pytest.mark.parametrize("seed", range(5))
def test_correction_cancels_a_small_base_displacement_to_first_order(seed):
    """EE(base ⊕ δ, q − M δ) = EE(base, q) + O(δ²), checked by PlaCo's forward kinematics."""
    rng = np.random.default_rng(seed)
    kin = RobotKinematics()
    pos = rng.uniform(-1, 1, 3) + [0, 0, 0.3]
    quat = quat_normalize(rng.normal(size=4))
    q = arx.Q_NOMINAL + rng.uniform(-0.3, 0.3, arx.N_ARM)
    q = np.clip(q, arx.Q_LOWER + 0.2, arx.Q_UPPER - 0.2)
    kin.update(pos, quat, q)
    jac = kin.ee_jacobian()
    p0, r0 = _ee_after(kin, pos, quat, q)
    delta = np.concatenate([rng.normal(size=3) * 2e-3, rng.normal(size=3) * 4e-3])
    moved_pos, moved_quat = pos + delta[:3], quat_mul(quat_from_rotvec(delta[3:]), quat)
    p_raw, r_raw = _ee_after(kin, moved_pos, moved_quat, q)
    p_fix, r_fix = _ee_after(kin, moved_pos, moved_quat, q - base_motion_correction(jac) @ delta)
    raw = np.linalg.norm(np.concatenate([p_raw - p0, quat_error_rotvec(r_raw, r0)]))
    fixed = np.linalg.norm(np.concatenate([p_fix - p0, quat_error_rotvec(r_fix, r0)]))
    assert raw > 1e-3
    assert fixed < 0.03 * raw


def _hold(wbc: WBCConfig, force_n: float = 0.0, settle_s: float = 1.0, after_s: float = 2.0) -> tuple[float, float]:
    """Robot A on its legs holds its EE pose; a lateral push at ``settle_s``: peak EE/base deviation [m]."""
    from hclm_lerobot.tasks.perturbations import LateralPush
    from hclm_lerobot.tasks.session import Session, SessionConfig

    session = Session(SessionConfig(task="carrying", locomotion="legged", render_cameras=False, wbc=wbc))
    obs = session.reset(0, perturbations=[LateralPush(0, force_n, 0.2, settle_s)] if force_n else [])
    pos, quat = obs.ee_pos.copy(), obs.ee_quat.copy()
    ee, base = [], []
    try:
        while session.time_s < settle_s + after_s:
            session.step(pos, quat, np.zeros(2))
            if session.time_s >= settle_s:
                o = session.observe(render=False)
                ee.append(o.ee_pos[0].copy())
                base.append(o.base_pos[0, :2].copy())
        assert not session.scene.fallen(0)
    finally:
        session.close()
    ee, base = np.array(ee), np.array(base)
    return float(np.linalg.norm(ee - ee[0], axis=1).max()), float(np.linalg.norm(base - base[0], axis=1).max())


def test_servo_lead_removes_most_of_the_standing_ee_sway():
    """The k_v/k_p lead on the arm servos: the standing gait sways the held EE by under 5 mm, less than half the sway without it."""
    with_lead, _ = _hold(WBCConfig(servo_velocity_lead=True))
    without, _ = _hold(WBCConfig(servo_velocity_lead=False))
    assert with_lead < 0.005
    assert with_lead < 0.5 * without


def test_a_100n_push_moves_the_base_several_cm_and_the_ee_under_2cm():
    """100 N for 0.2 s on a standing robot holding a fixed EE target."""
    ee_dev, base_dev = _hold(WBCConfig(), force_n=100.0, after_s=2.5)
    assert base_dev > 0.04
    assert ee_dev < 0.02


@functools.lru_cache(maxsize=None)
def _carry_internal_force_p95(wbc: WBCConfig) -> float:
    """p95 of ‖f_int‖ [N] while both grippers hold the rod (ideal bases, expert, no perturbation)."""
    from hclm_lerobot.tasks.session import Session, SessionConfig

    session = Session(SessionConfig(task="carrying", locomotion="ideal", render_cameras=False, wbc=wbc))
    session.reset(0)
    forces = []
    try:
        while not session.outcome.done:
            act = session.expert_action()
            session.step(act.pos, act.quat, act.gripper)
            if session.controller.shared_object is not None and np.all(act.gripper > 0.5):
                forces.append(session.controller.internal_force_now())
        assert session.outcome.success
    finally:
        session.close()
    assert len(forces) > 100
    return float(np.percentile(forces, 95))


def test_the_compliant_chain_carries_less_internal_force_than_unit_servo_scales():
    """Ideal bases, no perturbation: the default soft closed chain (servo scales 0.2, admittance
    D = 30 N·s/m beyond 1 N) has a lower p95 internal force than nominal servos in the chain with a
    slower, wider admittance (scales 1, D = 100 N·s/m beyond 2 N)."""
    default = WBCConfig()
    stiff = replace(default, closed_chain_servo_kp_scale=1.0, closed_chain_servo_kv_scale=1.0,
                    admittance=replace(default.admittance, damping_n_s_per_m=100.0, deadband_n=2.0))
    assert _carry_internal_force_p95(default) < _carry_internal_force_p95(stiff)
