"""Gymnasium env over a :class:`~hclm_lerobot.tasks.session.Session`, shaped for ``lerobot-eval``.

Observation (a dict, in the policy frame ``frame``; LeRobot's ``preprocess_observation`` maps the
keys to ``observation.state`` / ``observation.environment_state`` / ``observation.images.<cam>``)::

    agent_pos          (16,) float32   per robot EE pos [m], quat (w, x, y, z), gripper
    environment_state  (7 k,) float32  per task prop pos + quat
    pixels             {robot1_wrist, robot2_wrist}: (h, w, 3) uint8   (only with use_images)

Action: ``Box(16)``, the same layout (absolute EE targets + gripper commands), one 50 ms policy
period per ``step``. Reward 1 on success, else 0. ``info["is_success"]`` and ``info["target_filter"]``
(the safety filter's clip counts this episode, :mod:`hclm_lerobot.tasks.target_filter`) every step; on the last
step of an episode also ``info["final_info"] = {"is_success", "failure_reason"}``. The episode
terminates when the task succeeds or fails (fall, drop, collision, timeout, sim error) and is
truncated after ``episode_length`` steps. ``qp_fallback`` is the whole-body controller's
``WBCConfig.qp_fallback`` (None: its default), as ``hclm-eval --qp-fallback``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hclm_lerobot.datasets.policy_frame import CAMERA_NAMES, PolicyFrame, unpack_state
from hclm_lerobot.datasets.schema import GRIPPER_INDICES, QUAT_SLICES, STATE_DIM
from hclm_lerobot.errors import SimulationError
from hclm_lerobot.tasks.target_filter import as_number_array

__all__ = ["HCLMEnv"]

_SEED_RANGE = 2**31  # seeds drawn by the env's own RNG when reset() gets none


def _action_space() -> spaces.Box:
    low = np.full(STATE_DIM, -np.inf, dtype=np.float32)
    high = np.full(STATE_DIM, np.inf, dtype=np.float32)
    for sl in QUAT_SLICES:
        low[sl], high[sl] = -1.0, 1.0
    for i in GRIPPER_INDICES:
        low[i], high[i] = 0.0, 1.0
    return spaces.Box(low, high, dtype=np.float32)


class HCLMEnv(gym.Env):
    """One HCLM task as a gymnasium env (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str = "handover_kitchen",
        orientation: str = "nominal",
        frame: str = "BW",
        locomotion: str = "legged",
        scenery: str = "fixed",
        target_mark: bool = False,
        camera_height: int = 128,
        camera_width: int = 128,
        use_images: bool = True,
        episode_length: int | None = None,
        admittance: bool = True,
        qp_fallback: str | None = None,
        render_mode: str | None = "rgb_array",
    ) -> None:
        from hclm_lerobot.tasks.session import Session, SessionConfig, wbc_config

        self.session = Session(
            SessionConfig(
                task=task,
                orientation=orientation,
                locomotion=locomotion,
                scenery=scenery,
                target_mark=target_mark,
                camera_height=camera_height,
                camera_width=camera_width,
                render_cameras=use_images,
                admittance=admittance,
                wbc=wbc_config(qp_fallback),
            )
        )
        scenario = self.session.scenario
        self.task = task
        self.task_description = scenario.name
        self.render_mode = render_mode
        self.use_images = use_images
        self._view = PolicyFrame(frame)
        rate_hz = round(1.0 / self.session.wbc_config.waypoint_dt_s)
        self.metadata = {**self.metadata, "render_fps": rate_hz}
        # One step past the scenario's time limit, so a timeout terminates before truncation.
        self._max_episode_steps = episode_length or math.ceil(scenario.time_limit_s * rate_hz) + 1
        obs_spaces: dict[str, spaces.Space] = {
            "agent_pos": spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float32),
            "environment_state": spaces.Box(-np.inf, np.inf, (scenario.env_state_dim,), np.float32),
        }
        if use_images:
            img = spaces.Box(0, 255, (camera_height, camera_width, 3), np.uint8)
            obs_spaces["pixels"] = spaces.Dict({cam: img for cam in CAMERA_NAMES})
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = _action_space()
        self._steps = 0
        self._last_obs = None

    def _observation(self, obs) -> dict[str, Any]:
        out: dict[str, Any] = {
            "agent_pos": self._view.state(obs.ee_pos, obs.ee_quat, obs.gripper).astype(np.float32),
            "environment_state": self._view.env_state(obs.env_state).astype(np.float32),
        }
        if self.use_images:
            out["pixels"] = dict(zip(CAMERA_NAMES, obs.images, strict=True))
        self._last_obs = obs
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(_SEED_RANGE))
        obs = self.session.reset(episode_seed)
        self._view.begin_episode(self.session.canonical)
        self._steps = 0
        return self._observation(obs), {"is_success": False, "seed": episode_seed}

    def step(self, action):
        """One 50 ms policy period toward ``action`` (16 floats in the policy frame).

        Raises:
            ActionError: wrong shape, NaN/inf or a zero quaternion (nothing is applied).
        """
        vec = as_number_array(np.asarray(action).reshape(-1), "action", (STATE_DIM,))  # no strings or booleans
        self.session.target_filter.check(*unpack_state(vec))  # absurd values: ActionError before any frame maths
        targets = self._view.action_to_world(vec)
        session = self.session
        if not session.outcome.done:
            try:
                session.step(targets.pos, targets.quat, targets.gripper)
            except SimulationError:
                pass  # the outcome says "sim_error"
            self._steps += 1
        outcome = session.outcome
        terminated = bool(outcome.done)
        truncated = not terminated and self._steps >= self._max_episode_steps
        success = bool(outcome.done and outcome.success)
        # what the target safety filter changed in this episode so far (tasks.target_filter)
        info: dict[str, Any] = {"is_success": success, "target_filter": session.target_filter.summary()}
        if terminated or truncated:
            info["final_info"] = {"is_success": success, "failure_reason": outcome.reason or ("truncated" if truncated else "")}
        obs = self._observation(session.observe())
        return obs, 1.0 if success else 0.0, terminated, truncated, info

    def expert_action(self) -> np.ndarray:
        """The scripted expert's next waypoint as an action (16,) float32 in the env's frame (advances it)."""
        world = self.session.expert_action()
        return self._view.world_to_action(world.pos, world.quat, world.gripper).astype(np.float32)

    def render(self) -> np.ndarray:
        """Both wrist views side by side, (h, 2 w, 3) uint8 (rendered now if the env has no cameras)."""
        obs = self._last_obs if self._last_obs is not None and self._last_obs.images is not None else None
        images = obs.images if obs is not None else self.session.observe(render=True).images
        return np.concatenate(images, axis=1)

    def close(self) -> None:
        self.session.close()
