"""The image path of the HCLM diffusion policy: crop augmentation, resize, encoder, forward/backward."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest
import torch
from torch import nn

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import OBS_IMAGES

from hclm_lerobot.datasets import schema
from hclm_lerobot.datasets.in_memory import resize_images
from hclm_lerobot.errors import ConfigError
from hclm_lerobot.policies.hclm_diffusion import HCLMDiffusionConfig
from hclm_lerobot.policies.hclm_diffusion.modeling_hclm_diffusion import HCLMDiffusionPolicy
from hclm_lerobot.policies.hclm_diffusion.vision import HCLMRgbEncoder, crop_images

HW = (32, 32)  # recorded size of the synthetic wrist images
TINY = dict(
    device="cpu", down_dims=(32, 64), diffusion_step_embed_dim=16, vision_cnn_channels=(8, 16),
    vision_cnn_strides=(2, 2), spatial_softmax_num_keypoints=8, resize_shape=(24, 24), crop_ratio=0.75,
    num_inference_steps=3, num_action_samples=2,
)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _policy(**overrides) -> HCLMDiffusionPolicy:
    cfg = HCLMDiffusionConfig(**{**TINY, **overrides})
    cfg.input_features = {
        schema.OBS_STATE: PolicyFeature(FeatureType.STATE, (schema.STATE_DIM,)),
        **{key: PolicyFeature(FeatureType.VISUAL, (3, *HW)) for key in schema.IMAGE_KEYS},
    }
    cfg.output_features = {schema.ACTION: PolicyFeature(FeatureType.ACTION, (schema.STATE_DIM,))}
    unit = {"min": -torch.ones(schema.STATE_DIM), "max": torch.ones(schema.STATE_DIM)}
    torch.manual_seed(0)
    return HCLMDiffusionPolicy(cfg, dataset_stats={schema.OBS_STATE: unit, schema.ACTION: unit})


def _batch(policy: HCLMDiffusionPolicy, b: int = 3) -> dict[str, torch.Tensor]:
    """A normalised training batch of the model's shapes (what the preprocessor hands it)."""
    cfg = policy.config
    g = torch.Generator().manual_seed(1)
    batch = {
        schema.OBS_STATE: torch.rand(b, cfg.n_obs_steps, schema.STATE_DIM, generator=g) * 2 - 1,
        schema.ACTION: torch.rand(b, cfg.horizon, schema.STATE_DIM, generator=g) * 2 - 1,
        "action_is_pad": torch.zeros(b, cfg.horizon, dtype=torch.bool),
    }
    for key in schema.IMAGE_KEYS:
        batch[key] = torch.randn(b, cfg.n_obs_steps, 3, *HW, generator=g)
    return batch


def test_default_crop_is_seven_eighths_of_the_resized_image():
    cfg = HCLMDiffusionConfig(device="cpu")
    assert cfg.vision_backbone == "cnn" and cfg.resize_shape == (64, 64) and cfg.crop_shape == (56, 56)
    assert cfg.use_separate_rgb_encoder_per_camera and cfg.crop_is_random


@pytest.mark.parametrize(
    "kwargs",
    [{"vision_backbone": "vgg11"}, {"vision_cnn_channels": (8, 16), "vision_cnn_strides": (2,)},
     {"vision_cnn_strides": (2, 3)}, {"vision_cnn_channels": ()}, {"vision_cnn_groups": 0}, {"crop_ratio": 0.0}],
)
def test_invalid_vision_config_raises(kwargs):
    with pytest.raises(ConfigError):
        HCLMDiffusionConfig(**{**TINY, **kwargs})


def test_random_crop_takes_one_window_per_image_and_eval_takes_the_centre():
    """Every random crop equals the input's window at some top-left corner in [0, H - h] x [0, W - w];
    over 64 images the corners differ; the eval crop is the window at ((H - h) // 2, (W - w) // 2)."""
    x = torch.randn(64, 3, 10, 12)
    h, w = 7, 8
    out = crop_images(x, (h, w), random=True, generator=torch.Generator().manual_seed(0))
    assert out.shape == (64, 3, h, w)
    corners = set()
    for i in range(64):
        found = [(t, l) for t in range(10 - h + 1) for l in range(12 - w + 1) if torch.equal(out[i], x[i, :, t:t + h, l:l + w])]
        assert found, i
        corners.add(found[0])
    assert len(corners) > 5
    centre = crop_images(x, (h, w), random=False)
    assert torch.equal(centre, x[:, :, 1:1 + h, 2:2 + w])
    with pytest.raises(ConfigError, match="does not fit"):
        crop_images(x, (11, 8), random=False)


