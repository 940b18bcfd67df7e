"""The target mark (an ablation, ``--target-mark``): a visual-only disc that shows the wrist cameras
where a task's prop goes."""

import mujoco
import numpy as np
import pytest

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.sim import arena as arena_lib
from hclm_lerobot.sim.camera import FisheyeConfig
from hclm_lerobot.sim.scene import DualRobotScene, SceneConfig
from hclm_lerobot.tasks.base import Orientation
from hclm_lerobot.tasks.registry import make_scenario


@pytest.fixture(scope="module")
def scene():
    return DualRobotScene(SceneConfig(arena="kitchen", camera=FisheyeConfig(height=48, width=48)))


def _mark_geom(scene: DualRobotScene) -> int:
    return scene.model.geom(f"{arena_lib.TARGET_MARK_BODY}_geom").id


@pytest.mark.parametrize("arena", ["kitchen", "warehouse"])
@pytest.mark.parametrize("orientation", [Orientation.NOMINAL, Orientation.ARBITRARY])
def test_handover_marks_the_place_target_on_table_b(arena, orientation):
    scene = DualRobotScene(SceneConfig(arena=arena, camera=FisheyeConfig(height=48, width=48)))
    scenario = make_scenario(f"handover_{arena}")
    layout = scenario.sample_layout(np.random.default_rng(5), orientation)
    scenario.apply_layout(scene, layout, target_mark=True)
    g = _mark_geom(scene)
    target = np.asarray(layout.targets["place"], dtype=float)
    top = arena_lib.TABLE_HEIGHT_M
    np.testing.assert_allclose(scene.data.geom_xpos[g], [target[0], target[1], top + arena_lib.TARGET_MARK_HALF_THICKNESS_M], atol=1e-12)
    table_xy = np.asarray(layout.tables["table_b"][:2])
    assert np.linalg.norm(target[:2] - table_xy) + arena_lib.TARGET_MARK_RADIUS_M < arena_lib.TABLE_RADIUS_M
    # The disc's underside is flush with the table top (its half thickness above it).
    assert scene.data.geom_xpos[g][2] - scene.model.geom_size[g][1] == pytest.approx(top, abs=1e-12)


@pytest.mark.parametrize("task", ["carrying", "packing"])
def test_tasks_without_a_marked_target_park_the_mark_under_the_floor(scene, task):
    scenario = make_scenario(task)
    scenario.apply_layout(scene, scenario.sample_layout(np.random.default_rng(0), Orientation.NOMINAL), target_mark=True)
    pos = scene.data.geom_xpos[_mark_geom(scene)]
    assert pos[2] < -0.5, pos


def test_the_mark_has_no_contacts_and_leaves_the_dynamics_bit_identical(scene):
    g = _mark_geom(scene)
    assert scene.model.geom_contype[g] == 0 and scene.model.geom_conaffinity[g] == 0
    scenario = make_scenario("handover_kitchen")
    layout = scenario.sample_layout(np.random.default_rng(2), Orientation.NOMINAL)
    runs = []
    for marked in (True, False):
        scenario.apply_layout(scene, layout, target_mark=marked)
        # Stand the bottle on the place target, on top of the mark.
        target = np.asarray(layout.targets["place"], dtype=float)
        scene.set_prop_pose("bottle", target, np.array([1.0, 0.0, 0.0, 0.0]))
        assert (scene.data.geom_xpos[g][2] > 0) == marked
        mujoco.mj_forward(scene.model, scene.data)
        scene.step(200)
        runs.append(scene.data.qpos.copy())
        bottom_z = scene.prop_pose("bottle")[0][2] - arena_lib.BOTTLE_HALF_HEIGHT_M
        assert bottom_z == pytest.approx(arena_lib.TABLE_HEIGHT_M, abs=2e-3)  # rests on the table, not the disc
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_mark_renders_as_a_yellow_disc(scene):
    scenario = make_scenario("handover_kitchen")
    layout = scenario.sample_layout(np.random.default_rng(1), Orientation.NOMINAL)
    scenario.apply_layout(scene, layout, target_mark=True)
    centre = scene.target_mark_pos()
    view = dict(lookat=centre, distance_m=1.0, azimuth_deg=90.0, elevation_deg=-80.0)
    marked = scene.render_third_person(**view).astype(int)
    scene.place_target_mark(None)
    mujoco.mj_kinematics(scene.model, scene.data)
    unmarked = scene.render_third_person(**view).astype(int)
    changed = np.abs(marked - unmarked).sum(axis=-1) > 30
    assert changed.mean() > 0.005, changed.mean()
    r, gr, b = (marked[changed][:, k].mean() for k in range(3))
    assert r > 150 and gr > 130 and b < 0.6 * gr, (r, gr, b)  # the mark's colour, not the table's


@pytest.mark.parametrize("bad", [(np.nan, 0.0), (0.0, 0.0, 0.0), "x"])
def test_bad_mark_positions_raise(scene, bad):
    with pytest.raises(ConfigError, match="target mark"):
        scene.place_target_mark(bad, arena_lib.TABLE_HEIGHT_M)
    with pytest.raises(ConfigError, match="target mark"):
        scene.place_target_mark((0.0, 0.0), float("inf"))


@pytest.mark.parametrize("target_mark", [True, False])
def test_session_target_mark_option(target_mark):
    """``SessionConfig.target_mark`` (hclm-record / hclm-eval ``--target-mark``): the mark on the
    place target (the marked ablation), or parked (the default); the layouts are the same either way."""
    from hclm_lerobot.tasks.session import Session, SessionConfig

    s = Session(SessionConfig(task="handover_kitchen", target_mark=target_mark, camera_height=48, camera_width=48,
                              render_cameras=False))
    s.reset(4)
    target = np.asarray(s.layout.targets["place"], dtype=float)
    at = s.scene.data.geom_xpos[_mark_geom(s.scene)]
    if target_mark:
        np.testing.assert_allclose(at[:2], target[:2], atol=1e-12)
    else:
        assert at[2] < -0.5, at
    reference = make_scenario("handover_kitchen").sample_layout(np.random.default_rng(4), Orientation.NOMINAL)
    np.testing.assert_array_equal(s.layout.targets["place"], reference.targets["place"])


def test_cli_target_mark_reaches_the_configs(tmp_path):
    from hclm_lerobot.envs.config_hclm_env import HCLMEnvConfig
    from hclm_lerobot.scripts import eval as eval_cli
    from hclm_lerobot.scripts import record as record_cli

    for cli in (eval_cli, record_cli):
        parser = cli.build_parser()
        base = ["--task", "handover_kitchen"] + (["--root", str(tmp_path / "d")] if cli is record_cli else [])
        assert parser.parse_args(base).target_mark is False
        assert parser.parse_args([*base, "--target-mark"]).target_mark is True
    assert HCLMEnvConfig().gym_kwargs["target_mark"] is False
    assert HCLMEnvConfig(target_mark=True).gym_kwargs["target_mark"] is True
