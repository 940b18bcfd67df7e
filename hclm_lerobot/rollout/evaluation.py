"""Closed-loop trials on a Session: the scripted expert, or a policy with asynchronous inference.

A *controller* turns the latest observation into the next world-frame waypoint, once per 50 ms
policy period; :func:`run_trial` steps the session with it until the episode ends.

:class:`AsyncChunkPolicy` runs an ``hclm_diffusion`` checkpoint the way the real system does: a
background thread computes the next action chunk from the latest observation while the main loop
keeps executing the current chunk through the whole-body controller. Time is *simulated* time, so
results do not depend on the machine:

* a chunk requested at step ``r`` (from the observation of step ``r``) becomes available at step
  ``r + d``, ``d = ceil(latency_ms / 50 ms)``; its action ``j`` is the target for step ``r + j``,
  so on arrival the ``d`` actions whose time has passed are dropped;
* the next request is issued at ``r + max(n_action_steps - d, d)``: early enough that the next
  chunk arrives just as this one runs out when ``d <= n_action_steps / 2`` (latency hidden), and
  as soon as the thread is free otherwise (then the last action of a chunk is held while waiting);
* before the first chunk arrives the robots hold their current EE poses.

The main loop waits for the thread only at an arrival step whose chunk is not computed yet (wall
time); with ``latency_ms = 0`` that is plain synchronous inference.
"""

from __future__ import annotations

import math
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.policies import make_pre_post_processors

from hclm_lerobot.datasets.policy_frame import PolicyFrame, WorldTargets
from hclm_lerobot.datasets.schema import IMAGE_KEYS, OBS_ENV_STATE, OBS_STATE, STATE_DIM
from hclm_lerobot.errors import ConfigError, SimulationError
from hclm_lerobot.policies.hclm_diffusion import HCLMDiffusionConfig  # registers hclm_diffusion and its processor steps
from hclm_lerobot.policies.hclm_diffusion.modeling_hclm_diffusion import HCLMDiffusionPolicy
from hclm_lerobot.rollout.integrity import check_checkpoint
from hclm_lerobot.tasks.session import Session, SessionConfig

__all__ = [
    "AsyncChunkPolicy",
    "ChunkSchedule",
    "Controller",
    "EvalSpec",
    "EvalWorker",
    "ExpertController",
    "TrialEvents",
    "TrialResult",
    "TrialRun",
    "eval_trial",
    "latency_steps",
    "make_eval_worker",
    "resolve_checkpoint",
    "run_trial",
]

EXPERT = "expert"  # EvalSpec.policy of the scripted expert
POLICY_PERIOD_MS = 50.0  # one action per 50 ms (20 Hz)
MAX_STEPS_REASON = "max_steps"  # failure reason of a trial cut by max_steps
# Trial events (TrialEvents): a close is judged this long after its command, by the measured opening.
CLOSE_CHECK_S = 0.25
EMPTY_GRIPPER_M = 0.002  # fingers closer than this met nothing (the props are >= 1.2 cm thick)
STILL_RADIUS_M = 0.02  # both EEs within this of where they were: "still" (gait sway and jitter are smaller)


def latency_steps(latency_ms: float, period_ms: float = POLICY_PERIOD_MS) -> int:
    """Policy periods a chunk takes to arrive: ``ceil(latency_ms / period_ms)`` (0 for no latency)."""
    if not (math.isfinite(latency_ms) and latency_ms >= 0):
        raise ConfigError(f"{latency_ms=} must be finite and >= 0.")
    return math.ceil(latency_ms / period_ms - 1e-9)


class Controller(Protocol):
    """Maps the session's latest observation to the next world-frame waypoint."""

    needs_images: bool

    def begin(self, session, seed: int) -> None: ...

    def act(self, session, step: int, obs) -> WorldTargets: ...

    def close(self) -> None: ...


class ExpertController:
    """The task's scripted expert (privileged state); ignores the observation."""

    needs_images = False

    def begin(self, session, seed: int) -> None:
        pass

    def act(self, session, step: int, obs) -> WorldTargets:
        t = session.expert_action()
        return WorldTargets(t.pos, t.quat, t.gripper)

    def close(self) -> None:
        pass


