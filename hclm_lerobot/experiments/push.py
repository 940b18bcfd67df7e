"""``hclm-experiment push``: lateral pushes on robot A's base.

1. *Standing*: both robots stand holding fixed EE targets (carrying layout) and robot A's trunk is
   pushed body-laterally over a grid of magnitudes × durations: the peak EE and base deviation
   from the pre-push pose, and falls (``push_heatmap.png``), and the 100 N / 0.2 s time series
   (``push_timeseries.png``).
2. *During a task* (``task``, the scripted expert, ``task_trials`` seeds per cell): the success
   rate under the same grid against the unperturbed rate (``push_task_heatmap.png``) and, at
   100 N / 0.2 s, robot A's base and EE deviation from the unperturbed run of the same seed
   (``push_task_timeseries.png``).
"""

from __future__ import annotations

import sys
from collections import Counter
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from hclm_lerobot.errors import ConfigError, HclmError, SimulationError
from hclm_lerobot.experiments.common import RunOptions, write_json
from hclm_lerobot.tasks.perturbations import LateralPush
from hclm_lerobot.tasks.session import Session, SessionConfig
from hclm_lerobot.viz import plots
from hclm_lerobot.wbc.controller import WBCConfig

__all__ = ["PUSH_DURATIONS_S", "PUSH_FORCES_N", "PushStudy", "push_trial", "run", "task_push_episode"]

PUSH_FORCES_N = (25.0, 50.0, 75.0, 100.0, 125.0, 150.0)
PUSH_DURATIONS_S = (0.1, 0.2, 0.4)
QUICK_FORCES_N, QUICK_DURATIONS_S, QUICK_TASK_FORCES_N = (50.0, 100.0), (0.2,), (100.0,)
SERIES_PUSH = (100.0, 0.2)  # the push whose time series is drawn [N], [s]
STANDING_SETTLE_S = 1.0  # standing: the push starts after this [s]
STANDING_AFTER_S = 2.5  # ... and the run lasts this long after it [s]


@dataclass(frozen=True)
class PushStudy:
    """The study's size: the push grid, the task part (``task_trials = 0`` skips it) and its push time."""

    output_dir: Path
    seed: int = 0
    options: RunOptions = RunOptions()
    task: str = "carrying"
    task_trials: int = 5
    push_at_s: float = 12.0
    quick: bool = False

    def __post_init__(self) -> None:
        if self.task_trials < 0:
            raise ConfigError(f"{self.task_trials=} must be >= 0.")
        if self.push_at_s < 0:
            raise ConfigError(f"{self.push_at_s=} must be >= 0 s.")

    @property
    def trials_per_cell(self) -> int:
        """Seeded task episodes per push cell (``quick``: at most one)."""
        return min(self.task_trials, 1) if self.quick else self.task_trials


def push_trial(force_n: float, duration_s: float, seed: int, settle_s: float = STANDING_SETTLE_S,
               after_s: float = STANDING_AFTER_S, locomotion: str = "legged", wbc: WBCConfig | None = None) -> dict:
    """One push on robot A (body-lateral) while both robots hold their EE poses; deviations [m]."""
    session = Session(SessionConfig(task="carrying", locomotion=locomotion, render_cameras=False, wbc=wbc))
    obs = session.reset(seed, perturbations=[LateralPush(0, force_n, duration_s, settle_s)] if force_n > 0 else [])
    pos, quat = obs.ee_pos.copy(), obs.ee_quat.copy()
    t, ee, base, fallen = [], [], [], False
    try:
        while session.time_s < settle_s + after_s:
            session.step(pos, quat, np.zeros(2))
            o = session.observe(render=False)
            t.append(session.time_s)
            ee.append(o.ee_pos[0].copy())
            base.append(o.base_pos[0].copy())
            fallen = fallen or session.scene.fallen(0)
    except HclmError as exc:  # a simulation blow-up or a failed solve counts as a fall, recorded
        fallen = True
        print(f"push {force_n} N {duration_s} s: {exc}", file=sys.stderr)
    finally:
        session.close()
    t, ee, base = np.array(t), np.array(ee), np.array(base)
    ref = int(np.searchsorted(t, settle_s)) - 1
    ee_dev = np.linalg.norm(ee - ee[ref], axis=1)
    base_dev = np.linalg.norm(base[:, :2] - base[ref, :2], axis=1)
    after = t >= settle_s
    return {
        "force_n": force_n, "duration_s": duration_s, "fallen": bool(fallen),
        "ee_dev_max_m": float(ee_dev[after].max()), "base_dev_max_m": float(base_dev[after].max()),
        "t": t.tolist(), "ee_dev_m": ee_dev.tolist(), "base_dev_m": base_dev.tolist(),
    }


