"""LeRobot plugins: robot ``hclm_dual_sim``, teleoperator ``hclm_expert``, env ``hclm``, async schedule.

Everything runs the real simulation (ideal locomotion, 32x32 cameras) and LeRobot's own factories
and CLIs; nothing is mocked.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lerobot.envs.configs import EnvConfig
from lerobot.envs.utils import env_to_policy_features
from lerobot.robots import RobotConfig
from lerobot.robots.utils import make_robot_from_config
from lerobot.teleoperators import TeleoperatorConfig
from lerobot.teleoperators.utils import make_teleoperator_from_config
from lerobot.utils.constants import ACTION as LEROBOT_ACTION
from lerobot.utils.errors import DeviceAlreadyConnectedError, DeviceNotConnectedError
from lerobot.utils.feature_utils import hw_to_dataset_features

from hclm_lerobot.datasets import schema
from hclm_lerobot.datasets.policy_frame import EE_SIGN_REFERENCE, PolicyFrame
from hclm_lerobot.geometry import CanonicalFrame
from hclm_lerobot.envs import HCLMEnvConfig
from hclm_lerobot.rollout.chunk_schedule import ChunkSchedule, latency_steps
from hclm_lerobot.errors import ActionError, ConfigError
from hclm_lerobot.robots import HCLMDualSim, HCLMDualSimConfig, connected_robot
from hclm_lerobot.teleoperators import HCLMExpert, HCLMExpertConfig

REPO_ROOT = Path(__file__).resolve().parents[1]
CAM = 32
FAST = dict(locomotion="ideal", camera_height=CAM, camera_width=CAM)


def _state(d: dict) -> np.ndarray:
    return np.array([d[name] for name in schema.STATE_NAMES])


def _sim_snapshot(robot: HCLMDualSim) -> tuple:
    data = robot.session.scene.data
    return data.qpos.copy(), data.qvel.copy(), float(data.time), robot.session.time_s


@pytest.fixture(scope="module")
def calib_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("calibration")


@pytest.fixture(scope="module")
def robot(calib_dir):
    """A connected BW robot on arbitrary-orientation layouts (random global yaw and shift)."""
    r = make_robot_from_config(
        HCLMDualSimConfig(id="test_robot", orientation="arbitrary", seed=3, calibration_dir=calib_dir, **FAST)
    )
    r.connect()
    yield r
    r.disconnect()


@pytest.fixture(scope="module")
def teleop(robot, calib_dir):
    t = make_teleoperator_from_config(HCLMExpertConfig(robot_id="test_robot", calibration_dir=calib_dir))
    t.connect()
    yield t
    t.disconnect()


# --- registration, features, config -------------------------------------------------------------
def test_plugins_register_through_discover_packages_path_without_loading_the_sim():
    """What `--*.discover_packages_path=hclm_lerobot` does, in a fresh interpreter: the three types
    are registered and neither MuJoCo nor the controller's solvers are imported."""
    code = (
        "import sys, json\n"
        "from lerobot.configs.parser import load_plugin\n"
        "load_plugin('hclm_lerobot')\n"
        "from lerobot.robots import RobotConfig\n"
        "from lerobot.teleoperators import TeleoperatorConfig\n"
        "from lerobot.envs.configs import EnvConfig\n"
        "from lerobot.configs import PreTrainedConfig\n"
        "print(json.dumps({'robot': RobotConfig.get_choice_class('hclm_dual_sim').__name__,"
        " 'teleop': TeleoperatorConfig.get_choice_class('hclm_expert').__name__,"
        " 'env': EnvConfig.get_choice_class('hclm').__name__,"
        " 'policy': PreTrainedConfig.get_choice_class('hclm_diffusion').__name__,"
        " 'heavy': sorted(m for m in ('mujoco', 'casadi', 'placo', 'proxsuite') if m in sys.modules)}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO_ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got == {
        "robot": "HCLMDualSimConfig",
        "teleop": "HCLMExpertConfig",
        "env": "HCLMEnvConfig",
        "policy": "HCLMDiffusionConfig",
        "heavy": [],
    }


