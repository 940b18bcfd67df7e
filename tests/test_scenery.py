"""The scenery (floor and decorative furniture) moved with the layout transform: an arbitrary layout
then looks, to the wrist cameras, like the nominal layout it was turned from."""

import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.sim import arena as arena_lib
from hclm_lerobot.sim.camera import FisheyeConfig
from hclm_lerobot.sim.scene import DualRobotScene, SceneConfig
from hclm_lerobot.tasks.registry import make_scenario
from hclm_lerobot.tasks.base import Layout, Orientation, PlanarTransform, Pose

G = PlanarTransform(2.2, (0.9, -1.3))  # a yaw of 126 degrees and a planar shift, as 'arbitrary' draws them


def _turned(layout: Layout, g: PlanarTransform) -> Layout:
    """``layout`` (nominal: identity transform) with every placement moved by ``g``."""
    assert layout.transform == PlanarTransform()
    return Layout(
        transform=g,
        base_xy_yaw=tuple((*g.point(np.array(b[:2])).tolist(), g.yaw(b[2])) for b in layout.base_xy_yaw),
        tables={k: (*g.point(np.array(v[:2])).tolist(), g.yaw(v[2])) for k, v in layout.tables.items()},
        props={k: Pose(g.point(p.pos), g.quat(p.quat)) for k, p in layout.props.items()},
        targets={k: g.point(np.asarray(v, float)) for k, v in layout.targets.items()},
    )


def _wrist_views(scene: DualRobotScene, scenario, layout: Layout) -> np.ndarray:
    scenario.apply_layout(scene, layout)
    return np.stack(scene.render_wrists()).astype(float)


@pytest.fixture(scope="module")
def scenes():
    cfg = SceneConfig(arena="kitchen", camera=FisheyeConfig(height=48, width=48))
    return DualRobotScene(cfg), DualRobotScene(replace(cfg, scenery_follows_layout=True))


def test_scenery_geoms_move_by_the_layout_transform(scenes):
    _, scene = scenes
    names = arena_lib.scenery_geoms("kitchen")
    built = {n: scene.model.geom_pos[scene.model.geom(n).id].copy() for n in names}
    scene.set_scenery_transform(G.yaw_rad, G.translation_m)
    mujoco.mj_kinematics(scene.model, scene.data)
    turn = np.array([[math.cos(G.yaw_rad), -math.sin(G.yaw_rad)], [math.sin(G.yaw_rad), math.cos(G.yaw_rad)]])
    for n in names:
        gid = scene.model.geom(n).id
        expected = np.r_[turn @ built[n][:2] + G.translation_m, built[n][2]]
        np.testing.assert_allclose(scene.data.geom_xpos[gid], expected, atol=1e-9, err_msg=n)
        yaw_of_x_axis = math.atan2(scene.data.geom_xmat[gid][3], scene.data.geom_xmat[gid][0])
        assert math.isclose(math.remainder(yaw_of_x_axis - G.yaw_rad, 2 * math.pi), 0.0, abs_tol=1e-9), n
    scene.set_scenery_transform(0.0, (0.0, 0.0))
    for n in names:
        np.testing.assert_allclose(scene.model.geom_pos[scene.model.geom(n).id], built[n], atol=1e-12)
    with pytest.raises(ConfigError, match="scenery transform"):
        scene.set_scenery_transform(float("nan"), (0.0, 0.0))
    with pytest.raises(ConfigError, match="scenery transform"):
        scene.set_scenery_transform(0.1, (0.0, 0.0, 0.0))


def test_a_turned_layout_looks_nominal_only_when_the_scenery_follows(scenes):
    fixed, following = scenes
    scenario = make_scenario("packing")
    nominal = scenario.sample_layout(np.random.default_rng(3), Orientation.NOMINAL)
    turned = _turned(nominal, G)
    reference = _wrist_views(fixed, scenario, nominal)
    follow_diff = np.abs(_wrist_views(following, scenario, turned) - reference).mean()
    fixed_diff = np.abs(_wrist_views(fixed, scenario, turned) - reference).mean()
    assert follow_diff < 0.5, follow_diff  # grey levels of 255: the same picture up to rounding
    assert fixed_diff > 10 * max(follow_diff, 0.2), (fixed_diff, follow_diff)
    # A nominal layout (identity transform) puts the scenery back where the arena builds it.
    np.testing.assert_allclose(_wrist_views(following, scenario, nominal), reference, atol=1e-9)
