"""The UMI replay buffer on disk: keys, validation, reading and writing (zarr, JPEG-XL images).

A UMI replay buffer (``dataset.zarr.zip``, or a ``.zarr`` directory) is a zarr v2 group::

    data/robot{i}_eef_pos             (T, 3)  float32   TCP position in the map frame [m]
    data/robot{i}_eef_rot_axis_angle  (T, 3)  float32   TCP orientation, rotation vector θ n [rad]
    data/robot{i}_gripper_width       (T, 1)  float32   distance between the fingertips [m]
    data/robot{i}_demo_start_pose     (T, 6)  float64   episode's first TCP pose (pos, rotvec), per frame
    data/robot{i}_demo_end_pose       (T, 6)  float64   episode's last TCP pose, per frame
    data/camera{i}_rgb                (T, H, W, 3) uint8 fisheye wrist frames, one frame per chunk,
                                                         JPEG-XL ("imagecodecs_jpegxl" through numcodecs)
    meta/episode_ends                 (E,)    int64     cumulative end index of each episode

Every ``data/`` array is the concatenation of all episodes (episode ``e`` is rows
``episode_ends[e-1] : episode_ends[e]``). ``robot{i}`` is gripper ``i`` and ``camera{i}`` its wrist
camera. UMI's TCP frame is the GoPro's optical frame (x right, y down, z along the optical axis)
moved to the fingertips (:mod:`hclm_lerobot.datasets.umi.convert`).

This project reads and writes a few optional extensions, which a UMI reader ignores:

* ``data/robot{i}_base_pos`` / ``_base_rot_axis_angle`` (T, 3): the pose of the robot's base in the
  map frame (present in an export that keeps the bases);
* ``data/robot{i}_action_eef_pos`` / ``_action_eef_rot_axis_angle`` (T, 3) and
  ``_action_gripper_width`` (T, 1): commanded TCP targets (UMI derives actions from later poses);
* root attributes ``fps`` (frame rate [Hz]), ``episode_tasks`` (one task name per episode) and
  ``gravity_direction`` (unit gravity vector in the map frame).

Bad input raises :class:`~hclm_lerobot.errors.DatasetError` with one line naming the file, the
key and the fix.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import uuid
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numcodecs.registry
import numpy as np
import zarr
import zarr.errors

from hclm_lerobot.errors import DatasetError

try:  # JPEG-XL and the other image codecs UMI's buffers use, registered with numcodecs
    import imagecodecs
    from imagecodecs.numcodecs import Jpegxl as _Jpegxl
    from imagecodecs.numcodecs import register_codecs as _register_imagecodecs

    _register_imagecodecs()
    JPEGXL_AVAILABLE = bool(imagecodecs.JPEGXL.available)
except ImportError:  # pragma: no cover - imagecodecs is a dependency; kept for a stripped install
    _Jpegxl = None
    JPEGXL_AVAILABLE = False

__all__ = [
    "ACTION_GRIPPER_WIDTH",
    "ACTION_POS",
    "ACTION_ROTVEC",
    "BASE_POS",
    "BASE_ROTVEC",
    "CAMERA_RGB",
    "DEMO_END_POSE",
    "DEMO_START_POSE",
    "EEF_POS",
    "EEF_ROTVEC",
    "EPISODE_ENDS",
    "GRIPPER_WIDTH",
    "JPEGXL_AVAILABLE",
    "JPEGXL_CODEC_ID",
    "ReplayBuffer",
    "ReplayBufferWriter",
    "UmiEpisodeArrays",
    "jpegxl_compressor",
    "open_replay_buffer",
    "write_replay_buffer",
]

# Key templates (``i``: gripper / camera index in the buffer).
EEF_POS = "robot{i}_eef_pos"
EEF_ROTVEC = "robot{i}_eef_rot_axis_angle"
GRIPPER_WIDTH = "robot{i}_gripper_width"
DEMO_START_POSE = "robot{i}_demo_start_pose"
DEMO_END_POSE = "robot{i}_demo_end_pose"
CAMERA_RGB = "camera{i}_rgb"
BASE_POS = "robot{i}_base_pos"
BASE_ROTVEC = "robot{i}_base_rot_axis_angle"
ACTION_POS = "robot{i}_action_eef_pos"
ACTION_ROTVEC = "robot{i}_action_eef_rot_axis_angle"
ACTION_GRIPPER_WIDTH = "robot{i}_action_gripper_width"
EPISODE_ENDS = "episode_ends"
JPEGXL_CODEC_ID = "imagecodecs_jpegxl"
JPEGXL_LEVEL = 99  # UMI's default compression level (its replay-buffer generation script)

_REQUIRED_ROBOT_KEYS = (EEF_POS, EEF_ROTVEC, GRIPPER_WIDTH)
_ROBOT_KEY = re.compile(r"^robot(\d+)_eef_pos$")
_CAMERA_KEY = re.compile(r"^camera(\d+)_rgb$")
# The keyword arguments UMI's own JpegXl codec class accepts: the config is written with these only,
# so UMI's reader can open an exported buffer too.
_UMI_JPEGXL_CONFIG_KEYS = (
    "level", "effort", "distance", "lossless", "decodingspeed", "photometric", "planar",
    "usecontainer", "index", "keeporientation", "numthreads",
)  # fmt: skip


def jpegxl_compressor(level: int = JPEGXL_LEVEL):
    """The numcodecs JPEG-XL codec UMI compresses its frames with (``imagecodecs_jpegxl``).

    Raises:
        DatasetError: imagecodecs is missing or was built without JPEG-XL.
    """
    if not JPEGXL_AVAILABLE:
        raise DatasetError(
            "JPEG-XL is not available (imagecodecs missing or built without it); "
            "pip install imagecodecs, or export with codec='raw'."
        )

    class _UmiJpegxl(_Jpegxl):
        def get_config(self) -> dict[str, Any]:
            config = super().get_config()
            return {"id": config["id"], **{k: config.get(k) for k in _UMI_JPEGXL_CONFIG_KEYS}}

    return _UmiJpegxl(level=level, numthreads=1)


class UmiEpisodeArrays(NamedTuple):
    """One gripper's arrays over one episode, float64 (T rows)."""

    pos: np.ndarray  # (T, 3) TCP position [m], map frame
    rotvec: np.ndarray  # (T, 3) TCP rotation vector [rad], map frame
    width: np.ndarray  # (T,) gripper width [m]


