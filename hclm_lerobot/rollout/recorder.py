"""Scripted-expert episodes into a dual-frame LeRobotDataset v3 (the engine of ``hclm-record``).

The episodes run through the same LeRobot plugins as ``lerobot-record``: the ``hclm_expert``
teleoperator proposes each waypoint and the ``hclm_dual_sim`` robot (frame BW) applies it. Each
episode is buffered, then written in one go:

1. the end-effector pose trajectories of both robots — observed states and applied actions — are
   low-pass filtered in the canonical frame (zero-phase Butterworth, :data:`LOWPASS_CUTOFF_HZ` at
   20 Hz, :func:`~hclm_lerobot.geometry.lowpass_pose_trajectory`; grippers are left binary), as the
   paper smooths its demonstrations;
2. the world-frame copies are computed from the filtered canonical values,
   ``T_world_e = T_world_ref · T_ref_e`` — exactly the relation the W-frame policy processor checks —
   so both frames describe the same (filtered) trajectory;
3. every frame is added (``add_frame``) and the episode saved (``save_episode``).

Episode ``k`` uses seed ``seed + k``. By default only successful episodes are written; episodes cut
by ``max_steps`` are written too (marked truncated).

Crash safety (:mod:`~hclm_lerobot.rollout.journal`). Every written episode is durable the moment it
ends: the dataset is finalised after each episode, ``fsync`` ed and committed to the journal
``meta/hclm_record.json``, and reopened with ``LeRobotDataset.resume`` for the next one. An
interruption — Ctrl+C, SIGTERM (handled like Ctrl+C), SIGKILL, an error or a power cut — loses the
episode in progress only; a Ctrl+C or SIGTERM that comes while an episode is being written is held
back until it is committed. ``RecorderConfig(resume=True)`` (``hclm-record --resume``) repairs a
root left by a killed run (:func:`~hclm_lerobot.rollout.journal.repair`) and continues with the next
seed. One writer per root: a second one gets a ``LockError`` (:mod:`~hclm_lerobot.rollout.locks`).

The episode workers (:class:`RecordWorker`) import LeRobot's robot and teleoperator classes only,
not its dataset stack (``lerobot.datasets``, Hugging Face ``datasets``), which the writing process
alone loads.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from tqdm import tqdm

from hclm_lerobot.datasets.policy_frame import CAMERA_NAMES, POSE_DIM, pack_state, unpack_state
from hclm_lerobot.datasets.schema import (
    ACTION,
    ACTION_WORLD,
    IMAGE_KEYS,
    OBS_BASE_POSE_WORLD,
    OBS_ENV_STATE,
    OBS_ENV_STATE_WORLD,
    OBS_STATE,
    OBS_STATE_WORLD,
    OBS_T_WORLD_REF,
    STATE_NAMES,
    dual_robot_features,
)
from hclm_lerobot.errors import ConfigError, DatasetError, SimulationError
from hclm_lerobot.geometry import CanonicalFrame, LowPassConfig, lowpass_pose_trajectory, quat_sign_continuous
from hclm_lerobot.robots import HCLMDualSim, HCLMDualSimConfig
from hclm_lerobot.rollout.interrupts import deferred_interrupt, sigterm_as_interrupt
from hclm_lerobot.rollout.journal import commit, load_journal, repair
from hclm_lerobot.rollout.locks import exclusive_writer
from hclm_lerobot.rollout.parallel import ordered_map, worker_count
from hclm_lerobot.tasks.registry import make_scenario
from hclm_lerobot.tasks.session import policy_rate_hz
from hclm_lerobot.teleoperators import HCLMExpert, HCLMExpertConfig

__all__ = [
    "LOWPASS_CUTOFF_HZ",
    "EpisodeBuffer",
    "EpisodeResult",
    "RecordSummary",
    "Recorder",
    "RecorderConfig",
    "env_state_names",
]

# Cut-off of the demonstration smoothing [Hz] at the 20 Hz policy rate (Nyquist 10 Hz). The expert's
# moving segments are minimum-jerk profiles of >= 1 s (content below ~2 Hz); 4 Hz keeps them and
# removes the step-to-step tracking ripple of the whole-body controller. The paper low-passes its
# demonstrations without giving a cut-off; this one is ours. Order 2 per pass (4 after filtfilt).
LOWPASS_CUTOFF_HZ = 4.0
LOWPASS_ORDER = 2
# Decoder LeRobot reads videos with: PyAV (torchcodec needs a system FFmpeg; left to LeRobot's
# default, every open would try to load it and log its loader's tracebacks).
VIDEO_BACKEND = "pyav"
TRUNCATED = "truncated"  # EpisodeResult.reason of an episode cut by max_steps (kept, not a failure)
_POSE_FIELDS = ("x", "y", "z", "qw", "qx", "qy", "qz")


def env_state_names(props: tuple[str, ...]) -> list[str]:
    """Names of an environment state: ``{name}.{x, y, z, qw, qx, qy, qz}`` per prop or target pose."""
    return [f"{prop}.{f}" for prop in props for f in _POSE_FIELDS]


@dataclass(frozen=True)
class RecorderConfig:
    """What ``hclm-record`` records (see its ``--help`` for each field)."""

    task: str
    episodes: int
    root: Path
    repo_id: str
    orientation: str = "nominal"
    seed: int = 0
    use_videos: bool = True
    camera_size: int = 128  # [px], square wrist images
    use_images: bool = True
    locomotion: str = "legged"
    keep_failures: bool = False
    max_steps: int | None = None  # truncate (and keep) episodes at this many steps
    until_kept: int | None = None  # stop once this many episodes are kept (``episodes`` caps the attempts)
    push_to_hub: bool = False
    lowpass_cutoff_hz: float = LOWPASS_CUTOFF_HZ
    demo_noise_m: float = 0.0  # DART execution noise [m] (tasks.session); the actions stay the expert's
    qp_fallback: str | None = None  # WBCConfig.qp_fallback; None: the controller's default
    scenery: str = "fixed"  # where each episode puts the floor and furniture (tasks.base.Scenery)
    target_mark: bool = False  # the target mark on the task's marked target (SessionConfig.target_mark)
    resume: bool = False  # continue the recording at ``root`` (repaired first) instead of creating one

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"{self.episodes=} must be >= 1.")
        if self.max_steps is not None and self.max_steps < 2:
            raise ConfigError(f"{self.max_steps=} must be >= 2 (or None for whole episodes).")
        if self.until_kept is not None and not 1 <= self.until_kept <= self.episodes:
            raise ConfigError(f"{self.until_kept=} must be in [1, episodes={self.episodes}] (or None).")
        if self.camera_size < 8:
            raise ConfigError(f"--camera-size {self.camera_size} must be >= 8 px.")
        if "/" not in self.repo_id:
            raise ConfigError(f"{self.repo_id=} must look like 'owner/name' (e.g. 'local/handover').")
        if self.seed < 0:
            raise ConfigError(f"--seed {self.seed} must be >= 0 (episode k uses seed SEED + k).")
        root = Path(self.root)
        if root.exists() and not root.is_dir():
            raise DatasetError(f"--root {root} is a file, not a folder; pick a new folder for the dataset.")
        if self.resume:
            load_journal(root)  # DatasetError unless an hclm-record root
        elif root.exists() and any(root.iterdir()):
            raise DatasetError(f"--root {root} exists and is not empty; pick a new --root, delete it, "
                               "or continue it with --resume.")
        self.robot_config()  # validates task, orientation, locomotion

    def as_journal(self) -> dict[str, Any]:
        """The recording's settings as stored in the journal (JSON-able; ``root`` and ``resume`` left out)."""
        out = dataclasses.asdict(self)
        for key in ("root", "resume"):
            out.pop(key)
        return out

    @classmethod
    def from_journal(cls, root: Path, **overrides: Any) -> "RecorderConfig":
        """The config of the recording at ``root`` (its journal), with ``overrides``, resuming it."""
        stored = load_journal(root)["config"]
        return cls(**{**stored, **overrides, "root": Path(root), "resume": True})

    def robot_config(self):
        return HCLMDualSimConfig(
            id="hclm_record",
            task=self.task,
            orientation=self.orientation,
            frame="BW",
            camera_height=self.camera_size,
            camera_width=self.camera_size,
            locomotion=self.locomotion,
            seed=self.seed,
            render_cameras=self.use_images,
            reset_on_record_announcement=False,
            demo_noise_m=self.demo_noise_m,
            qp_fallback=self.qp_fallback,
            scenery=self.scenery,
            target_mark=self.target_mark,
        )

    def lowpass(self, fps: int) -> LowPassConfig:
        return LowPassConfig(cutoff_hz=self.lowpass_cutoff_hz, sample_rate_hz=float(fps), order=LOWPASS_ORDER)


