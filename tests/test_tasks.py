"""Scenarios through the real simulation and whole-body controller: success and failure reasons."""

import numpy as np
import pytest

from hclm_lerobot.errors import ActionError, ConfigError
from hclm_lerobot.tasks.base import Orientation, PlanarTransform, min_jerk, sample_transform
from hclm_lerobot.tasks.registry import SCENARIOS, make_scenario
from hclm_lerobot.tasks.session import Session, SessionConfig, run_expert_episode


@pytest.mark.parametrize("task", ["handover_kitchen", "carrying", "packing"])
def test_expert_episode_succeeds(task):
    """A seeded scripted-expert episode (ideal locomotion) ends in success with no failure reason."""
    session = Session(SessionConfig(task=task, locomotion="ideal", render_cameras=False))
    outcome = run_expert_episode(session, seed=11)
    assert outcome.done and outcome.success and outcome.reason is None, outcome
    assert session.time_s < session.time_limit_s
    session.close()


def test_layout_is_seeded_and_arbitrary_moves_everything():
    """Same seed, same layout; 'arbitrary' applies one global rigid transform to robots, tables and props."""
    sc = make_scenario("handover_warehouse")
    a = sc.sample_layout(np.random.default_rng(3), Orientation.NOMINAL)
    b = sc.sample_layout(np.random.default_rng(3), Orientation.NOMINAL)
    assert a.base_xy_yaw == b.base_xy_yaw and np.allclose(a.props["bottle"].pos, b.props["bottle"].pos)
    rng = np.random.default_rng(5)
    g = sample_transform(np.random.default_rng(5), Orientation.ARBITRARY)
    c = sc.sample_layout(rng, Orientation.ARBITRARY)
    # Undo g on the arbitrary layout: distances between all placed things equal the nominal ones.
    pts = lambda lay: np.array([*[p[:2] for p in lay.base_xy_yaw], *[t[:2] for t in lay.tables.values()], lay.props["bottle"].pos[:2]])  # noqa: E731
    d_nom = np.linalg.norm(pts(a)[:, None] - pts(a)[None], axis=-1)
    d_arb = np.linalg.norm(pts(c)[:, None] - pts(c)[None], axis=-1)
    assert np.abs(d_nom - d_arb).max() < 0.25  # same layout up to the nominal jitter
    assert g.yaw_rad != 0.0 and c.transform.yaw_rad == pytest.approx(g.yaw_rad)


def test_planar_transform_is_rigid():
    g = PlanarTransform(0.7, (1.0, -2.0))
    p, q = np.array([0.3, -0.4, 0.5]), np.array([-1.2, 0.8, 0.1])
    assert np.linalg.norm(g.point(p) - g.point(q)) == pytest.approx(np.linalg.norm(p - q))
    assert g.point(p)[2] == p[2]


def test_min_jerk_profile():
    assert min_jerk(0.0) == 0.0 and min_jerk(1.0) == 1.0 and min_jerk(0.5) == pytest.approx(0.5)
    assert min_jerk(2.0) == 1.0


def test_unknown_task_and_bad_arguments_raise():
    with pytest.raises(ConfigError, match="unknown task"):
        make_scenario("juggling")
    with pytest.raises(ConfigError):
        SessionConfig(task="carrying", orientation="sideways")
    with pytest.raises(ConfigError):
        SessionConfig(task="carrying", locomotion="wheels")
    assert set(SCENARIOS) == {"handover_kitchen", "handover_warehouse", "carrying", "packing"}


@pytest.fixture(scope="module")
def carrying_session():
    s = Session(SessionConfig(task="carrying", locomotion="ideal", render_cameras=False))
    yield s
    s.close()


