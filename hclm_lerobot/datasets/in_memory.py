"""An in-memory view of a low-dimensional :class:`LeRobotDataset` for fast CPU training.

``LeRobotDataset.__getitem__`` reads one Arrow row per queried frame (``T_o`` states and ``T_p``
actions per sample): about 10 ms a sample on this project's 2-core machine, which is more than the
state-only policy's whole training step at batch 64. :class:`InMemoryDataset` reads every column
once into tensors and answers the same queries by indexing them. It reproduces LeRobot 0.6.1's
``DatasetReader.get_item`` for datasets without cameras:

* the row's own columns, plus ``task`` (the task string);
* for each key with delta indices ``Δ``, the frames ``clamp(i + Δ, start, end − 1)`` of the
  sample's episode ``[start, end)`` and ``key_is_pad = (i + Δ < start) | (i + Δ >= end)``.

Everything else (``meta``, ``num_frames``, ``episodes``, …) is the wrapped dataset's, so
``lerobot-train`` uses it unchanged (see :mod:`hclm_lerobot.scripts._lerobot_train_in_memory`).
Datasets with image or video features are refused: their frames do not fit in memory.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from hclm_lerobot.errors import DatasetError


class InMemoryDataset(torch.utils.data.Dataset):
    """Map-style dataset over ``dataset``'s frames, served from tensors (see the module docstring)."""

    def __init__(self, dataset: Any) -> None:
        meta = dataset.meta
        if meta.camera_keys:
            raise DatasetError(
                f"InMemoryDataset holds low-dimensional datasets only; {meta.repo_id!r} has cameras {meta.camera_keys}"
            )
        self._dataset = dataset
        hf = dataset.hf_dataset
        if hf is None:
            raise DatasetError(f"dataset {meta.repo_id!r} has no loaded frames (finalize it first)")
        table = hf.with_format(None).data  # the Arrow table, without LeRobot's per-row transform
        self._columns: dict[str, torch.Tensor] = {}
        for name in table.column_names:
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
        reader = dataset._ensure_reader() if hasattr(dataset, "_ensure_reader") else None
        delta = getattr(reader, "delta_indices", None) if reader is not None else getattr(dataset, "delta_indices", None)
        self._delta = {k: np.asarray(v, dtype=np.int64) for k, v in (delta or {}).items()}
        self._tasks = [str(name) for name in meta.tasks.index]

    def __len__(self) -> int:
        return self._n_frames

    def __getitem__(self, idx: int) -> dict[str, Any]:
        if not -len(self) <= idx < len(self):
            raise IndexError(f"frame {idx} out of range for {len(self)} frames")
        idx = int(idx) % len(self)
        item: dict[str, Any] = {name: col[idx] for name, col in self._columns.items()}
        abs_idx = int(item["index"])
        start, end = self._ep_bounds[int(item["episode_index"])]
        for key, deltas in self._delta.items():
            wanted = abs_idx + deltas
            rows = self._rel_of_abs[np.clip(wanted, start, end - 1)]
            item[key] = self._columns[key][rows]
            item[f"{key}_is_pad"] = torch.as_tensor((wanted < start) | (wanted >= end))
        item["task"] = self._tasks[int(item["task_index"])]
        return item

    def __getattr__(self, name: str) -> Any:
        # Only called for names this object lacks: meta, num_frames, episodes, features, …
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._dataset, name)
