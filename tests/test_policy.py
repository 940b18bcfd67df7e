"""The HCLM diffusion policy: registration, config validation, training, valid actions, round trips.

Everything runs on a tiny synthetic dual-frame dataset (2 episodes x 30 frames, 32x32 images)
with a small U-Net, so the file stays well under a minute on two CPU cores.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.lerobot_types import TransitionKey
from lerobot.policies import get_policy_class, make_policy, make_pre_post_processors
from lerobot.policies.diffusion.modeling_diffusion import DiffusionModel
from lerobot.processor.converters import batch_to_transition
from lerobot.utils.constants import OBS_IMAGES

from hclm_lerobot.datasets import schema
from hclm_lerobot.errors import ConfigError, DatasetError
from hclm_lerobot.policies.hclm_diffusion import (
    HCLMDiffusionConfig,
    HCLMSelectFrameProcessorStep,
)
from hclm_lerobot.policies.hclm_diffusion.modeling_hclm_diffusion import POSITION_INDICES, HCLMDiffusionPolicy
from hclm_lerobot.policies.hclm_diffusion.processor_hclm_diffusion import (
    binarize_grippers,
    normalize_quaternions,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
FPS = 20
EPISODE_LEN = 30
IMAGE_HW = (32, 32)
ENV_DIM = 7  # one object: pos (3) + quat (4)

# Small everything: two U-Net stages of 32/64 channels, a two-layer CNN with 8 keypoints, the 32x32
# images neither resized nor cropped.
TINY = dict(
    device="cpu",
    down_dims=(32, 64),
    diffusion_step_embed_dim=16,
    vision_cnn_channels=(8, 16),
    vision_cnn_strides=(2, 2),
    spatial_softmax_num_keypoints=8,
    resize_shape=None,
    crop_shape=None,
    num_inference_steps=5,
    num_action_samples=1,  # one sample per observation, so a test's noise (B, H, 16) fixes the chunk; K > 1 is tested on its own
)


# --- A dual-frame synthetic dataset whose world copies are computed with scipy ------------------
def _synthetic_episode(rng: np.random.Generator) -> list[dict]:
    """One episode: both EEs move at constant velocity and spin about z; grippers close halfway;
    action(k) = state(k + 1). World copies: p_W = R p + t, q_W = q_ref q (scipy, independently)."""
    rot_ref = Rotation.random(random_state=rng)
    t_ref = rng.uniform(-2.0, 2.0, size=3)
    T_world_ref = np.eye(4)
    T_world_ref[:3, :3] = rot_ref.as_matrix()
    T_world_ref[:3, 3] = t_ref

    dt = 1.0 / FPS
    p0 = rng.uniform(-0.5, 0.5, size=(2, 3))
    vel = rng.uniform(-0.2, 0.2, size=(2, 3))  # [m/s]
    rot0 = Rotation.random(2, random_state=rng)
    omega = rng.uniform(-0.5, 0.5, size=2)  # [rad/s]
    obj_pos = rng.uniform(-1.0, 1.0, size=3)
    obj_rot = Rotation.random(random_state=rng)

    def pose(k: int, world: bool):
        pos = p0 + vel * k * dt
        rots = [Rotation.from_rotvec([0.0, 0.0, omega[r] * k * dt]) * rot0[r] for r in range(2)]
        grip = np.array([float(k >= EPISODE_LEN // 2), float(k < EPISODE_LEN // 2)])
        if world:
            pos = pos @ rot_ref.as_matrix().T + t_ref
            rots = [rot_ref * r for r in rots]
        quat = np.stack([r.as_quat(scalar_first=True) for r in rots])
        return schema.state_vector(pos, quat, grip)

    def env(world: bool):
        pos, rot = obj_pos, obj_rot
        if world:
            pos, rot = rot_ref.apply(obj_pos) + t_ref, rot_ref * obj_rot
        return np.concatenate([pos, rot.as_quat(scalar_first=True)]).astype(np.float32)

    q_ref = rot_ref.as_quat(scalar_first=True)
    base_pose = np.concatenate([t_ref, q_ref, t_ref + [1.0, 0.0, 0.0], q_ref]).astype(np.float32)
    frames = []
    for k in range(EPISODE_LEN):
        nxt = min(k + 1, EPISODE_LEN - 1)
        frame = {
            key: np.full((*IMAGE_HW, 3), (8 * k + 40 * i) % 256, dtype=np.uint8)
            for i, key in enumerate(schema.IMAGE_KEYS)
        }
        frame.update(
            {
                schema.OBS_STATE: pose(k, world=False),
                schema.ACTION: pose(nxt, world=False),
                schema.OBS_STATE_WORLD: pose(k, world=True),
                schema.ACTION_WORLD: pose(nxt, world=True),
                schema.OBS_BASE_POSE_WORLD: base_pose,
                schema.OBS_T_WORLD_REF: T_world_ref.astype(np.float32).ravel(),
                schema.OBS_ENV_STATE: env(world=False),
                schema.OBS_ENV_STATE_WORLD: env(world=True),
                "task": "handover",
            }
        )
        frames.append(frame)
    return frames


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("hclm_ds") / "ds"
    features = schema.dual_robot_features(image_hw=IMAGE_HW, use_videos=False, env_state_dim=ENV_DIM)
    ds = LeRobotDataset.create("local/hclm_tiny", fps=FPS, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for _ in range(2):
        for frame in _synthetic_episode(rng):
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def meta(dataset_root) -> LeRobotDatasetMetadata:
    return LeRobotDatasetMetadata("local/hclm_tiny", root=dataset_root)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def batch(dataset_root, meta) -> dict:
    """Every training sample of the tiny dataset in one batch, with an action.world chunk too."""
    cfg = HCLMDiffusionConfig(**TINY)
    delta = resolve_delta_timestamps(cfg, meta)
    delta[schema.ACTION_WORLD] = delta[schema.ACTION]
    ds = LeRobotDataset("local/hclm_tiny", root=dataset_root, delta_timestamps=delta)
    return next(iter(torch.utils.data.DataLoader(ds, batch_size=len(ds), shuffle=False)))


def _features(meta) -> dict:
    """The dataset's features as LeRobot's policy features (what make_policy hands the config)."""
    from lerobot.utils.feature_utils import dataset_to_policy_features

    return dataset_to_policy_features(meta.features)


def _policy_and_processors(meta, **overrides):
    cfg = HCLMDiffusionConfig(**{**TINY, **overrides})
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    return cfg, policy, pre, post


def _train(policy, pre, batch, steps: int, lr: float = 1e-3) -> list[float]:
    torch.manual_seed(0)
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    policy.train()
    losses = []
    for _ in range(steps):
        loss, _ = policy.forward(pre(dict(batch)))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    policy.eval()
    return losses


def _current_observation(batch: dict, i: int) -> dict:
    """Sample i's latest observation as a robot would send it: no batch, no history axis."""
    return {
        k: v[i, -1] for k, v in batch.items() if k.startswith("observation.") and not k.endswith("_is_pad")
    }


