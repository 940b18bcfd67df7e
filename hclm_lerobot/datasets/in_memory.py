"""An in-memory view of a :class:`LeRobotDataset` for fast CPU training, wrist frames included.

``LeRobotDataset.__getitem__`` reads one Arrow row per queried frame (``T_o`` states and ``T_p``
actions per sample) and decodes ``T_o`` video frames per camera: about 10 ms a sample for the
states alone on this project's 2-core machine, more than the state-only policy's whole training
step at batch 64, and tens of milliseconds more per sample with two wrist videos.
:class:`InMemoryDataset` reads every column once into tensors, decodes every camera frame once
into a ``uint8`` tensor, and answers the same queries by indexing them. It reproduces LeRobot
0.6.1's ``DatasetReader.get_item``:

* the row's own columns, plus ``task`` (the task string);
* for each key with delta indices ``Δ``, the frames ``clamp(i + Δ, start, end − 1)`` of the
  sample's episode ``[start, end)`` and ``key_is_pad = (i + Δ < start) | (i + Δ >= end)``;
* camera frames as the reader returns them: video frames ``uint8 (C, H, W)`` when the dataset was
  opened with ``return_uint8`` (as ``lerobot-train`` does), else ``float32`` in [0, 1]; image
  (PNG) features ``float32`` in [0, 1]; the dataset's ``image_transforms`` applied to each;
  ``(T, C, H, W)`` for a key with delta indices.

Two options trade exactness for memory, for a policy that would do the same itself:
``image_hw`` holds the frames resized to the policy's input size (:func:`resize_images`, then
rounded back to ``uint8``: at most half a grey level from resizing on the fly); ``camera_keys``
holds only the cameras the policy reads (``()``: none, for a state-only policy; the samples then
lack the camera keys). Everything else (``meta``, ``num_frames``, ``episodes``, …) is the wrapped
dataset's, so ``lerobot-train`` uses it unchanged (see :mod:`hclm_lerobot.scripts._lerobot_train_in_memory`).
At 64x64 two wrist cameras take 24 kB a frame: 0.7 GB for 30,000 frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from hclm_lerobot.errors import DatasetError

__all__ = ["InMemoryDataset", "resize_images"]


def resize_images(images: torch.Tensor, hw: Sequence[int] | None) -> torch.Tensor:
    """``(..., C, H, W)`` float images resized to ``hw`` (bilinear, antialiased, ``align_corners=False``);
    returned as they are when ``hw`` is None or already their size. A linear filter: it commutes with
    a per-channel affine normalisation, so resizing before or after the preprocessor agrees."""
    if hw is None or tuple(images.shape[-2:]) == tuple(hw):
        return images
    lead = images.shape[:-3]
    flat = images.reshape(-1, *images.shape[-3:])
    out = F.interpolate(flat, size=tuple(int(d) for d in hw), mode="bilinear", antialias=True, align_corners=False)
    return out.reshape(*lead, *out.shape[-3:])


def _to_uint8_resized(frames: torch.Tensor, hw: Sequence[int] | None) -> torch.Tensor:
    """``uint8 (N, C, H, W)`` -> ``uint8 (N, C, h, w)``: ``round(255 resize(x / 255))``, clamped."""
    if hw is None or tuple(frames.shape[-2:]) == tuple(hw):
        return frames
    out = resize_images(frames.to(torch.float32) / 255, hw)
    return (out * 255).round_().clamp_(0, 255).to(torch.uint8)


class InMemoryDataset(torch.utils.data.Dataset):
    """Map-style dataset over ``dataset``'s frames, served from tensors (see the module docstring).

    Args:
        dataset: a loaded ``LeRobotDataset`` (finalized; any ``episodes`` selection and delta
            timestamps are kept).
        image_hw: ``(h, w)`` to hold the camera frames at (None: as recorded).
        camera_keys: the cameras to hold (None: all of the dataset's).

    Raises:
        DatasetError: an unloaded dataset, an unknown camera, or a depth camera.
    """

    def __init__(self, dataset: Any, image_hw: Sequence[int] | None = None, camera_keys: Sequence[str] | None = None) -> None:
        meta = dataset.meta
        self._dataset = dataset
        hf = dataset.hf_dataset
        if hf is None:
            raise DatasetError(f"dataset {meta.repo_id!r} has no loaded frames (finalize it first)")
        cameras = list(meta.camera_keys) if camera_keys is None else list(camera_keys)
        unknown = sorted(set(cameras) - set(meta.camera_keys))
        if unknown:
            raise DatasetError(f"dataset {meta.repo_id!r} has no cameras {unknown}; it has {meta.camera_keys}")
        depth = sorted(set(cameras) & set(getattr(meta, "depth_keys", ())))
        if depth:
            raise DatasetError(f"InMemoryDataset holds RGB cameras only; {depth} are depth maps")
        if image_hw is not None and (len(image_hw) != 2 or min(image_hw) < 1):
            raise DatasetError(f"{image_hw=} must be a (height, width) pair of positive sizes, or None")
        self.image_hw = tuple(int(d) for d in image_hw) if image_hw is not None else None
        reader = dataset._ensure_reader()
        self._return_uint8 = bool(reader._return_uint8)
        self._image_transforms = reader._image_transforms

        table = hf.with_format(None).data  # the Arrow table, without LeRobot's per-row transform
        self._columns: dict[str, torch.Tensor] = {}
        for name in table.column_names:
            if name in meta.camera_keys:  # image (PNG) features: decoded below, if held
                continue
            feature = hf.features[name]
            dtype = np.dtype(getattr(feature, "feature", feature).dtype)  # List(Value(d)) or Value(d)
            self._columns[name] = torch.as_tensor(np.asarray(table.column(name).to_pylist(), dtype=dtype))
        abs_index = self._columns["index"].numpy().astype(np.int64)
        self._rel_of_abs = np.full(int(abs_index.max()) + 1, -1, dtype=np.int64)
        self._rel_of_abs[abs_index] = np.arange(len(abs_index))
        self._n_frames = len(abs_index)
        episodes = meta.episodes
        self._ep_bounds = {
            int(e): (int(f), int(t))
            for e, f, t in zip(episodes["episode_index"], episodes["dataset_from_index"], episodes["dataset_to_index"], strict=True)
        }
        self._delta = {k: np.asarray(v, dtype=np.int64) for k, v in (reader.delta_indices or {}).items()}
        self._delta = {k: v for k, v in self._delta.items() if k not in meta.camera_keys or k in cameras}
        groups: dict[tuple[int, ...], list[str]] = {}
        for key, deltas in self._delta.items():
            groups.setdefault(tuple(deltas.tolist()), []).append(key)
        self._delta_groups = [(np.asarray(d, dtype=np.int64), keys) for d, keys in groups.items()]
        self._tasks = [str(name) for name in meta.tasks.index]
        self._video_keys = set(meta.video_keys)
        self._frames: dict[str, torch.Tensor] = {}
        for key in cameras:
            if key in self._video_keys:
                self._frames[key] = self._decode_video(dataset, reader, key)
            else:
                self._frames[key] = self._decode_images(hf, key)

    def _decode_video(self, dataset: Any, reader: Any, key: str) -> torch.Tensor:
        """Every row's frame of video ``key`` (the frame the reader picks for the row's timestamp),
        one decoding pass per episode, ``uint8 (N, C, h, w)`` in row order."""
        from lerobot.datasets.video_utils import decode_video_frames

        meta = dataset.meta
        timestamps = self._columns["timestamp"].to(torch.float64)
        episode = self._columns["episode_index"].numpy()
        out: torch.Tensor | None = None
        for ep in np.unique(episode):
            rows = np.flatnonzero(episode == ep)
            info = meta.episodes[int(ep)]
            query = [float(info[f"videos/{key}/from_timestamp"]) + float(t) for t in timestamps[rows]]
            frames = decode_video_frames(
                dataset.root / meta.get_video_file_path(int(ep), key), query, dataset.tolerance_s,
                reader._video_backend, return_uint8=True,
            )
            frames = _to_uint8_resized(frames, self.image_hw)
            if out is None:
                out = torch.empty((self._n_frames, *frames.shape[1:]), dtype=torch.uint8)
            out[torch.as_tensor(rows)] = frames
        return out

    def _decode_images(self, hf: Any, key: str) -> torch.Tensor:
        """Every row's PNG image of ``key`` as ``uint8 (N, C, h, w)`` (decoded 256 rows at a time)."""
        plain = hf.with_format(None)
        chunks = []
        for start in range(0, self._n_frames, 256):
            images = plain[start:start + 256][key]
            arr = torch.as_tensor(np.stack([np.asarray(img.convert("RGB")) for img in images])).permute(0, 3, 1, 2)
            chunks.append(_to_uint8_resized(arr.contiguous(), self.image_hw))
        return torch.cat(chunks)

    def _serve(self, key: str, frames: torch.Tensor) -> torch.Tensor:
        """Held ``uint8`` frames as the reader returns them (dtype, then ``image_transforms``)."""
        if not (key in self._video_keys and self._return_uint8):
            frames = frames.to(torch.float32) / 255
        return self._image_transforms(frames) if self._image_transforms is not None else frames

    def __len__(self) -> int:
        return self._n_frames

    def __getitem__(self, idx: int) -> dict[str, Any]:
        if not -len(self) <= idx < len(self):
            raise IndexError(f"frame {idx} out of range for {len(self)} frames")
        idx = int(idx) % len(self)
        item: dict[str, Any] = {name: col[idx] for name, col in self._columns.items()}
        abs_idx = int(item["index"])
        start, end = self._ep_bounds[int(item["episode_index"])]
        for key, frames in self._frames.items():
            if key not in self._delta:
                item[key] = self._serve(key, frames[idx])
        for deltas, keys in self._delta_groups:  # keys sharing their delta indices share rows and padding
            wanted = abs_idx + deltas
            rows = torch.from_numpy(self._rel_of_abs[np.clip(wanted, start, end - 1)])
            pad = torch.from_numpy((wanted < start) | (wanted >= end))
            for key in keys:
                item[key] = self._serve(key, self._frames[key][rows]) if key in self._frames else self._columns[key][rows]
                item[f"{key}_is_pad"] = pad.clone()
        item["task"] = self._tasks[int(item["task_index"])]
        return item

    def __getattr__(self, name: str) -> Any:
        # Only called for names this object lacks: meta, num_frames, episodes, features, …
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._dataset, name)