def test_drop_is_reported(carrying_session):
    """Both grippers opening while the rod is carried away from the table drops it: reason 'drop'."""
    s = carrying_session
    s.reset(2)
    while s.expert.segment.name != "carry":
        act = s.expert_action()
        s.step(act.pos, act.quat, act.gripper)
    for _ in range(80):  # carried well clear of the table
        act = s.expert_action()
        s.step(act.pos, act.quat, act.gripper)
    pos, quat = s.observe(render=False).ee_pos, s.observe(render=False).ee_quat
    for _ in range(60):
        s.step(pos, quat, np.zeros(2))
        if s.outcome.done:
            break
    assert s.outcome.done and not s.outcome.success and s.outcome.reason == "drop"


def test_timeout_is_reported(carrying_session):
    """Holding still never succeeds: the episode times out."""
    s = carrying_session
    s.reset(3)
    obs = s.observe(render=False)
    s.time_limit_s = 1.0
    while not s.outcome.done:
        s.step(obs.ee_pos, obs.ee_quat, np.zeros(2))
    assert s.outcome.reason == "timeout"


def test_bad_action_changes_nothing(carrying_session):
    """NaN or wrong-shape targets raise ActionError before the simulation moves."""
    s = carrying_session
    s.reset(4)
    qpos = s.scene.data.qpos.copy()
    obs = s.observe(render=False)
    bad = obs.ee_pos.copy()
    bad[0, 1] = np.nan
    with pytest.raises(ActionError):
        s.step(bad, obs.ee_quat, np.zeros(2))
    with pytest.raises(ActionError):
        s.step(obs.ee_pos[:1], obs.ee_quat, np.zeros(2))
    with pytest.raises(ActionError):
        s.step(obs.ee_pos, np.zeros((2, 4)), np.zeros(2))
    assert np.array_equal(qpos, s.scene.data.qpos)


def test_packing_handle_grasp_sits_between_the_pads():
    """At A's close the handle is HANDLE_GRASP_DEPTH_M behind the EE site, with the whole bar between
    the finger pads (measured from the compiled finger geoms, not the constants) at least 1.5 cm inside
    the tips, and the tips short of the container's wall; after the lift the container is held."""
    from hclm_lerobot.sim import arena as arena_lib
    from hclm_lerobot.tasks.packing import HANDLE_GRASP_DEPTH_M

    s = Session(SessionConfig(task="packing", locomotion="ideal", render_cameras=False))
    s.reset(4)
    m, d = s.scene.model, s.scene.data
    rob = s.scene.robots[0]
    while s.expert.segment.name != "A_close":
        act = s.expert_action()
        s.step(act.pos, act.quat, act.gripper)
    R, p = d.xmat[rob.gripper_body].reshape(3, 3), d.xpos[rob.gripper_body]
    to_gripper = lambda x: R.T @ (x - p)  # noqa: E731
    handle = to_gripper(d.geom_xpos[m.geom("container_handle").id])
    ee = to_gripper(d.site_xpos[rob.ee_site])
    assert handle[0] == pytest.approx(ee[0] - HANDLE_GRASP_DEPTH_M, abs=0.003)
    assert abs(handle[1]) < 0.003 and abs(handle[2] - ee[2]) < 0.006
    pads = [gid for gid in range(m.ngeom) if m.geom_bodyid[gid] in rob.finger_bodies]
    tip = max(to_gripper(d.geom_xpos[g])[0] + m.geom_size[g][0] for g in pads)  # boxes along gripper x
    root = min(to_gripper(d.geom_xpos[g])[0] - m.geom_size[g][0] for g in pads)
    r = arena_lib.CONTAINER_HANDLE_RADIUS_M
    assert handle[0] + r <= tip - 0.015 and handle[0] - r >= root + 0.01
    wall = to_gripper(d.geom_xpos[m.geom("container_wall1").id])[0] - m.geom_size[m.geom("container_wall1").id][0]
    assert tip < wall - 0.005, (tip, wall)
    while s.expert.segment.name != "B_lift":
        act = s.expert_action()
        s.step(act.pos, act.quat, act.gripper)
    assert s.scene.grasping(0, "container")
    s.close()