def _save(policy, pre, post, path: Path) -> None:
    policy.save_pretrained(path)
    pre.save_pretrained(path)
    post.save_pretrained(path)


def _first_actions(runs, obs: dict, noise: torch.Tensor) -> list[torch.Tensor]:
    """The first postprocessed action of each (policy, pre, post) from ``obs`` with the same noise."""
    outputs = []
    for p, pr, po in runs:
        p.eval()
        p.reset()
        outputs.append(po(p.select_action(pr(dict(obs)), noise=noise.clone())))
    return outputs


def _assert_valid_actions(action: torch.Tensor) -> None:
    for sl in schema.QUAT_SLICES:
        q = action[..., sl]
        torch.testing.assert_close(torch.linalg.vector_norm(q, dim=-1), torch.ones(q.shape[:-1]))
        assert bool((q[..., 0] >= 0).all())
    grip = action[..., list(schema.GRIPPER_INDICES)]
    assert bool(((grip == 0) | (grip == 1)).all())


# --- Registration and config ---------------------------------------------------------------------
def test_registered_and_found_by_naming_convention():
    """LeRobot resolves type "hclm_diffusion" to our config, policy and processor factory."""
    assert PreTrainedConfig.get_choice_class("hclm_diffusion") is HCLMDiffusionConfig
    assert get_policy_class("hclm_diffusion") is HCLMDiffusionPolicy
    cfg = HCLMDiffusionConfig(device="cpu")
    assert cfg.type == "hclm_diffusion" and cfg.frame == "BW"
    assert HCLMDiffusionConfig(device="cpu", frame="w").frame == "W"
    pre, post = make_pre_post_processors(cfg)  # make_hclm_diffusion_pre_post_processors, by name
    assert any(isinstance(step, HCLMSelectFrameProcessorStep) for step in pre.steps)
    assert cfg.noise_scheduler_type == "DDIM" and cfg.num_inference_steps == 10
    assert cfg.num_action_samples == 8
    assert cfg.pretrained_backbone_weights is None and cfg.use_group_norm
    assert cfg.drop_n_last_frames == cfg.horizon - cfg.n_action_steps - cfg.n_obs_steps + 1


