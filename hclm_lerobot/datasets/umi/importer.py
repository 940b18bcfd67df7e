"""UMI replay buffers -> this project's dual-robot LeRobotDataset v3 (the engine of ``hclm-import-umi``).

Per episode of each input buffer (:mod:`~hclm_lerobot.datasets.umi.layout`), with the frames of
:mod:`~hclm_lerobot.datasets.umi.convert`:

1. gripper ``i`` of the buffer becomes robot ``robot_map[i]`` (default ``robot0`` -> robot 1,
   ``robot1`` -> robot 2); its TCP poses become EE poses, ``T_map_ee = T_map_tcp · T_ee_tcp⁻¹``,
   levelled into ``W`` with the map's gravity direction (the buffer's ``gravity_direction``
   attribute, else the one given, else ``(0, 0, -1)``: UMI's table-tag frame has z up);
2. everything is resampled from the buffer's rate (its ``fps`` attribute, else ``fps_in_hz``, else
   UMI's 60 Hz) to the policy rate (20 Hz) at ``t_k = k / 20 s``: positions and widths linearly,
   orientations by slerp, images from the nearest frame, resized to the wrist-camera size;
3. the gripper width becomes the gripper state/command (:class:`~.convert.GripperWidthMap`);
4. ``T_ref`` is robot 1's base at the first frame where the buffer holds base poses (this
   project's export extension), else the level base implied by robot 1's first gripper pose
   through the nominal gripper-in-base transform (:mod:`~.convert`, "T_ref without a robot base");
5. ``observation.state`` = both EE poses and grippers in ``ref`` (quaternions sign-continuous, the
   first aligned with :data:`~hclm_lerobot.datasets.policy_frame.EE_SIGN_REFERENCE` as a recording
   has them); ``action`` = the buffer's commanded targets where it has them, else the next frame's
   state (the last frame repeats its own), which is what a handheld demonstration tells;
6. the same low-pass filter as ``hclm-record`` on both EE pose trajectories in ``ref``
   (zero-phase Butterworth, :data:`DEMO_LOWPASS_CUTOFF_HZ`, order :data:`DEMO_LOWPASS_ORDER`;
   grippers unfiltered); then the world copies ``T_W_e = T_ref · T_ref_e`` from the filtered values;
7. no environment state (the dataset has no ``observation.environment_state`` features), the base
   poses as held by the buffer or as implied (constant per episode), and ``meta/umi_import.json``
   saying where each quantity came from.

The dataset is written into a temporary directory next to ``root`` and renamed to ``root`` at the
end: after any error (or Ctrl+C) ``root`` does not exist.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import time
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np

from hclm_lerobot.datasets.policy_frame import EE_SIGN_REFERENCE, pack_state
from hclm_lerobot.datasets.schema import (
    ACTION,
    ACTION_WORLD,
    DEFAULT_IMAGE_HW,
    DUAL_ROBOT_TYPE,
    IMAGE_KEYS,
    NUM_ROBOTS,
    OBS_BASE_POSE_WORLD,
    OBS_STATE,
    OBS_STATE_WORLD,
    OBS_T_WORLD_REF,
    dual_robot_features,
)
from hclm_lerobot.datasets.umi import convert
from hclm_lerobot.datasets.umi.layout import (
    ACTION_GRIPPER_WIDTH,
    ACTION_POS,
    ACTION_ROTVEC,
    BASE_POS,
    BASE_ROTVEC,
    ReplayBuffer,
    open_replay_buffer,
)
from hclm_lerobot.errors import ConfigError, DatasetError
from hclm_lerobot.geometry import (
    CanonicalFrame,
    LowPassConfig,
    lowpass_pose_trajectory,
    matrix_to_quat,
    pose_to_matrix,
    quat_from_rotvec,
    quat_mul,
    quat_sign_continuous,
)
from hclm_lerobot.tasks.session import policy_rate_hz
from hclm_lerobot.viz.progress import progress as progress_bar

__all__ = [
    "DEFAULT_ROBOT_MAP",
    "DEMO_LOWPASS_CUTOFF_HZ",
    "DEMO_LOWPASS_ORDER",
    "UMI_FPS_HZ",
    "UmiImportConfig",
    "UmiImportSummary",
    "import_umi",
    "parse_robot_map",
]

UMI_FPS_HZ = 60.0  # GoPro rate of UMI's recordings, used when neither the buffer nor the user gives one
# hclm-record's demonstration filter (rollout.recorder.LOWPASS_CUTOFF_HZ / LOWPASS_ORDER; a test
# asserts they agree): 4 Hz at the 20 Hz policy rate, order 2 per pass.
DEMO_LOWPASS_CUTOFF_HZ = 4.0
DEMO_LOWPASS_ORDER = 2
DEFAULT_ROBOT_MAP: dict[int, int] = {0: 1, 1: 2}
ROBOT_TYPE = DUAL_ROBOT_TYPE  # as hclm-record writes: imported and recorded datasets merge
PROVENANCE_FILE = "meta/umi_import.json"
DEFAULT_TASK = "umi"
_DEFAULT_GRAVITY_MAP = (0.0, 0.0, -1.0)


def parse_robot_map(text: str) -> dict[int, int]:
    """``"0:1,1:2"`` -> ``{0: 1, 1: 2}`` (buffer gripper index -> robot 1 or 2); ConfigError otherwise."""
    out: dict[int, int] = {}
    for item in text.split(","):
        try:
            src, dst = (int(x) for x in item.split(":"))
        except ValueError as exc:
            raise ConfigError(f"--robot-map {text!r}: write buffer_gripper:robot pairs, e.g. '0:1,1:2'.") from exc
        out[src] = dst
    _check_robot_map(out)
    return out


def _check_robot_map(robot_map: Mapping[int, int]) -> None:
    if sorted(robot_map.values()) != list(range(1, NUM_ROBOTS + 1)) or any(k < 0 for k in robot_map):
        raise ConfigError(
            f"robot map {dict(robot_map)} must send two distinct buffer grippers (>= 0) to robots 1 and 2, e.g. {{0: 1, 1: 2}}."
        )


@dataclass(frozen=True)
class UmiImportConfig:
    """What :func:`import_umi` converts (each field is an ``hclm-import-umi`` flag)."""

    inputs: tuple[Path, ...]
    root: Path
    repo_id: str
    robot_map: Mapping[int, int] = field(default_factory=lambda: dict(DEFAULT_ROBOT_MAP))
    fps_in_hz: float | None = None  # None: the buffer's "fps" attribute, else UMI_FPS_HZ
    fps_out_hz: int = field(default_factory=policy_rate_hz)
    gravity_map: tuple[float, float, float] | None = None  # None: the buffer's, else (0, 0, -1)
    camera_size: int = DEFAULT_IMAGE_HW[0]  # [px], square wrist images
    use_images: bool = True
    use_videos: bool = True
    lowpass_cutoff_hz: float | None = DEMO_LOWPASS_CUTOFF_HZ  # None: no filtering
    gripper: convert.GripperWidthMap = field(default_factory=convert.GripperWidthMap)
    gripper_in_base: tuple[np.ndarray, np.ndarray] | None = None  # None: convert.nominal_gripper_in_base()
    task: str | None = None  # None: the buffer's episode_tasks attribute, else "umi"

    def __post_init__(self) -> None:
        object.__setattr__(self, "inputs", tuple(Path(p) for p in self.inputs))
        object.__setattr__(self, "root", Path(self.root))
        if not self.inputs:
            raise ConfigError("give at least one UMI replay buffer (--input).")
        _check_robot_map(self.robot_map)
        if "/" not in self.repo_id:
            raise ConfigError(f"{self.repo_id=} must look like 'owner/name' (e.g. 'local/umi_handover').")
        if self.fps_in_hz is not None and not (0.0 < self.fps_in_hz < math.inf):
            raise ConfigError(f"{self.fps_in_hz=} must be a positive frame rate [Hz].")
        if self.camera_size < 8:
            raise ConfigError(f"{self.camera_size=} must be >= 8 px.")
        if self.lowpass_cutoff_hz is not None:
            self.lowpass()  # validates the cut-off against the output rate
        if self.gravity_map is not None:
            convert.levelling_rotation(self.gravity_map)
        if self.root.exists() and (not self.root.is_dir() or any(self.root.iterdir())):
            raise DatasetError(f"{self.root} exists and is not an empty directory; pick a new --root or delete it first.")

    def lowpass(self) -> LowPassConfig | None:
        if self.lowpass_cutoff_hz is None:
            return None
        return LowPassConfig(cutoff_hz=self.lowpass_cutoff_hz, sample_rate_hz=float(self.fps_out_hz), order=DEMO_LOWPASS_ORDER)


@dataclass
class UmiImportSummary:
    """What an import did (``as_dict`` is ``hclm-import-umi --json``'s object)."""

    root: str
    repo_id: str
    fps: int
    inputs: list[dict[str, Any]] = field(default_factory=list)
    episodes: int = 0
    frames: int = 0
    wall_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["wall_s"] = round(self.wall_s, 3)
        return out


class _Plan(NamedTuple):
    """How one buffer is read (decided once per buffer, reported in the summary)."""

    path: Path
    robots: tuple[int, int]  # buffer gripper index of robot 1, robot 2
    fps_in_hz: float
    fps_source: str
    gravity_map: tuple[float, float, float]
    gravity_source: str
    bases: bool
    actions: bool
    tasks: tuple[str, ...]

    def report(self, n_episodes: int) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "episodes": n_episodes,
            "robot_map": {f"robot{i}": r + 1 for r, i in enumerate(self.robots)},
            "fps_in_hz": self.fps_in_hz,
            "fps_source": self.fps_source,
            "gravity_map": list(self.gravity_map),
            "gravity_source": self.gravity_source,
            "T_ref_source": "buffer base poses (robot 1 at the first frame)" if self.bases else "implied (nominal gripper-in-base, level)",
            "action_source": "buffer commanded targets" if self.actions else "next frame's state",
        }