@dataclass
class ChunkSchedule:
    """When chunks are requested and arrive, in policy steps (see the module docstring)."""

    n_action_steps: int
    delay: int  # d = latency in steps
    next_request: int = 0
    pending: tuple[int, int] | None = None  # (request step, arrival step)

    @property
    def period(self) -> int:
        return max(self.n_action_steps - self.delay, self.delay, 1)

    def should_request(self, step: int) -> bool:
        return self.pending is None and step >= self.next_request

    def requested(self, step: int) -> None:
        self.pending = (step, step + self.delay)

    def arrives(self, step: int) -> bool:
        return self.pending is not None and step >= self.pending[1]

    def arrived(self) -> int:
        """Mark the pending chunk as arrived; returns its request step."""
        r, _ = self.pending
        self.pending = None
        self.next_request = r + self.period
        return r


def resolve_checkpoint(path: str | Path) -> Path:
    """A ``pretrained_model`` folder from itself, a checkpoint folder or a training output folder."""
    p = Path(path)
    for candidate in (p, p / "pretrained_model", p / "checkpoints" / "last" / "pretrained_model"):
        if (candidate / "config.json").is_file() and (candidate / "model.safetensors").is_file():
            return candidate
    raise ConfigError(
        f"{str(path)!r} is not a policy checkpoint: expected a folder with config.json and model.safetensors "
        "(e.g. OUTPUT_DIR/checkpoints/last/pretrained_model), or 'expert'."
    )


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


