"""The dual Go2+ARX5 simulation: model, stepping, cameras, standing and walking with the trained policy."""

import numpy as np
import pytest

from hclm_lerobot.errors import ConfigError, SimulationError
from hclm_lerobot.sim import arx5_params as arx
from hclm_lerobot.sim.camera import FisheyeConfig, fisheye_maps
from hclm_lerobot.sim.scene import DualRobotScene, SceneConfig
from hclm_lerobot.wbc.locomotion import LocomotionConfig, make_locomotion

SEPARATED = ((0.0, 0.0, 0.0), (0.0, 1.5, 0.0))


@pytest.fixture(scope="module")
def scene():
    s = DualRobotScene(SceneConfig(arena="kitchen"))
    yield s
    s.close()


def test_scene_has_two_full_robots(scene):
    """Each robot: 12 leg + 6 arm + 2 finger joints, 12 leg motors, 6 arm + 2 finger position actuators."""
    m = scene.model
    assert m.opt.timestep == pytest.approx(0.001)
    for h in scene.robots:
        assert len(h.leg_qpos) == 12 and len(h.arm_qpos) == 6 and len(h.finger_qpos) == 2
        assert all(m.actuator_gaintype[a] == 0 and m.actuator_biastype[a] == 0 for a in h.leg_actuators)  # torque motors
        assert all(m.actuator_biastype[a] == 1 for a in h.arm_actuators)  # position servos
    assert scene.config.substeps_per_tick == 10


def test_wrist_cameras_render_fisheye_images(scene):
    """Both wrist cameras give (128, 128, 3) uint8 fisheye images with black corners (outside the fisheye circle)."""
    scene.reset(SEPARATED)
    for i in (0, 1):
        img = scene.render_wrist(i)
        assert img.shape == (128, 128, 3) and img.dtype == np.uint8
        assert img[0, 0].sum() == 0 and img[-1, -1].sum() == 0
        assert img[64, 64].sum() > 0
    _, _, valid = fisheye_maps(FisheyeConfig())
    assert 0.5 < valid.mean() < 1.0


def test_fisheye_centre_ray_maps_to_render_centre():
    """The principal point of the fisheye samples the centre of the pinhole render (independent projection)."""
    cfg = FisheyeConfig(height=65, width=65)
    mx, my, _ = fisheye_maps(cfg)
    rh, rw = cfg.render_hw
    assert mx[32, 32] == pytest.approx((rw - 1) / 2, abs=1e-3)
    assert my[32, 32] == pytest.approx((rh - 1) / 2, abs=1e-3)


@pytest.mark.parametrize("bad", [dict(arena="garage"), dict(physics_dt_s=0.0015, control_dt_s=0.01)])
def test_bad_scene_config_raises(bad):
    with pytest.raises(ConfigError):
        SceneConfig(**bad)


@pytest.mark.parametrize("hw", [(0, 128), (128, 5000), (12, 12)])
def test_bad_camera_size_raises(hw):
    with pytest.raises(ConfigError):
        FisheyeConfig(height=hw[0], width=hw[1])


def _settle(scene, locos, seconds=1.0):
    for loco in locos:
        loco.set_twist(np.zeros(3))
    scene.step(int(seconds / scene.config.physics_dt_s))


def test_standing_10s_with_arm_swinging_keeps_height(scene):
    """Standing 10 s with the trained policy, one arm swinging through its range: each base within 2 cm of its start height."""
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    locos = [make_locomotion(scene, i) for i in (0, 1)]
    _settle(scene, locos)
    z0 = np.array([scene.base_pose(i)[0][2] for i in (0, 1)])
    worst = np.zeros(2)
    lo, hi = np.array([-1.2, 0.3, 0.3, -1.2, -1.2, -1.2]), np.array([1.2, 1.8, 1.8, 1.2, 1.2, 1.2])
    for k in range(1000):  # 10 s of 10 ms ticks
        t = k * 0.01
        phase = 0.5 - 0.5 * np.cos(2 * np.pi * t / 5.0)
        scene.set_arm_targets(0, lo + phase * (hi - lo))
        scene.step()
        z = np.array([scene.base_pose(i)[0][2] for i in (0, 1)])
        worst = np.maximum(worst, np.abs(z - z0))
    assert np.all(worst < 0.02), worst
    assert not any(scene.fallen(i) for i in (0, 1))


def test_walking_forward_tracks_velocity(scene):
    """Walking at 0.3 m/s forward with the arm mounted: median velocity error < 0.1 m/s, never falls."""
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    locos = [make_locomotion(scene, i) for i in (0, 1)]
    _settle(scene, locos)
    for loco in locos:
        loco.set_twist(np.array([0.3, 0.0, 0.0]))
    errors = []
    for k in range(600):
        scene.step()
        assert not any(scene.fallen(i) for i in (0, 1))
        if k >= 100:  # after the command's slew and the trim settle
            errors.append([abs(loco.measured_twist()[0] - 0.3) for loco in locos])
    med = np.median(np.array(errors), axis=0)
    assert np.all(med < 0.1), med
    assert scene.base_pose(0)[0][0] > 1.0


def test_ideal_locomotion_follows_twist_exactly(scene):
    """Ideal mode integrates the commanded twist: after the slew, 2 s at 0.2 m/s moves about 0.4 m."""
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    locos = [make_locomotion(scene, i, LocomotionConfig(mode="ideal")) for i in (0, 1)]
    for loco in locos:
        loco.set_twist(np.array([0.2, 0.0, 0.0]))
    scene.step(200)  # slew
    x0 = scene.base_pose(0)[0][0]
    scene.step(2000)
    assert scene.base_pose(0)[0][0] - x0 == pytest.approx(0.4, abs=0.01)


def test_blow_up_is_detected(scene):
    """A non-finite state raises SimulationError instead of silently propagating NaN."""
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    scene.data.qvel[scene.robots[0].arm_dof[0]] = np.nan
    with pytest.raises(SimulationError):
        scene.step()
    scene.reset(SEPARATED)


def test_arm_targets_validated(scene):
    with pytest.raises(ConfigError):
        scene.set_arm_targets(0, np.full(arx.N_ARM, np.nan))
    with pytest.raises(ConfigError):
        scene.set_arm_targets(0, np.zeros(3))
