"""Demonstration noise (DART; hclm_lerobot.tasks.session, module docstring).

The executed target is ``p* + w n``, the returned (recorded) one is the expert's ``p*``; ``n`` is an
Ornstein–Uhlenbeck process with per-axis std σ; ``w`` fades the noise out before a grasp closes.
"""

from __future__ import annotations

import numpy as np
import pytest

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.tasks.base import ExpertContext, Pose, ScriptedExpert, Segment
from hclm_lerobot.tasks.session import Session, SessionConfig, ou_step


def test_ou_step_has_the_stated_stationary_std_and_correlation():
    """500 independent processes (rows of robots stacked) for 220 steps, the first 120 (12 tau) dropped."""
    sigma, dt, tau = 0.01, 0.05, 0.5
    rng = np.random.default_rng(0)
    n = np.zeros((500, 2, 3))
    xs = []
    for _ in range(220):
        n = ou_step(n, rng.standard_normal(n.shape), sigma, dt, tau)
        xs.append(n.copy())
    x = np.array(xs[120:]).reshape(100, 500, 6)  # (time, process, axis)
    # The 2 sqrt(3) sigma norm cap trims the tails a little: std within 5 % of sigma.
    assert np.std(x, axis=(0, 1)) == pytest.approx(np.full(6, sigma), rel=0.05)
    lag1 = np.mean([np.corrcoef(x[:-1, :, j].ravel(), x[1:, :, j].ravel())[0, 1] for j in range(6)])
    assert lag1 == pytest.approx(np.exp(-dt / tau), abs=0.01)
    assert np.linalg.norm(np.array(xs), axis=-1).max() <= 2 * np.sqrt(3) * sigma + 1e-12


def _ctx() -> ExpertContext:
    pose = Pose(np.zeros(3), np.array([1.0, 0, 0, 0]))
    return ExpertContext(0.0, (pose, pose), (pose, pose), {}, None)


def test_exploration_weight_fades_before_a_grasp_and_is_zero_while_holding():
    hold = lambda c: c.prev  # noqa: E731
    # robot 1 approaches (1 s), grasps, closes, releases; robot 2 closes at the end only.
    expert = ScriptedExpert(
        [Segment("approach", 1.0, hold, (0.0, 0.0)), Segment("grasp", 1.0, hold, (0.0, 0.0)),
         Segment("close", 0.5, hold, (1.0, 0.0)), Segment("release", 0.5, hold, (0.0, 0.0)),
         Segment("retreat", 0.5, hold, (0.0, 0.0)), Segment("b_close", 0.5, hold, (0.0, 1.0))],
        waypoint_dt_s=0.1,
    )
    weights = []
    while not expert.finished:
        expert.act(_ctx())
        weights.append(expert.exploration_weight.copy())
    w = np.array(weights)
    # approach: the next segment keeps both open -> 1; grasp: robot 1's next segment closes -> 1 - t/T.
    np.testing.assert_allclose(w[:10, 0], 1.0)
    np.testing.assert_allclose(w[10:20, 0], 1.0 - np.arange(10) / 10.0, atol=1e-9)
    np.testing.assert_allclose(w[20:, 0], 0.0)  # closed, then after its last grasp: no noise
    np.testing.assert_allclose(w[:30, 1], 1.0)  # robot 2 closes only in b_close: full noise before ...
    np.testing.assert_allclose(w[30:35, 1], 1.0 - np.arange(5) / 5.0, atol=1e-9)  # ... fading in retreat
    np.testing.assert_allclose(w[35:, 1], 0.0)


@pytest.fixture(scope="module")
def noisy_session():
    session = Session(SessionConfig(task="carrying", locomotion="ideal", render_cameras=False, demo_noise_m=0.02))
    yield session
    session.close()


def test_expert_episode_executes_noise_but_returns_the_clean_target(noisy_session):
    session = noisy_session
    session.reset(5)
    offsets = []
    for _ in range(40):
        t = session.expert_action()
        applied = session.step(t.pos, t.quat, t.gripper)
        np.testing.assert_allclose(applied.pos, t.pos, atol=1e-12)  # the label is the expert's
        offsets.append(session.controller._to.pos - t.pos)  # what the WBC was told to track
    off = np.array(offsets)
    assert np.abs(off).max() > 0.005  # noise is executed ...
    assert np.linalg.norm(off, axis=-1).max() <= 2 * np.sqrt(3) * 0.02 + 1e-9  # ... within the cap
    # Same seed, same noise; layouts come from another generator, so they are unchanged.
    layout = session.layout
    session.reset(5)
    t = session.expert_action()
    session.step(t.pos, t.quat, t.gripper)
    np.testing.assert_allclose(session.controller._to.pos - t.pos, offsets[0], atol=1e-12)
    assert session.layout.base_xy_yaw == layout.base_xy_yaw


def test_no_noise_when_a_policy_drives(noisy_session):
    session = noisy_session
    obs = session.reset(5)
    for _ in range(5):
        session.step(obs.ee_pos, obs.ee_quat, np.zeros(2))
        np.testing.assert_allclose(session.controller._to.pos, obs.ee_pos, atol=1e-12)


@pytest.mark.parametrize("bad", [-0.01, float("nan"), 0.5])
def test_bad_noise_level_is_a_config_error(bad):
    with pytest.raises(ConfigError):
        SessionConfig(task="carrying", demo_noise_m=bad)