@pytest.mark.parametrize(
    "kwargs",
    [
        {"frame": "world"},
        {"n_action_steps": 20},  # > horizon
        {"n_obs_steps": 10},  # n_action_steps > horizon - n_obs_steps + 1
        {"horizon": 18},  # not a multiple of 2 ** len(down_dims) (DiffusionConfig's own check)
        {"gripper_threshold": 1.5},
        {"num_inference_steps": 0},
        {"down_dims": (60, 128)},  # not divisible by n_groups
        {"pretrained_backbone_weights": "ResNet18_Weights.IMAGENET1K_V1"},  # with GroupNorm
        {"prediction_type": "velocity"},
        {"relative_position_scale_m": 0.0},
        {"relative_position_scale_m": float("nan")},
        {"ema_power": 0.0},
        {"ema_max_decay": 1.0},
        {"num_action_samples": 0},
        {"image_obs_steps": 0},
        {"image_obs_steps": 3},  # > n_obs_steps
    ],
)
def test_invalid_config_raises(kwargs):
    with pytest.raises(ConfigError):
        HCLMDiffusionConfig(device="cpu", **kwargs)


@pytest.mark.parametrize("use_env_state", [False, True])
def test_policy_that_would_see_only_the_ee_poses_is_rejected(use_env_state):
    """No cameras and no (or no usable) environment state: not enough to condition on, said clearly."""
    cfg = HCLMDiffusionConfig(**TINY, use_images=False, use_env_state=use_env_state)
    cfg.input_features = {schema.OBS_STATE: PolicyFeature(FeatureType.STATE, (16,))}
    cfg.output_features = {schema.ACTION: PolicyFeature(FeatureType.ACTION, (16,))}
    with pytest.raises(ConfigError, match="environment_state"):
        HCLMDiffusionPolicy(cfg)


def test_default_policy_observes_wrist_images_and_ee_poses_only(meta):
    """The default config on a dataset that records everything (world copies, base poses,
    T_world_ref, the environment state): its inputs are the two wrist images and the EE state, the
    privileged environment state is not among them, nor in the U-Net's conditioning width."""
    cfg = HCLMDiffusionConfig(device="cpu")
    assert cfg.use_images and not cfg.use_env_state
    assert schema.OBS_ENV_STATE in meta.features
    policy = make_policy(cfg, ds_meta=meta)
    assert set(cfg.input_features) == {schema.OBS_STATE, *schema.IMAGE_KEYS}
    assert schema.OBS_ENV_STATE not in cfg.input_features and cfg.env_state_feature is None
    assert policy.diffusion.n_props == 0 and schema.OBS_ENV_STATE not in policy._queues
    enc = policy.diffusion.rgb_encoder
    feature_dim = (enc[0] if cfg.use_separate_rgb_encoder_per_camera else enc).feature_dim
    cond = (schema.STATE_DIM + feature_dim * len(schema.IMAGE_KEYS)) * cfg.n_obs_steps + cfg.diffusion_step_embed_dim
    assert policy.diffusion.unet.mid_modules[0].cond_encoder[-1].in_features == cond


def test_privileged_state_only_policy_keeps_the_environment_state(meta):
    """use_images=False, use_env_state=True: the EE state and the environment state; the dual-frame
    extras and the cameras are not inputs."""
    cfg = HCLMDiffusionConfig(**TINY, use_images=False, use_env_state=True)
    make_policy(cfg, ds_meta=meta)
    assert set(cfg.input_features) == {schema.OBS_STATE, schema.OBS_ENV_STATE}
    assert set(cfg.output_features) == {schema.ACTION}
    assert cfg.image_features == {}


def test_privileged_policy_on_a_dataset_without_environment_state_is_rejected(meta):
    cfg = HCLMDiffusionConfig(**TINY, use_env_state=True)
    cfg.input_features = {k: v for k, v in _features(meta).items() if k != schema.OBS_ENV_STATE}
    cfg.output_features = {schema.ACTION: PolicyFeature(FeatureType.ACTION, (16,))}
    with pytest.raises(ConfigError, match="use_env_state"):
        HCLMDiffusionPolicy(cfg)


# --- Processor steps -----------------------------------------------------------------------------
def test_action_projection_gives_unit_quaternions_same_rotation_and_binary_grippers():
    """q -> q/|q| with w >= 0 is the same rotation; positions untouched; zero q -> identity."""
    gen = torch.Generator().manual_seed(0)
    raw = torch.randn(64, 16, generator=gen) * 3
    raw[0, 3:7] = 0.0
    out = binarize_grippers(normalize_quaternions(raw), threshold=0.5)
    _assert_valid_actions(out)
    torch.testing.assert_close(out[0, 3:7], torch.tensor([1.0, 0.0, 0.0, 0.0]))
    for sl, pos in zip(schema.QUAT_SLICES, schema.POS_SLICES, strict=True):
        q_in = raw[1:, sl] / torch.linalg.vector_norm(raw[1:, sl], dim=-1, keepdim=True)
        dots = (q_in * out[1:, sl]).sum(-1).abs()
        torch.testing.assert_close(dots, torch.ones_like(dots))  # ±q: same rotation
        torch.testing.assert_close(out[:, pos], raw[:, pos])
    idx = list(schema.GRIPPER_INDICES)
    torch.testing.assert_close(out[:, idx], (raw[:, idx] >= 0.5).float())


