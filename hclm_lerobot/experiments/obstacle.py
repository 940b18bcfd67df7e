"""``hclm-experiment obstacle``: a post appears in robot A's path during Cooperative Carrying.

The MPC's and the QP's control barrier functions make robot A's base detour around it while both
EEs keep tracking the expert: per episode the smallest barrier value, the closest base–post
distance, the EE tracking error and success; the first episode's base paths are drawn
(``obstacle_trajectory.png``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.experiments.common import RunOptions, write_json
from hclm_lerobot.tasks.perturbations import SuddenObstacle
from hclm_lerobot.tasks.session import Session, SessionConfig
from hclm_lerobot.viz import plots
from hclm_lerobot.wbc.controller import WBCConfig

__all__ = ["OBSTACLE_BEHIND_M", "OBSTACLE_RADIUS_M", "ObstacleStudy", "obstacle_trial", "run"]

OBSTACLE_BEHIND_M = 0.45  # post centre behind robot A's start line [m]
OBSTACLE_SIDE_M = 0.6  # ... and this far along robot A's sideways carrying path [m]
OBSTACLE_RADIUS_M = 0.15
APPEAR_S, QUICK_APPEAR_S = 9.0, 8.0  # when the post appears [s]


@dataclass(frozen=True)
class ObstacleStudy:
    """``trials`` seeded carrying episodes (seeds ``seed``, ``seed + 1``, ...; ``quick``: one)."""

    output_dir: Path
    seed: int = 0
    options: RunOptions = RunOptions()
    trials: int = 1
    quick: bool = False

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ConfigError(f"{self.trials=} must be >= 1.")


def obstacle_trial(seed: int, locomotion: str, t_appear_s: float, wbc: WBCConfig | None = None) -> dict:
    """One carrying episode by the expert with a post appearing next to robot A's path at ``t_appear_s``.

    Returns the figures of the episode (``success``, ``min_barrier_value_m2``: the smallest
    ``h = d² − (r_post + ρ)²`` of robot A's base while the post stands, ρ the footprint radius plus
    the safety margin, *without* the locomotion tube; ``min_base_obstacle_distance_m``, EE tracking
    error, MPC failures) and the trajectories the figure draws (``base_xy``, ``centre``, ``rho``).
    """
    session = Session(SessionConfig(task="carrying", locomotion=locomotion, render_cameras=False, wbc=wbc))
    session.reset(seed)
    layout = session.layout
    # Robot A walks sideways (+y of the layout) while carrying: a post appears half way along its
    # path, just behind it, intruding into its barrier so the base must detour towards the rod.
    a_xy = np.array(layout.base_xy_yaw[0][:2])
    side = layout.transform.direction(np.array([0.0, 1.0, 0.0]))[:2]
    forward = layout.transform.direction(np.array([1.0, 0.0, 0.0]))[:2]
    centre = a_xy + OBSTACLE_SIDE_M * side - OBSTACLE_BEHIND_M * forward
    session.reset(seed, perturbations=[SuddenObstacle(tuple(centre), OBSTACLE_RADIUS_M, t_appear_s)])
    base_xy, ee_err, h_min = [], [], float("inf")
    rho = session.controller.config.mpc.robot_radius_m + session.controller.config.mpc.margin_m
    while not session.outcome.done:
        act = session.expert_action()
        session.step(act.pos, act.quat, act.gripper)
        o = session.observe(render=False)
        base_xy.append(o.base_pos[:, :2].copy())
        ee_err.append(np.linalg.norm(o.ee_pos - act.pos, axis=1))
        if session.perturbation_state.get("obstacle_on"):
            d = np.linalg.norm(o.base_pos[0, :2] - centre)
            h_min = min(h_min, d * d - (OBSTACLE_RADIUS_M + rho) ** 2)
    base_xy, ee_err = np.array(base_xy), np.array(ee_err)
    out = {
        "seed": seed, "success": bool(session.outcome.success), "failure": session.outcome.reason,
        "min_barrier_value_m2": h_min,
        "min_base_obstacle_distance_m": float(np.min(np.linalg.norm(base_xy[:, 0] - centre, axis=1))),
        "ee_tracking_error_m": {"median": np.median(ee_err, axis=0).tolist(), "max": ee_err.max(axis=0).tolist()},
        "mpc_failures": session.controller.stats["mpc_failures"],
        "barrier_tube_m": session.controller.config.tracking_margin_m,
        "base_xy": base_xy, "centre": centre, "rho": rho,
    }
    session.close()
    return out


def _trial(options: RunOptions, t_appear_s: float, seed: int) -> dict:
    return obstacle_trial(seed, options.locomotion, t_appear_s, wbc=options.wbc())


def run(study: ObstacleStudy) -> dict:
    """The episodes, the first one's figure and ``obstacle.json`` (per trial and over all trials)."""
    t_appear = QUICK_APPEAR_S if study.quick else APPEAR_S
    trials = 1 if study.quick else study.trials
    seeds = [study.seed + k for k in range(trials)]
    runs = list(study.options.map(partial(_trial, study.options, t_appear), seeds))
    first = runs[0]
    out = study.output_dir
    figure = plots.obstacle_trajectory(first["base_xy"], first["centre"], OBSTACLE_RADIUS_M, first["rho"],
                                       f"seed {first['seed']}", out / "obstacle_trajectory.png")
    per_trial = [{k: v for k, v in r.items() if k not in ("base_xy", "centre", "rho")} for r in runs]
    summary = {
        "experiment": "obstacle", "locomotion": study.options.locomotion, "seed": study.seed,
        "trials": len(runs), "successes": sum(r["success"] for r in runs),
        "min_barrier_value_m2": min(r["min_barrier_value_m2"] for r in runs),
        "min_base_obstacle_distance_m": min(r["min_base_obstacle_distance_m"] for r in runs),
        "mpc_failures": sum(r["mpc_failures"] for r in runs),
        "barrier_tube_m": first["barrier_tube_m"],
        "per_trial": per_trial,
        "figures": [figure],
    }
    write_json(out / "obstacle.json", summary)
    return summary
