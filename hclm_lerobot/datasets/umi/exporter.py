"""This project's recorded datasets -> UMI replay buffers (the inverse of :mod:`.importer`).

Each episode's world-frame copies (``observation.world.state``, ``action.world``,
``observation.world.base_pose``) become UMI's keys: the EE poses as TCP poses in the map frame
``p_map = T_map_world p_W`` (:func:`~.convert.ee_to_tcp`), the gripper states as widths
(:class:`~.convert.GripperWidthMap`), the wrist images as ``camera{i}_rgb`` (JPEG-XL, one frame per
chunk), robot 1 as ``robot0`` and robot 2 as ``robot1``. ``demo_start_pose`` / ``demo_end_pose`` hold
the episode's first and last TCP pose on every row, as UMI writes them.

``remove_bases=True`` leaves the bases out, so the buffer holds what a handheld recording would:
the grippers' poses in the map and nothing about the robots carrying them. Otherwise the base
poses and (``include_actions``) the commanded targets go into the extension keys of
:mod:`.layout`, and an import reproduces the recording's BW state and action. A rigid
``T_map_world`` other than the identity stands for a SLAM map that is not gravity-aligned; the
buffer's ``gravity_direction`` attribute is then ``R_map_world (0, 0, -1)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hclm_lerobot.datasets.policy_frame import unpack_state
from hclm_lerobot.datasets.schema import ACTION_WORLD, IMAGE_KEYS, NUM_ROBOTS, OBS_BASE_POSE_WORLD, OBS_STATE_WORLD
from hclm_lerobot.datasets.umi import convert
from hclm_lerobot.datasets.umi import layout as L
from hclm_lerobot.errors import ConfigError, DatasetError
from hclm_lerobot.geometry import check_transform, matrix_to_quat, quat_mul, quat_to_rotvec

__all__ = ["UmiExportConfig", "export_umi", "parse_episodes"]


@dataclass(frozen=True)
class UmiExportConfig:
    """What :func:`export_umi` writes (each field is an ``hclm-import-umi --export-to`` flag)."""

    root: Path  # the project's dataset (LeRobotDataset root)
    repo_id: str
    output: Path  # the replay buffer: "*.zarr.zip" (zip store) or a directory
    remove_bases: bool = False
    include_actions: bool = True
    episodes: tuple[int, ...] | None = None  # None: every episode
    use_images: bool = True
    image_size: int | None = None  # [px], square; None keeps the recording's size
    codec: str = field(default_factory=lambda: "jpegxl" if L.JPEGXL_AVAILABLE else "raw")
    jpegxl_level: int = L.JPEGXL_LEVEL
    T_map_world: np.ndarray | None = None  # (4, 4) rigid; None: the map is the world
    gripper: convert.GripperWidthMap = field(default_factory=convert.GripperWidthMap)

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))
        object.__setattr__(self, "output", Path(self.output))
        if self.codec not in ("jpegxl", "raw"):
            raise ConfigError(f"{self.codec=} must be 'jpegxl' (UMI's) or 'raw' (uncompressed).")
        if self.image_size is not None and self.image_size < 8:
            raise ConfigError(f"{self.image_size=} must be >= 8 px (or None to keep the recording's).")
        if self.episodes is not None and (not self.episodes or min(self.episodes) < 0):
            raise ConfigError(f"{self.episodes=} must list episode indices >= 0 (or be None for all).")
        if self.T_map_world is not None:
            object.__setattr__(self, "T_map_world", check_transform(self.T_map_world, name="T_map_world").copy())
            if self.T_map_world.shape != (4, 4):
                raise ConfigError(f"T_map_world must be one (4, 4) rigid transform, got {self.T_map_world.shape}.")
        if self.output.exists():
            raise DatasetError(f"{self.output} exists; pick a new output path or delete it first.")


def _episode_images(ds, episode: int, rows: slice, key: str) -> np.ndarray:
    """The episode's frames (n, H, W, 3) uint8 of camera ``key`` (PNG column or video)."""
    if key in ds.meta.video_keys:
        from lerobot.datasets.video_utils import decode_video_frames

        ep = ds.meta.episodes[episode]
        timestamps = np.asarray(ds.hf_dataset.with_format(None).select(range(rows.start, rows.stop))["timestamp"], dtype=np.float64)
        path = ds.root / ds.meta.get_video_file_path(episode, key)
        frames = decode_video_frames(path, (timestamps + ep[f"videos/{key}/from_timestamp"]).tolist(), ds.tolerance_s, "pyav", return_uint8=True)
        return frames.permute(0, 2, 3, 1).numpy().astype(np.uint8)
    column = ds.hf_dataset.with_format(None).select(range(rows.start, rows.stop))[key]
    return np.stack([np.asarray(img.convert("RGB")) for img in column]).astype(np.uint8)