class EpisodeResult(NamedTuple):
    seed: int
    steps: int
    success: bool
    reason: str | None  # failure reason, TRUNCATED when cut by max_steps, None on success
    kept: bool


@dataclass
class RecordSummary:
    """Counts and timing of a recording (``as_dict`` is the ``--json`` object)."""

    root: str
    repo_id: str
    fps: int
    episodes: list[EpisodeResult] = field(default_factory=list)
    frames: int = 0
    wall_s: float = 0.0
    interrupted: bool = False
    pushed: bool = False
    lowpass_cutoff_hz: float = LOWPASS_CUTOFF_HZ
    demo_noise_m: float = 0.0
    resumed_episodes: int = 0  # episodes attempted by the run(s) this one continues
    repaired: tuple[str, ...] = ()  # files the resume deleted or restored
    jobs: int = 1  # worker processes (or Ray actors) that ran the episodes

    def as_dict(self) -> dict[str, Any]:
        failures = Counter(e.reason for e in self.episodes if e.reason not in (None, TRUNCATED))
        return {
            "root": self.root,
            "repo_id": self.repo_id,
            "episodes_recorded": sum(e.kept for e in self.episodes),
            "episodes_attempted": len(self.episodes),
            "episodes_successful": sum(e.success for e in self.episodes),
            "episodes_truncated": sum(e.reason == TRUNCATED for e in self.episodes),
            "failures": dict(failures),
            "frames": self.frames,
            "fps": self.fps,
            "demo_noise_m": self.demo_noise_m,
            "wall_s": round(self.wall_s, 3),
            "frames_per_s": round(self.frames / self.wall_s, 3) if self.wall_s > 0 else 0.0,
            "lowpass_cutoff_hz": self.lowpass_cutoff_hz,
            "interrupted": self.interrupted,
            "resumed_episodes": self.resumed_episodes,
            "repaired_files": list(self.repaired),
            "jobs": self.jobs,
            "pushed_to_hub": self.pushed,
            "seeds": [e.seed for e in self.episodes],
        }


