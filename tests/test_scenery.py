"""The scenery (floor and decorative furniture) and its modes: moved with the layout transform, an
arbitrary layout looks, to the wrist cameras, like the nominal layout it was turned from."""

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
from hclm_lerobot.tasks.base import Layout, Orientation, PlanarTransform, Pose, sample_transform
from hclm_lerobot.tasks.session import SCENERY_STREAM, Session, SessionConfig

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


def _wrist_views(scene: DualRobotScene, scenario, layout: Layout, scenery: PlanarTransform) -> np.ndarray:
    scene.set_scenery_transform(scenery.yaw_rad, scenery.translation_m)
    scenario.apply_layout(scene, layout)
    return np.stack(scene.render_wrists()).astype(float)


@pytest.fixture(scope="module")
def scene():
    return DualRobotScene(SceneConfig(arena="kitchen", camera=FisheyeConfig(height=48, width=48)))


def test_scenery_geoms_move_by_the_transform(scene):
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


def test_a_turned_layout_looks_nominal_only_when_the_scenery_turns_with_it(scene):
    scenario = make_scenario("packing")
    nominal = scenario.sample_layout(np.random.default_rng(3), Orientation.NOMINAL)
    turned = _turned(nominal, G)
    reference = _wrist_views(scene, scenario, nominal, PlanarTransform())
    follow_diff = np.abs(_wrist_views(scene, scenario, turned, G) - reference).mean()
    fixed_diff = np.abs(_wrist_views(scene, scenario, turned, PlanarTransform()) - reference).mean()
    assert follow_diff < 0.5, follow_diff  # grey levels of 255: the same picture up to rounding
    assert fixed_diff > 10 * max(follow_diff, 0.2), (fixed_diff, follow_diff)
    np.testing.assert_allclose(_wrist_views(scene, scenario, nominal, PlanarTransform()), reference, atol=1e-9)


def test_inverse_transform_undoes_the_transform():
    points = np.random.default_rng(0).normal(size=(5, 3))
    for g in (G, PlanarTransform(-3.0, (-1.4, 0.2)), PlanarTransform()):
        np.testing.assert_allclose(g.inverse().point(g.point(points)), points, atol=1e-12)
        np.testing.assert_allclose(g.point(g.inverse().point(points)), points, atol=1e-12)
        assert math.isclose(g.inverse().yaw(g.yaw(0.3)), 0.3, abs_tol=1e-12)


def test_session_scenery_modes_keep_the_layouts():
    """fixed: identity; layout: the layout's g; random: its own draw from the episode seed's stream.
    The layouts (robots, tables, props) are the same in all three."""
    session = Session(SessionConfig(task="packing", orientation="arbitrary", locomotion="ideal", render_cameras=False))
    wall = session.scene.model.geom("wall_n").id
    wall_built = session.scene.model.geom_pos[wall].copy()
    layouts, transforms = {}, {}
    for mode in ("fixed", "layout", "random"):
        session.config = replace(session.config, scenery=mode)
        session.reset(seed=7)
        layouts[mode], transforms[mode] = session.layout, session.scenery_transform
        np.testing.assert_allclose(session.scene.data.geom_xpos[wall][:2], transforms[mode].point(wall_built)[:2],
                                   atol=1e-9)  # fmt: skip
    assert transforms["fixed"] == PlanarTransform()
    assert transforms["layout"] == layouts["layout"].transform != PlanarTransform()
    h = sample_transform(np.random.default_rng([7, SCENERY_STREAM]), Orientation.ARBITRARY)
    assert transforms["random"] == h.inverse()
    assert transforms["random"] != transforms["layout"]
    for mode in ("layout", "random"):
        assert layouts[mode].base_xy_yaw == layouts["fixed"].base_xy_yaw and layouts[mode].tables == layouts["fixed"].tables
    with pytest.raises(ConfigError, match="unknown scenery"):
        SessionConfig(scenery="garden")


def test_lerobot_eval_env_takes_the_scenery():
    """``--env.scenery`` reaches the env's session: a ``layout`` env moves the scenery by each
    episode's layout transform; an unknown name fails at config time."""
    from hclm_lerobot.envs.config_hclm_env import HCLMEnvConfig
    from hclm_lerobot.envs.hclm_env import HCLMEnv

    config = HCLMEnvConfig(task="packing", orientation="arbitrary", scenery="layout", locomotion="ideal", use_images=False)
    assert config.gym_kwargs["scenery"] == "layout"
    env = HCLMEnv(**config.gym_kwargs)
    env.reset(seed=3)
    assert env.session.scenery_transform == env.session.layout.transform != PlanarTransform()
    env.close()
    with pytest.raises(ConfigError, match="unknown scenery 'garden'"):
        HCLMEnvConfig(task="packing", scenery="garden")