def _plan(buf: ReplayBuffer, cfg: UmiImportConfig) -> _Plan:
    inverse = {robot: i for i, robot in cfg.robot_map.items()}
    robots = (inverse[1], inverse[2])
    for i in robots:
        if i not in buf.robot_ids:
            have = ", ".join(f"robot{k}" for k in buf.robot_ids)
            raise DatasetError(
                f"{buf.path}: key 'data/robot{i}_eef_pos' is missing (the buffer has {have}); the dual-robot "
                f"dataset needs two grippers: import a bimanual recording or map its grippers with --robot-map."
            )
        if cfg.use_images and i not in buf.camera_ids:
            raise DatasetError(
                f"{buf.path}: key 'data/camera{i}_rgb' is missing (robot{i}'s wrist camera); import with --no-images "
                "for a buffer without cameras."
            )
    attrs = buf.attrs
    fps_attr = attrs.get("fps")
    if fps_attr is not None and cfg.fps_in_hz is not None and not math.isclose(float(fps_attr), cfg.fps_in_hz):
        raise DatasetError(f"{buf.path}: the buffer says fps={fps_attr} but --fps-in is {cfg.fps_in_hz}; drop --fps-in or fix it.")
    if fps_attr is not None:
        fps_in, fps_source = float(fps_attr), "buffer"
    elif cfg.fps_in_hz is not None:
        fps_in, fps_source = cfg.fps_in_hz, "user"
    else:
        fps_in, fps_source = UMI_FPS_HZ, "UMI default"
    if cfg.gravity_map is not None:
        gravity, gravity_source = tuple(float(x) for x in cfg.gravity_map), "user"
    elif attrs.get("gravity_direction") is not None:
        gravity, gravity_source = tuple(float(x) for x in attrs["gravity_direction"]), "buffer"
    else:
        gravity, gravity_source = _DEFAULT_GRAVITY_MAP, "assumed -z (UMI's table-tag frame)"
    convert.levelling_rotation(gravity)

    def all_have(templates: Sequence[str]) -> bool:
        flags = [buf.has(t, i) for t in templates for i in robots]
        if any(flags) and not all(flags):
            missing = [t.format(i=i) for t in templates for i in robots if not buf.has(t, i)]
            raise DatasetError(f"{buf.path}: key 'data/{missing[0]}' is missing while its siblings exist; re-export the buffer.")
        return all(flags)

    tasks = attrs.get("episode_tasks")
    if tasks is not None and len(tasks) != buf.n_episodes:
        raise DatasetError(f"{buf.path}: attribute 'episode_tasks' has {len(tasks)} names for {buf.n_episodes} episodes.")
    task_names = tuple([cfg.task] * buf.n_episodes) if cfg.task else tuple(tasks or [DEFAULT_TASK] * buf.n_episodes)
    return _Plan(
        buf.path, robots, fps_in, fps_source, gravity, gravity_source,
        bases=all_have((BASE_POS, BASE_ROTVEC)),
        actions=all_have((ACTION_POS, ACTION_ROTVEC, ACTION_GRIPPER_WIDTH)),
        tasks=task_names,
    )  # fmt: skip


