"""Timings of the WBC optimisers for two robots (feeds ``hclm-bench``'s ``mpc_solve_ms``).

``python -m hclm_lerobot.wbc._time_mpc [n_ticks]`` prints one JSON object:

* ``mpc_solve_ms``: wall time of one MPC tick for BOTH robots (two :class:`KinematicMPC` solves,
  each with the partner's predicted base trajectory and 2 obstacles), ``{"median", "p99"}``;
* ``qp_solve_ms``: one reactive-QP tick for both robots (build + solve, three tasks + heading
  rows), ``{"median", "p99"}``.

Scenario (kinematic closed loop, ``x ← x + Δt u0``): robot A starts at the origin facing +x,
robot B 3 m ahead facing A; both EE references follow a handover point that keeps moving
(``(1.5 + 0.8 sin 0.2t, 0.8 sin 0.3t)``, EE 5 cm either side of it, 0.45 m high), so the bases
walk, turn and approach each other and the obstacles (a cylinder and a box near the ends of the
point's path) for the whole run. Timings depend on machine load; run on an idle machine.
"""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

from hclm_lerobot.geometry import quat_from_yaw
from hclm_lerobot.sim.arx5_params import Q_NOMINAL
from hclm_lerobot.wbc.casadi_model import ee_jacobian_function, ee_pose_function
from hclm_lerobot.wbc.mpc import BoxObstacle, CircleObstacle, KinematicMPC, MPCConfig
from hclm_lerobot.wbc.qp import (
    Task,
    VelocityQP,
    VelocityQPConfig,
    base_velocity_task,
    build_qp,
    heading_velocity_constraint,
    posture_task,
    velocity_bounds,
)

_BASE_Z_M = 0.3
_EE_HEIGHT_M = 0.45
_OBSTACLES = (CircleObstacle((1.5, 1.7), 0.25), BoxObstacle((1.5, -1.8), (0.4, 0.2)))


def _stats_ms(samples_s: list[float]) -> dict[str, float]:
    ms = 1e3 * np.asarray(samples_s)
    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99))}


def _references(t_s: float, cfg: MPCConfig) -> tuple[np.ndarray, np.ndarray]:
    """EE reference trajectories (N+1, 7) of robots A and B at time ``t_s``."""
    ts = t_s + cfg.dt_s * np.arange(cfg.horizon + 1)
    point = np.stack([1.5 + 0.8 * np.sin(0.2 * ts), 0.8 * np.sin(0.3 * ts), np.full_like(ts, _EE_HEIGHT_M)], -1)
    offset = np.array([0.05, 0.0, 0.0])
    ref_a = np.concatenate([point - offset, np.tile(quat_from_yaw(0.0), (len(ts), 1))], axis=1)
    ref_b = np.concatenate([point + offset, np.tile(quat_from_yaw(math.pi), (len(ts), 1))], axis=1)
    return ref_a, ref_b


def _start_states() -> list[np.ndarray]:
    xs = []
    for xy, yaw in (((0.0, 0.0), 0.0), ((3.0, 0.0), math.pi)):
        x = np.zeros(12)
        x[:2], x[2], x[5], x[6:] = xy, _BASE_Z_M, yaw, Q_NOMINAL
        xs.append(x)
    return xs


def time_mpc(n_ticks: int = 300) -> dict[str, float]:
    """Median/p99 [ms] of one MPC tick for both robots (module doc); also the success rate."""
    cfg = MPCConfig()
    mpcs = [KinematicMPC(cfg), KinematicMPC(cfg)]
    xs = _start_states()
    hold = np.array([_BASE_Z_M, 0.0, 0.0])
    preds = [np.tile(x, (cfg.horizon + 1, 1)) for x in xs]  # last predictions, for the partner
    shift = np.minimum(np.arange(cfg.horizon + 1) + 1, cfg.horizon)  # last tick's stage k+1 is now's k
    samples, successes = [], 0
    for tick in range(n_ticks):
        refs = _references(tick * cfg.dt_s, cfg)
        t0 = time.perf_counter()
        results = [
            mpcs[i].solve(xs[i], refs[i], preds[1 - i][shift, :2], _OBSTACLES, hold) for i in range(2)
        ]
        samples.append(time.perf_counter() - t0)
        for i, res in enumerate(results):
            successes += res.success
            xs[i] = xs[i] + cfg.dt_s * res.u0
            preds[i] = res.x_pred
    out = _stats_ms(samples)
    out["success_rate"] = successes / (2 * n_ticks)
    return out


def time_qp(n_ticks: int = 300) -> dict[str, float]:
    """Median/p99 [ms] of one reactive-QP tick for both robots: EE task (CasADi Jacobian), base
    task, posture task, heading-frame rows; build + solve, the state integrated at 100 Hz."""
    cfg = VelocityQPConfig()
    solvers = [VelocityQP(cfg), VelocityQP(cfg)]
    fk, jac = ee_pose_function(), ee_jacobian_function()
    xs = _start_states()
    samples = []
    for tick in range(n_ticks):
        t0 = time.perf_counter()
        for i in range(2):
            x = xs[i]
            p_ee = np.asarray(fk(x[:3], x[3:6], x[6:])[0]).ravel()
            J = np.asarray(jac(x[:3], x[3:6], x[6:]))
            target = np.zeros(6)
            target[:3] = 2.0 * (np.array([1.5, 0.3 * math.sin(0.5 * tick * cfg.dt_s), _EE_HEIGHT_M]) - p_ee)
            tasks = [
                Task("ee", J, target, 1.0),
                base_velocity_task(np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.1]), 0.1),
                posture_task(x[6:], Q_NOMINAL, 2.0, 0.01),
            ]
            problem = build_qp(tasks, velocity_bounds(x[6:], cfg), cfg, [heading_velocity_constraint(x[5], cfg)])
            nu = solvers[i].solve(problem)
            xs[i] = x + cfg.dt_s * nu  # ω ≈ Euler rates here: only a load generator
        samples.append(time.perf_counter() - t0)
    return _stats_ms(samples)


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    n_ticks = int(args[0]) if args else 300
    print(json.dumps({"mpc_solve_ms": time_mpc(n_ticks), "qp_solve_ms": time_qp(n_ticks), "n_ticks": n_ticks}))


if __name__ == "__main__":
    main()
