"""An ``hclm_diffusion`` checkpoint as a closed-loop controller with asynchronous chunk inference.

:class:`AsyncChunkPolicy` follows :class:`~hclm_lerobot.rollout.chunk_schedule.ChunkSchedule`: a chunk
requested at step ``r`` from the last ``T_o`` observations (in the policy frame) arrives at step
``r + d``, ``d = ceil(latency_ms / 50 ms)``, and its action ``j`` is the target of step ``r + j``
(the schedule and its timing are described in :mod:`hclm_lerobot.rollout.chunk_schedule`). Each
request draws its noise ``(K, T_p, 16)`` from a generator seeded by the trial's seed, so a trial
is reproducible whatever thread computes it.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.policies import make_pre_post_processors

from hclm_lerobot.datasets.policy_frame import PolicyFrame, WorldTargets
from hclm_lerobot.datasets.schema import IMAGE_KEYS, OBS_ENV_STATE, OBS_STATE, STATE_DIM
from hclm_lerobot.errors import ConfigError
from hclm_lerobot.policies.hclm_diffusion import HCLMDiffusionConfig  # registers hclm_diffusion and its processor steps
from hclm_lerobot.policies.hclm_diffusion.modeling_hclm_diffusion import HCLMDiffusionPolicy
from hclm_lerobot.rollout.chunk_schedule import ChunkSchedule, latency_steps
from hclm_lerobot.rollout.integrity import check_checkpoint, resolve_checkpoint

__all__ = ["AsyncChunkPolicy"]


@dataclass
class _Stats:
    inference_ms: list[float] = field(default_factory=list)
    wait_ms: float = 0.0


class AsyncChunkPolicy:
    """An ``hclm_diffusion`` checkpoint with asynchronous chunk inference (see the module docstring).

    Args:
        path: checkpoint folder (see :func:`resolve_checkpoint`).
        latency_ms: artificial inference latency in simulated time [ms].
        device: torch device; None: the checkpoint's if available, else CPU.
        n_action_steps: actions executed per chunk (T_a); None: the checkpoint's.
        num_action_samples: chunks sampled per request and averaged into one, K
            (``HCLMDiffusionConfig.num_action_samples``); None: the checkpoint's.
    """

    def __init__(
        self,
        path: str | Path,
        latency_ms: float = 0.0,
        device: str | None = None,
        n_action_steps: int | None = None,
        num_action_samples: int | None = None,
    ) -> None:
        self.path = resolve_checkpoint(path)
        check_checkpoint(self.path)  # CheckpointError naming a missing, truncated or malformed file
        config = PreTrainedConfig.from_pretrained(self.path)
        if not isinstance(config, HCLMDiffusionConfig):
            raise ConfigError(f"{self.path} holds a {config.type!r} policy; hclm-eval runs 'hclm_diffusion' policies.")
        if device is None:
            device = config.device if config.device == "cpu" or torch.cuda.is_available() else "cpu"
        config.device = device
        if n_action_steps is not None:  # an inference-time choice; the config's own checks apply (ConfigError)
            config = replace(config, n_action_steps=n_action_steps)
        if num_action_samples is not None:  # inference-time (ConfigError if < 1)
            config = replace(config, num_action_samples=num_action_samples)
        self.n_action_steps = config.n_action_steps  # executed per chunk
        with contextlib.redirect_stdout(sys.stderr):  # LeRobot prints a progress line; stdout carries --json output
            self.policy = HCLMDiffusionPolicy.from_pretrained(self.path, config=config)
        self.policy.to(device).eval()
        self.pre, self.post = make_pre_post_processors(
            self.policy.config,
            pretrained_path=str(self.path),
            preprocessor_overrides={"device_processor": {"device": device}},
        )
        cfg = self.policy.config
        self.config = cfg
        self.device = device
        self.frame = PolicyFrame(cfg.frame)
        self.image_keys = [k for k in IMAGE_KEYS if k in cfg.image_features]
        unknown = sorted(set(cfg.image_features) - set(IMAGE_KEYS))
        if unknown:
            raise ConfigError(f"the policy reads cameras {unknown}; the sim provides {list(IMAGE_KEYS)}.")
        self.needs_images = bool(self.image_keys)
        self.image_hw = tuple(cfg.image_features[self.image_keys[0]].shape[1:]) if self.needs_images else None
        self.env_state_dim = cfg.env_state_feature.shape[0] if cfg.env_state_feature is not None else None
        self.delay = latency_steps(latency_ms)
        self.latency_ms = float(latency_ms)
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hclm-inference")
        self.stats = _Stats()

    # -- episode ----------------------------------------------------------------------------------
    def begin(self, session, seed: int) -> None:
        if self.env_state_dim is not None and self.env_state_dim != session.scenario.env_state_dim:
            raise ConfigError(
                f"the policy expects an environment state of {self.env_state_dim} floats, task "
                f"{session.scenario.name!r} has {session.scenario.env_state_dim}."
            )
        self.policy.reset()
        self.frame.begin_episode(session.canonical)
        self._window: deque[dict[str, np.ndarray]] = deque(maxlen=self.config.n_obs_steps)
        self._schedule = ChunkSchedule(self.n_action_steps, self.delay)
        self._future: Future | None = None
        self._chunk: tuple[int, np.ndarray] | None = None  # (request step, (n, 16) actions in policy frame)
        self._generator = torch.Generator().manual_seed(int(seed))

    def _frame_obs(self, obs) -> dict[str, np.ndarray]:
        out = {OBS_STATE: self.frame.state(obs.ee_pos, obs.ee_quat, obs.gripper).astype(np.float32)}
        if self.env_state_dim is not None:
            out[OBS_ENV_STATE] = self.frame.env_state(obs.env_state).astype(np.float32)
        for key in self.image_keys:
            img = obs.images[IMAGE_KEYS.index(key)]
            out[key] = np.ascontiguousarray(np.transpose(img, (2, 0, 1)), dtype=np.float32) / 255.0
        return out

    def _infer(self, window: list[dict[str, np.ndarray]], noise) -> tuple[np.ndarray, float]:
        """(runs in the inference thread) -> actions (n_action_steps, 16) in the policy frame, compute [ms]."""
        t0 = time.perf_counter()
        # The history axis stands in for the batch axis through the per-frame preprocessor.
        batch = {k: torch.from_numpy(np.stack([w[k] for w in window])) for k in window[0]}
        batch = self.pre(batch)
        batch = {k: v.unsqueeze(0) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        with torch.inference_mode():
            chunk = self.policy.predict_action_chunk(batch, noise=noise.to(self.device))
        chunk = self.post(chunk)
        return chunk[0].to("cpu").numpy().astype(np.float64), 1000.0 * (time.perf_counter() - t0)

    def act(self, session, step: int, obs) -> WorldTargets:
        frame_obs = self._frame_obs(obs)
        if not self._window:
            self._window.extend([frame_obs] * self.config.n_obs_steps)
        else:
            self._window.append(frame_obs)
        sched = self._schedule
        # Order within a step: take an arriving chunk (which frees the thread), request the next one
        # from this step's observation, and with no latency take that one at once.
        if sched.arrives(step):
            self._take_chunk()
        if sched.should_request(step):
            noise = torch.randn(
                (self.config.num_action_samples, self.config.horizon, STATE_DIM), generator=self._generator
            )
            self._future = self._executor.submit(self._infer, list(self._window), noise)
            sched.requested(step)
        if sched.arrives(step):
            self._take_chunk()
        if self._chunk is None:  # nothing has arrived yet: hold the current EE poses
            return WorldTargets(obs.ee_pos.copy(), obs.ee_quat.copy(), obs.gripper.copy())
        r, actions = self._chunk
        return self.frame.action_to_world(actions[min(step - r, len(actions) - 1)])

    def _take_chunk(self) -> None:
        t0 = time.perf_counter()
        actions, compute_ms = self._future.result()  # blocks only if the thread is not done yet
        self.stats.wait_ms += 1000.0 * (time.perf_counter() - t0)
        self.stats.inference_ms.append(compute_ms)
        r = self._schedule.arrived()
        self._chunk = (r, actions[: self.n_action_steps])
        self._future = None

    def close(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)
