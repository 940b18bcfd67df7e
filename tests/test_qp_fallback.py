"""What the controller does on a tick whose velocity QP cannot be solved (WBCConfig.qp_fallback)."""

from __future__ import annotations

import numpy as np
import pytest

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.tasks.session import Session, SessionConfig
from hclm_lerobot.wbc.controller import WBCConfig
from hclm_lerobot.wbc.barriers import CircleObstacle


def _run_inside_an_obstacle(fallback: str, steps: int = 6):
    """Robot 0 starts 5 cm from the centre of a 0.25 m obstacle: the one-tick barrier row asks for
    more speed away from it than the limits allow, so the QP is infeasible on the first ticks."""
    session = Session(SessionConfig(task="carrying", locomotion="ideal", render_cameras=False,
                                    wbc=WBCConfig(qp_fallback=fallback, use_mpc=False)))
    try:
        obs = session.reset(0)
        base0 = session.scene.base_pose(0)[0][:2].copy()
        centre = base0 + np.array([0.05, 0.0])
        session.controller.set_obstacles([CircleObstacle(tuple(centre), 0.25)])
        held = 0
        for _ in range(steps):
            session.step(obs.ee_pos, obs.ee_quat, np.zeros(2))
            held += int(session.controller._last_info.qp_failed[0])
        moved = float(np.linalg.norm(session.scene.base_pose(0)[0][:2] - centre) - 0.05)
        return dict(session.controller.stats), held, moved
    finally:
        session.close()


def test_relaxed_fallback_moves_out_where_the_hold_stays():
    stats_hold, held_hold, moved_hold = _run_inside_an_obstacle("hold")
    stats_relax, held_relax, moved_relax = _run_inside_an_obstacle("relax")
    assert stats_hold["qp_failures"] > 0 and stats_hold["qp_relaxed"] == 0 and held_hold > 0
    assert stats_relax["qp_failures"] > 0 and stats_relax["qp_relaxed"] == stats_relax["qp_failures"]
    assert held_relax == 0 and stats_relax["qp_relax_violation_max"] > 0.0
    # the relaxed ticks back the base away from the obstacle's centre; the held ones leave it in place
    assert moved_relax > moved_hold + 0.01, (moved_relax, moved_hold)


def test_unknown_fallback_is_a_config_error():
    with pytest.raises(ConfigError, match="qp_fallback"):
        WBCConfig(qp_fallback="ignore")


def _run_near_an_obstacle(escape_speed_m_s: float = 0.25, steps: int = 6):
    """Robot 0 starts inside the barrier circle of an obstacle behind it, at the distance where the
    one-tick DCBF row ``2 dᵀv Δt >= γ (R² − |d|²)`` asks for ``escape_speed_m_s`` away from it: more
    than the ±0.05 m/s base band around the (zero) reference allows, less than the 0.6 m/s limit."""
    cfg = WBCConfig(use_mpc=False)
    session = Session(SessionConfig(task="carrying", locomotion="ideal", render_cameras=False, wbc=cfg))
    try:
        obs = session.reset(0)
        ctrl = session.controller
        pos, quat = session.scene.base_pose(0)
        yaw = 2.0 * np.arctan2(quat[3], quat[0])
        heading = np.array([np.cos(yaw), np.sin(yaw)])
        radius = 0.2
        ctrl.set_obstacles([CircleObstacle((0.0, 0.0), radius)])
        (_, big_r), = [b for b in ctrl._barrier_list(0, [session.scene.base_pose(0), session.scene.base_pose(1)])
                       if np.allclose(b[0], 0.0)]
        # |v| = γ (R² − d²) / (2 d Δt)  ->  d² + (2 Δt |v| / γ) d − R² = 0
        k = 2.0 * cfg.tick_dt_s * escape_speed_m_s / cfg.qp_dcbf_gamma_per_tick
        d = (-k + np.sqrt(k * k + 4.0 * big_r**2)) / 2.0
        centre = pos[:2] - d * heading  # behind the robot: the escape is straight ahead
        ctrl.set_obstacles([CircleObstacle(tuple(centre), radius)])
        held = 0
        for _ in range(steps):
            session.step(obs.ee_pos, obs.ee_quat, np.zeros(2))
            held += int(ctrl._last_info.qp_failed[0])
        moved = float(np.linalg.norm(session.scene.base_pose(0)[0][:2] - centre) - d)
        return dict(ctrl.stats), held, moved, d, big_r
    finally:
        session.close()


def test_band_release_obeys_the_barrier_where_the_band_would_hold():
    cfg = WBCConfig()
    steps = 6
    stats, held, moved, d, big_r = _run_near_an_obstacle(steps=steps)
    assert 0.0 < d < big_r  # inside the barrier circle, the row asks for 0.25 m/s > the 0.05 m/s band
    # the banded QP is infeasible; every failed banded tick is solved without the band, nothing
    # holds, and the base leaves the circle's centre faster than the band would let it
    assert stats["qp_failures"] > 0 and stats["qp_band_released"] == stats["qp_failures"] and held == 0
    band_reach_m = cfg.base_freedom[0] * steps * cfg.waypoint_dt_s
    assert moved > band_reach_m + 0.01, (moved, band_reach_m)