class TrialEvents:
    """What happened in a trial, for failure analysis (``hclm-eval --json``: ``trial_details``).

    * ``closes``: every gripper close command, ``{"t_s", "robot", "holding", "dz_m", "lost_t_s"}``;
      ``holding`` says whether the measured opening ``CLOSE_CHECK_S`` later is above ``EMPTY_GRIPPER_M``
      (something between the fingers; None if the episode ended first); ``dz_m`` is the EE's height
      above the centre of the nearest prop at the command, ``z_ee - z_prop`` [m] (for a grasp at the
      prop's centre height, as in carrying, the vertical grasp error); ``lost_t_s`` the first time
      after a holding close that the fingers met, still commanded closed, with nothing between them
      (the prop slipped out; None if it never did);
    * ``prop_shift_before_grasp_m``: how far the task's props had moved from their start when the
      first close was commanded (a prop knocked during the approach);
    * ``longest_still_s``: the longest stretch in which both EEs stayed within ``STILL_RADIUS_M`` of
      where they were at its start (a stalled policy; the expert's longest is its final hold);
    * ``prop_rise_max_m``: the highest any prop rose above its start, ``max_t max_k (z_k(t) - z_k(0))``;
    * with targets in the environment state (carrying's goal), ``target_distance_min_m`` and
      ``target_distance_final_m``: the horizontal distance from each target to its nearest prop,
      the largest over the targets, at its smallest over the episode and at the last observation
      (a carry that never came near the goal, or came and left); None without targets.
    """

    def __init__(self, n_props: int, dt_s: float) -> None:
        self.n_props, self.dt_s = n_props, dt_s
        self.closes: list[dict] = []
        self._pending: list[dict] = []
        self._held: list[dict] = []  # holding closes whose gripper is still commanded closed
        self._prev_cmd = np.zeros(2)
        self._anchor_ee: np.ndarray | None = None
        self._props0: np.ndarray | None = None
        self.prop_shift_before_grasp_m: float | None = None
        self._still = 0.0
        self.longest_still_s = 0.0
        self.prop_rise_max_m = 0.0
        self.target_distance_min_m: float | None = None
        self.target_distance_final_m: float | None = None

    def observe(self, t_s: float, obs, command: np.ndarray) -> None:
        """Record the observation of time ``t_s`` and the gripper command sent after it."""
        positions = np.asarray(obs.env_state, dtype=float).reshape(-1, 7)[:, :3]  # props, then targets
        props, targets = positions[: self.n_props], positions[self.n_props :, :2]
        if self._props0 is None:
            self._props0 = props.copy()
        if len(props):
            self.prop_rise_max_m = max(self.prop_rise_max_m, float((props[:, 2] - self._props0[:, 2]).max()))
        if len(targets) and len(props):
            d = float(np.linalg.norm(targets[:, None, :] - props[None, :, :2], axis=-1).min(axis=1).max())
            self.target_distance_final_m = d
            self.target_distance_min_m = d if self.target_distance_min_m is None else min(self.target_distance_min_m, d)
        opening = np.asarray(obs.gripper_opening_m, dtype=float)
        closed = np.asarray(command) > 0.5
        for ev in list(self._held):  # a holding grasp: kept while closed, lost if the fingers meet
            if not closed[ev["robot"]]:
                self._held.remove(ev)
            elif opening[ev["robot"]] <= EMPTY_GRIPPER_M:
                ev["lost_t_s"] = round(float(t_s), 3)
                self._held.remove(ev)
        for ev in [e for e in self._pending if t_s >= e["t_s"] + CLOSE_CHECK_S - 1e-9]:
            ev["holding"] = bool(opening[ev["robot"]] > EMPTY_GRIPPER_M)
            self._pending.remove(ev)
            if ev["holding"] and closed[ev["robot"]]:
                self._held.append(ev)
        ee = np.asarray(obs.ee_pos, dtype=float)
        for i in np.flatnonzero(closed & ~(self._prev_cmd > 0.5)):
            if self.prop_shift_before_grasp_m is None:
                self.prop_shift_before_grasp_m = float(np.linalg.norm(props - self._props0, axis=1).max(initial=0.0))
            dz = None
            if len(props):
                nearest = props[int(np.argmin(np.linalg.norm(props - ee[i], axis=1)))]
                dz = round(float(ee[i, 2] - nearest[2]), 4)
            ev = {"t_s": round(float(t_s), 3), "robot": int(i), "holding": None, "dz_m": dz, "lost_t_s": None}
            self.closes.append(ev)
            self._pending.append(ev)
        self._prev_cmd = np.asarray(command, dtype=float).copy()
        if self._anchor_ee is not None and np.linalg.norm(ee - self._anchor_ee, axis=1).max() <= STILL_RADIUS_M:
            self._still += self.dt_s
            self.longest_still_s = max(self.longest_still_s, self._still)
        else:  # moved away (or the first step): a new stretch starts here
            self._anchor_ee, self._still = ee, 0.0

    def as_dict(self) -> dict:
        return {
            "closes": self.closes,
            "prop_shift_before_grasp_m": None if self.prop_shift_before_grasp_m is None else round(self.prop_shift_before_grasp_m, 4),
            "longest_still_s": round(self.longest_still_s, 3),
            "prop_rise_max_m": round(self.prop_rise_max_m, 4),
            "target_distance_min_m": None if self.target_distance_min_m is None else round(self.target_distance_min_m, 4),
            "target_distance_final_m": None if self.target_distance_final_m is None else round(self.target_distance_final_m, 4),
        }


@dataclass(frozen=True)
class TrialResult:
    seed: int
    success: bool
    reason: str | None
    steps: int
    sim_time_s: float
    wall_s: float
    events: dict | None = None  # TrialEvents.as_dict()


