"""Fisheye wrist images: a wide pinhole render remapped through an OpenCV fisheye model.

The output camera follows OpenCV's Kannala–Brandt fisheye model (``cv2.fisheye``):
a ray at angle ``θ`` from the optical axis lands at radius ``r = f · θ_d`` with
``θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`` pixels from the principal point. For every
output pixel the inverse model (``cv2.fisheye.undistortPoints``) gives the ray, which is
projected into the pinhole render (vertical field of view ``render_fovy_deg``) and sampled
with ``cv2.remap`` (bilinear). The maps are computed once per configuration.

:class:`FisheyeRemap` is the fast path the scene uses: it samples several pinhole views that lie
side by side in one OpenGL framebuffer (rows bottom-up) in one ``cv2.remap`` call, with the
vertical flip, the view offsets and the black outside of the fisheye circle folded into
fixed-point maps (``cv2.convertMaps`` to ``CV_16SC2``, 1/32-pixel steps): pixels outside the
circle point outside the render and read the constant black border.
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


OUTSIDE_PX = -4.0  # map coordinate of pixels outside the fisheye circle: all four bilinear taps are border


class FisheyeRemap:
    """``n_views`` pinhole renders side by side, ``(render_h, n_views * render_w, 3)``, to ``(n_views, h, w, 3)`` fisheye images.

    ``bottom_up``: the render's first row is the image's bottom row (OpenGL's ``glReadPixels``).
    """

    def __init__(self, cfg: FisheyeConfig, n_views: int = 1, bottom_up: bool = True) -> None:
        if not 1 <= n_views <= 8:
            raise ConfigError(f"{n_views=} must be in [1, 8]")
        self.cfg, self.n_views, self.bottom_up = cfg, int(n_views), bool(bottom_up)
        map_x, map_y, valid = fisheye_maps(cfg)
        rh, rw = cfg.render_hw
        if bottom_up:
            map_y = (rh - 1) - map_y
        xs = [np.where(valid, map_x + k * rw, OUTSIDE_PX) for k in range(self.n_views)]
        ys = [np.where(valid, map_y, OUTSIDE_PX) for _ in range(self.n_views)]
        # Views stacked along rows of the output: view k fills rows [k h, (k+1) h).
        self._map1, self._map2 = cv2.convertMaps(
            np.concatenate(xs, axis=0).astype(np.float32), np.concatenate(ys, axis=0).astype(np.float32), cv2.CV_16SC2
        )
        self.render_shape = (rh, self.n_views * rw, 3)

    def __call__(self, pinhole: np.ndarray) -> np.ndarray:
        """A new ``(n_views, h, w, 3)`` uint8 array (each view C-contiguous)."""
        if pinhole.shape != self.render_shape or pinhole.dtype != np.uint8:
            raise ConfigError(f"pinhole render is {pinhole.shape} {pinhole.dtype}, expected {self.render_shape} uint8 for {self.cfg}")
        h, w = self.cfg.height, self.cfg.width
        out = np.empty((self.n_views * h, w, 3), dtype=np.uint8)
        cv2.remap(pinhole, self._map1, self._map2, interpolation=cv2.INTER_LINEAR, dst=out,
                  borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        return out.reshape(self.n_views, h, w, 3)


@functools.lru_cache(maxsize=16)
def fisheye_remap(cfg: FisheyeConfig, n_views: int = 1, bottom_up: bool = True) -> FisheyeRemap:
    """The cached :class:`FisheyeRemap` of a configuration."""
    return FisheyeRemap(cfg, n_views, bottom_up)


def pinhole_to_fisheye(image: np.ndarray, cfg: FisheyeConfig) -> np.ndarray:
    """Remap one top-down ``(render_h, render_w, 3)`` uint8 pinhole render into the ``(h, w, 3)`` fisheye image."""
    rh, rw = cfg.render_hw
    if image.shape[:2] != (rh, rw):
        raise ConfigError(f"pinhole render is {image.shape[:2]}, expected {(rh, rw)} for {cfg}")
    return fisheye_remap(cfg, 1, False)(np.ascontiguousarray(image, dtype=np.uint8))[0]