class ReplayBuffer:
    """A UMI replay buffer opened for reading (see the module docstring for the layout).

    The constructor checks the layout: ``data/`` and ``meta/episode_ends`` present, episode ends
    strictly increasing, every ``data/`` array as long as the last episode end, each gripper with
    its three pose/gripper keys. Arrays are read lazily (:meth:`robot`, :meth:`frames`).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise DatasetError(f"{self.path} does not exist; pass a UMI replay buffer (dataset.zarr.zip or a .zarr directory).")
        self._store = None
        self._check_codecs()
        try:
            if self.path.is_file():
                self._store = zarr.storage.ZipStore(self.path, mode="r")
                self._root = zarr.open_group(self._store, mode="r")
            else:
                self._root = zarr.open_group(str(self.path), mode="r")
        except (zarr.errors.BaseZarrError, zipfile.BadZipFile, OSError, ValueError, KeyError) as exc:
            self.close()
            raise DatasetError(f"{self.path} is not a zarr replay buffer ({type(exc).__name__}: {exc}); pass UMI's dataset.zarr.zip.") from exc
        try:
            self._check_layout()
        except BaseException:
            self.close()
            raise

    def _check_codecs(self) -> None:
        """Every array's compressor and filters must be registered with numcodecs (zarr v2 metadata).

        Read from the ``.zarray`` files before zarr opens anything: zarr itself fails on the first
        unknown codec while listing a group, without naming the array.
        """
        suffix = "/.zarray"
        try:
            if self.path.is_file():
                with zipfile.ZipFile(self.path) as z:
                    metas = {n[: -len(suffix)]: z.read(n) for n in z.namelist() if n.endswith(suffix)}
            else:
                metas = {str(p.parent.relative_to(self.path)): p.read_bytes() for p in self.path.glob("*/*" + suffix)}
        except (zipfile.BadZipFile, OSError):
            return  # not a zip / unreadable: the zarr open below reports it
        for key, raw in sorted(metas.items()):
            try:
                meta = json.loads(raw)
            except ValueError:
                continue
            codecs = [meta.get("compressor")] + list(meta.get("filters") or [])
            for codec in codecs:
                known = (*numcodecs.registry.codec_registry, *numcodecs.registry.entries)  # registered or an entry point
                if isinstance(codec, dict) and codec.get("id") not in known:
                    raise DatasetError(
                        f"{self.path}: '{key}' uses codec '{codec.get('id')}', which this installation cannot decode; "
                        "pip install imagecodecs (UMI's frames are JPEG-XL, 'imagecodecs_jpegxl') or the package providing it."
                    )

    # -- lifecycle --------------------------------------------------------------------------------
    def close(self) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None

    def __enter__(self) -> "ReplayBuffer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- layout -----------------------------------------------------------------------------------
    def _group(self, name: str):
        if name not in self._root.group_keys():
            raise DatasetError(f"{self.path}: group '{name}/' is missing; a UMI replay buffer has 'data/' and 'meta/'.")
        return self._root[name]

    def _check_layout(self) -> None:
        data = self._group("data")
        meta = self._group("meta")
        if EPISODE_ENDS not in meta.array_keys():
            raise DatasetError(f"{self.path}: key 'meta/{EPISODE_ENDS}' is missing; it holds the cumulative end index of each episode.")
        ends = np.asarray(meta[EPISODE_ENDS][:])
        if ends.ndim != 1 or ends.size == 0 or not np.issubdtype(ends.dtype, np.integer):
            raise DatasetError(f"{self.path}: 'meta/{EPISODE_ENDS}' must be a non-empty 1-D integer array, got {ends.dtype} {ends.shape}.")
        if ends[0] <= 0 or np.any(np.diff(ends) <= 0):
            raise DatasetError(f"{self.path}: 'meta/{EPISODE_ENDS}' must be strictly increasing and > 0 (an episode has >= 1 frame), got {ends.tolist()[:8]}...")
        self.episode_ends = ends.astype(np.int64)
        self.n_frames = int(ends[-1])
        self._data = data
        self.keys = tuple(sorted(data.array_keys()))
        for key in self.keys:
            try:
                length = data[key].shape[0] if data[key].ndim else 0
            except zarr.errors.UnknownCodecError as exc:
                raise self._codec_error(key, exc) from exc
            if length != self.n_frames:
                raise DatasetError(
                    f"{self.path}: 'data/{key}' has {length} rows but 'meta/{EPISODE_ENDS}' ends at {self.n_frames}; "
                    "every data array holds all episodes' frames (re-export the buffer)."
                )
        self.robot_ids = tuple(sorted(int(m.group(1)) for k in self.keys if (m := _ROBOT_KEY.match(k))))
        self.camera_ids = tuple(sorted(int(m.group(1)) for k in self.keys if (m := _CAMERA_KEY.match(k))))
        if not self.robot_ids:
            raise DatasetError(f"{self.path}: no 'data/robot{{i}}_eef_pos' key; a UMI replay buffer holds one per gripper.")
        for i in self.robot_ids:
            for template, shape in zip(_REQUIRED_ROBOT_KEYS, ((3,), (3,), (1,)), strict=True):
                self._require(template.format(i=i), shape)
        for i in self.camera_ids:
            arr = self._data[CAMERA_RGB.format(i=i)]
            if arr.ndim != 4 or arr.shape[3] != 3 or arr.dtype != np.uint8:
                raise DatasetError(f"{self.path}: 'data/{CAMERA_RGB.format(i=i)}' must be (T, H, W, 3) uint8 RGB, got {arr.dtype} {arr.shape}.")

    def _require(self, key: str, tail: tuple[int, ...]):
        if key not in self.keys:
            raise DatasetError(f"{self.path}: key 'data/{key}' is missing; every gripper needs {', '.join(t.format(i='{i}') for t in _REQUIRED_ROBOT_KEYS)}.")
        arr = self._data[key]
        if tuple(arr.shape[1:]) != tail or not np.issubdtype(arr.dtype, np.floating):
            raise DatasetError(f"{self.path}: 'data/{key}' must be float (T, {', '.join(map(str, tail))}), got {arr.dtype} {arr.shape}.")
        return arr

    def _codec_error(self, key: str, exc: Exception) -> DatasetError:
        return DatasetError(
            f"{self.path}: 'data/{key}' uses a codec this installation cannot decode ({exc}); "
            "pip install imagecodecs (UMI's frames are JPEG-XL, 'imagecodecs_jpegxl')."
        )

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def attrs(self) -> Mapping[str, Any]:
        """The root group's attributes (this project's extensions: fps, episode_tasks, gravity_direction)."""
        return dict(self._root.attrs)

    def episode_slice(self, episode: int) -> slice:
        start = 0 if episode == 0 else int(self.episode_ends[episode - 1])
        return slice(start, int(self.episode_ends[episode]))

    def has(self, template: str, i: int) -> bool:
        return template.format(i=i) in self.keys

    def array(self, template: str, i: int, episode: int, tail: tuple[int, ...]) -> np.ndarray:
        """Float64 rows of ``data/{template.format(i)}`` for one episode; shape (T, *tail)."""
        key = template.format(i=i)
        arr = self._require(key, tail)
        return np.asarray(arr[self.episode_slice(episode)], dtype=np.float64)

    def robot(self, i: int, episode: int, *, action: bool = False) -> UmiEpisodeArrays:
        """Gripper ``i``'s observed (or, with ``action``, commanded) TCP poses and widths in ``episode``.

        Raises:
            DatasetError: a pose or width is NaN or infinite (named by key and frame).
        """
        pos_t, rot_t, width_t = (ACTION_POS, ACTION_ROTVEC, ACTION_GRIPPER_WIDTH) if action else _REQUIRED_ROBOT_KEYS
        out = UmiEpisodeArrays(
            self.array(pos_t, i, episode, (3,)),
            self.array(rot_t, i, episode, (3,)),
            self.array(width_t, i, episode, (1,))[:, 0],
        )
        for template, values in zip((pos_t, rot_t, width_t), out, strict=True):
            self._check_finite(template.format(i=i), episode, values)
        return out

    def base(self, i: int, episode: int) -> tuple[np.ndarray, np.ndarray]:
        """Base ``i``'s position (T, 3) [m] and rotation vector (T, 3) in the map frame (extension keys)."""
        pos = self.array(BASE_POS, i, episode, (3,))
        rot = self.array(BASE_ROTVEC, i, episode, (3,))
        self._check_finite(BASE_POS.format(i=i), episode, pos)
        self._check_finite(BASE_ROTVEC.format(i=i), episode, rot)
        return pos, rot

    def _check_finite(self, key: str, episode: int, values: np.ndarray) -> None:
        bad = ~np.all(np.isfinite(values.reshape(len(values), -1)), axis=1)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise DatasetError(
                f"{self.path}: 'data/{key}' is NaN/inf in episode {episode} at frame {k} "
                f"({int(bad.sum())} frames); drop that episode (tracking was lost) before importing."
            )

    def frames(self, i: int, episode: int, rows: np.ndarray) -> np.ndarray:
        """Camera ``i``'s frames (n, H, W, 3) uint8 at episode-relative ``rows`` (decoded chunk by chunk)."""
        key = CAMERA_RGB.format(i=i)
        if i not in self.camera_ids:
            raise DatasetError(f"{self.path}: key 'data/{key}' is missing; import with use_images=False (--no-images) for a buffer without cameras.")
        start = self.episode_slice(episode).start
        try:
            return np.asarray(self._data[key].oindex[np.asarray(rows, dtype=np.int64) + start])
        except zarr.errors.UnknownCodecError as exc:
            raise self._codec_error(key, exc) from exc