def _levelled(pos: np.ndarray, quat: np.ndarray, R_level: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map-frame poses -> W: ``p_W = R_level p``, ``q_W = q_level ⊗ q``."""
    return pos @ R_level.T, quat_mul(matrix_to_quat(R_level), quat)


class _Trajectory(NamedTuple):
    pos: np.ndarray  # (n, 2, 3) W
    quat: np.ndarray  # (n, 2, 4) W
    grip: np.ndarray  # (n, 2)


def _robot_trajectory(buf, plan, episode, r, R_level, gripper, *, action: bool) -> _Trajectory:
    pos, quat, grip = [], [], []
    for i in plan.robots:
        arrays = buf.robot(i, episode, action=action)
        p_tcp, q_tcp = convert.resample_poses(arrays.pos, quat_from_rotvec(arrays.rotvec), r)  # the measured poses
        p, q = _levelled(*convert.tcp_to_ee(p_tcp, q_tcp), R_level)
        pos.append(p)
        quat.append(q)
        grip.append(gripper.to_command(convert.resample_linear(arrays.width, r)))
    return _Trajectory(np.stack(pos, 1), np.stack(quat, 1), np.stack(grip, 1))


def _to_canonical(traj: _Trajectory, cf: CanonicalFrame, sign_reference: np.ndarray) -> np.ndarray:
    """(n, 2, 8) in ref (pos, quat, gripper per robot); quaternions sign-continuous, the first aligned with ``sign_reference[r]``."""
    out = np.empty((len(traj.pos), NUM_ROBOTS, 8))
    for r in range(NUM_ROBOTS):
        p, q = cf.to_canonical(traj.pos[:, r], traj.quat[:, r])
        if np.dot(q[0], sign_reference[r]) < 0.0:
            q[0] = -q[0]
        out[:, r, :3] = p
        out[:, r, 3:7] = quat_sign_continuous(q)
        out[:, r, 7] = traj.grip[:, r]
    return out


def _aligned_to(action: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Flip each action quaternion (n, 2, 8) onto the hemisphere of the same frame's state quaternion."""
    out = action.copy()
    flip = np.sum(out[..., 3:7] * state[..., 3:7], axis=-1) < 0.0
    out[..., 3:7][flip] *= -1.0
    return out


def _smooth(traj: np.ndarray, lowpass: LowPassConfig | None) -> np.ndarray:
    if lowpass is None:
        return traj
    out = traj.copy()
    for r in range(NUM_ROBOTS):
        out[:, r, :3], out[:, r, 3:7] = lowpass_pose_trajectory(traj[:, r, :3], traj[:, r, 3:7], lowpass)
    return out


def _to_world(traj: np.ndarray, cf: CanonicalFrame) -> np.ndarray:
    out = traj.copy()
    for r in range(NUM_ROBOTS):
        out[:, r, :3], out[:, r, 3:7] = cf.from_canonical(traj[:, r, :3], traj[:, r, 3:7])
    return out


def _flat(traj: np.ndarray) -> np.ndarray:
    """(n, 2, 8) -> (n, 16) float32 in the schema's layout."""
    return np.stack([pack_state(t[:, :3], t[:, 3:7], t[:, 7]) for t in traj]).astype(np.float32)


def _resize(frames: np.ndarray, size: int) -> np.ndarray:
    if frames.shape[1:3] == (size, size):
        return frames
    interp = cv2.INTER_AREA if frames.shape[1] > size else cv2.INTER_LINEAR
    return np.stack([cv2.resize(f, (size, size), interpolation=interp) for f in frames])


def episode_frames(buf: ReplayBuffer, plan: _Plan, episode: int, cfg: UmiImportConfig) -> list[dict[str, Any]]:
    """One buffer episode as dataset frames (module docstring, steps 1-7)."""
    n_in = buf.episode_slice(episode).stop - buf.episode_slice(episode).start
    r = convert.resampling(n_in, plan.fps_in_hz, cfg.fps_out_hz)
    R_level = convert.levelling_rotation(plan.gravity_map)
    state_w = _robot_trajectory(buf, plan, episode, r, R_level, cfg.gripper, action=False)
    gripper_in_base = cfg.gripper_in_base or convert.nominal_gripper_in_base()

    if plan.bases:
        base_pos, base_quat = [], []
        for i in plan.robots:
            p, rv = buf.base(i, episode)
            p, q = convert.resample_poses(*_levelled(p, quat_from_rotvec(rv), R_level), r)
            base_pos.append(p)
            base_quat.append(quat_sign_continuous(q, positive_first_w=True))
        base = np.concatenate([np.stack(base_pos, 1), np.stack(base_quat, 1)], axis=-1)  # (n, 2, 7)
    else:
        implied = [convert.implied_base_pose(state_w.pos[0, k], state_w.quat[0, k], gripper_in_base) for k in range(NUM_ROBOTS)]
        base = np.broadcast_to(np.stack([np.concatenate(pq) for pq in implied]), (len(r.lo), NUM_ROBOTS, 7))
    T_world_ref = pose_to_matrix(base[0, 0, :3], base[0, 0, 3:])
    cf = CanonicalFrame(T_world_ref)

    state = _to_canonical(state_w, cf, EE_SIGN_REFERENCE)
    if plan.actions:
        action_w = _robot_trajectory(buf, plan, episode, r, R_level, cfg.gripper, action=True)
        action = _to_canonical(action_w, cf, EE_SIGN_REFERENCE)
        action = _aligned_to(action, state)
        action[..., 3:7] = np.swapaxes(quat_sign_continuous(np.swapaxes(action[..., 3:7], 0, 1)), 0, 1)
    else:
        action = state[np.minimum(np.arange(len(state)) + 1, len(state) - 1)]
    lowpass = cfg.lowpass()
    state, action = _smooth(state, lowpass), _smooth(action, lowpass)
    state_flat, action_flat = _flat(state), _flat(action)
    state_world, action_world = _flat(_to_world(state, cf)), _flat(_to_world(action, cf))
    base_flat = base.reshape(len(base), -1).astype(np.float32)
    T_flat = T_world_ref.astype(np.float32).reshape(16)

    images = None
    if cfg.use_images:
        images = [_resize(buf.frames(i, episode, r.nearest), cfg.camera_size) for i in plan.robots]
    out = []
    for k in range(len(state_flat)):
        frame: dict[str, Any] = {
            OBS_STATE: state_flat[k],
            ACTION: action_flat[k],
            OBS_STATE_WORLD: state_world[k],
            ACTION_WORLD: action_world[k],
            OBS_BASE_POSE_WORLD: base_flat[k],
            OBS_T_WORLD_REF: T_flat,
            "task": plan.tasks[episode],
        }
        if images is not None:
            frame.update({key: cam[k] for key, cam in zip(IMAGE_KEYS, images, strict=True)})
        out.append(frame)
    return out


def dataset_features(cfg: UmiImportConfig) -> dict[str, dict]:
    """The dual-robot features without an environment state (and without cameras if ``use_images`` is off)."""
    features = dual_robot_features(image_hw=(cfg.camera_size, cfg.camera_size), use_videos=cfg.use_videos)
    if not cfg.use_images:
        for key in IMAGE_KEYS:
            features.pop(key)
    return features


def import_umi(cfg: UmiImportConfig, progress: bool = False) -> UmiImportSummary:
    """Convert ``cfg.inputs`` into one new dataset at ``cfg.root`` (module docstring); all or nothing.

    Raises:
        DatasetError: a bad buffer (missing key, one gripper where two are needed, mismatched
            lengths, NaN poses, unknown codec) or an unusable ``root``; ``root`` is then not created.
    """
    from lerobot.datasets import LeRobotDataset

    start = time.perf_counter()
    summary = UmiImportSummary(root=str(cfg.root), repo_id=cfg.repo_id, fps=cfg.fps_out_hz)
    tmp = cfg.root.parent / f".{cfg.root.name}.partial-{uuid.uuid4().hex[:8]}"
    dataset = None
    with contextlib.ExitStack() as stack:
        buffers = [stack.enter_context(open_replay_buffer(p)) for p in cfg.inputs]
        plans = [_plan(buf, cfg) for buf in buffers]  # every buffer checked before anything is written
        try:
            cfg.root.parent.mkdir(parents=True, exist_ok=True)
            dataset = LeRobotDataset.create(
                cfg.repo_id, cfg.fps_out_hz, features=dataset_features(cfg), root=tmp, robot_type=ROBOT_TYPE,
                use_videos=cfg.use_videos, image_writer_threads=2 if cfg.use_images else 0,
            )  # fmt: skip
            total = sum(buf.n_episodes for buf in buffers)
            with progress_bar(total=total, desc="hclm-import-umi", unit="episode", disable=not progress) as bar:
                for buf, plan in zip(buffers, plans, strict=True):
                    for e in range(buf.n_episodes):
                        frames = episode_frames(buf, plan, e, cfg)
                        for frame in frames:
                            dataset.add_frame(frame)
                        dataset.save_episode(parallel_encoding=False)  # no fork beside the image writer's threads
                        summary.episodes += 1
                        summary.frames += len(frames)
                        bar.update(1)
                    summary.inputs.append(plan.report(buf.n_episodes))
            dataset.finalize()
            dataset = None
            summary.wall_s = time.perf_counter() - start
            provenance = {**summary.as_dict(), "config": _config_report(cfg)}
            (tmp / PROVENANCE_FILE).write_text(json.dumps(provenance, indent=2) + "\n")
            _move_into_place(tmp, cfg.root)
        except BaseException:
            if dataset is not None:
                with contextlib.suppress(Exception):
                    dataset.finalize()
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return summary


def _config_report(cfg: UmiImportConfig) -> dict[str, Any]:
    p_be, q_be = cfg.gripper_in_base or convert.nominal_gripper_in_base()
    return {
        "camera_size": cfg.camera_size,
        "use_images": cfg.use_images,
        "use_videos": cfg.use_videos,
        "lowpass_cutoff_hz": cfg.lowpass_cutoff_hz,
        "lowpass_order": DEMO_LOWPASS_ORDER,
        "gripper_open_width_m": cfg.gripper.open_width_m,
        "gripper_closed_width_m": cfg.gripper.closed_width_m,
        "gripper_closed_below_m": cfg.gripper.closed_below_m,
        "gripper_in_base_pos_m": [float(x) for x in p_be],
        "gripper_in_base_quat_wxyz": [float(x) for x in q_be],
        "environment_state": None,
    }


def _move_into_place(tmp: Path, root: Path) -> None:
    """Rename the finished dataset onto ``root`` (an empty directory there is replaced)."""
    if root.is_dir() and not any(root.iterdir()):
        root.rmdir()
    try:
        os.rename(tmp, root)
    except OSError as exc:
        raise DatasetError(f"could not move the imported dataset onto {root} ({exc}); pick a new --root.") from exc