def run_trial(session, controller: Controller, seed: int, max_steps: int | None = None, logger=None, log_prefix: str = "") -> TrialResult:
    """Reset with ``seed`` and let ``controller`` act until the episode ends or ``max_steps`` steps.

    A trial cut by ``max_steps`` is a failure with reason ``"max_steps"``; a physics blow-up ends it
    with ``"sim_error"``. With a :class:`~hclm_lerobot.viz.rerun_log.RerunLogger`, every step is logged.
    """
    start = time.perf_counter()
    session.reset(seed)
    controller.begin(session, seed)
    render = controller.needs_images or logger is not None
    ticks = session.controller.config.ticks_per_waypoint
    events = TrialEvents(len(session.scenario.env_state_props), session.controller.config.waypoint_dt_s)
    step = 0
    while not session.outcome.done and (max_steps is None or step < max_steps):
        t_obs = session.time_s
        obs = session.observe(render=render)
        targets = controller.act(session, step, obs)
        events.observe(t_obs, obs, targets.gripper)
        if logger is not None:
            props = {p: session.scene.prop_pose(p) for p in session.scenario.env_state_props}
            logger.log_step(t_obs, obs, targets, props=props, prefix=log_prefix)
        try:
            session.step(targets.pos, targets.quat, targets.gripper)
        except SimulationError:
            pass  # the session's outcome is now ("sim_error")
        step += 1
        if logger is not None:  # ‖f_int‖ over the period just run (largest of its WBC ticks)
            logger.set_time(session.time_s)
            force = max((t.internal_force_n for t in session.tick_log[-ticks:]), default=0.0)
            logger.log_scalar(f"{log_prefix}/wbc/internal_force_n" if log_prefix else "wbc/internal_force_n", force)
    outcome = session.outcome
    if outcome.done:
        success, reason = bool(outcome.success), (None if outcome.success else outcome.reason)
    else:
        success, reason = False, MAX_STEPS_REASON
    stats = session.controller.stats  # this episode's (reset with the session)
    details = events.as_dict() | {"qp_failures": int(stats["qp_failures"]), "qp_band_released": int(stats["qp_band_released"]),
                                  "qp_relaxed": int(stats["qp_relaxed"]), "mpc_failures": int(stats["mpc_failures"]),
                                  "target_filter": session.target_filter.summary()}
    return TrialResult(int(seed), success, reason, step, float(session.time_s), time.perf_counter() - start, details)


@dataclass(frozen=True)
class EvalSpec:
    """What one evaluation worker builds: the session and the controller (``policy``: ``"expert"``
    or a checkpoint folder, with the :class:`AsyncChunkPolicy` options) and the trials' step cap."""

    session: "SessionConfig"
    policy: str = EXPERT
    latency_ms: float = 0.0
    device: str | None = None
    n_action_steps: int | None = None
    num_action_samples: int | None = None
    max_steps: int | None = None

    def controller(self) -> Controller:
        if self.policy == EXPERT:
            return ExpertController()
        return AsyncChunkPolicy(self.policy, latency_ms=self.latency_ms, device=self.device,
                                n_action_steps=self.n_action_steps, num_action_samples=self.num_action_samples)


class TrialRun(NamedTuple):
    """A trial's result and the inference it cost: per chunk [ms], and the loop's wait for it [ms]."""

    result: TrialResult
    inference_ms: list[float]
    wait_ms: float


class EvalWorker:
    """One process's session and controller, running seeded trials (:func:`eval_trial`)."""

    def __init__(self, spec: EvalSpec, controller: Controller | None = None) -> None:
        self.spec = spec
        self.controller = controller if controller is not None else spec.controller()
        self.session = Session(spec.session)

    def trial(self, seed: int, logger=None, log_prefix: str = "") -> TrialRun:
        stats = getattr(self.controller, "stats", None)
        n0, w0 = (len(stats.inference_ms), stats.wait_ms) if stats is not None else (0, 0.0)
        result = run_trial(self.session, self.controller, seed, self.spec.max_steps, logger, log_prefix)
        if stats is None:
            return TrialRun(result, [], 0.0)
        return TrialRun(result, list(stats.inference_ms[n0:]), stats.wait_ms - w0)

    def close(self) -> None:
        self.controller.close()
        self.session.close()


def make_eval_worker(spec: EvalSpec) -> EvalWorker:
    """``setup`` of :func:`~hclm_lerobot.rollout.parallel.ordered_map` for evaluation."""
    return EvalWorker(spec)


def eval_trial(worker: EvalWorker, seed: int) -> TrialRun:
    """``task`` of :func:`~hclm_lerobot.rollout.parallel.ordered_map` for evaluation."""
    return worker.trial(seed)