class EpisodeBuffer:
    """One episode's canonical states/actions, world extras and images, before filtering."""

    def __init__(self) -> None:
        self.states: list[np.ndarray] = []  # (16,) BW
        self.actions: list[np.ndarray] = []  # (16,) BW, as applied
        self.images: list[tuple[np.ndarray, np.ndarray] | None] = []
        self.base_poses: list[np.ndarray] = []  # (2, 7) world
        self.env_states: list[np.ndarray] = []  # (7 k,) BW
        self.T_world_ref: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.states)

    def append(self, state, action, images, extras) -> None:
        if self.T_world_ref is None:
            self.T_world_ref = np.array(extras.T_world_ref)
        self.states.append(np.asarray(state, dtype=np.float64))
        self.actions.append(np.asarray(action, dtype=np.float64))
        self.images.append(images)
        self.base_poses.append(np.asarray(extras.base_pose_world, dtype=np.float64))
        self.env_states.append(np.asarray(extras.env_state, dtype=np.float64))

    def frames(self, task: str, lowpass: LowPassConfig) -> list[dict[str, Any]]:
        """The episode's dataset frames: filtered canonical values and their world copies."""
        if not self.states:
            return []
        cf = CanonicalFrame(self.T_world_ref)
        state = _smooth(np.stack(self.states), lowpass)  # (N, 16)
        action = _smooth(np.stack(self.actions), lowpass)
        state_w = _to_world(state, cf)
        action_w = _to_world(action, cf)

        n = len(self.states)
        env = np.stack(self.env_states).reshape(n, -1, POSE_DIM)  # (N, k, 7)
        env_quat = quat_sign_continuous(np.swapaxes(env[..., 3:], 0, 1), positive_first_w=True)  # (k, N, 4)
        env_bw = np.concatenate([env[..., :3], np.swapaxes(env_quat, 0, 1)], axis=-1)  # (N, k, 7)
        env_pos_w, env_quat_w = cf.from_canonical(env_bw[..., :3], env_bw[..., 3:])
        env_w = np.concatenate([env_pos_w, env_quat_w], axis=-1)

        base = np.stack(self.base_poses)  # (N, 2, 7)
        base_quat = quat_sign_continuous(np.swapaxes(base[..., 3:], 0, 1), positive_first_w=True)
        base = np.concatenate([base[..., :3], np.swapaxes(base_quat, 0, 1)], axis=-1)
        T_flat = self.T_world_ref.astype(np.float32).reshape(16)

        out = []
        for k in range(n):
            frame: dict[str, Any] = {
                OBS_STATE: state[k].astype(np.float32),
                ACTION: action[k].astype(np.float32),
                OBS_STATE_WORLD: state_w[k].astype(np.float32),
                ACTION_WORLD: action_w[k].astype(np.float32),
                OBS_BASE_POSE_WORLD: base[k].reshape(-1).astype(np.float32),
                OBS_T_WORLD_REF: T_flat,
                OBS_ENV_STATE: env_bw[k].reshape(-1).astype(np.float32),
                OBS_ENV_STATE_WORLD: env_w[k].reshape(-1).astype(np.float32),
                "task": task,
            }
            if self.images[k] is not None:
                frame.update(dict(zip(IMAGE_KEYS, self.images[k], strict=True)))
            out.append(frame)
        return out