def test_world_frame_chunk_matches_recorded_world_action(batch):
    """The W step's composed action chunk equals the recorded action.world (scipy) up to q sign."""
    cfg = HCLMDiffusionConfig(**TINY, frame="W")
    out = HCLMSelectFrameProcessorStep(frame="W")(batch_to_transition(dict(batch)))
    action, recorded = out[TransitionKey.ACTION], batch[schema.ACTION_WORLD]
    assert action.shape == recorded.shape == (len(recorded), cfg.horizon, 16)
    for pos in schema.POS_SLICES:
        torch.testing.assert_close(action[..., pos], recorded[..., pos], atol=1e-5, rtol=0)
    for sl in schema.QUAT_SLICES:
        dots = (action[..., sl] * recorded[..., sl]).sum(-1).abs()
        torch.testing.assert_close(dots, torch.ones_like(dots), atol=1e-5, rtol=0)
    obs = out[TransitionKey.OBSERVATION]
    torch.testing.assert_close(obs[schema.OBS_STATE], batch[schema.OBS_STATE_WORLD])
    torch.testing.assert_close(obs[schema.OBS_ENV_STATE], batch[schema.OBS_ENV_STATE_WORLD])


def test_world_frame_step_rejects_inconsistent_copies(batch):
    batch = dict(batch)
    batch[schema.OBS_T_WORLD_REF] = torch.eye(4).flatten().expand_as(batch[schema.OBS_T_WORLD_REF]).clone()
    with pytest.raises(DatasetError, match="T_world_ref"):
        HCLMSelectFrameProcessorStep(frame="W")(batch_to_transition(dict(batch)))


# --- Training and acting -------------------------------------------------------------------------
def test_state_only_training_learns_and_actions_are_valid(meta, batch):
    """30 steps on a trivially learnable set (chunks are linear in time): the denoising loss falls
    several-fold; the postprocessed actions have unit quaternions and binary grippers.

    The test predicts the clean chunk ("sample"): an epsilon-predicting U-Net, the default, needs
    a few hundred steps before its loss leaves ~1 (checked for finiteness below)."""
    cfg, policy, pre, post = _policy_and_processors(meta, use_images=False, use_env_state=True, prediction_type="sample")
    losses = _train(policy, pre, batch, steps=30, lr=3e-3)
    assert np.all(np.isfinite(losses))
    assert np.mean(losses[-5:]) < 0.3 * np.mean(losses[:5]), losses

    policy.reset()
    obs = _current_observation(batch, 3)
    actions = [post(policy.select_action(pre(dict(obs)))) for _ in range(cfg.n_action_steps + 1)]
    assert actions[0].shape == (1, 16)
    _assert_valid_actions(torch.cat(actions))


def test_default_epsilon_policy_loss_is_finite(meta, batch):
    _, policy, pre, _ = _policy_and_processors(meta, use_images=False, use_env_state=True)
    assert np.all(np.isfinite(_train(policy, pre, batch, steps=3)))


def test_image_policy_trains_and_acts(meta, batch):
    cfg, policy, pre, post = _policy_and_processors(meta, use_images=True, crop_shape=(28, 28))
    assert set(cfg.image_features) == set(schema.IMAGE_KEYS)
    batch = {k: v[:4] for k, v in batch.items() if isinstance(v, torch.Tensor)}
    losses = _train(policy, pre, batch, steps=2)
    assert np.all(np.isfinite(losses))
    policy.reset()
    action = post(policy.select_action(pre(_current_observation(batch, 0))))
    assert action.squeeze(0).shape == (16,)
    _assert_valid_actions(action)