def test_resize_commutes_with_the_per_channel_normalisation():
    """Resizing after the preprocessor's (x - mean) / std equals normalising the resized frames, so
    frames held at the policy's size (InMemoryDataset) meet the same encoder input as recorded ones."""
    x = torch.rand(5, 3, 32, 32)
    mean, std = torch.tensor([0.4, 0.5, 0.6])[:, None, None], torch.tensor([0.2, 0.25, 0.3])[:, None, None]
    torch.testing.assert_close(resize_images((x - mean) / std, (24, 24)), (resize_images(x, (24, 24)) - mean) / std, atol=1e-5, rtol=0)
    assert resize_images(x, (32, 32)) is x


def test_augmentation_keeps_shapes_and_leaves_the_state_untouched():
    """In training the encoder sees random 18x18 windows of the 24x24 resized images; in eval the
    centre one. The conditioning has the same shape in both modes, its state part is the input state
    exactly, only the image features move; the batch itself is not modified."""
    policy = _policy()
    model = policy.diffusion
    batch = _batch(policy)
    batch[OBS_IMAGES] = torch.stack([batch[k] for k in schema.IMAGE_KEYS], dim=-4)
    before = {k: v.clone() for k, v in batch.items()}
    enc = model.rgb_encoder[0]
    images = batch[OBS_IMAGES][:, :, 0].flatten(0, 1)
    conds = {}
    for train in (True, False):
        model.train(train)
        assert enc.preprocess(images).shape == (images.shape[0], 3, 18, 18)
        torch.manual_seed(4)
        conds[train] = model._prepare_global_conditioning(batch).reshape(3, policy.config.n_obs_steps, -1)
    assert conds[True].shape == conds[False].shape
    for cond in conds.values():
        torch.testing.assert_close(cond[..., : schema.STATE_DIM], batch[schema.OBS_STATE], atol=0, rtol=0)
    assert not torch.allclose(conds[True][..., schema.STATE_DIM:], conds[False][..., schema.STATE_DIM:])
    for k, v in before.items():
        assert torch.equal(batch[k], v), k


@pytest.mark.parametrize("separate", [True, False])
def test_image_policy_forward_and_backward_reach_every_encoder_weight(separate):
    """One training forward/backward at tiny size: a finite loss, and a non-zero gradient on every
    parameter of the camera encoder(s) and of the U-Net; then a chunk of valid shape in eval."""
    policy = _policy(use_separate_rgb_encoder_per_camera=separate)
    n_encoders = len(schema.IMAGE_KEYS) if separate else 1
    encoders = list(policy.diffusion.rgb_encoder) if separate else [policy.diffusion.rgb_encoder]
    assert len(encoders) == n_encoders and all(isinstance(e, HCLMRgbEncoder) for e in encoders)
    policy.train()
    loss, _ = policy.forward(_batch(policy))
    assert torch.isfinite(loss)
    loss.backward()
    for name, p in policy.diffusion.named_parameters():
        assert p.grad is not None and float(p.grad.abs().sum()) > 0, name
    policy.eval()
    obs = {k: v for k, v in _batch(policy, b=2).items() if k.startswith("observation.")}
    chunk = policy.predict_action_chunk(obs)
    assert chunk.shape == (2, policy.config.n_action_steps, schema.STATE_DIM) and torch.isfinite(chunk).all()


def test_resnet18_backbone_by_one_flag():
    """vision_backbone="resnet18": torchvision's ResNet-18 from scratch, BatchNorm replaced by GroupNorm."""
    policy = _policy(vision_backbone="resnet18", spatial_softmax_num_keypoints=4)
    enc = policy.diffusion.rgb_encoder[0]
    assert not any(isinstance(m, nn.BatchNorm2d) for m in enc.modules())
    assert any(isinstance(m, nn.GroupNorm) for m in enc.backbone.modules())
    assert sum(p.numel() for p in enc.backbone.parameters()) > 10_000_000
    loss, _ = policy.forward(_batch(policy, b=2))
    assert torch.isfinite(loss)