def test_factories_build_the_plugin_classes(calib_dir):
    assert RobotConfig.get_choice_class("hclm_dual_sim") is HCLMDualSimConfig
    assert TeleoperatorConfig.get_choice_class("hclm_expert") is HCLMExpertConfig
    assert EnvConfig.get_choice_class("hclm") is HCLMEnvConfig
    robot = make_robot_from_config(HCLMDualSimConfig(calibration_dir=calib_dir, **FAST))
    teleop = make_teleoperator_from_config(HCLMExpertConfig(calibration_dir=calib_dir))
    assert isinstance(robot, HCLMDualSim) and robot.name == "hclm_dual_sim" and not robot.is_connected
    assert isinstance(teleop, HCLMExpert) and teleop.name == "hclm_expert"


def test_robot_features_define_the_schema_keys(calib_dir):
    """LeRobot's own feature conversion of the robot's features gives the schema's keys and names."""
    robot = HCLMDualSim(HCLMDualSimConfig(calibration_dir=calib_dir, **FAST))
    obs_ft = robot.observation_features
    assert [k for k, v in obs_ft.items() if v is float] == list(schema.STATE_NAMES)
    assert {k: v for k, v in obs_ft.items() if v is not float} == {
        "robot1_wrist": (CAM, CAM, 3),
        "robot2_wrist": (CAM, CAM, 3),
    }
    assert list(robot.action_features) == list(schema.ACTION_NAMES)
    ds_obs = hw_to_dataset_features(obs_ft, "observation", use_video=False)
    ds_act = hw_to_dataset_features(robot.action_features, LEROBOT_ACTION)
    assert ds_obs[schema.OBS_STATE]["names"] == list(schema.STATE_NAMES)
    assert ds_act[schema.ACTION]["names"] == list(schema.ACTION_NAMES)
    assert set(ds_obs) - {schema.OBS_STATE} == set(schema.IMAGE_KEYS)
    no_cam = HCLMDualSim(HCLMDualSimConfig(calibration_dir=calib_dir, render_cameras=False, **FAST))
    assert set(no_cam.observation_features) == set(schema.STATE_NAMES)


@pytest.mark.parametrize(
    "kwargs",
    [{"fps": 30}, {"frame": "world"}, {"task": "juggling"}, {"orientation": "sideways"}, {"locomotion": "wheels"}],
)
def test_invalid_robot_config_raises(kwargs, calib_dir):
    with pytest.raises(ConfigError):
        HCLMDualSimConfig(calibration_dir=calib_dir, **kwargs)


# --- lifecycle ------------------------------------------------------------------------------------
def test_unconnected_devices_raise(calib_dir):
    robot = HCLMDualSim(HCLMDualSimConfig(calibration_dir=calib_dir, **FAST))
    with pytest.raises(DeviceNotConnectedError):
        robot.get_observation()
    with pytest.raises(DeviceNotConnectedError):
        robot.send_action(dict.fromkeys(schema.ACTION_NAMES, 0.0))
    with pytest.raises(DeviceNotConnectedError):
        robot.disconnect()
    teleop = HCLMExpert(HCLMExpertConfig(calibration_dir=calib_dir))
    with pytest.raises(DeviceNotConnectedError):
        teleop.get_action()


def test_connect_twice_raises_and_registry_finds_the_robot(robot, calib_dir):
    with pytest.raises(DeviceAlreadyConnectedError):
        robot.connect()
    assert robot.is_calibrated
    assert connected_robot("test_robot") is robot
    assert connected_robot() is robot  # the most recently connected one
    with pytest.raises(DeviceNotConnectedError, match="no_such_robot"):
        connected_robot("no_such_robot")


# --- actions ----------------------------------------------------------------------------------------
def _bad_actions(good: dict) -> list[dict]:
    nan = dict(good, **{"robot1.ee.x": float("nan")})
    inf = dict(good, **{"robot2.ee.qw": float("inf")})
    missing = {k: v for k, v in good.items() if k != "robot2.gripper"}
    unknown = dict(good, **{"robot3.ee.x": 0.0})
    text = dict(good, **{"robot1.ee.y": "left"})
    zero_quat = dict(good, **{f"robot1.ee.q{c}": 0.0 for c in "wxyz"})
    return [nan, inf, missing, unknown, text, zero_quat, list(good.values())]


