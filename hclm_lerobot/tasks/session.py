"""A running episode: scene + whole-body controller + scenario + canonical frame.

This is the contract the LeRobot robot, teleoperator and env plugins stand on. Everything here
is world-frame; :attr:`Session.canonical` (``T_ref = T_wb1(0)``) maps to the policy's frame.

One :meth:`Session.step` is one policy period (50 ms = 5 WBC ticks = 50 physics steps).

Success. A scenario's success test (object at its goal, held or released as the task wants) is
gated: an episode driven by the scripted expert (:meth:`Session.expert_action` called) succeeds
once the expert's schedule has finished with the test true, as recorded demonstrations end; an
episode driven by anyone else (a policy) succeeds once the test has held for
``POLICY_SUCCESS_HOLD_S`` without a break, so passing through the goal is not enough.

Demonstration noise (DART, Laskey et al. 2017). With ``SessionConfig.demo_noise_m = σ > 0`` an
expert-driven episode executes ``p* + w_i(t) n_i(t)`` instead of the expert's target ``p*``, where
``n_i`` is an Ornstein–Uhlenbeck process per robot (stationary standard deviation σ per axis,
correlation time ``demo_noise_tau_s``; ``n ← a n + sqrt(1 − a²) σ ε``, ``a = exp(−Δt / τ)``,
its norm clipped at ``2 sqrt(3) σ``) and ``w_i`` the expert's exploration weight (1 on approaches
with an open gripper, fading to 0 before a grasp closes, 0 while holding:
:meth:`~hclm_lerobot.tasks.base.ScriptedExpert._exploration_weight`). :meth:`Session.step`
returns the *clean* target, which is what a recorder stores as the action: the recorded states
leave the nominal path and the labels pull back to it, so a policy learns to correct its own drift.
The noise has its own generator (seeded by the episode seed), so layouts do not change.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from hclm_lerobot.errors import ConfigError, SimulationError
from hclm_lerobot.geometry import CanonicalFrame
from hclm_lerobot.sim.camera import FisheyeConfig
from hclm_lerobot.sim.scene import DualRobotScene, SceneConfig
from hclm_lerobot.tasks.base import Orientation, Outcome, Scenery, scenery_transform
from hclm_lerobot.tasks.registry import make_scenario
from hclm_lerobot.tasks.target_filter import SHOULDER_BODY, TargetFilter, TargetFilterConfig
from hclm_lerobot.wbc.controller import EETargets, TickInfo, WBCConfig, WholeBodyController, validate_targets
from hclm_lerobot.wbc.locomotion import LocomotionMode

LEGGED_EXPERT_TIME_SCALE = 1.4
POLICY_SUCCESS_HOLD_S = 1.0  # a non-expert episode succeeds once the success test held this long [s]
DEMO_NOISE_STREAM = 0xDA27  # second seed word of the demonstration-noise generator
SCENERY_STREAM = 0x5CE7  # second seed word of the scenery generator (Scenery.RANDOM)


def wbc_config(qp_fallback: str | None = None) -> WBCConfig:
    """The whole-body controller's config with the options a user picks (None: the default);
    ConfigError names a bad value."""
    return WBCConfig() if qp_fallback is None else WBCConfig(qp_fallback=qp_fallback)


def policy_rate_hz() -> int:
    """The policy/dataset rate [Hz]: one action per whole-body-controller waypoint period."""
    return round(1.0 / WBCConfig().waypoint_dt_s)


def ou_step(n: np.ndarray, eps: np.ndarray, sigma: float, dt_s: float, tau_s: float) -> np.ndarray:
    """One step of the demonstration-noise process, rows = robots:

    ``n' = a n + sqrt(1 − a²) σ ε`` with ``a = exp(−dt / τ)`` (stationary per-axis std σ, lag-1
    autocorrelation ``a``), then each row's norm clipped at ``2 sqrt(3) σ`` (twice its RMS).
    """
    a = float(np.exp(-dt_s / tau_s))
    out = a * np.asarray(n, float) + np.sqrt(1.0 - a * a) * sigma * np.asarray(eps, float)
    cap = 2.0 * np.sqrt(3.0) * sigma
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    return out * np.minimum(1.0, cap / np.maximum(norm, 1e-12))


@dataclass(frozen=True)
class SessionConfig:
    task: str = "handover_kitchen"
    orientation: str = "nominal"
    seed: int = 0
    locomotion: str = "legged"
    camera_height: int = 128
    camera_width: int = 128
    render_cameras: bool = True
    admittance: bool = True
    wbc: WBCConfig | None = None
    # Scripted-expert slow-down; None: 1.0 with ideal locomotion, 1.4 on the legs.
    expert_time_scale: float | None = None
    # Execution noise on expert-driven episodes (module docstring) [m]; 0: none.
    demo_noise_m: float = 0.0
    demo_noise_tau_s: float = 0.5
    # SceneConfig.native_ccd: MuJoCo's native convex collider (default) or libccd (False), see there.
    native_ccd: bool = True
    # Where each episode puts the floor and furniture: "fixed" | "layout" | "random" (tasks.base.Scenery).
    scenery: str = "fixed"
    # The arena's target mark on the task's marked target (Scenario.marked_target): a visual-only
    # disc, the ablation True; False (default): the target unmarked.
    target_mark: bool = False
    # Bounds on every waypoint before the WBC (tasks.target_filter).
    target_filter: TargetFilterConfig = field(default_factory=TargetFilterConfig)

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ConfigError(f"--seed {self.seed!r} must be an integer >= 0.")
        if not (np.isfinite(self.demo_noise_m) and 0.0 <= self.demo_noise_m <= 0.1):
            raise ConfigError(f"{self.demo_noise_m=} must be in [0, 0.1] m.")
        if not (np.isfinite(self.demo_noise_tau_s) and self.demo_noise_tau_s > 0):
            raise ConfigError(f"{self.demo_noise_tau_s=} must be > 0 s.")
        make_scenario(self.task)  # validates the name
        Orientation.parse(self.orientation)
        Scenery.parse(self.scenery)
        LocomotionMode.parse(self.locomotion)
        FisheyeConfig(height=self.camera_height, width=self.camera_width)


class Observation(NamedTuple):
    """World-frame observation of both robots (privileged object poses included)."""

    ee_pos: np.ndarray  # (2, 3)
    ee_quat: np.ndarray  # (2, 4)
    gripper: np.ndarray  # (2,) commanded state 0/1
    gripper_opening_m: np.ndarray  # (2,)
    base_pos: np.ndarray  # (2, 3)
    base_quat: np.ndarray  # (2, 4)
    env_state: np.ndarray  # (7 k,) pose of each task prop: pos + quat
    images: tuple[np.ndarray, np.ndarray] | None  # wrist fisheye images (h, w, 3) uint8


class Session:
    """One scenario episode after another on one scene (see the module docstring)."""

    def __init__(self, config: SessionConfig | None = None) -> None:
        self.config = config or SessionConfig()
        cfg = self.config
        self.scenario = make_scenario(cfg.task)
        self.orientation = Orientation.parse(cfg.orientation)
        scene_cfg = SceneConfig(
            arena=self.scenario.arena,
            camera=FisheyeConfig(height=cfg.camera_height, width=cfg.camera_width),
            native_ccd=cfg.native_ccd,
        )
        self.scene = DualRobotScene(scene_cfg)
        self.target_filter = TargetFilter(cfg.target_filter)
        self._shoulder_bodies = [self.scene.model.body(f"{h.name}/{SHOULDER_BODY}").id for h in self.scene.robots]
        wbc = cfg.wbc or WBCConfig()
        from dataclasses import replace

        wbc = replace(
            wbc,
            locomotion=replace(wbc.locomotion, mode=LocomotionMode.parse(cfg.locomotion)),
            admittance=replace(wbc.admittance, enabled=cfg.admittance),
        )
        self.wbc_config = wbc
        legged = LocomotionMode.parse(cfg.locomotion) is LocomotionMode.LEGGED
        self.expert_time_scale = cfg.expert_time_scale or (LEGGED_EXPERT_TIME_SCALE if legged else 1.0)
        self.time_limit_s = self.scenario.time_limit_s * self.expert_time_scale
        self.controller: WholeBodyController | None = None
        self.layout = None
        self.expert = None
        self.time_s = 0.0
        self.outcome = Outcome(False, False, None)
        self.last_gripper = np.zeros(2)
        self.tick_log: list[TickInfo] = []
        self._rng = np.random.default_rng(cfg.seed)
        self.episode_seed = cfg.seed
        self._episode_callbacks: list = []
        self.perturbations: list = []
        self.perturbation_state: dict = {}

    # -- episodes ------------------------------------------------------------------------------
    def add_substep_callback(self, fn) -> None:
        """A physics-rate callback that lives for the current episode only."""
        self.scene.add_substep_callback(fn)
        self._episode_callbacks.append(fn)

    def reset(self, seed: int | None = None, perturbations: Sequence = ()) -> Observation:
        """New episode: sample a layout (seeded), place everything, let the robots settle.

        ``perturbations`` (see :mod:`hclm_lerobot.tasks.perturbations`) act during this episode;
        their times count from the end of the settling phase.
        """
        for fn in self._episode_callbacks:
            self.scene.remove_substep_callback(fn)
        self._episode_callbacks = []
        self.perturbations = list(perturbations)
        self.perturbation_state: dict = {}
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self.episode_seed = seed
        self.layout = self.scenario.sample_layout(self._rng, self.orientation)
        self.scenery_transform = scenery_transform(
            Scenery.parse(self.config.scenery), self.layout.transform,
            np.random.default_rng([self.episode_seed, SCENERY_STREAM]),
        )
        self.scene.set_scenery_transform(self.scenery_transform.yaw_rad, self.scenery_transform.translation_m)
        self.scenario.apply_layout(self.scene, self.layout, target_mark=self.config.target_mark)
        if self.controller is None:
            self.controller = WholeBodyController(self.scene, self.wbc_config)
        self.controller.set_obstacles(self.scenario.obstacles(self.layout))
        self.controller.reset()
        # Settle on the legs holding the initial EE poses (0.5 s), then start the clock.
        for _ in range(50):
            self.controller.tick()
        self.controller.reset()
        self.expert = self.scenario.make_expert(self.layout, time_scale=self.expert_time_scale)
        self.expert_driven = False  # set by expert_action(); selects the success gate (module doc)
        self._success_since_s: float | None = None
        self.time_s = 0.0
        self.outcome = Outcome(False, False, None)
        self.last_gripper = np.zeros(2)
        self.tick_log = []
        self.target_filter.reset()
        self._demo_noise = np.zeros((2, 3))
        self._demo_noise_rng = np.random.default_rng([self.episode_seed, DEMO_NOISE_STREAM])
        base_pos, base_quat = self.scene.base_pose(0)
        self.canonical = CanonicalFrame.from_base_pose(base_pos, base_quat)
        for p in self.perturbations:
            p.attach(self)
        return self.observe()

    def observe(self, render: bool | None = None) -> Observation:
        s = self.scene
        ee = [s.ee_pose(i) for i in range(2)]
        base = [s.base_pose(i) for i in range(2)]
        env = self.scenario.env_state(s, self.layout)
        render = self.config.render_cameras if render is None else render
        images = s.render_wrists() if render else None
        return Observation(
            np.stack([e[0] for e in ee]),
            np.stack([e[1] for e in ee]),
            self.last_gripper.copy(),
            np.array([s.gripper_opening(i) for i in range(2)]),
            np.stack([b[0] for b in base]),
            np.stack([b[1] for b in base]),
            env,
            images,
        )

    def expert_action(self) -> EETargets:
        """The scripted expert's next world-frame waypoint (advances the expert)."""
        if self.expert is None:
            raise ConfigError("call reset() before expert_action()")
        self.expert_driven = True
        ctx = self.scenario.context(self.scene, self.layout, self.time_s)
        pos, quat, grip, _shared = self.expert.act(ctx)
        return EETargets(pos, quat, grip)

    def step(self, pos_world, quat_world, gripper, shared_object: str | None = None) -> EETargets:
        """Apply one waypoint (world frame) for one policy period; returns the applied targets.

        The targets pass the safety filter first (:mod:`~hclm_lerobot.tasks.target_filter`: clipped
        to the workspace and counted in ``target_filter.counts``); bad targets raise
        :class:`~hclm_lerobot.errors.ActionError` before anything changes.
        ``shared_object`` turns the admittance on while both grippers are closed; by default
        it is inferred from contacts: both grippers closed with both fingers on the same prop.
        """
        if self.controller is None:
            raise ConfigError("call reset() before step()")
        shoulders = self.scene.data.xpos[self._shoulder_bodies]
        # ActionError before anything moves
        target = validate_targets(*self.target_filter.apply(pos_world, quat_world, gripper, shoulders))
        drift = sum((p.offsets(self, self.time_s) for p in self.perturbations if hasattr(p, "offsets")), np.zeros((2, 3)))
        noise = self._next_demo_noise()
        applied = self.controller.set_targets(target.pos + drift + noise, target.quat, target.gripper)
        self.last_gripper = applied.gripper.copy()
        self.controller.shared_object = shared_object if shared_object is not None else self._infer_shared(applied)
        try:
            self.tick_log.extend(self.controller.run_waypoint())
        except SimulationError:
            self.outcome = Outcome(True, False, "sim_error")
            raise
        self.time_s += self.controller.config.waypoint_dt_s
        for p in self.perturbations:
            p.on_step(self)
        self.outcome = self._evaluate()
        return EETargets(applied.pos - noise, applied.quat, applied.gripper)

    def _next_demo_noise(self) -> np.ndarray:
        """This step's demonstration noise (2, 3) [m] (module docstring); zeros unless expert-driven."""
        sigma = self.config.demo_noise_m
        if sigma <= 0.0 or not self.expert_driven:
            return np.zeros((2, 3))
        eps = self._demo_noise_rng.standard_normal((2, 3))
        self._demo_noise = ou_step(
            self._demo_noise, eps, sigma, self.controller.config.waypoint_dt_s, self.config.demo_noise_tau_s
        )
        return self._demo_noise * self.expert.exploration_weight[:, None]

    def _evaluate(self) -> Outcome:
        """The episode's outcome after a step, with the success gate of the module docstring."""
        if self.expert_driven:
            return self.scenario.evaluate(self.scene, self.layout, self.time_s, self.expert.finished, self.time_limit_s)
        outcome = self.scenario.evaluate(self.scene, self.layout, self.time_s, True, self.time_limit_s)
        if not outcome.success:
            self._success_since_s = None
            return outcome
        if self._success_since_s is None:
            self._success_since_s = self.time_s
        if self.time_s - self._success_since_s >= POLICY_SUCCESS_HOLD_S - 1e-9:
            return outcome
        if self.time_s >= self.time_limit_s:
            return Outcome(True, False, "timeout")
        return Outcome(False, False, None)

    def _infer_shared(self, applied: EETargets) -> str | None:
        if not np.all(applied.gripper > 0.5):
            return None
        for prop in self.scenario.env_state_props:
            if all(self.scene.grasping(i, prop) for i in range(2)):
                return prop
        return None

    def close(self) -> None:
        self.scene.close()


def run_expert_episode(session: Session, seed: int, on_step=None) -> Outcome:
    """Reset with ``seed`` and let the scripted expert act until the episode ends."""
    session.reset(seed)
    while not session.outcome.done:
        act = session.expert_action()
        session.step(act.pos, act.quat, act.gripper)
        if on_step is not None:
            on_step(session, act)
    return session.outcome