def _smooth(traj: np.ndarray, lowpass: LowPassConfig) -> np.ndarray:
    """Low-pass both robots' EE pose trajectories of (N, 16); grippers unchanged."""
    pos, quat, grip = (np.stack(x) for x in zip(*(unpack_state(v) for v in traj), strict=True))
    for r in range(pos.shape[1]):
        pos[:, r], quat[:, r] = lowpass_pose_trajectory(pos[:, r], quat[:, r], lowpass)
    return np.stack([pack_state(p, q, g) for p, q, g in zip(pos, quat, grip, strict=True)])


def _to_world(traj: np.ndarray, cf: CanonicalFrame) -> np.ndarray:
    """(N, 16) canonical -> world: ``T_world_ref · T_ref_e`` per robot; quaternion signs follow."""
    rows = []
    for v in traj:
        pos, quat, grip = unpack_state(v)
        pw, qw = cf.from_canonical(pos, quat)
        rows.append(pack_state(pw, qw, grip))
    return np.stack(rows)


def dataset_features(cfg: RecorderConfig, env_props: tuple[str, ...]) -> dict[str, dict]:
    features = dual_robot_features(
        image_hw=(cfg.camera_size, cfg.camera_size),
        use_videos=cfg.use_videos,
        env_state_names=env_state_names(env_props),
    )
    if not cfg.use_images:
        for key in IMAGE_KEYS:
            features.pop(key)
    return features