def test_bad_actions_raise_action_error_and_change_nothing(robot, teleop):
    good = teleop.get_action()
    before = _sim_snapshot(robot)
    for bad in _bad_actions(good):
        with pytest.raises(ActionError):
            robot.send_action(bad)
    after = _sim_snapshot(robot)
    np.testing.assert_array_equal(before[0], after[0])  # qpos
    np.testing.assert_array_equal(before[1], after[1])  # qvel
    assert before[2:] == after[2:]  # physics time, episode time


def test_teleop_action_is_applied_and_returned(robot, teleop):
    """The expert's action has the 16 names, finite values, unit quaternions; send_action applies
    one 50 ms period and returns it (normalised) in the robot's frame."""
    action = teleop.get_action()
    assert list(action) == list(schema.ACTION_NAMES)
    vec = np.array(list(action.values()))
    assert np.all(np.isfinite(vec))
    for sl in schema.QUAT_SLICES:
        assert abs(np.linalg.norm(vec[sl]) - 1.0) < 1e-9
    t0 = robot.session.time_s
    applied = robot.send_action(action)
    assert robot.session.time_s == pytest.approx(t0 + 0.05)
    np.testing.assert_allclose(_state(applied), vec, atol=1e-9)
    # A non-unit quaternion comes back normalised, with its sign.
    scaled = dict(action, **{f"robot2.ee.q{c}": -2.0 * action[f"robot2.ee.q{c}"] for c in "wxyz"})
    back = _state(robot.send_action(scaled))
    np.testing.assert_allclose(back[schema.QUAT_SLICES[1]], -vec[schema.QUAT_SLICES[1]], atol=1e-9)


def test_robot_parks_when_the_episode_ends(robot, teleop):
    """Once the episode is over (here: the bottle dropped to the floor) send_action validates but
    no longer steps the simulation, and returns the held targets, until the next reset."""
    robot.reset_episode(8)
    held = robot.send_action(teleop.get_action())
    _, quat = robot.session.scene.prop_pose("bottle")
    pos = robot.extras().base_pose_world[0, :3] + np.array([0.0, -1.0, 0.0])
    robot.session.scene.set_prop_pose("bottle", np.array([pos[0], pos[1], 0.05]), quat)
    robot.send_action(teleop.get_action())
    assert robot.outcome.done and robot.outcome.reason == "drop"
    before = _sim_snapshot(robot)
    again = robot.send_action(teleop.get_action())
    after = _sim_snapshot(robot)
    np.testing.assert_array_equal(before[0], after[0])
    assert before[2:] == after[2:]
    assert again != held  # the last applied targets (of the dropping step), not the first
    with pytest.raises(ActionError):
        robot.send_action(dict(again, **{"robot1.ee.x": float("nan")}))
    robot.reset_episode()
    assert not robot.outcome.done


def test_policy_frame_round_trips_and_world_frame_is_the_identity():
    """BW: action_to_world ∘ world_to_action_keep_sign is the identity (signs included) and the state
    of T_ref · x is x; W: the state is the world pose itself."""
    rng = np.random.default_rng(0)
    rot = Rotation.random(random_state=rng)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot.as_matrix(), rng.normal(size=3)
    pos = rng.normal(size=(2, 3))
    quat = Rotation.random(2, random_state=rng).as_quat(scalar_first=True)
    quat[0] *= -1.0 if quat[0, 0] > 0 else 1.0  # a negative w to keep track of
    grip = np.array([0.0, 1.0])
    bw, w = PolicyFrame("BW"), PolicyFrame("W")
    for view in (bw, w):
        view.begin_episode(CanonicalFrame(T))
    vec = bw.world_to_action_keep_sign(pos, quat, grip)
    back = bw.action_to_world(vec)
    np.testing.assert_allclose(back.pos, pos, atol=1e-12)
    np.testing.assert_allclose(back.quat, quat, atol=1e-12)
    world_pos = rot.apply(pos) + T[:3, 3]
    world_quat = (rot * Rotation.from_quat(quat, scalar_first=True)).as_quat(scalar_first=True)
    state = bw.state(world_pos, world_quat, grip)
    np.testing.assert_allclose(state[schema.POS_SLICES[0]], pos[0], atol=1e-12)
    assert state[schema.QUAT_SLICES[0]][0] >= 0.0  # first observation: w >= 0
    np.testing.assert_allclose(w.state(world_pos, world_quat, grip)[schema.POS_SLICES[1]], world_pos[1], atol=0)