def task_push_episode(session: Session, force_n: float, duration_s: float, seed: int, start_s: float) -> dict:
    """One expert episode of ``session``'s task with a lateral push on robot A at ``start_s``.

    Returns success, failure reason and robot A's base/EE positions per policy step (world) [m].
    """
    session.reset(seed, perturbations=[LateralPush(0, force_n, duration_s, start_s)] if force_n > 0 else [])
    t, ee, base = [], [], []
    while not session.outcome.done:
        target = session.expert_action()
        try:
            session.step(target.pos, target.quat, target.gripper)
        except SimulationError:
            break  # the outcome is now "sim_error"
        obs = session.observe(render=False)
        t.append(session.time_s)
        ee.append(obs.ee_pos[0].copy())
        base.append(obs.base_pos[0].copy())
    out = session.outcome
    return {"force_n": force_n, "duration_s": duration_s, "seed": seed, "success": bool(out.success),
            "reason": None if out.success else out.reason, "t": t, "ee": ee, "base": base}


def _standing_push(options: RunOptions, seed: int, push: tuple[float, float]) -> dict:
    return push_trial(push[0], push[1], seed, locomotion=options.locomotion, wbc=options.wbc())


def _task_session(task: str, options: RunOptions) -> Session:
    return Session(SessionConfig(task=task, locomotion=options.locomotion, render_cameras=False, wbc=options.wbc()))


def _task_push(session: Session, job: tuple[float, float, int, float]) -> dict:
    return task_push_episode(session, *job)


def run_task_push(study: PushStudy, forces, durations) -> dict:
    """Success rate of the expert under pushes during ``study.task`` (against unperturbed runs)."""
    seeds = [study.seed + k for k in range(study.trials_per_cell)]
    grid = [(0.0, 0.1)] + [(f, d) for f in forces for d in durations]  # first: unperturbed
    jobs = [(f, d, seed, study.push_at_s) for f, d in grid for seed in seeds]
    episodes = study.options.map(_task_push, jobs, setup=partial(_task_session, study.task, study.options))
    try:
        return _task_cells(study, forces, durations, seeds, episodes)
    finally:
        episodes.close()  # the workers' sessions close


def _task_cells(study: PushStudy, forces, durations, seeds: list[int], episodes) -> dict:
    """The task grid's figures from its episodes (the unperturbed ones first, then cell by cell)."""
    nominal = {seed: next(episodes) for seed in seeds}
    base_rate = sum(r["success"] for r in nominal.values()) / len(seeds)
    cells, series = [], None
    for f in forces:
        for d in durations:
            runs = [next(episodes) for _ in seeds]
            rate = sum(r["success"] for r in runs) / len(runs)
            cells.append({"force_n": f, "duration_s": d, "successes": sum(r["success"] for r in runs), "trials": len(runs),
                          "success_rate": rate, "drop": base_rate - rate,
                          "failures": dict(Counter(r["reason"] for r in runs if not r["success"]))})
            if (f, d) == SERIES_PUSH:
                pushed, ref = runs[0], nominal[seeds[0]]
                n = min(len(pushed["t"]), len(ref["t"]))
                series = {
                    "seed": seeds[0], "t": pushed["t"][:n],
                    "ee_dev_m": np.linalg.norm(np.subtract(pushed["ee"][:n], ref["ee"][:n]), axis=1).tolist(),
                    "base_dev_m": np.linalg.norm(np.subtract(pushed["base"][:n], ref["base"][:n])[:, :2], axis=1).tolist(),
                }
    return {"task": study.task, "push_at_s": study.push_at_s, "seeds": seeds, "unperturbed_success_rate": base_rate,
            "unperturbed_failures": dict(Counter(r["reason"] for r in nominal.values() if not r["success"])),
            "cells": cells, "series_100n_0p2s": series}