def test_images_at_the_last_image_obs_steps_only(dataset_root, meta):
    """n_obs_steps 3, image_obs_steps 1: the conditioning is the three states followed by each
    camera's encoding of the latest image alone (computed here from the encoders directly), the
    earlier images do not move it, and the policy trains and acts."""
    cfg, policy, pre, post = _policy_and_processors(meta, use_images=True, n_obs_steps=3, image_obs_steps=1)
    assert cfg.image_steps == 1
    ds = LeRobotDataset("local/hclm_tiny", root=dataset_root, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    raw = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=False)))
    batch = pre(dict(raw))
    batch[OBS_IMAGES] = torch.stack([batch[key] for key in cfg.image_features], dim=-4)
    model = policy.diffusion
    model.eval()
    with torch.no_grad():
        cond = model._prepare_global_conditioning(batch)
        images = batch[OBS_IMAGES][:, -1]  # (B, n_cameras, C, H, W)
        expected = torch.cat(
            [batch[schema.OBS_STATE].flatten(start_dim=1)] + [enc(images[:, i]) for i, enc in enumerate(model.rgb_encoder)], dim=-1
        )
        torch.testing.assert_close(cond, expected)
        earlier = dict(batch)
        earlier[OBS_IMAGES] = batch[OBS_IMAGES].clone()
        earlier[OBS_IMAGES][:, :-1] = torch.rand_like(earlier[OBS_IMAGES][:, :-1])
        torch.testing.assert_close(model._prepare_global_conditioning(earlier), cond)
        latest = dict(batch)
        latest[OBS_IMAGES] = batch[OBS_IMAGES].clone()
        latest[OBS_IMAGES][:, -1] = torch.rand_like(latest[OBS_IMAGES][:, -1])
        assert not torch.allclose(model._prepare_global_conditioning(latest), cond)
    assert cond.shape[1] == 3 * 16 + 2 * model.rgb_encoder[0].feature_dim
    losses = _train(policy, pre, {k: v for k, v in raw.items() if isinstance(v, torch.Tensor)}, steps=2)
    assert np.all(np.isfinite(losses))
    policy.reset()
    obs = {k: v[0, -1] for k, v in raw.items() if k.startswith("observation.") and not k.endswith("_is_pad")}
    _assert_valid_actions(post(policy.select_action(pre(obs))))


def test_world_frame_policy_normalises_with_world_statistics(meta, batch):
    """A "W" policy's preprocessed state and action fill [-1, 1] (MIN_MAX of the world copies; the
    canonical statistics would put them outside), and its training loss is finite."""
    _, policy, pre, _ = _policy_and_processors(meta, use_images=False, use_env_state=True, frame="W")
    processed = pre(dict(batch))
    for key in (schema.OBS_STATE, schema.ACTION):
        values = processed[key]
        assert float(values.abs().max()) <= 1.0 + 1e-4, key
        assert float(values.amax()) > 0.99 and float(values.amin()) < -0.99, key
    assert np.all(np.isfinite(_train(policy, pre, batch, steps=2)))


def test_save_and_load_give_identical_actions(meta, batch, tmp_path):
    cfg, policy, pre, post = _policy_and_processors(meta, use_images=False, use_env_state=True)
    _train(policy, pre, batch, steps=2)
    _save(policy, pre, post, tmp_path)

    loaded = HCLMDiffusionPolicy.from_pretrained(tmp_path)
    loaded_pre, loaded_post = make_pre_post_processors(loaded.config, pretrained_path=str(tmp_path))
    assert [type(s) for s in loaded_post.steps] == [type(s) for s in post.steps]

    obs = _current_observation(batch, 5)
    noise = torch.randn(1, cfg.horizon, 16, generator=torch.Generator().manual_seed(1))
    outputs = _first_actions(((policy, pre, post), (loaded, loaded_pre, loaded_post)), obs, noise)
    torch.testing.assert_close(outputs[0], outputs[1], atol=0, rtol=0)


# --- Residual (relative) position targets ----------------------------------------------------------
@pytest.mark.parametrize("frame", ["BW", "W"])
def test_relative_target_is_metric_offset_from_current_ee_position(meta, batch, frame):
    """The U-Net's position target is (p_action - p_now) / scale in metres, checked against the raw
    dataset values (world copies for "W"); to_absolute inverts it exactly."""
    cfg, policy, pre, _ = _policy_and_processors(meta, use_images=False, use_env_state=True, frame=frame)
    processed = pre(dict(batch))
    model = policy.diffusion
    target = model.to_relative(processed[schema.ACTION], processed[schema.OBS_STATE])

    state_key = schema.OBS_STATE if frame == "BW" else schema.OBS_STATE_WORLD
    raw_state = batch[state_key][:, -1].double().numpy()
    raw_action = batch[schema.ACTION].double()
    if frame == "W":  # the world chunk, composed independently of the model
        from hclm_lerobot.policies.hclm_diffusion.processor_hclm_diffusion import bw_chunk_to_world

        raw_action = bw_chunk_to_world(
            raw_action, batch[schema.OBS_STATE].double(), batch[schema.OBS_STATE_WORLD].double(),
            batch[schema.OBS_T_WORLD_REF].double(),
        )
    raw_action = raw_action.numpy()
    for sl in schema.POS_SLICES:
        expected = (raw_action[..., sl] - raw_state[:, None, sl]) / cfg.relative_position_scale_m
        np.testing.assert_allclose(target[..., sl].double().numpy(), expected, atol=2e-5)
    others = [i for i in range(16) if not any(sl.start <= i < sl.stop for sl in schema.POS_SLICES)]
    torch.testing.assert_close(target[..., others], processed[schema.ACTION][..., others])
    torch.testing.assert_close(model.to_absolute(target, processed[schema.OBS_STATE]), processed[schema.ACTION],
                               atol=1e-5, rtol=0)