# --- frames -----------------------------------------------------------------------------------------
def test_bw_state_is_the_world_state_seen_from_robot1s_initial_base(robot, teleop):
    """obs_BW = T_ref⁻¹ · T_we with T_ref = T_wb1(0) (checked with scipy), and T_ref⁻¹ T_wb1(0) = I."""
    robot.reset_episode(11)
    extras = robot.extras()
    T = extras.T_world_ref
    base1 = extras.base_pose_world[0]
    np.testing.assert_allclose(T[:3, 3], base1[:3], atol=1e-9)
    R_b1 = Rotation.from_quat(base1[3:], scalar_first=True)
    np.testing.assert_allclose((Rotation.from_matrix(T[:3, :3]).inv() * R_b1).magnitude(), 0.0, atol=1e-7)
    for _ in range(3):
        robot.send_action(teleop.get_action())
    state_bw = _state(robot.get_observation())
    state_w = robot.extras().world_state
    R_ref, t_ref = Rotation.from_matrix(T[:3, :3]), T[:3, 3]
    for pos, quat, grip in zip(schema.POS_SLICES, schema.QUAT_SLICES, schema.GRIPPER_INDICES, strict=True):
        np.testing.assert_allclose(state_bw[pos], R_ref.inv().apply(state_w[pos] - t_ref), atol=1e-9)
        r_bw = Rotation.from_quat(state_bw[quat], scalar_first=True)
        r_w = Rotation.from_quat(state_w[quat], scalar_first=True)
        assert (R_ref.inv() * r_w * r_bw.inv()).magnitude() < 1e-7
        assert state_bw[grip] == state_w[grip]


def test_bw_initial_state_does_not_see_the_global_yaw(robot):
    """Under orientation=arbitrary the world layout is rotated by a random yaw and shifted per seed,
    yet robot 1's canonical EE pose at t = 0 (its own arm at rest on its own base) is the same."""
    states, worlds = [], []
    for seed in (21, 22):
        robot.reset_episode(seed)
        states.append(_state(robot.get_observation()))
        worlds.append(robot.extras().world_state)
    pos1 = schema.POS_SLICES[0]
    assert np.linalg.norm(worlds[0][pos1] - worlds[1][pos1]) > 0.05  # the worlds differ...
    assert np.linalg.norm(states[0][pos1] - states[1][pos1]) < 0.01  # ...the canonical views do not


def test_observed_quaternions_are_sign_continuous(robot, teleop):
    robot.reset_episode(5)
    quats = []
    for _ in range(6):
        quats.append(_state(robot.get_observation()))
        robot.send_action(teleop.get_action())
    quats = np.stack(quats)
    for sl, ref in zip(schema.QUAT_SLICES, EE_SIGN_REFERENCE, strict=True):
        q = quats[:, sl]
        assert q[0] @ ref >= 0.0
        assert np.all(np.sum(q[1:] * q[:-1], axis=1) >= 0.0)


def test_episode_seeds_follow_reset_episode_and_the_record_announcement(robot, caplog):
    """reset_episode() starts seed + k for the k-th episode; lerobot-record's "Recording episode k"
    log record starts episode k (seed + k) and, when that episode is fresh, does not reset it again."""
    caplog.set_level(logging.INFO)  # lerobot-record's init_logging lets INFO records through too
    robot.reset_episode(robot.config.seed)  # as after connect (episode index unchanged)
    start = robot.episode_index
    robot.reset_episode()
    assert robot.extras().episode_seed == robot.config.seed + start + 1
    logging.getLogger().info("Recording episode 7")  # what lerobot-record's log_say emits
    assert robot.episode_index == 7 and robot.extras().episode_seed == robot.config.seed + 7
    qpos = robot.session.scene.data.qpos.copy()
    logging.info("Recording episode 7")  # re-announced while still fresh: no new reset
    np.testing.assert_array_equal(robot.session.scene.data.qpos, qpos)


