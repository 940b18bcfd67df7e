"""Fisheye wrist images: a wide pinhole render remapped through an OpenCV fisheye model.

The output camera follows OpenCV's Kannala–Brandt fisheye model (``cv2.fisheye``):
a ray at angle ``θ`` from the optical axis lands at radius ``r = f · θ_d`` with
``θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`` pixels from the principal point. For every
output pixel the inverse model (``cv2.fisheye.undistortPoints``) gives the ray, which is
projected into the pinhole render (vertical field of view ``render_fovy_deg``) and sampled
with ``cv2.remap``. The maps are computed once per configuration.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from hclm_lerobot.errors import ConfigError

MIN_IMAGE_SIDE = 16
MAX_IMAGE_SIDE = 1024


@dataclass(frozen=True)
class FisheyeConfig:
    """A square-pixel fisheye camera rendered from a wider pinhole view."""

    height: int = 128
    width: int = 128
    fisheye_fov_deg: float = 140.0  # full field of view across the shorter side
    render_fovy_deg: float = 140.0  # must match the MJCF camera fovy
    render_scale: float = 1.5  # pinhole render side / output side
    distortion: tuple[float, float, float, float] = (-0.02, 0.003, 0.0, 0.0)  # k1..k4

    def __post_init__(self) -> None:
        for name in ("height", "width"):
            value = getattr(self, name)
            if not isinstance(value, int) or not MIN_IMAGE_SIDE <= value <= MAX_IMAGE_SIDE:
                raise ConfigError(
                    f"camera {name}={value!r} must be an int in [{MIN_IMAGE_SIDE}, {MAX_IMAGE_SIDE}] pixels"
                )
        if not 20.0 <= self.fisheye_fov_deg <= 200.0:
            raise ConfigError(f"{self.fisheye_fov_deg=} must be in [20, 200] degrees")
        if not 10.0 <= self.render_fovy_deg < 170.0:
            raise ConfigError(f"{self.render_fovy_deg=} must be in [10, 170) degrees")
        if not 0.5 <= self.render_scale <= 4.0:
            raise ConfigError(f"{self.render_scale=} must be in [0.5, 4]")

    @property
    def render_hw(self) -> tuple[int, int]:
        return (round(self.height * self.render_scale), round(self.width * self.render_scale))

    def camera_matrix(self) -> np.ndarray:
        """Fisheye intrinsics K: the half field of view lands on the shorter half side."""
        half_theta = math.radians(self.fisheye_fov_deg) / 2.0
        k1, k2, k3, k4 = self.distortion
        theta_d = half_theta * (1 + k1 * half_theta**2 + k2 * half_theta**4 + k3 * half_theta**6 + k4 * half_theta**8)
        f = (min(self.height, self.width) / 2.0) / theta_d
        return np.array([[f, 0.0, (self.width - 1) / 2.0], [0.0, f, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]])


@functools.lru_cache(maxsize=16)
def fisheye_maps(cfg: FisheyeConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(map_x, map_y, valid)`` sampling the pinhole render for each fisheye pixel."""
    h, w = cfg.height, cfg.width
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pixels = np.stack([uu.ravel(), vv.ravel()], axis=-1)[:, None, :]
    k = cfg.camera_matrix()
    d = np.asarray(cfg.distortion, dtype=np.float64).reshape(4, 1)
    # Normalised ray directions (x/z, y/z) of each output pixel; rays past 90° fold back, so
    # also compute θ directly to mask them.
    undist = cv2.fisheye.undistortPoints(pixels, k, d).reshape(-1, 2)
    r_pix = np.hypot(pixels[:, 0, 0] - k[0, 2], pixels[:, 0, 1] - k[1, 2]) / k[0, 0]
    rh, rw = cfg.render_hw
    f_render = (rh / 2.0) / math.tan(math.radians(cfg.render_fovy_deg) / 2.0)
    map_x = (undist[:, 0] * f_render + (rw - 1) / 2.0).reshape(h, w).astype(np.float32)
    map_y = (undist[:, 1] * f_render + (rh - 1) / 2.0).reshape(h, w).astype(np.float32)
    half_fov = math.radians(cfg.fisheye_fov_deg) / 2.0
    valid = (r_pix.reshape(h, w) <= half_fov * 1.0001) & (map_x >= 0) & (map_x <= rw - 1) & (map_y >= 0) & (map_y <= rh - 1)
    return map_x, map_y, valid


def pinhole_to_fisheye(image: np.ndarray, cfg: FisheyeConfig) -> np.ndarray:
    """Remap a ``(render_h, render_w, 3)`` pinhole render into the ``(h, w, 3)`` fisheye image."""
    rh, rw = cfg.render_hw
    if image.shape[:2] != (rh, rw):
        raise ConfigError(f"pinhole render is {image.shape[:2]}, expected {(rh, rw)} for {cfg}")
    map_x, map_y, valid = fisheye_maps(cfg)
    out = cv2.remap(image, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    out[~valid] = 0
    return out
