"""Closed-loop trials on a Session: the scripted expert, or a policy with asynchronous inference.

A *controller* turns the latest observation into the next world-frame waypoint, once per 50 ms
policy period; :func:`run_trial` steps the session with it until the episode ends. The scripted
expert is :class:`ExpertController`; a checkpoint is
:class:`~hclm_lerobot.rollout.chunk_policy.AsyncChunkPolicy`, on the simulated-time schedule of
:class:`~hclm_lerobot.rollout.chunk_schedule.ChunkSchedule`.

This module imports neither torch nor LeRobot: an expert evaluation (and each of its ``--jobs``
workers) starts without them; :meth:`EvalSpec.controller` imports the policy stack for a checkpoint.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from hclm_lerobot.datasets.policy_frame import WorldTargets
from hclm_lerobot.errors import SimulationError
from hclm_lerobot.tasks.session import Session, SessionConfig

__all__ = [
    "Controller",
    "EvalSpec",
    "EvalWorker",
    "ExpertController",
    "TrialEvents",
    "TrialResult",
    "TrialRun",
    "eval_trial",
    "make_eval_worker",
    "run_trial",
]

EXPERT = "expert"  # EvalSpec.policy of the scripted expert
MAX_STEPS_REASON = "max_steps"  # failure reason of a trial cut by max_steps
# Trial events (TrialEvents): a close is judged this long after its command, by the measured opening.
CLOSE_CHECK_S = 0.25
EMPTY_GRIPPER_M = 0.002  # fingers closer than this met nothing (the props are >= 1.2 cm thick)
STILL_RADIUS_M = 0.02  # both EEs within this of where they were: "still" (gait sway and jitter are smaller)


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
        from hclm_lerobot.rollout.chunk_policy import AsyncChunkPolicy  # torch and LeRobot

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
