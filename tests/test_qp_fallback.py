"""What the controller does on a tick whose velocity QP cannot be solved (WBCConfig.qp_fallback)."""

from __future__ import annotations

import numpy as np
import pytest

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.tasks.session import Session, SessionConfig
from hclm_lerobot.wbc.controller import WBCConfig
from hclm_lerobot.wbc.mpc import CircleObstacle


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