def open_replay_buffer(path: str | Path) -> ReplayBuffer:
    """Open and check a UMI replay buffer (use as a context manager to close a zip store)."""
    return ReplayBuffer(path)


class ReplayBufferWriter:
    """Writes a UMI replay buffer to ``path`` (``.zip``: a zip store; else a directory), atomically.

    The buffer is built under a temporary name next to ``path`` and renamed into place by
    :meth:`finish`; leaving the ``with`` block any other way (an error, Ctrl+C) deletes it, so
    ``path`` either is complete or does not exist. Every zip entry is written once: the camera
    arrays (``image_shapes``: key -> (H, W, 3), ``n_frames`` rows, one frame per chunk, JPEG-XL or
    raw) are filled episode by episode with :meth:`write_frames`; the low-dimensional arrays go in
    whole at :meth:`finish`.

    Raises:
        DatasetError: ``path`` exists, an unknown codec, or JPEG-XL unavailable.
    """

    def __init__(
        self,
        path: str | Path,
        n_frames: int,
        image_shapes: Mapping[str, tuple[int, int, int]],
        attrs: Mapping[str, Any] | None = None,
        *,
        codec: str = "jpegxl",
        jpegxl_level: int = JPEGXL_LEVEL,
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise DatasetError(f"{self.path} exists; pick a new output path or delete it first.")
        if codec not in ("jpegxl", "raw"):
            raise DatasetError(f"{codec=} is not a known image codec; choose 'jpegxl' (UMI's) or 'raw' (uncompressed).")
        if n_frames < 1:
            raise DatasetError("a replay buffer needs at least one frame.")
        compressor = jpegxl_compressor(jpegxl_level) if codec == "jpegxl" else None
        self.n_frames = int(n_frames)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.parent / f".{self.path.name}.partial-{uuid.uuid4().hex[:8]}"
        self._store = zarr.storage.ZipStore(self._tmp, mode="w") if self.path.suffix == ".zip" else str(self._tmp)
        self._root = zarr.create_group(self._store, zarr_format=2, attributes=dict(attrs or {}))
        self._data = self._root.create_group("data")
        self._images = {}
        for key, shape in image_shapes.items():
            if not _CAMERA_KEY.match(key) or len(shape) != 3 or shape[2] != 3:
                raise DatasetError(f"image array '{key}' must be named camera{{i}}_rgb with frames (H, W, 3), got {shape}.")
            self._images[key] = self._data.create_array(
                key, shape=(self.n_frames, *shape), dtype=np.uint8, chunks=(1, *shape), compressor=compressor
            )

    def __enter__(self) -> "ReplayBufferWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._store is not None:  # not finished: discard
            self._close_store()
            if self._tmp.is_dir():
                shutil.rmtree(self._tmp, ignore_errors=True)
            else:
                self._tmp.unlink(missing_ok=True)

    def _close_store(self) -> None:
        if hasattr(self._store, "close"):
            self._store.close()
        self._store = None

    def write_frames(self, key: str, start: int, frames: np.ndarray) -> None:
        """Frames (n, H, W, 3) uint8 of camera array ``key`` at rows ``start .. start + n``."""
        self._images[key][start : start + len(frames)] = np.asarray(frames, dtype=np.uint8)

    def finish(self, lowdim: Mapping[str, np.ndarray], episode_ends: Sequence[int]) -> Path:
        """Write the low-dimensional ``data/`` arrays and ``meta/episode_ends``, then move into place."""
        ends = np.asarray(episode_ends, dtype=np.int64)
        if ends.ndim != 1 or ends.size == 0 or int(ends[-1]) != self.n_frames or np.any(np.diff(ends) <= 0):
            raise DatasetError(f"episode ends {ends.tolist()[:8]} must increase strictly up to {self.n_frames} frames.")
        for key, values in lowdim.items():
            arr = np.asarray(values)
            if arr.shape[0] != self.n_frames:
                raise DatasetError(f"'data/{key}' has {arr.shape[0]} rows, the episodes {self.n_frames}; pass arrays covering every episode.")
            self._data.create_array(key, shape=arr.shape, dtype=arr.dtype, chunks=arr.shape)[...] = arr
        meta = self._root.create_group("meta")
        meta.create_array(EPISODE_ENDS, shape=ends.shape, dtype=np.int64, chunks=ends.shape)[...] = ends
        self._close_store()
        os.rename(self._tmp, self.path)
        return self.path


def write_replay_buffer(
    path: str | Path,
    data: Mapping[str, np.ndarray],
    episode_ends: Sequence[int],
    attrs: Mapping[str, Any] | None = None,
    *,
    codec: str = "jpegxl",
    jpegxl_level: int = JPEGXL_LEVEL,
) -> Path:
    """Write a whole replay buffer at once (:class:`ReplayBufferWriter`): ``data`` maps ``data/`` keys
    to arrays over all episodes (``camera{i}_rgb``: (T, H, W, 3) uint8), ``episode_ends`` the
    cumulative ends, ``attrs`` the root attributes."""
    ends = np.asarray(episode_ends, dtype=np.int64)
    images = {k: np.asarray(v) for k, v in data.items() if _CAMERA_KEY.match(k)}
    n = int(ends[-1]) if ends.size else 0
    with ReplayBufferWriter(
        path, n, {k: v.shape[1:] for k, v in images.items()}, attrs, codec=codec, jpegxl_level=jpegxl_level
    ) as writer:
        for key, frames in images.items():
            if len(frames) != n:
                raise DatasetError(f"'data/{key}' has {len(frames)} rows, the episodes {n}; pass arrays covering every episode.")
            writer.write_frames(key, 0, frames)
        return writer.finish({k: v for k, v in data.items() if k not in images}, ends)