@pytest.mark.parametrize("frame", ["BW", "W"])
def test_object_relative_features_are_metric_prop_minus_ee(meta, batch, frame):
    """(p_prop - p_ee) / scale for both robots and every prop, from the raw dataset values."""
    cfg, policy, pre, _ = _policy_and_processors(meta, use_images=False, use_env_state=True, frame=frame)
    model = policy.diffusion
    assert model.n_props >= 1
    processed = pre(dict(batch))
    rel = model.object_relative(processed[schema.OBS_STATE], processed[schema.OBS_ENV_STATE])
    world = frame == "W"
    state = batch[schema.OBS_STATE_WORLD if world else schema.OBS_STATE].double().numpy()
    env = batch[schema.OBS_ENV_STATE_WORLD if world else schema.OBS_ENV_STATE].double().numpy()
    expected = []
    for sl in schema.POS_SLICES:
        for k in range(model.n_props):
            expected.append((env[..., 7 * k : 7 * k + 3] - state[..., sl]) / cfg.relative_position_scale_m)
    np.testing.assert_allclose(rel.double().numpy(), np.concatenate(expected, axis=-1), atol=2e-5)
    # ... and they reach the U-Net: its conditioning is wider by 2 * n_props * 3 per step.
    base = schema.STATE_DIM + env.shape[-1]
    assert model.unet.mid_modules[0].cond_encoder[-1].in_features == (base + 6 * model.n_props) * cfg.n_obs_steps + cfg.diffusion_step_embed_dim


@pytest.mark.parametrize("frame", ["BW", "W"])
def test_ee_relative_features_are_metric_ee2_minus_ee1_and_reach_the_unet(meta, batch, frame):
    """(p_ee_2 - p_ee_1) / scale per step, from the raw dataset values; the image policy's
    conditioning ends each step with them, and trains with them."""
    cfg, policy, pre, _ = _policy_and_processors(meta, use_images=True, ee_relative_features=True, frame=frame)
    model = policy.diffusion
    small = {k: v[:4] for k, v in batch.items() if isinstance(v, torch.Tensor)}
    processed = pre(dict(small))
    state = small[schema.OBS_STATE_WORLD if frame == "W" else schema.OBS_STATE].double().numpy()
    p1, p2 = (state[..., sl] for sl in schema.POS_SLICES)
    expected = (p2 - p1) / cfg.relative_position_scale_m
    np.testing.assert_allclose(model.ee_relative(processed[schema.OBS_STATE]).double().numpy(), expected, atol=2e-5)
    processed[OBS_IMAGES] = torch.stack([processed[key] for key in cfg.image_features], dim=-4)
    with torch.no_grad():
        cond = model._prepare_global_conditioning(processed).reshape(4, cfg.n_obs_steps, -1)
    np.testing.assert_allclose(cond[..., -3:].double().numpy(), expected, atol=2e-5)
    assert np.all(np.isfinite(_train(policy, pre, small, steps=2)))


def test_relative_policy_without_statistics_refuses_to_act(meta, batch):
    """Built without dataset statistics (and not loaded from a checkpoint): a clear ConfigError."""
    cfg = HCLMDiffusionConfig(**{**TINY, "use_images": False, "use_env_state": True})
    make_policy(cfg, ds_meta=meta)  # fills the features
    bare = HCLMDiffusionPolicy(cfg)
    _, _, pre, _ = _policy_and_processors(meta, use_images=False, use_env_state=True)
    with pytest.raises(ConfigError, match="position statistics"):
        bare.reset()
        bare.select_action(pre(_current_observation(batch, 0)))


def test_absolute_parametrisation_still_available(meta, batch):
    cfg, policy, pre, post = _policy_and_processors(meta, use_images=False, use_env_state=True, relative_actions=False)
    assert np.all(np.isfinite(_train(policy, pre, batch, steps=2)))
    policy.reset()
    _assert_valid_actions(post(policy.select_action(pre(_current_observation(batch, 0)))))