def _tcp_rows(vectors: np.ndarray, T_map_world: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """(n, 16) world vectors -> per robot TCP pos (n, 3), rotvec (n, 3) in the map, gripper (n,)."""
    q_map_world = matrix_to_quat(T_map_world[:3, :3])
    pos, quat, grip = (np.stack(x) for x in zip(*(unpack_state(v) for v in vectors), strict=True))
    out_p, out_r, out_g = [], [], []
    for r in range(NUM_ROBOTS):
        p_map = pos[:, r] @ T_map_world[:3, :3].T + T_map_world[:3, 3]
        q_map = quat_mul(q_map_world, quat[:, r] / np.linalg.norm(quat[:, r], axis=-1, keepdims=True))
        p_tcp, rv = convert.ee_to_tcp(p_map, q_map)
        out_p.append(p_tcp)
        out_r.append(rv)
        out_g.append(grip[:, r])
    return out_p, out_r, out_g


def export_umi(cfg: UmiExportConfig) -> dict[str, Any]:
    """Write ``cfg.root``'s episodes as a UMI replay buffer at ``cfg.output`` (atomic); returns a summary.

    Raises:
        DatasetError: the dataset cannot be loaded, lacks the world-frame copies, or an episode
            index is out of range.
    """
    from lerobot.datasets import LeRobotDataset

    try:
        ds = LeRobotDataset(cfg.repo_id, root=cfg.root, video_backend="pyav")
    except Exception as exc:  # LeRobot raises many kinds for a missing or broken dataset
        raise DatasetError(f"cannot load the dataset at {cfg.root} ({type(exc).__name__}: {exc}); pass a dataset hclm-record wrote.") from exc
    for key in (OBS_STATE_WORLD, ACTION_WORLD, OBS_BASE_POSE_WORLD):
        if key not in ds.meta.features:
            raise DatasetError(f"{cfg.root}: feature '{key}' is missing; export a dual-robot dataset recorded by hclm-record.")
    episodes = list(range(ds.num_episodes)) if cfg.episodes is None else list(cfg.episodes)
    if max(episodes) >= ds.num_episodes:
        raise DatasetError(f"{cfg.root} has {ds.num_episodes} episodes; episode {max(episodes)} does not exist.")
    cameras = [k for k in IMAGE_KEYS if k in ds.meta.camera_keys] if cfg.use_images else []
    if cfg.use_images and len(cameras) != NUM_ROBOTS:
        raise DatasetError(f"{cfg.root} has no wrist images {IMAGE_KEYS}; export with use_images=False (--no-images).")
    T_map_world = np.eye(4) if cfg.T_map_world is None else cfg.T_map_world
    q_map_world = matrix_to_quat(T_map_world[:3, :3])
    hf = ds.hf_dataset.with_format(None)
    lengths = [int(ds.meta.episodes[e]["length"]) for e in episodes]
    image_shapes = {}
    for i, key in enumerate(cameras):
        h, w, _ = ds.meta.features[key]["shape"]
        size = (h, w) if cfg.image_size is None else (cfg.image_size, cfg.image_size)
        image_shapes[L.CAMERA_RGB.format(i=i)] = (*size, 3)
    gravity = T_map_world[:3, :3] @ np.array([0.0, 0.0, -1.0])
    attrs = {
        "fps": int(ds.fps),
        "episode_tasks": [str(ds.meta.episodes[e]["tasks"][0]) for e in episodes],
        "gravity_direction": [float(x) for x in gravity],
        "source": {"root": str(cfg.root), "repo_id": cfg.repo_id, "episodes": episodes, "bases": not cfg.remove_bases,
                   "actions": cfg.include_actions},
    }  # fmt: skip

    columns: dict[str, list[np.ndarray]] = {}

    def add(key: str, values: np.ndarray) -> None:
        columns.setdefault(key, []).append(values)

    with L.ReplayBufferWriter(cfg.output, sum(lengths), image_shapes, attrs, codec=cfg.codec, jpegxl_level=cfg.jpegxl_level) as writer:
        start = 0
        for e, n in zip(episodes, lengths, strict=True):
            ep = ds.meta.episodes[e]
            rows = slice(int(ep["dataset_from_index"]), int(ep["dataset_to_index"]))
            sub = hf.select(range(rows.start, rows.stop))
            p, rv, g = _tcp_rows(np.asarray(sub[OBS_STATE_WORLD], dtype=np.float64), T_map_world)
            for i in range(NUM_ROBOTS):
                add(L.EEF_POS.format(i=i), p[i].astype(np.float32))
                add(L.EEF_ROTVEC.format(i=i), rv[i].astype(np.float32))
                add(L.GRIPPER_WIDTH.format(i=i), cfg.gripper.to_width(g[i])[:, None].astype(np.float32))
                pose = np.concatenate([p[i], rv[i]], axis=1)
                add(L.DEMO_START_POSE.format(i=i), np.repeat(pose[:1], n, axis=0))
                add(L.DEMO_END_POSE.format(i=i), np.repeat(pose[-1:], n, axis=0))
            if cfg.include_actions:
                pa, rva, ga = _tcp_rows(np.asarray(sub[ACTION_WORLD], dtype=np.float64), T_map_world)
                for i in range(NUM_ROBOTS):
                    add(L.ACTION_POS.format(i=i), pa[i].astype(np.float32))
                    add(L.ACTION_ROTVEC.format(i=i), rva[i].astype(np.float32))
                    add(L.ACTION_GRIPPER_WIDTH.format(i=i), cfg.gripper.to_width(ga[i])[:, None].astype(np.float32))
            if not cfg.remove_bases:
                base = np.asarray(sub[OBS_BASE_POSE_WORLD], dtype=np.float64).reshape(n, NUM_ROBOTS, 7)
                for i in range(NUM_ROBOTS):
                    add(L.BASE_POS.format(i=i), (base[:, i, :3] @ T_map_world[:3, :3].T + T_map_world[:3, 3]).astype(np.float32))
                    q = base[:, i, 3:] / np.linalg.norm(base[:, i, 3:], axis=-1, keepdims=True)
                    add(L.BASE_ROTVEC.format(i=i), quat_to_rotvec(quat_mul(q_map_world, q)).astype(np.float32))
            for i, key in enumerate(cameras):
                frames = _episode_images(ds, e, rows, key)
                h, w, _ = image_shapes[L.CAMERA_RGB.format(i=i)]
                if frames.shape[1:3] != (h, w):
                    frames = np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_AREA) for f in frames])
                writer.write_frames(L.CAMERA_RGB.format(i=i), start, frames)
            start += n
        keys = sorted([*columns, *image_shapes])
        writer.finish({k: np.concatenate(v) for k, v in columns.items()}, np.cumsum(lengths))
    return {
        "output": str(cfg.output),
        "episodes": len(episodes),
        "frames": int(sum(lengths)),
        "fps": int(ds.fps),
        "codec": cfg.codec if cameras else None,
        "bases": not cfg.remove_bases,
        "actions": cfg.include_actions,
        "gravity_direction": attrs["gravity_direction"],
        "keys": keys,
    }


def parse_episodes(text: str) -> tuple[int, ...]:
    """``"0-24"`` / ``"0,3,5"`` / ``"0-4,10"`` -> episode indices (for the CLI)."""
    out: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                a, b = (int(x) for x in part.split("-"))
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
    except ValueError as exc:
        raise ConfigError(f"--episodes {text!r}: write indices and ranges, e.g. '0-24' or '0,3,5'.") from exc
    return tuple(out)
