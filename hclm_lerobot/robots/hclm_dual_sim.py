"""LeRobot robot ``hclm_dual_sim``: two Go2+ARX5 robots in MuJoCo, commanded through the whole-body controller.

``send_action`` takes both arms' absolute EE targets and gripper commands (16 floats, in the
configured frame), maps them to the world through ``T_world_ref`` when the frame is BW and runs one
50 ms policy period of the WBC (MPC -> admittance -> QP -> locomotion, 100 Hz) and the physics
(1 kHz) through :meth:`Session.step <hclm_lerobot.tasks.session.Session.step>`.

Episodes. ``connect()`` starts episode 0 (seed ``config.seed``); :meth:`HCLMDualSim.reset_episode`
starts the next one (seed ``config.seed + k`` for the k-th). Once an episode has ended (success or
failure, see :attr:`HCLMDualSim.outcome`) the robot is *parked*: ``send_action`` validates its input
but no longer steps the simulation and returns the held targets, until the next reset.

``lerobot-record`` (0.6.1) has no per-episode hook for a robot: its loop only calls
``get_observation`` / ``send_action``, for ``episode_time_s`` of wall time, then (between episodes)
for ``reset_time_s`` without recording. What it does do is announce every recorded episode through
``log_say(f"Recording episode {dataset.num_episodes}")``, i.e. a ``logging.info`` record on the root
logger, right before the episode's loop. With ``config.reset_on_record_announcement`` the robot
watches for that record (a logging filter installed by ``connect`` and removed by ``disconnect``)
and starts episode ``k`` with seed ``config.seed + k``: dataset episode k is sim episode k, and a
re-recorded episode replays the same seed. What the reset period runs is not recorded.

Process-level registry: a connected robot registers itself in :mod:`hclm_lerobot.tasks.connected`
so that the ``hclm_expert`` teleoperator can play its expert (:func:`connected_robot`).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np

from lerobot.robots.robot import Robot
from lerobot.utils.errors import DeviceAlreadyConnectedError, DeviceNotConnectedError

from hclm_lerobot.datasets.policy_frame import CAMERA_NAMES, PolicyFrame, unpack_state
from hclm_lerobot.datasets.schema import ACTION_NAMES, DUAL_ROBOT_TYPE, STATE_DIM, STATE_NAMES
from hclm_lerobot.errors import ActionError, SimulationError
from hclm_lerobot.tasks import connected

from .config_hclm_dual_sim import HCLMDualSimConfig

__all__ = ["HCLMDualSim", "RobotExtras", "connected_robot"]

# The announcement lerobot-record 0.6.1 logs before each recorded episode (lerobot_record.record).
_RECORD_ANNOUNCEMENT = re.compile(r"^Recording episode (\d+)$")


class RobotExtras(NamedTuple):
    """What a dual-frame recorder needs beyond the observation (all at the latest observation).

    ``T_world_ref`` is the episode's canonical reference (BW), whatever the robot's frame.
    """

    T_world_ref: np.ndarray  # (4, 4) pose of the canonical frame in the world
    world_state: np.ndarray  # (16,) the state in the world frame (quats sign-continuous)
    base_pose_world: np.ndarray  # (2, 7) per robot base pos (3) [m] + quat (4)
    env_state_world: np.ndarray  # (7 k,) per task prop pos + quat, world
    env_state: np.ndarray  # (7 k,) the same in the robot's frame
    time_s: float  # simulated time since the episode start [s]
    episode_index: int
    episode_seed: int
    target_filter: dict | None = None  # the target safety filter's clip counts this episode (tasks.target_filter)


def connected_robot(robot_id: str | None = None) -> "HCLMDualSim":
    """The connected ``hclm_dual_sim`` robot with ``robot_id``, or the most recently connected one (None).

    Raises:
        DeviceNotConnectedError: no such robot is connected.
    """
    return connected.connected(robot_id)


class _RecordAnnouncementFilter(logging.Filter):
    """Calls ``on_episode(k)`` for every "Recording episode k" record; never drops a record."""

    def __init__(self, on_episode) -> None:
        super().__init__()
        self._on_episode = on_episode

    def filter(self, record: logging.LogRecord) -> bool:
        match = _RECORD_ANNOUNCEMENT.match(str(record.msg))
        if match:
            self._on_episode(int(match.group(1)))
        return True


class HCLMDualSim(Robot):
    """Two Go2+ARX5 robots in one MuJoCo scene (see the module docstring)."""

    config_class = HCLMDualSimConfig
    name = DUAL_ROBOT_TYPE

    def __init__(self, config: HCLMDualSimConfig) -> None:
        super().__init__(config)
        self.config = config
        self.cameras: dict = {}  # no LeRobot camera objects: the wrist images are rendered by the sim
        self._session = None
        self._view = PolicyFrame(config.frame)
        self._world_view = PolicyFrame("W")  # world-frame state for extras(), with its own sign memory
        self._episode_index = 0
        self._held: np.ndarray | None = None  # (16,) last applied action, configured frame
        self._announcement_filter: _RecordAnnouncementFilter | None = None

    # -- features -------------------------------------------------------------------------------
    @cached_property
    def observation_features(self) -> dict[str, Any]:
        features: dict[str, Any] = {name: float for name in STATE_NAMES}
        if self.config.render_cameras:
            shape = (self.config.camera_height, self.config.camera_width, 3)
            features.update({cam: shape for cam in CAMERA_NAMES})
        return features

    @cached_property
    def action_features(self) -> dict[str, type]:
        return {name: float for name in ACTION_NAMES}

    # -- lifecycle ------------------------------------------------------------------------------
    @property
    def is_connected(self) -> bool:
        return self._session is not None

    @property
    def is_calibrated(self) -> bool:
        return True  # a simulation needs no calibration

    def connect(self, calibrate: bool = True) -> None:
        """Build the scene and the controller, and start episode 0 (seed ``config.seed``)."""
        if self.is_connected:
            raise DeviceAlreadyConnectedError(f"{self} is already connected; call disconnect() first.")
        from hclm_lerobot.tasks.session import Session  # builds the simulation: imported on connect only

        self._session = Session(self.config.session_config())
        self.reset_episode(self.config.seed)
        self._episode_index = 0
        if self.config.reset_on_record_announcement:
            self._announcement_filter = _RecordAnnouncementFilter(self._on_record_announcement)
            logging.getLogger().addFilter(self._announcement_filter)
        connected.register(self)

    def calibrate(self) -> None:
        """Nothing to calibrate in simulation."""

    def configure(self) -> None:
        """Nothing to configure beyond the config."""

    def disconnect(self) -> None:
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected.")
        connected.unregister(self)
        if self._announcement_filter is not None:
            logging.getLogger().removeFilter(self._announcement_filter)
            self._announcement_filter = None
        self._session.close()
        self._session = None

    # -- episodes -------------------------------------------------------------------------------
    @property
    def session(self):
        """The running :class:`~hclm_lerobot.tasks.session.Session` (world frame)."""
        self._require_connected()
        return self._session

    @property
    def outcome(self):
        """The current episode's :class:`~hclm_lerobot.tasks.base.Outcome` (done, success, reason)."""
        return self.session.outcome

    @property
    def episode_index(self) -> int:
        """Index k of the current episode (0 after ``connect``; its seed is ``config.seed + k``)."""
        return self._episode_index

    def reset_episode(self, seed: int | None = None) -> None:
        """Start the next episode (k + 1, seed ``config.seed + k + 1``), or one with ``seed`` (k unchanged)."""
        session = self.session
        if seed is None:
            self._episode_index += 1
            seed = self.config.seed + self._episode_index
        session.reset(seed)
        self._view.begin_episode(session.canonical)
        self._world_view.begin_episode(session.canonical)
        self._held = None

    def _on_record_announcement(self, k: int) -> None:
        seed = self.config.seed + k
        session = self._session
        fresh = session.time_s == 0.0 and session.episode_seed == seed  # e.g. episode 0 right after connect
        self._episode_index = k
        if not fresh:
            self.reset_episode(seed)

    # -- observations ---------------------------------------------------------------------------
    def get_observation(self) -> dict[str, Any]:
        """The 16 state floats in the configured frame (+ the wrist images (h, w, 3) uint8)."""
        self._require_connected()
        obs = self._session.observe()
        state = self._view.state(obs.ee_pos, obs.ee_quat, obs.gripper)
        out: dict[str, Any] = {name: float(v) for name, v in zip(STATE_NAMES, state, strict=True)}
        if self.config.render_cameras:
            out.update(dict(zip(CAMERA_NAMES, obs.images, strict=True)))
        return out

    def extras(self) -> RobotExtras:
        """World poses, ``T_world_ref`` and environment states at the current instant (no rendering)."""
        session = self.session
        obs = session.observe(render=False)
        base = np.concatenate([obs.base_pos, obs.base_quat], axis=1)
        return RobotExtras(
            T_world_ref=np.array(session.canonical.T_world_ref),
            world_state=self._world_view.state(obs.ee_pos, obs.ee_quat, obs.gripper),
            base_pose_world=base,
            env_state_world=np.asarray(obs.env_state, dtype=np.float64),
            env_state=self._view.env_state(obs.env_state),
            time_s=float(session.time_s),
            episode_index=self._episode_index,
            episode_seed=int(session.episode_seed),
            target_filter=session.target_filter.summary(),
        )

    # -- actions --------------------------------------------------------------------------------
    def action_vector(self, action: Mapping[str, Any]) -> np.ndarray:
        """Check an action dict (exactly the 16 names, finite numbers) -> (16,) float64.

        Raises:
            ActionError: not a mapping, missing or unknown keys, non-numeric or non-finite values.
        """
        if not isinstance(action, Mapping):
            raise ActionError(f"an hclm_dual_sim action is a dict of the 16 names {list(ACTION_NAMES)}, got {type(action).__name__}")
        missing = [k for k in ACTION_NAMES if k not in action]
        unknown = sorted(set(action) - set(ACTION_NAMES))
        if missing or unknown:
            raise ActionError(
                f"action keys do not match hclm_dual_sim's {STATE_DIM} names: missing {missing}, unknown {unknown}; "
                "nothing was applied"
            )
        not_numbers = [k for k in ACTION_NAMES if isinstance(action[k], (str, bytes, bool, np.bool_))]
        if not_numbers:  # float() would take "0.3" and True
            raise ActionError(f"action values {not_numbers} must be numbers, got "
                              f"{[action[k] for k in not_numbers]}; nothing was applied")
        try:
            vec = np.array([float(action[k]) for k in ACTION_NAMES])
        except (TypeError, ValueError) as exc:
            raise ActionError(f"action values must be numbers: {exc}; nothing was applied") from exc
        if not np.all(np.isfinite(vec)):
            bad = [k for k, v in zip(ACTION_NAMES, vec, strict=True) if not np.isfinite(v)]
            raise ActionError(f"action values {bad} are NaN or inf; nothing was applied")
        return vec

    def send_action(self, action: Mapping[str, Any]) -> dict[str, float]:
        """Run one 50 ms policy period toward ``action``; returns the applied action (configured frame).

        The applied action has unit quaternions (same sign as given) and grippers clipped to [0, 1].
        Bad input raises :class:`~hclm_lerobot.errors.ActionError` before anything changes; a parked
        robot (episode over) returns the held targets without stepping. A physics blow-up ends the
        episode (outcome ``sim_error``) and parks the robot instead of raising.
        """
        self._require_connected()
        vec = self.action_vector(action)
        self._session.target_filter.check(*unpack_state(vec))  # ActionError on absurd values, before any frame maths
        targets = self._view.action_to_world(vec)
        if self._session.outcome.done:
            applied = self._held if self._held is not None else self._view.world_to_action_keep_sign(*targets)
        else:
            try:
                world = self._session.step(targets.pos, targets.quat, targets.gripper)
            except SimulationError:  # the episode blew up: its outcome is "sim_error" and the robot is parked
                applied = self._held if self._held is not None else self._view.world_to_action_keep_sign(*targets)
            else:
                applied = self._view.world_to_action_keep_sign(world.pos, world.quat, world.gripper)
                self._held = applied
        return {name: float(v) for name, v in zip(ACTION_NAMES, applied, strict=True)}

    def expert_action(self) -> dict[str, float]:
        """The scripted expert's next waypoint as an action in the configured frame (advances the expert)."""
        world = self.session.expert_action()
        vec = self._view.world_to_action(world.pos, world.quat, world.gripper)
        return {name: float(v) for name, v in zip(ACTION_NAMES, vec, strict=True)}

    def _require_connected(self) -> None:
        if self._session is None:
            raise DeviceNotConnectedError(f"{self} is not connected; call connect() first.")