# --- Consensus over K sampled chunks -----------------------------------------------------------------
@pytest.mark.parametrize(("use_images", "prediction_type"), [(False, "epsilon"), (False, "sample"), (True, "epsilon")])
def test_batched_k_sample_chunk_equals_k_sequential_samples(meta, batch, use_images, prediction_type):
    """generate_actions (one encoding of each observation, one batched pass over B K chunks with the
    per-step conditioning hoisted, closed-form DDIM) = the mean over k of K chunks sampled one at a
    time by LeRobot's own loop (``DiffusionModel.conditional_sample``: U-Net forward + diffusers'
    ``DDIMScheduler.step``), each from its own encoding of the observation and its own noise row
    from a seeded generator (numpy mean as the reference)."""
    k = 5
    cfg, policy, pre, _ = _policy_and_processors(
        meta, use_images=use_images, use_env_state=not use_images, num_action_samples=k, prediction_type=prediction_type, crop_shape=(28, 28) if use_images else None
    )
    _train(policy, pre, batch, steps=2)  # weights off their initialisation
    policy.eval()
    model = policy.diffusion
    processed = pre(dict(batch))
    if use_images:
        processed[OBS_IMAGES] = torch.stack([processed[key] for key in cfg.image_features], dim=-4)
    b = 3
    processed = {key: v[:b] if isinstance(v, torch.Tensor) else v for key, v in processed.items()}
    noise = torch.randn(b * k, cfg.horizon, 16, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        got = model.generate_actions(processed, noise=noise.clone())
        raw = []
        for i in range(b * k):
            one = {key: v[i // k : i // k + 1] if isinstance(v, torch.Tensor) else v for key, v in processed.items()}
            cond = model._prepare_global_conditioning(one)
            raw.append(DiffusionModel.conditional_sample(model, 1, global_cond=cond, noise=noise[i : i + 1].clone())[0])
    raw = torch.stack(raw).double().numpy().reshape(b, k, cfg.horizon, 16)
    assert np.abs(raw - raw.mean(axis=1, keepdims=True)).max() > 1e-3  # the K samples differ: the mean is real
    start = cfg.n_obs_steps - 1
    ref = torch.from_numpy(raw.mean(axis=1)[:, start : start + cfg.n_action_steps]).float()
    torch.testing.assert_close(got, model.to_absolute(ref, processed[schema.OBS_STATE]), atol=1e-5, rtol=0)
    assert got.shape == (b, cfg.n_action_steps, 16)


def test_k_sample_chunk_spread_shrinks_and_wrong_noise_is_refused(meta, batch):
    """Mean-of-K chunks scatter less over noise draws than single samples (by ~1/sqrt(K) for
    independent samples); noise for the wrong number of chunks is a ConfigError, not a broadcast."""
    cfg, policy, pre, _ = _policy_and_processors(meta, use_images=False, use_env_state=True)
    _train(policy, pre, batch, steps=30)
    processed = pre(dict(batch))
    one = {key: v[:1] if isinstance(v, torch.Tensor) else v for key, v in processed.items()}
    gen = torch.Generator().manual_seed(0)
    spreads = {}
    for k in (1, 8):
        policy.diffusion.config.num_action_samples = k
        with torch.no_grad():
            draws = torch.cat([policy.diffusion.generate_actions(one, noise=torch.randn(k, cfg.horizon, 16, generator=gen)) for _ in range(24)])
        spreads[k] = draws[..., list(POSITION_INDICES)].std(dim=0).mean().item()
    assert spreads[8] < 0.6 * spreads[1], spreads
    with pytest.raises(ConfigError, match="num_action_samples"):
        with torch.no_grad():
            policy.diffusion.generate_actions(one, noise=torch.randn(3, cfg.horizon, 16))
    policy.diffusion.config.num_action_samples = 1


# --- Weight averaging (EMA) --------------------------------------------------------------------------
def test_ema_update_is_the_stated_recursion(meta):
    """theta_ema <- d_k theta_ema + (1 - d_k) theta with d_k = min(max, 1 - (1 + k)^-power), in float64."""
    _, policy, _, _ = _policy_and_processors(meta, use_images=False, use_env_state=True, use_ema=True, ema_power=0.75, ema_max_decay=0.5)
    theta = next(policy.diffusion.parameters())
    avg = next(policy.diffusion_ema.parameters())
    assert not avg.requires_grad and all(a is not b for a, b in zip(policy.get_optim_params(), policy.diffusion_ema.parameters()))
    expected = avg.detach().double().clone()
    for k in range(4):
        with torch.no_grad():
            theta.add_(1.0 + k)  # new "trained" weights
        policy.update()
        decay = min(0.5, 1.0 - (1.0 + k) ** -0.75)  # 0 (a copy), 0.405, then clamped at 0.5
        expected = decay * expected + (1.0 - decay) * theta.detach().double()
        torch.testing.assert_close(avg.detach().double(), expected, atol=1e-6, rtol=0)
    assert int(policy.ema_updates) == 4


def test_ema_policy_samples_with_the_average_and_keeps_it_through_save_and_load(meta, batch, tmp_path):
    cfg, policy, pre, post = _policy_and_processors(meta, use_images=False, use_env_state=True, use_ema=True)
    obs = _current_observation(batch, 5)
    noise = torch.randn(1, cfg.horizon, 16, generator=torch.Generator().manual_seed(1))
    assert policy.sampling_model is policy.diffusion  # never updated: the trained weights
    torch.manual_seed(0)
    opt = torch.optim.Adam(policy.get_optim_params(), lr=1e-2)
    policy.train()
    for _ in range(3):
        loss, _ = policy.forward(pre(dict(batch)))
        opt.zero_grad()
        loss.backward()
        opt.step()
        policy.update()
    policy.eval()
    assert policy.sampling_model is policy.diffusion_ema
    processed = pre({k: v[5:6] for k, v in batch.items() if k.startswith("observation.") and not k.endswith("_is_pad")})
    with torch.no_grad():
        chunk = policy.predict_action_chunk(processed, noise=noise.clone())
        from_avg = policy.diffusion_ema.generate_actions(processed, noise=noise.clone())
        from_trained = policy.diffusion.generate_actions(processed, noise=noise.clone())
    torch.testing.assert_close(chunk, from_avg, atol=0, rtol=0)
    assert not torch.allclose(chunk, from_trained)

    _save(policy, pre, post, tmp_path)
    loaded = HCLMDiffusionPolicy.from_pretrained(tmp_path)
    assert int(loaded.ema_updates) == 3
    loaded_pre, loaded_post = make_pre_post_processors(loaded.config, pretrained_path=str(tmp_path))
    outputs = _first_actions(((policy, pre, post), (loaded, loaded_pre, loaded_post)), obs, noise)
    torch.testing.assert_close(outputs[0], outputs[1], atol=0, rtol=0)


def test_checkpoint_without_an_average_samples_with_its_trained_weights(meta, batch, tmp_path):
    """A checkpoint saved without an average (use_ema=False) loaded with the
    default use_ema=True: the average was never updated, so the trained weights act."""
    assert HCLMDiffusionConfig(device="cpu").use_ema
    cfg, policy, pre, post = _policy_and_processors(meta, use_images=False, use_env_state=True, use_ema=False)
    assert policy.diffusion_ema is None
    policy.update()  # a no-op without an average
    _train(policy, pre, batch, steps=2)
    _save(policy, pre, post, tmp_path)
    config = PreTrainedConfig.from_pretrained(tmp_path)
    config.use_ema = True
    loaded = HCLMDiffusionPolicy.from_pretrained(tmp_path, config=config)
    assert loaded.diffusion_ema is not None and int(loaded.ema_updates) == 0
    assert loaded.sampling_model is loaded.diffusion
    obs = _current_observation(batch, 5)
    noise = torch.randn(1, cfg.horizon, 16, generator=torch.Generator().manual_seed(1))
    outputs = _first_actions(((policy, pre, post), (loaded, pre, post)), obs, noise)
    torch.testing.assert_close(outputs[0], outputs[1], atol=0, rtol=0)


# --- The real CLI ----------------------------------------------------------------------------------
def test_lerobot_train_cli_writes_a_loadable_checkpoint(dataset_root, tmp_path):
    """`lerobot-train --policy.type=hclm_diffusion` (plugin loaded by discover_packages_path)."""
    out = tmp_path / "out"
    cmd = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=hclm_diffusion",
        "--policy.discover_packages_path=hclm_lerobot",
        "--policy.use_images=false",
        "--policy.use_env_state=true",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.down_dims=[32,64]",
        "--policy.use_ema=true",
        "--dataset.repo_id=local/hclm_tiny",
        f"--dataset.root={dataset_root}",
        "--dataset.video_backend=pyav",
        "--steps=2",
        "--batch_size=2",
        "--num_workers=0",
        "--log_freq=1",
        "--save_freq=2",
        f"--output_dir={out}",
        "--wandb.enable=false",
    ]
    python_path = os.pathsep.join(filter(None, [str(REPO_ROOT), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONPATH": python_path}
    result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-4000:]

    model_dir = out / "checkpoints" / "000002" / "pretrained_model"
    assert (model_dir / "model.safetensors").is_file()
    config = json.loads((model_dir / "config.json").read_text())
    assert config["type"] == "hclm_diffusion" and config["use_images"] is False
    assert config["down_dims"] == [32, 64]
    policy = HCLMDiffusionPolicy.from_pretrained(model_dir)
    assert int(policy.ema_updates) == 2  # lerobot-train called policy.update() after each step
    _, post = make_pre_post_processors(policy.config, pretrained_path=str(model_dir))
    assert [s.__class__.__name__ for s in post.steps][-2:] == [
        "HCLMNormalizeQuaternionsProcessorStep",
        "HCLMBinarizeGripperProcessorStep",
    ]
