"""The wrist-image encoder of the HCLM diffusion policy: resize, crop, a small CNN, spatial softmax.

Per image ``x`` of shape ``(3, H, W)`` (normalised by the preprocessor), :class:`HCLMRgbEncoder` computes

    x_r = resize(x, resize_shape)                (datasets.in_memory.resize_images: bilinear, antialiased;
                                                 skipped for frames held at that size already)
    x_c = crop(x_r, crop_shape)                  (training: a random window per image; eval: the centre)
    F   = backbone(x_c)                          (C, h, w) feature map
    k_j = sum_p softmax_p(a_j(F))_p * u_p         (spatial softmax: the expected image position u_p of
                                                 each of the ``spatial_softmax_num_keypoints`` maps a_j)
    z   = relu(W [k_1 ... k_K] + b)              (2 K features)

The backbone is ``vision_backbone``: ``"cnn"``, a stack of 3x3 convolutions (stride 2 for every
entry of ``vision_cnn_strides`` equal to 2) with GroupNorm and ReLU, channels
``vision_cnn_channels``; or a torchvision ResNet (``"resnet18"``, ``"resnet34"``, ...) built from
scratch (nothing is downloaded) without its pooling and classifier, BatchNorm replaced by
GroupNorm when ``use_group_norm``. The random crop is the usual diffusion-policy augmentation: the
scene shifts by up to ``resize - crop`` pixels, independently per image and observation step.
"""

from __future__ import annotations

import torch
import torchvision
from torch import Tensor, nn

from lerobot.policies.diffusion.modeling_diffusion import SpatialSoftmax

from hclm_lerobot.datasets.in_memory import resize_images
from hclm_lerobot.errors import ConfigError

from .configuration_hclm_diffusion import CNN_BACKBONE

__all__ = ["HCLMRgbEncoder", "crop_images", "resize_images"]


def crop_images(images: Tensor, hw: tuple[int, int], random: bool, generator: torch.Generator | None = None) -> Tensor:
    """``(N, C, H, W)`` -> ``(N, C, h, w)`` windows: the centre one (``random=False``; top-left at
    ``((H - h) // 2, (W - w) // 2)``), or one top-left corner per image drawn uniformly from
    ``[0, H - h] x [0, W - w]``."""
    n, _, height, width = images.shape
    h, w = hw
    if h > height or w > width:
        raise ConfigError(f"crop {hw} does not fit in images of {height}x{width}.")
    if not random:
        top, left = (height - h) // 2, (width - w) // 2
        return images[:, :, top:top + h, left:left + w]
    # One slice per image (faster on CPU than one advanced-indexing gather over the batch).
    top = torch.randint(0, height - h + 1, (n,), generator=generator).tolist()
    left = torch.randint(0, width - w + 1, (n,), generator=generator).tolist()
    return torch.stack([images[i, :, t:t + h, l:l + w] for i, (t, l) in enumerate(zip(top, left, strict=True))])


def _small_cnn(channels: tuple[int, ...], strides: tuple[int, ...], groups: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    c_in = 3
    for c_out, stride in zip(channels, strides, strict=True):
        layers += [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), nn.GroupNorm(min(groups, c_out), c_out), nn.ReLU()]
        c_in = c_out
    return nn.Sequential(*layers)


def _resnet(name: str, use_group_norm: bool) -> nn.Sequential:
    if not hasattr(torchvision.models, name):
        raise ConfigError(f"vision_backbone={name!r} is neither {CNN_BACKBONE!r} nor a torchvision ResNet.")
    backbone = nn.Sequential(*list(getattr(torchvision.models, name)(weights=None).children())[:-2])
    if use_group_norm:
        for parent in list(backbone.modules()):
            for child_name, child in parent.named_children():
                if isinstance(child, nn.BatchNorm2d):
                    setattr(parent, child_name, nn.GroupNorm(child.num_features // 16, child.num_features))
    return backbone


class HCLMRgbEncoder(nn.Module):
    """``(N, 3, H, W)`` normalised images -> ``(N, 2 K)`` keypoint features (module docstring)."""

    def __init__(self, config) -> None:
        super().__init__()
        self.resize_shape = tuple(config.resize_shape) if config.resize_shape is not None else None
        self.crop_shape = tuple(config.crop_shape) if config.crop_shape is not None else None
        self.crop_is_random = config.crop_is_random
        if config.vision_backbone == CNN_BACKBONE:
            self.backbone = _small_cnn(tuple(config.vision_cnn_channels), tuple(config.vision_cnn_strides), config.vision_cnn_groups)
        else:
            self.backbone = _resnet(config.vision_backbone, config.use_group_norm)
        image_shape = next(iter(config.image_features.values())).shape
        hw = self.crop_shape or self.resize_shape or tuple(image_shape[1:])
        with torch.no_grad():
            feature_map = self.backbone(torch.zeros(1, image_shape[0], *hw)).shape[1:]
        self.pool = SpatialSoftmax(feature_map, num_kp=config.spatial_softmax_num_keypoints)
        self.feature_dim = config.spatial_softmax_num_keypoints * 2
        self.out = nn.Linear(self.feature_dim, self.feature_dim)

    def preprocess(self, x: Tensor) -> Tensor:
        """Resize, then crop (random in training, centre in eval): what the backbone sees."""
        x = resize_images(x, self.resize_shape)
        if self.crop_shape is not None:
            x = crop_images(x, self.crop_shape, random=self.training and self.crop_is_random)
        return x

    def forward(self, x: Tensor) -> Tensor:
        features = self.backbone(self.preprocess(x))
        return torch.relu(self.out(torch.flatten(self.pool(features), start_dim=1)))
