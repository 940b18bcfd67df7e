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


def _swing_arm(scene, k):
    t = k * scene.config.control_dt_s
    scene.set_arm_targets(0, arx.Q_NOMINAL + np.array([0.5 * np.sin(t), 0.3 * np.sin(0.7 * t), 0.3 * np.sin(0.7 * t), 0.4 * np.sin(t), 0.4 * np.sin(t), 0.6 * np.sin(t)]))


@pytest.mark.parametrize("twist, axis, target", [((0.3, 0.0, 0.0), 0, 0.3), ((0.0, 0.0, 0.6), 2, 0.6)])
def test_legged_tracking_with_the_arm_moving(scene, twist, axis, target):
    """Legged locomotion with robot A's arm swinging: median error of 0.5 s averages < 0.1 over 5 s.

    (The instantaneous yaw rate swings with every step; DESIGN.md measures 0.5 s averages.)
    """
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    locos = [make_locomotion(scene, i) for i in (0, 1)]
    _settle(scene, locos)
    for loco in locos:
        loco.set_twist(np.array(twist))
    measured = []
    for k in range(600):
        _swing_arm(scene, k)
        scene.step()
        assert not scene.fallen(0)
        if k >= 100:
            measured.append(locos[0].measured_twist()[axis])
    averages = np.array(measured).reshape(-1, 50).mean(axis=1)  # 0.5 s windows
    errors = np.abs(averages - target)
    assert np.median(errors) < 0.1, errors


def test_torchscript_policy_file_is_accepted(scene, tmp_path):
    """The runner takes any legged-gym-layout policy file: a TorchScript 45 -> 12 net drives the legs."""
    import torch

    from hclm_lerobot.sim.assets import go2_policy_path
    from hclm_lerobot.wbc.locomotion.go2_policy import PolicyNetwork

    net = torch.jit.script(torch.nn.Sequential(torch.nn.Linear(45, 12), torch.nn.Tanh()))
    path = tmp_path / "policy.pt"
    net.save(str(path))
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    loco = make_locomotion(scene, 0, LocomotionConfig(policy_path=path))
    scene.step(50)
    assert loco.network.path == path
    obs = np.linspace(-1, 1, 45)
    expected = net(torch.tensor(obs, dtype=torch.float32)[None]).detach().numpy()[0]
    assert np.allclose(loco.network(obs), expected, atol=1e-6)
    onnx = PolicyNetwork(go2_policy_path())  # the bundled ONNX file given explicitly by path
    assert onnx(np.zeros(45)).shape == (12,)
    with pytest.raises(ConfigError):
        LocomotionConfig(policy_path=tmp_path / "missing.onnx")