def _record_episode(robot, teleop, max_steps: int | None, on_step: Callable[[int], None]) -> tuple[EpisodeBuffer, EpisodeResult]:
    """Expert -> robot until the episode ends (or ``max_steps``); frame k = (obs k, action applied from k)."""
    buf = EpisodeBuffer()
    seed = robot.extras().episode_seed
    truncated = False
    limit = max_steps if max_steps is not None else math.inf
    while True:
        if len(buf) >= limit:
            truncated = True
            break
        obs = robot.get_observation()
        extras = robot.extras()
        action = teleop.get_action()
        try:
            applied = robot.send_action(action)
        except SimulationError:
            break  # the session has marked the outcome "sim_error"
        images = tuple(obs[c] for c in CAMERA_NAMES) if CAMERA_NAMES[0] in obs else None
        buf.append(
            np.array([obs[name] for name in STATE_NAMES]),
            np.array([applied[name] for name in STATE_NAMES]),
            images,
            extras,
        )
        on_step(len(buf))
        if robot.outcome.done:
            break
    outcome = robot.outcome
    success = bool(outcome.done and outcome.success)
    if truncated:
        reason = TRUNCATED
    elif success:
        reason = None
    else:
        reason = outcome.reason or "failure"
    return buf, EpisodeResult(seed, len(buf), success, reason, False)