def _task_figures(task: dict, forces, durations, out: Path) -> list[str]:
    drop = np.full((len(durations), len(forces)), np.nan)
    for c in task["cells"]:
        drop[durations.index(c["duration_s"]), forces.index(c["force_n"])] = 100 * c["drop"]
    title = f"{task['task']}: success-rate drop [%] (unperturbed {100 * task['unperturbed_success_rate']:.0f} %)"
    figures = [plots.success_drop_heatmap(drop, forces, durations, title, out / "push_task_heatmap.png")]
    series = task["series_100n_0p2s"]
    if series is not None:
        at = task["push_at_s"]
        figures.append(plots.push_timeseries(
            [(series["t"], series["ee_dev_m"], "EE deviation from the unpushed run", "-"),
             (series["t"], series["base_dev_m"], "base deviation from the unpushed run", "-")],
            (at, at + SERIES_PUSH[1]), f"{SERIES_PUSH[0]:.0f} N push, {SERIES_PUSH[1]} s",
            f"{task['task']}, seed {series['seed']}: robot A", out / "push_task_timeseries.png"))
    return figures


def run(study: PushStudy) -> dict:
    """The standing grid, then (``task_trials > 0``) the task grid; figures and ``push.json``."""
    forces = QUICK_FORCES_N if study.quick else PUSH_FORCES_N
    durations = QUICK_DURATIONS_S if study.quick else PUSH_DURATIONS_S
    loco = study.options.locomotion
    pushes = [(f, d) for f in forces for d in durations] + [(0.0, SERIES_PUSH[1])]  # last: no push
    *results, baseline = study.options.map(partial(_standing_push, study.options, study.seed), pushes)
    out = study.output_dir
    grid = {k: np.full((len(durations), len(forces)), np.nan) for k in ("ee_dev_max_m", "base_dev_max_m", "fallen")}
    for r in results:
        i, j = durations.index(r["duration_s"]), forces.index(r["force_n"])
        for k in grid:
            grid[k][i, j] = float(r[k])
    figures = [plots.grid_heatmaps(
        [(100 * grid["ee_dev_max_m"], "peak EE deviation [cm]", ".1f"),
         (100 * grid["base_dev_max_m"], "peak base deviation [cm]", ".1f"),
         (grid["fallen"], "fell (1) / stood (0)", ".0f")], forces, durations, out / "push_heatmap.png")]
    ref = next((r for r in results if (r["force_n"], r["duration_s"]) == SERIES_PUSH), results[0])
    figures.append(plots.push_timeseries(
        [(ref["t"], ref["ee_dev_m"], "EE deviation (pushed robot)", "-"),
         (ref["t"], ref["base_dev_m"], "base deviation (pushed robot)", "-"),
         (baseline["t"], baseline["ee_dev_m"], "EE, no push", "--")],
        (STANDING_SETTLE_S, STANDING_SETTLE_S + ref["duration_s"]), f"{ref['force_n']:.0f} N push", "",
        out / "push_timeseries.png", threshold_m=0.02))
    summary = {
        "experiment": "push", "locomotion": loco, "seed": study.seed,
        "grid": [{k: r[k] for k in ("force_n", "duration_s", "fallen", "ee_dev_max_m", "base_dev_max_m")} for r in results],
        "no_push": {k: baseline[k] for k in ("ee_dev_max_m", "base_dev_max_m", "fallen")},
        "at_100n_0p2s": {k: ref[k] for k in ("ee_dev_max_m", "base_dev_max_m", "fallen")},
        "figures": figures,
    }
    if study.trials_per_cell > 0:
        task_forces = QUICK_TASK_FORCES_N if study.quick else forces
        task = run_task_push(study, task_forces, durations)
        summary["task"] = task
        summary["figures"] += _task_figures(task, task_forces, durations, out)
    write_json(out / "push.json", summary)
    return summary
