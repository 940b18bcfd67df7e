"""InMemoryDataset serves exactly what LeRobotDataset serves, from tensors."""

from __future__ import annotations

import json
import os
import signal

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


def test_index_range_and_bad_options_are_refused(root):
    fast = InMemoryDataset(LeRobotDataset("local/in_memory", root=root, delta_timestamps=DELTA_TIMESTAMPS))
    with pytest.raises(IndexError):
        fast[len(fast)]
    ds = LeRobotDataset("local/in_memory", root=root)
    with pytest.raises(DatasetError, match="no cameras"):
        InMemoryDataset(ds, camera_keys=[schema.IMAGE_KEYS[0]])
    with pytest.raises(DatasetError, match="image_hw"):
        InMemoryDataset(ds, image_hw=(0, 8))


# --- Camera frames ----------------------------------------------------------------------------------
def _assert_samples_equal(ds, fast, indices) -> None:
    for i in indices:
        want, got = ds[i], fast[i]
        assert set(want) == set(got), i
        for key, value in want.items():
            if isinstance(value, torch.Tensor):
                assert got[key].dtype == value.dtype and got[key].shape == value.shape, (i, key)
                assert torch.equal(got[key], value), (i, key)
            else:
                assert got[key] == value, (i, key)


@pytest.fixture(scope="module")
def png_root(tmp_path_factory):
    """Two short episodes whose wrist images are stored as PNG (no video), random pixels."""
    root = tmp_path_factory.mktemp("in_memory_png") / "ds"
    features = schema.dual_robot_features(image_hw=(12, 16), use_videos=False, env_state_dim=None)
    ds = LeRobotDataset.create("local/png", fps=FPS, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(3)
    for n in (5, 4):
        for _ in range(n):
            frame = {"task": "handover"}
            for key, spec in features.items():
                if spec["dtype"] == "image":
                    frame[key] = rng.integers(0, 256, size=spec["shape"], dtype=np.uint8)
                else:
                    frame[key] = rng.normal(size=spec["shape"]).astype(np.float32)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


def test_png_image_dataset_frames_equal_lerobot_dataset(png_root):
    delta = {**DELTA_TIMESTAMPS, **{k: [-1 / FPS, 0.0] for k in schema.IMAGE_KEYS}}
    delta.pop(schema.OBS_ENV_STATE)
    ds = LeRobotDataset("local/png", root=png_root, delta_timestamps=delta)
    fast = InMemoryDataset(ds)
    assert fast[0][schema.IMAGE_KEYS[0]].shape == (2, 3, 12, 16)
    _assert_samples_equal(ds, fast, range(len(ds)))


@pytest.fixture(scope="module")
def video_root(tmp_path_factory):
    """One short expert episode recorded by the project's recorder, both wrist cameras as video."""
    from hclm_lerobot.rollout.recorder import Recorder, RecorderConfig

    root = tmp_path_factory.mktemp("in_memory_video") / "ds"
    Recorder(RecorderConfig(
        task="handover_kitchen", episodes=1, root=root, repo_id="local/video", locomotion="ideal",
        use_images=True, use_videos=True, camera_size=32, max_steps=12, seed=0,
    )).run(progress=False)
    return root


def _video_delta(meta, n_obs=2, horizon=8):
    """What resolve_delta_timestamps gives a policy with n_obs_steps=2: every observation key, and
    the action chunk."""
    delta = {k: [i / FPS for i in range(1 - n_obs, 1)] for k in meta.features if k.startswith("observation.")}
    delta[schema.ACTION] = [i / FPS for i in range(1 - n_obs, 1 - n_obs + horizon)]
    return delta


@pytest.mark.parametrize("return_uint8", [True, False])
def test_recorded_video_dataset_frames_equal_lerobot_dataset(video_root, return_uint8):
    """Every sample of a recorded episode (both wrist videos over the T_o history, padding at the
    episode ends) is the one LeRobotDataset decodes, uint8 as lerobot-train opens it or float."""
    from lerobot.datasets import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/video", root=video_root)
    assert set(meta.video_keys) == set(schema.IMAGE_KEYS)
    ds = LeRobotDataset("local/video", root=video_root, delta_timestamps=_video_delta(meta),
                        video_backend="pyav", return_uint8=return_uint8)
    fast = InMemoryDataset(ds)
    sample = fast[0][schema.IMAGE_KEYS[1]]
    assert sample.shape == (2, 3, 32, 32) and sample.dtype == (torch.uint8 if return_uint8 else torch.float32)
    _assert_samples_equal(ds, fast, range(len(ds)))
    assert float(fast[len(ds) // 2][schema.IMAGE_KEYS[0]].float().std()) > 0  # real pictures, not blank


def test_video_frames_held_at_the_policy_size_are_the_resized_frames(video_root):
    """image_hw: each held frame is LeRobotDataset's frame resized (torchvision's antialiased
    bilinear resize as the reference) to within one grey level; camera_keys=() holds none."""
    from torchvision.transforms.functional import InterpolationMode, resize

    meta = LeRobotDataset("local/video", root=video_root).meta
    ds = LeRobotDataset("local/video", root=video_root, delta_timestamps=_video_delta(meta), video_backend="pyav", return_uint8=True)
    fast = InMemoryDataset(ds, image_hw=(16, 24))
    for i in (0, len(ds) - 1):
        want, got = ds[i], fast[i]
        for key in schema.IMAGE_KEYS:
            ref = resize(want[key].float() / 255, [16, 24], interpolation=InterpolationMode.BILINEAR, antialias=True) * 255
            assert got[key].dtype == torch.uint8 and got[key].shape == (2, 3, 16, 24)
            assert float((got[key].float() - ref).abs().max()) <= 1.0, key
        torch.testing.assert_close(got[schema.OBS_STATE], want[schema.OBS_STATE], atol=0, rtol=0)
    bare = InMemoryDataset(ds, camera_keys=())
    item = bare[0]
    assert not set(schema.IMAGE_KEYS) & set(item) and not any(k.startswith("observation.images") for k in item)
    torch.testing.assert_close(item[schema.OBS_STATE], ds[0][schema.OBS_STATE], atol=0, rtol=0)


# --- The in-memory training seam ---------------------------------------------------------------------
def test_lerobot_train_seam_has_the_expected_signature():
    """lerobot_train builds its datasets through make_train_eval_datasets(cfg) (a name of its own
    module, imported from LeRobot's dataset factory): the seam hclm-train --in-memory replaces."""
    import inspect

    import lerobot.scripts.lerobot_train as lerobot_train
    from lerobot.datasets import factory

    from hclm_lerobot.scripts import _lerobot_train_in_memory as seam

    assert seam.lerobot_dataset_factory() is factory.make_train_eval_datasets is lerobot_train.make_train_eval_datasets
    assert list(inspect.signature(lerobot_train.make_train_eval_datasets).parameters) == ["cfg"]
    assert "make_train_eval_datasets(cfg)" in inspect.getsource(lerobot_train.train)


def test_lerobot_train_trains_two_steps_on_the_in_memory_datasets(video_root, tmp_path):
    """lerobot_train.train through in_memory_training: the datasets it trains on are the in-memory
    ones (frames held at the image policy's resize_shape), two steps give a checkpoint, and the
    LeRobot name is restored afterwards. Fails the day train() stops building its datasets there."""
    import lerobot.scripts.lerobot_train as lerobot_train
    from lerobot.configs.default import DatasetConfig, WandBConfig
    from lerobot.configs.train import TrainPipelineConfig

    from hclm_lerobot.policies.hclm_diffusion import HCLMDiffusionConfig
    from hclm_lerobot.scripts._lerobot_train_in_memory import in_memory_training

    original = lerobot_train.make_train_eval_datasets
    policy = HCLMDiffusionConfig(
        device="cpu", down_dims=(32, 64), diffusion_step_embed_dim=16, vision_cnn_channels=(8, 16),
        vision_cnn_strides=(2, 2), spatial_softmax_num_keypoints=8, resize_shape=(24, 24), horizon=8,
        n_action_steps=4, num_inference_steps=2, num_action_samples=1, push_to_hub=False,
    )
    cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id="local/video", root=str(video_root), video_backend="pyav"),
        policy=policy, output_dir=tmp_path / "train", steps=2, batch_size=4, num_workers=0, save_freq=2,
        log_freq=1, wandb=WandBConfig(enable=False),
    )
    with in_memory_training() as built:
        assert lerobot_train.make_train_eval_datasets is not original
        lerobot_train.train(cfg)
    assert lerobot_train.make_train_eval_datasets is original
    assert len(built) == 1 and isinstance(built[0], InMemoryDataset)
    assert built[0].image_hw == (24, 24) and built[0][0][schema.IMAGE_KEYS[0]].shape == (2, 3, 24, 24)
    assert (tmp_path / "train" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()


def test_hclm_train_runs_data_parallel_through_accelerate(video_root, tmp_path):
    """``hclm-train --in-memory --num-processes 2``: two CPU ranks (accelerate launch, gloo) train
    the image policy on the in-memory dataset, each step seeing 2 x --batch_size samples, and the
    main rank writes the checkpoint."""
    import subprocess
    import sys

    out_dir = tmp_path / "ddp"
    argv = [sys.executable, "-m", "hclm_lerobot.scripts.train", "--in-memory", "--num-processes", "2", "--json",
            "--dataset.repo_id=local/video", f"--dataset.root={video_root}", f"--output_dir={out_dir}",
            "--policy.device=cpu", "--num_workers=0", "--steps=2", "--batch_size=2", "--save_freq=2", "--log_freq=1",
            "--policy.down_dims=[32,64]", "--policy.diffusion_step_embed_dim=16", "--policy.vision_cnn_channels=[8,16]",
            "--policy.vision_cnn_strides=[2,2]", "--policy.spatial_softmax_num_keypoints=8",
            "--policy.resize_shape=[24,24]", "--policy.horizon=8", "--policy.n_action_steps=4",
            "--policy.num_inference_steps=2", "--policy.num_action_samples=1"]
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env={**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"})
    try:
        out, err = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        pytest.fail(f"hclm-train --num-processes 2 did not end in 300 s; its last output:\n{err[-3000:]}")
    assert proc.returncode == 0, err[-3000:]
    assert "Effective batch size: 2 x 2 = 4" in err, err[-3000:]
    result = json.loads(out.strip().splitlines()[-1])
    assert result["num_processes"] == 2 and result["checkpoint"] == str(out_dir / "checkpoints" / "last" / "pretrained_model")
    assert (out_dir / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()


def test_a_one_process_training_returns_from_end_training():
    """The rank exit applies to data-parallel runs only: a one-process ``end_training`` returns,
    and the block restores ``Accelerator.end_training``."""
    from accelerate import Accelerator

    from hclm_lerobot.scripts._lerobot_train_rank import exit_at_end_of_distributed_training

    original = Accelerator.end_training
    with exit_at_end_of_distributed_training():
        assert Accelerator.end_training is not original
        accelerator = Accelerator(cpu=True)
        assert accelerator.num_processes == 1
        accelerator.end_training()
    assert Accelerator.end_training is original
