"""The target safety filter: bounds against an independent computation, clips, rejections, counts."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from hclm_lerobot.errors import ActionError, ConfigError
from hclm_lerobot.sim.scene import DualRobotScene
from hclm_lerobot.tasks.target_filter import (
    CLIP_KINDS,
    SHOULDER_BODY,
    TargetFilter,
    TargetFilterConfig,
    arm_reach_m,
)

Q = np.array([[1.0, 0.0, 0.0, 0.0]] * 2)
G = np.array([0.0, 1.0])
SHOULDERS = np.array([[0.0, 0.0, 0.45], [1.0, 0.0, 0.45]])


def test_reach_is_the_chain_length_from_the_shoulder():
    # ARX5 offsets written out: joint3 |(-0.264,0,0)|, joint4 |(0.245,0,-0.056)|, joint5 |(0.06575,-0.001,0.0825)|,
    # joint6 |(0.02845,0,0.0825)| and the EE 0.145 m along link 6's x.
    by_hand = 0.264 + math.hypot(0.245, 0.056) + math.sqrt(0.06575**2 + 0.001**2 + 0.0825**2) + math.hypot(0.02845, 0.0825) + 0.145
    assert arm_reach_m() == pytest.approx(by_hand, abs=1e-12)


def test_no_joint_configuration_reaches_beyond_the_bound():
    """MuJoCo forward kinematics over random joint angles within the limits: ‖EE − shoulder‖ ≤ reach."""
    scene = DualRobotScene()
    m, d = scene.model, scene.data
    h = scene.robots[0]
    shoulder = m.body(f"{h.name}/{SHOULDER_BODY}").id
    lo, hi = m.jnt_range[m.dof_jntid[h.arm_dof]].T
    rng = np.random.default_rng(0)
    dists = []
    for _ in range(3000):
        d.qpos[h.arm_qpos] = rng.uniform(lo, hi)
        mujoco.mj_kinematics(m, d)
        dists.append(np.linalg.norm(d.site_xpos[h.ee_site] - d.xpos[shoulder]))
    scene.close()
    assert max(dists) <= arm_reach_m() + 1e-9
    assert max(dists) >= 0.85 * arm_reach_m()  # the bound is not loose (sampled: 0.753 of 0.853 m)


def test_reach_clip_lands_on_the_ball_along_the_same_direction():
    f = TargetFilter()
    reach = f.config.reach_m
    far = SHOULDERS[0] + np.array([3.0, 4.0, 0.0])  # 5 m from robot 0's shoulder
    pos = np.stack([far, SHOULDERS[1] + [0.3, 0.0, 0.0]])
    out, quat, grip = f.apply(pos, Q, G, SHOULDERS)
    assert np.linalg.norm(out[0] - SHOULDERS[0]) == pytest.approx(reach)
    np.testing.assert_allclose((out[0] - SHOULDERS[0]) / reach, [0.6, 0.8, 0.0])
    np.testing.assert_array_equal(out[1], pos[1])  # inside: untouched
    assert f.summary() == {"reach_clipped": 1, "height_clipped": 0, "quat_normalised": 0, "gripper_clipped": 0}


def test_height_clip_keeps_the_margin_above_the_floor():
    cfg = TargetFilterConfig(min_ee_height_m=0.05)
    f = TargetFilter(cfg)
    pos = np.stack([SHOULDERS[0] + [0.3, 0.0, -0.5], SHOULDERS[1] + [0.3, 0.0, -0.2]])  # z = -0.05 and 0.25
    out, _, _ = f.apply(pos, Q, G, SHOULDERS)
    assert out[0, 2] == pytest.approx(0.05) and out[0, :2] == pytest.approx(pos[0, :2])
    assert out[1, 2] == pytest.approx(0.25)
    assert f.counts["height_clipped"] == 1


def test_quaternions_normalised_and_grippers_clipped_and_counted():
    f = TargetFilter()
    quat = np.array([[2.0, 0.0, 0.0, 0.0], [0.0, 0.6, 0.8, 0.0]])
    _, q, g = f.apply(SHOULDERS + [0.3, 0, 0], quat, np.array([1.5, -0.2]), SHOULDERS)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    np.testing.assert_allclose(q[0], [1, 0, 0, 0])
    np.testing.assert_array_equal(g, [1.0, 0.0])
    assert f.counts["quat_normalised"] == 1 and f.counts["gripper_clipped"] == 2
    f.reset()
    assert all(f.counts[k] == 0 for k in CLIP_KINDS)


@pytest.mark.parametrize(
    ("pos", "quat", "grip", "culprit"),
    [
        (np.full((2, 3), 1e300), Q, G, "position"),
        (SHOULDERS, Q * 1e300, G, "quaternion"),
        (SHOULDERS, Q * 1e-6, G, "quaternion"),
        (SHOULDERS, Q, np.array([0.0, 1e6]), "gripper"),
        ([["0.3", 0, 0], [0, 0, 0]], Q, G, "'0.3'"),
        (SHOULDERS, Q, [True, False], "True"),
        (SHOULDERS, Q, np.array([True, False]), "bool"),
        (SHOULDERS, Q, [None, 0.0], "None"),
        (np.zeros((3, 3)), Q, G, "shape"),
        (np.full((2, 3), np.nan), Q, G, "NaN"),
    ],
)
def test_absurd_targets_raise_action_error_naming_the_value(pos, quat, grip, culprit):
    f = TargetFilter()
    with pytest.raises(ActionError, match=culprit):
        f.apply(pos, quat, grip, SHOULDERS)
    assert all(f.counts[k] == 0 for k in CLIP_KINDS)


@pytest.mark.parametrize(
    "kwargs",
    [dict(min_ee_height_m=-0.1), dict(base_lead_m=float("nan")), dict(quat_norm_min=1.5),
     dict(max_abs_gripper=0.5), dict(max_abs_position_m=True)],
)
def test_config_validates(kwargs):
    with pytest.raises(ConfigError):
        TargetFilterConfig(**kwargs)