class Recorder:
    """Runs a :class:`RecorderConfig`; :attr:`summary` is up to date even after an interruption."""

    def __init__(self, cfg: RecorderConfig) -> None:
        self.cfg = cfg
        self.summary = RecordSummary(
            root=str(cfg.root), repo_id=cfg.repo_id, fps=0, lowpass_cutoff_hz=cfg.lowpass_cutoff_hz,
            demo_noise_m=cfg.demo_noise_m,
        )

    def run(self, progress: bool = True, jobs: int | None = 1, ray_address: str | None = None) -> RecordSummary:
        """Record ``cfg.episodes`` episodes (seeds ``seed .. seed + episodes - 1``) into the dataset.

        With ``cfg.until_kept = N`` it stops as soon as N episodes are kept, so a dataset of exactly
        N successful demonstrations takes the first N successful seeds (``episodes`` caps the attempts).
        With ``cfg.resume`` the root is repaired to its last commit and the recording continues with
        the seed after the last attempted one (the attempts so far count towards both totals).

        The episodes run in ``jobs`` worker processes (or Ray actors with ``ray_address``; see
        :func:`~hclm_lerobot.rollout.parallel.ordered_map`), each with its own robot and
        teleoperator; this process writes the dataset, in seed order, so it is the same dataset
        whatever ``jobs`` is. Every written episode is finalised and committed
        (:func:`~hclm_lerobot.rollout.journal.commit`) before the next one is written.

        ``push_to_hub()`` only after a complete recording with at least one frame. A
        KeyboardInterrupt (Ctrl+C or SIGTERM) is re-raised after the last finished episode is committed.
        """
        from lerobot.datasets import LeRobotDataset  # this process writes; the episode workers do not need it

        cfg, summary = self.cfg, self.summary
        fps = summary.fps = policy_rate_hz()
        lowpass = cfg.lowpass(fps)
        scenario = make_scenario(cfg.task)
        start = time.perf_counter()
        with exclusive_writer(cfg.root, "dataset"), sigterm_as_interrupt():
            if cfg.resume:
                report = repair(cfg.root)
                summary.repaired = report.deleted + report.restored
                journal = load_journal(cfg.root)
                summary.episodes = [EpisodeResult(**e) for e in journal["episodes"]]
                summary.resumed_episodes = len(summary.episodes)
                summary.frames = int(journal["info"]["total_frames"])
            seeds = [cfg.seed + k for k in range(len(summary.episodes), cfg.episodes)]
            summary.jobs = worker_count(jobs, max(1, len(seeds)))
            bar = tqdm(total=cfg.episodes, initial=len(summary.episodes), desc="hclm-record", unit="episode",
                       file=sys.stderr, disable=not progress)
            episodes = ordered_map(record_episode, seeds, summary.jobs, ray_address=ray_address,
                                   setup=partial(RecordWorker, cfg.robot_config(), cfg.max_steps))
            dataset = None
            try:
                if cfg.resume:
                    dataset = LeRobotDataset.resume(cfg.repo_id, root=cfg.root,
                                                    image_writer_threads=4 if cfg.use_images else 0,
                                                    video_backend=VIDEO_BACKEND)
                else:
                    if Path(cfg.root).exists() and any(Path(cfg.root).iterdir()):  # again, under the lock
                        raise DatasetError(f"--root {cfg.root} was written by another run meanwhile; pick a new "
                                           "--root or continue it with --resume.")
                    dataset = LeRobotDataset.create(
                        cfg.repo_id,
                        fps,
                        features=dataset_features(cfg, scenario.env_state_entries),
                        root=cfg.root,
                        robot_type=HCLMDualSim.name,
                        use_videos=cfg.use_videos,
                        image_writer_threads=4 if cfg.use_images else 0,
                        video_backend=VIDEO_BACKEND,
                    )
                    commit(cfg.root, cfg.as_journal(), [])  # resumable from the start
                if not self._done():
                    for buf, result in episodes:
                        keep = len(buf) > 0 and (result.success or result.reason == TRUNCATED or cfg.keep_failures)
                        with deferred_interrupt():
                            if keep:
                                for frame in buf.frames(scenario.name, lowpass):
                                    dataset.add_frame(frame)
                                # The cameras' videos one after the other in this process: LeRobot's
                                # parallel encoding forks from here, where the image writer's threads
                                # run (a fork of a multi-threaded process may deadlock in the child).
                                dataset.save_episode(parallel_encoding=False)
                                dataset.finalize()
                                summary.frames += len(buf)
                            summary.episodes.append(result._replace(kept=keep))
                            commit(cfg.root, cfg.as_journal(), [e._asdict() for e in summary.episodes])
                            if keep:
                                dataset = LeRobotDataset.resume(cfg.repo_id, root=cfg.root,
                                                                image_writer_threads=4 if cfg.use_images else 0,
                                                                video_backend=VIDEO_BACKEND)
                            bar.update(1)
                            bar.set_postfix(seed=result.seed, kept=sum(e.kept for e in summary.episodes))
                        if self._done():
                            break
            except KeyboardInterrupt:
                summary.interrupted = True
                raise
            finally:
                episodes.close()  # stops the workers (the episodes not yet started are cancelled)
                bar.close()
                if dataset is not None:
                    dataset.finalize()
                summary.wall_s = time.perf_counter() - start
        if cfg.push_to_hub and summary.frames > 0:
            dataset.push_to_hub()
            summary.pushed = True
        return summary

    def _done(self) -> bool:
        """``until_kept`` episodes kept (the attempts are capped by the seeds handed out)."""
        kept = sum(e.kept for e in self.summary.episodes)
        return self.cfg.until_kept is not None and kept >= self.cfg.until_kept


class RecordWorker:
    """One process's robot (``hclm_dual_sim``) and expert teleoperator (``hclm_expert``), connected."""

    def __init__(self, robot_config: HCLMDualSimConfig, max_steps: int | None) -> None:
        self.max_steps = max_steps
        self.robot = HCLMDualSim(robot_config)
        self.teleop = HCLMExpert(HCLMExpertConfig(robot_id=robot_config.id))
        self.robot.connect()
        self.teleop.connect()

    def episode(self, seed: int) -> tuple[EpisodeBuffer, EpisodeResult]:
        """The expert's episode with ``seed``, buffered (not filtered yet)."""
        self.robot.reset_episode(seed)
        return _record_episode(self.robot, self.teleop, self.max_steps, lambda n: None)

    def close(self) -> None:
        if self.teleop.is_connected:
            self.teleop.disconnect()
        if self.robot.is_connected:
            self.robot.disconnect()


def record_episode(worker: RecordWorker, seed: int) -> tuple[EpisodeBuffer, EpisodeResult]:
    """``task`` of :func:`~hclm_lerobot.rollout.parallel.ordered_map` for recording."""
    return worker.episode(seed)