# --- env ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def vec_env():
    cfg = HCLMEnvConfig(task="handover_kitchen", episode_length=3, **FAST)
    envs = cfg.create_envs(n_envs=1, use_async_envs=False)
    vec = envs["hclm"][0]
    yield cfg, vec
    vec.close()


def test_env_config_maps_to_policy_features(vec_env):
    cfg, _ = vec_env
    features = env_to_policy_features(cfg)
    assert features[schema.OBS_STATE].shape == (16,)
    assert features[schema.OBS_ENV_STATE].shape == (14,)  # the bottle and the place target
    assert features[schema.ACTION].shape == (16,)
    for key in schema.IMAGE_KEYS:
        assert features[key].shape == (3, CAM, CAM)
    assert set(features) == {schema.OBS_STATE, schema.OBS_ENV_STATE, schema.ACTION, *schema.IMAGE_KEYS}
    with pytest.raises(ConfigError):
        HCLMEnvConfig(task="juggling")
    with pytest.raises(ConfigError):
        HCLMEnvConfig(task="handover_kitchen", qp_fallback="pray")


def test_env_qp_fallback_reaches_the_controller(vec_env):
    """The env runs the controller its config names (the default fallback, as hclm-eval; or relax)."""
    from hclm_lerobot.envs.hclm_env import HCLMEnv
    from hclm_lerobot.wbc.controller import WBCConfig

    cfg, vec = vec_env
    assert cfg.gym_kwargs["qp_fallback"] is None
    assert vec.envs[0].unwrapped.session.wbc_config.qp_fallback == WBCConfig().qp_fallback == "hold"
    env = HCLMEnv(**HCLMEnvConfig(task="carrying", qp_fallback="relax", use_images=False, **FAST).gym_kwargs)
    try:
        assert env.session.wbc_config.qp_fallback == "relax"
    finally:
        env.close()


def test_env_reset_step_truncation_and_final_info(vec_env):
    """Observations match the spaces; an expert action steps the sim; after episode_length steps the
    vector env reports the episode's end with final_info["is_success"] as lerobot-eval reads it."""
    _, vec = vec_env
    env = vec.envs[0].unwrapped
    obs, info = vec.reset(seed=[4])
    assert vec.single_observation_space.contains({k: (v[0] if not isinstance(v, dict) else {c: x[0] for c, x in v.items()}) for k, v in obs.items()})
    assert obs["agent_pos"].shape == (1, 16) and obs["pixels"]["robot1_wrist"].shape == (1, CAM, CAM, 3)
    assert env.session.episode_seed == 4
    for _ in range(3):
        obs, reward, terminated, truncated, info = vec.step(env.expert_action()[None])
        assert "is_success" in info and reward.shape == (1,)
    assert env.session.time_s == pytest.approx(0.15)
    assert truncated[0] and not terminated[0]
    assert "final_info" in info and not bool(info["final_info"]["is_success"][0])
    assert env.render().shape == (CAM, 2 * CAM, 3)
    with pytest.raises(ActionError):
        env.step(np.full(16, np.nan))
    with pytest.raises(ActionError):
        env.step(np.zeros(15))


# --- async inference schedule ----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("n_action_steps", "delay", "requests", "arrivals"),
    [
        (8, 0, [0, 8, 16], [0, 8, 16]),  # synchronous: request and use at once
        (8, 3, [0, 5, 10], [3, 8, 13]),  # latency hidden: each chunk arrives as the previous runs out
        (8, 5, [0, 5, 10], [5, 10, 15]),  # latency > n/2: request as soon as the thread is free
    ],
)
def test_chunk_schedule(n_action_steps, delay, requests, arrivals):
    """A chunk requested at step r arrives at r + d; the next request follows at
    r + max(n - d, d), so chunks are used for steps [r + d, next arrival)."""
    sched = ChunkSchedule(n_action_steps, delay)
    got_requests, got_arrivals = [], []
    def take(step: int) -> None:
        r = sched.arrived()
        assert step - r == delay  # the first `delay` actions of the chunk are dropped
        got_arrivals.append(step)

    for step in range(18):  # the order of AsyncChunkPolicy.act
        if sched.arrives(step):
            take(step)
        if sched.should_request(step):
            sched.requested(step)
            got_requests.append(step)
        if sched.arrives(step):
            take(step)
    assert got_requests[:3] == requests and got_arrivals[:3] == arrivals


