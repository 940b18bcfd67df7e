"""InMemoryDataset serves exactly what LeRobotDataset serves, from tensors."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest
import torch

from lerobot.datasets import LeRobotDataset

from hclm_lerobot.datasets import schema
from hclm_lerobot.datasets.in_memory import InMemoryDataset
from hclm_lerobot.errors import DatasetError

FPS = 20
EPISODE_LENS = (7, 4, 9)
DELTA_TIMESTAMPS = {
    schema.OBS_STATE: [-1 / FPS, 0.0],
    schema.OBS_ENV_STATE: [-1 / FPS, 0.0],
    schema.ACTION: [i / FPS for i in range(-1, 7)],
}


def _low_dim_features() -> dict:
    features = schema.dual_robot_features(image_hw=(8, 8), use_videos=False, env_state_dim=7)
    return {k: v for k, v in features.items() if v["dtype"] not in ("image", "video")}


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("in_memory") / "ds"
    features = _low_dim_features()
    ds = LeRobotDataset.create("local/in_memory", fps=FPS, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(7)
    for n in EPISODE_LENS:
        for _ in range(n):
            frame = {"task": "carry the rod"}
            for key, spec in features.items():
                frame[key] = rng.normal(size=spec["shape"]).astype(np.float32)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


@pytest.mark.parametrize("episodes", [None, [0, 2]])
def test_every_sample_equals_lerobot_dataset(root, episodes):
    """All keys, values, dtypes and padding masks, at every index incl. episode boundaries."""
    ds = LeRobotDataset("local/in_memory", root=root, delta_timestamps=DELTA_TIMESTAMPS, episodes=episodes)
    fast = InMemoryDataset(ds)
    assert len(fast) == len(ds) == (sum(EPISODE_LENS) if episodes is None else EPISODE_LENS[0] + EPISODE_LENS[2])
    assert fast.num_frames == ds.num_frames and fast.meta is ds.meta  # everything else is delegated
    padded = 0
    for i in range(len(ds)):
        want, got = ds[i], fast[i]
        assert set(want) == set(got)
        for key, value in want.items():
            if isinstance(value, torch.Tensor):
                assert got[key].dtype == value.dtype and torch.equal(got[key], value), (i, key)
            else:
                assert got[key] == value, (i, key)
        padded += int(got[f"{schema.ACTION}_is_pad"].sum())
    assert padded > 0  # the windows did cross episode ends


def test_index_range_and_camera_datasets_are_refused(root, tmp_path):
    fast = InMemoryDataset(LeRobotDataset("local/in_memory", root=root, delta_timestamps=DELTA_TIMESTAMPS))
    with pytest.raises(IndexError):
        fast[len(fast)]
    features = schema.dual_robot_features(image_hw=(8, 8), use_videos=False, env_state_dim=None)
    cams = LeRobotDataset.create("local/cams", fps=FPS, features=features, root=tmp_path / "cams", use_videos=False)
    with pytest.raises(DatasetError, match="cameras"):
        InMemoryDataset(cams)
