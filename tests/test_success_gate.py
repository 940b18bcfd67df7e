"""The success gate of non-expert episodes (hclm_lerobot.tasks.session, module docstring).

A policy never advances the scripted expert, so its episodes cannot wait for the expert's schedule:
they succeed once the task's success test has held for POLICY_SUCCESS_HOLD_S. Checked by replaying
an expert episode's own waypoints open loop (ideal bases, so the replay is the same physics).
"""

from __future__ import annotations

import numpy as np
import pytest

from hclm_lerobot.tasks.session import POLICY_SUCCESS_HOLD_S, Session, SessionConfig


@pytest.fixture(scope="module")
def carrying():
    session = Session(SessionConfig(task="carrying", locomotion="ideal", render_cameras=False))
    session.reset(3)
    waypoints = []
    while not session.outcome.done:
        t = session.expert_action()
        waypoints.append((t.pos.copy(), t.quat.copy(), t.gripper.copy()))
        session.step(t.pos, t.quat, t.gripper)
    assert session.outcome.success, session.outcome
    yield session, waypoints, session.time_s
    session.close()


def test_replayed_expert_waypoints_succeed_after_the_hold(carrying):
    session, waypoints, expert_end_s = carrying
    session.reset(3)
    first_true = None
    for k, (pos, quat, grip) in enumerate(waypoints + [waypoints[-1]] * int(3 * POLICY_SUCCESS_HOLD_S / 0.05)):
        session.step(pos, quat, grip)
        assert not session.expert_driven
        if first_true is None and session.scenario.success(session.scene, session.layout, True):
            first_true = session.time_s
        if session.outcome.done:
            break
    assert session.outcome.success, session.outcome
    assert first_true is not None
    # Not before the success test has held for the hold time, and not much later either.
    assert session.time_s - first_true == pytest.approx(POLICY_SUCCESS_HOLD_S, abs=0.051)
    assert session.time_s <= expert_end_s + POLICY_SUCCESS_HOLD_S + 0.05


def test_holding_still_is_a_timeout_not_a_success(carrying):
    session, _, _ = carrying
    obs = session.reset(3)
    steps = 0
    while not session.outcome.done and steps < 20:
        session.step(obs.ee_pos, obs.ee_quat, np.zeros(2))
        steps += 1
    assert not session.outcome.done  # nothing happened yet, so nothing is decided
    session.time_limit_s = session.time_s + 0.1  # end the episode soon
    for _ in range(3):
        session.step(obs.ee_pos, obs.ee_quat, np.zeros(2))
    assert session.outcome.done and not session.outcome.success and session.outcome.reason == "timeout"
