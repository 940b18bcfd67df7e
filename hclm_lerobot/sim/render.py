"""Offscreen MuJoCo rendering into preallocated buffers, several views per pass.

:class:`OffscreenView` owns one OpenGL context (the backend ``MUJOCO_GL`` selects), one
``MjrContext`` built for its own framebuffer and :class:`RenderQuality`, and one ``MjvScene``.
:meth:`OffscreenView.render` builds the scene once (``mjv_updateScene``: geoms and lights), then for
each further camera sets the scene's camera (``mjv_updateCamera``) and its lights
(``mjv_makeLights``: the headlight follows the camera), and draws each into its own viewport, the
views side by side in one framebuffer, and reads the pixels once (``mjr_readPixels``) into a buffer
allocated at construction. Rows come out bottom-up (OpenGL's order); the caller folds the flip into
its remap (:class:`~hclm_lerobot.sim.camera.FisheyeRemap`) or its copy.

The quality settings that MuJoCo bakes into a context (multisampling, the tessellation of spheres,
cylinders and capsules, the framebuffer size) are read from ``model.vis`` when the context is made;
:class:`OffscreenView` sets them for its own context and restores the model's values, so each view
has its own and the model is left as it was.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco.rendering.classic import gl_context  # noqa: E402

from hclm_lerobot.errors import ConfigError  # noqa: E402

MAX_VIEWS = 4
MAX_FRAMEBUFFER_SIDE = 4096


@dataclass(frozen=True)
class RenderQuality:
    """What one context draws with: MSAA samples and the tessellation of the built-in primitives.

    ``num_slices`` / ``num_stacks`` are MuJoCo's ``visual/quality`` ``numslices`` / ``numstacks``
    (segments around / along spheres, cylinders and capsules; MuJoCo's defaults are 28 and 16).
    """

    multisamples: int = 4
    num_slices: int = 28
    num_stacks: int = 16

    def __post_init__(self) -> None:
        if self.multisamples not in (0, 2, 4, 8, 16):
            raise ConfigError(f"{self.multisamples=} must be one of 0, 2, 4, 8, 16 (MSAA samples)")
        if not 4 <= self.num_slices <= 128:
            raise ConfigError(f"{self.num_slices=} must be in [4, 128]")
        if not 2 <= self.num_stacks <= 64:
            raise ConfigError(f"{self.num_stacks=} must be in [2, 64]")


def fixed_camera(camera_id: int) -> mujoco.MjvCamera:
    """An ``MjvCamera`` looking through the model's camera ``camera_id``."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
    cam.fixedcamid = int(camera_id)
    return cam


class OffscreenView:
    """Up to ``n_views`` cameras of ``height x width`` pixels drawn side by side in one framebuffer."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int, geomgroup: Sequence[int],
                 quality: RenderQuality | None = None, n_views: int = 1, max_geom: int = 2000) -> None:
        if not 1 <= n_views <= MAX_VIEWS:
            raise ConfigError(f"{n_views=} must be in [1, {MAX_VIEWS}]")
        if not (1 <= height <= MAX_FRAMEBUFFER_SIDE and 1 <= width * n_views <= MAX_FRAMEBUFFER_SIDE):
            raise ConfigError(f"view {height}x{width} x {n_views} exceeds the {MAX_FRAMEBUFFER_SIDE}-pixel framebuffer")
        if len(geomgroup) > mujoco.mjNGROUP:
            raise ConfigError(f"{geomgroup=} has more than {mujoco.mjNGROUP} groups")
        self.model = model
        self.height, self.width, self.n_views = int(height), int(width), int(n_views)
        self.quality = quality or RenderQuality()
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 0
        self.option.geomgroup[: len(geomgroup)] = geomgroup
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self._rects = [mujoco.MjrRect(k * self.width, 0, self.width, self.height) for k in range(self.n_views)]
        self._read_rects = [mujoco.MjrRect(0, 0, n * self.width, self.height) for n in range(1, self.n_views + 1)]
        # One pixel buffer per number of views drawn (each is read as a whole, C-contiguous).
        self._pixels = [np.empty((self.height, n * self.width, 3), dtype=np.uint8) for n in range(1, self.n_views + 1)]
        self._gl = gl_context.GLContext(self.width * self.n_views, self.height)
        self._gl.make_current()
        vis = model.vis
        saved = (vis.global_.offwidth, vis.global_.offheight, vis.quality.offsamples,
                 vis.quality.numslices, vis.quality.numstacks)
        try:
            vis.global_.offwidth, vis.global_.offheight = self.width * self.n_views, self.height
            vis.quality.offsamples = self.quality.multisamples
            vis.quality.numslices, vis.quality.numstacks = self.quality.num_slices, self.quality.num_stacks
            self._ctx: mujoco.MjrContext | None = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        finally:
            (vis.global_.offwidth, vis.global_.offheight, vis.quality.offsamples,
             vis.quality.numslices, vis.quality.numstacks) = saved
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)

    def render(self, data: mujoco.MjData, cameras: Sequence[mujoco.MjvCamera]) -> np.ndarray:
        """Draw ``cameras`` (view k at columns ``[k w, (k+1) w)``); the ``(h, n w, 3)`` buffer, rows bottom-up.

        The buffer is reused by the next call with as many cameras: copy what must be kept.
        """
        n = len(cameras)
        if not 1 <= n <= self.n_views:
            raise ConfigError(f"{n} cameras for a view built for 1..{self.n_views}")
        if self._ctx is None:
            raise ConfigError("render() after close()")
        self._gl.make_current()
        m, scn = self.model, self.scene
        mujoco.mjv_updateScene(m, data, self.option, None, cameras[0], mujoco.mjtCatBit.mjCAT_ALL.value, scn)
        for k, cam in enumerate(cameras):
            if k:  # this camera, and the headlight that rides on it
                mujoco.mjv_updateCamera(m, data, cam, scn)
                mujoco.mjv_makeLights(m, data, scn)
            mujoco.mjr_render(self._rects[k], scn, self._ctx)
        pixels = self._pixels[n - 1]
        mujoco.mjr_readPixels(pixels, None, self._read_rects[n - 1], self._ctx)
        return pixels

    def close(self) -> None:
        """Free the GL resources (idempotent)."""
        if self._ctx is not None:
            self._gl.make_current()
            self._ctx.free()
            self._ctx = None
            self._gl.free()

    def __del__(self) -> None:  # a view dropped without close() frees its context
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown: the GL library may be gone
            pass
