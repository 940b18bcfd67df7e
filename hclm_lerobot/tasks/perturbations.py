"""Perturbation injectors usable in any scenario: a push on a base, a sudden obstacle, reference drift.

Each injector is attached to a :class:`~hclm_lerobot.tasks.session.Session` with
:meth:`Session.add_perturbation` and is called once per 20 Hz policy step (``on_step``) with the
session's time; pushes also act at the physics rate through a scene substep callback so their
duration is exact to 1 ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.geometry import quat_rotate
from hclm_lerobot.wbc.barriers import CircleObstacle


@dataclass(frozen=True)
class LateralPush:
    """A force of ``force_n`` [N] along the robot's body y axis (left), on its trunk, for ``duration_s``."""

    robot: int = 0
    force_n: float = 100.0
    duration_s: float = 0.2
    start_s: float = 2.0

    def __post_init__(self) -> None:
        if self.robot not in (0, 1):
            raise ConfigError(f"{self.robot=} must be 0 or 1")
        if not (0 <= abs(self.force_n) <= 1000 and 0 < self.duration_s <= 5 and self.start_s >= 0):
            raise ConfigError(f"bad push {self}: |force| <= 1000 N, 0 < duration <= 5 s, start >= 0")

    def attach(self, session) -> None:
        scene = session.scene
        dt = scene.config.physics_dt_s
        start = round(self.start_s / dt)
        stop = start + round(self.duration_s / dt)
        counter = {"k": 0}  # physics steps since the episode's clock started

        def substep() -> None:
            counter["k"] += 1
            k = counter["k"]
            if start <= k < stop:
                _, quat = scene.base_pose(self.robot)
                scene.apply_base_force(self.robot, self.force_n * quat_rotate(quat, np.array([0.0, 1.0, 0.0])))
            elif k == stop:
                scene.apply_base_force(self.robot, np.zeros(3))

        session.add_substep_callback(substep)

    def on_step(self, session) -> None:  # noqa: D401 - acts at the physics rate
        return None


@dataclass(frozen=True)
class SuddenObstacle:
    """A cylinder (radius ``radius_m``) that appears at ``appear_s`` at ``center_xy_m`` (world).

    It is a real collision body in the scene and is announced to the whole-body controller (the
    MPC and QP barriers) at the same instant.
    """

    center_xy_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.15
    appear_s: float = 3.0

    def attach(self, session) -> None:
        session.scene.place_obstacle(None)
        session.perturbation_state["obstacle_on"] = False

    def on_step(self, session) -> None:
        if session.time_s >= self.appear_s and not session.perturbation_state["obstacle_on"]:
            centre = np.asarray(self.center_xy_m, dtype=float)
            session.scene.place_obstacle(centre, self.radius_m)
            obstacles = list(session.scenario.obstacles(session.layout))
            obstacles.append(CircleObstacle(centre, self.radius_m))
            session.controller.set_obstacles(obstacles)
            session.perturbation_state["obstacle_on"] = True


@dataclass(frozen=True)
class ReferenceDrift:
    """Uncoordinated drift added to both arms' EE targets (vision jitter / odometry error).

    From ``start_s``, robot ``i``'s target moves by ``rate_m_s`` along ``direction_i`` (world; the
    two directions default to opposite ones along the line joining the EEs at the start), plus
    optional white jitter of ``jitter_m`` [m] standard deviation. ``duration_s`` caps the drift.
    """

    rate_m_s: float = 0.02
    start_s: float = 0.0
    duration_s: float = 5.0
    jitter_m: float = 0.0
    seed: int = 0

    def offsets(self, session, t_s: float) -> np.ndarray:
        """EE target offsets (2, 3) [m] at session time ``t_s``."""
        if t_s < self.start_s:
            return np.zeros((2, 3))
        state = session.perturbation_state
        if "drift_dirs" not in state:
            ee = np.stack([session.scene.ee_pose(i)[0] for i in range(2)])
            d = ee[1] - ee[0]
            d[2] = 0.0
            d /= max(np.linalg.norm(d), 1e-9)
            state["drift_dirs"] = np.stack([-d, d])
        tau = min(t_s - self.start_s, self.duration_s)
        out = self.rate_m_s * tau * state["drift_dirs"]
        if self.jitter_m > 0:
            out = out + state["drift_rng"].normal(0.0, self.jitter_m, size=(2, 3))
        return out

    def attach(self, session) -> None:
        session.perturbation_state.pop("drift_dirs", None)
        session.perturbation_state["drift_rng"] = np.random.default_rng(self.seed)

    def on_step(self, session) -> None:
        return None