def test_latency_steps():
    assert [latency_steps(ms) for ms in (0, 1, 50, 51, 120)] == [0, 1, 1, 2, 3]
    with pytest.raises(ConfigError):
        latency_steps(-1.0)


# --- lerobot-record --------------------------------------------------------------------------------------
def test_lerobot_record_cli_records_one_seeded_episode_per_dataset_episode(tmp_path, calib_dir):
    """`lerobot-record --robot.type=hclm_dual_sim --teleop.type=hclm_expert` writes a dataset whose
    episode k starts from the initial state of seed SEED + k."""
    root = tmp_path / "lerobot_record"
    cmd = [
        str(Path(sys.executable).with_name("lerobot-record")),
        "--robot.type=hclm_dual_sim",
        "--robot.discover_packages_path=hclm_lerobot",
        "--robot.locomotion=ideal",
        f"--robot.camera_height={CAM}",
        f"--robot.camera_width={CAM}",
        "--robot.seed=5",
        f"--robot.calibration_dir={calib_dir}",
        "--teleop.type=hclm_expert",
        "--teleop.discover_packages_path=hclm_lerobot",
        f"--teleop.calibration_dir={calib_dir}",
        "--dataset.repo_id=local/lerobot_record",
        f"--dataset.root={root}",
        "--dataset.num_episodes=2",
        "--dataset.episode_time_s=1.5",
        "--dataset.reset_time_s=0",
        "--dataset.fps=20",
        "--dataset.single_task=handover_kitchen",
        "--dataset.video=false",
        "--dataset.push_to_hub=false",
        "--display_data=false",
        "--play_sounds=false",
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-4000:]

    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset("local/lerobot_record", root=root)
    assert ds.num_episodes == 2 and ds.fps == 20 and ds.meta.robot_type == "hclm_dual_sim"
    assert ds.meta.features[schema.OBS_STATE]["names"] == list(schema.STATE_NAMES)
    first = [int(i) for i in ds.meta.episodes["dataset_from_index"]]
    fresh = HCLMDualSim(HCLMDualSimConfig(seed=5, render_cameras=False, calibration_dir=calib_dir, **FAST))
    fresh.connect()
    try:
        for k, index in enumerate(first):
            if k:
                fresh.reset_episode()
            expected = _state(fresh.get_observation())
            np.testing.assert_allclose(ds[index][schema.OBS_STATE].numpy(), expected, atol=1e-5)
    finally:
        fresh.disconnect()


def test_first_quaternion_sign_is_the_same_in_every_episode_for_a_robot_facing_the_other_way():
    """Robot 2's first EE quaternion (≈ (0, 0, 0, ±1)) gets one sign whatever sign the simulator's
    w >= 0 convention happened to give; later states stay continuous with the previous one."""
    pos = np.array([[0.4, 0.0, 0.4], [1.4, 0.0, 0.4]])
    a = np.array([0.99, 0.1, 0.0, 0.05])
    b = np.array([0.004, -0.14, 0.003, 0.99])
    firsts = []
    for sign_b in (1.0, -1.0):
        view = PolicyFrame("W")
        view.begin_episode(CanonicalFrame.identity())
        quat = np.stack([a, sign_b * b])
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        first = schema.split_state(view.state(pos, quat, np.zeros(2))).quat
        firsts.append(first)
        assert first[0, 0] > 0 and first[1, 3] > 0
        later = schema.split_state(view.state(pos, -quat, np.zeros(2))).quat  # the simulator flips: continuity
        np.testing.assert_allclose(later, first)
    np.testing.assert_allclose(firsts[0], firsts[1])
