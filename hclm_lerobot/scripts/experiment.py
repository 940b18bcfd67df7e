"""``hclm-experiment``: the paper's studies.

* ``push``: lateral pushes on robot A's base while both robots stand holding fixed EE targets
  (legged WBC), over a grid of magnitudes × durations: peak EE and base deviation from the
  pre-push pose, falls (heatmap PNGs), and the 100 N / 0.2 s time series (PNG); then the same
  grid during a task (``--task``, expert, ``--task-trials`` seeds per cell): success-rate drop
  against the unperturbed rate (heatmap PNG) and, at 100 N / 0.2 s, robot A's base and EE
  deviation from the unperturbed run of the same seed (PNG).
* ``obstacle``: during Cooperative Carrying an obstacle appears in robot A's path; the MPC/QP
  barriers make the base detour while the EEs keep tracking: minimum barrier value, EE tracking
  error, success, trajectory PNG.
* ``compliance``: uncoordinated reference drift injected while both grippers hold the object
  (handover exchange, carrying), with and without cooperative admittance: internal force norm
  over time (PNG) and peaks.
* ``latency``: one trained policy evaluated with simulated inference latencies (asynchronous
  chunks, :mod:`hclm_lerobot.rollout.evaluation`): success rate against latency (PNG) and the largest
  latency before success drops.
* ``table1``: W vs BW policies trained from the same expert dataset, evaluated under nominal and
  arbitrary orientations (the paper's Table I layout).
* ``openloop``: a checkpoint's open-loop action error on a dataset's own frames (is the network
  fitting the expert? — the counterpart of the closed-loop success of ``table1``).

Every command takes ``--output-dir``, ``--seed``, a size option for a quick run, prints progress on
stderr and, with ``--json``, its figures as one JSON object on the last stdout line.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.scripts._cli import emit, progress


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=float))


def _wbc(args, chain: str | None = None):
    """The WBCConfig of a run: the default with ``chain``'s preset (default ``--closed-chain``'s)
    and ``--no-qp-band-release``."""
    from hclm_lerobot.wbc.controller import WBCConfig

    return WBCConfig(qp_release_band=args.qp_band_release).with_closed_chain(chain or args.closed_chain)


def _eval_wbc_args(args) -> list[str]:
    """The controller options of a run as ``hclm-eval`` arguments (the twin of :func:`_wbc`)."""
    return ["--closed-chain", args.closed_chain, *([] if args.qp_band_release else ["--no-qp-band-release"])]


# ------------------------------------------------------------------------------------------ push
PUSH_FORCES_N = (25.0, 50.0, 75.0, 100.0, 125.0, 150.0)
PUSH_DURATIONS_S = (0.1, 0.2, 0.4)


def push_trial(force_n: float, duration_s: float, seed: int, settle_s: float = 1.0, after_s: float = 2.5,
               locomotion: str = "legged", wbc=None) -> dict:
    """One push on robot A (body-lateral) while both robots hold their EE poses; deviations [m]."""
    from hclm_lerobot.tasks.perturbations import LateralPush
    from hclm_lerobot.tasks.session import Session, SessionConfig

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
    except Exception as exc:  # simulation blow-up counts as a fall, recorded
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


def task_push_episode(session, force_n: float, duration_s: float, seed: int, start_s: float) -> dict:
    """One expert episode of ``session``'s task with a lateral push on robot A at ``start_s``.

    Returns success, failure reason and robot A's base/EE positions per policy step (world) [m].
    """
    from hclm_lerobot.errors import SimulationError
    from hclm_lerobot.tasks.perturbations import LateralPush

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


def run_task_push(args, forces, durations) -> dict:
    """Success rate of the legged expert under pushes during ``args.task`` (vs. unperturbed)."""
    from collections import Counter

    from hclm_lerobot.tasks.session import Session, SessionConfig

    seeds = [args.seed + k for k in range(args.task_trials)]
    session = Session(SessionConfig(task=args.task, locomotion=args.locomotion, render_cameras=False, wbc=_wbc(args)))
    cells, nominal = [], {}
    try:
        bar = progress(total=len(seeds) * (1 + len(forces) * len(durations)), desc=f"push on {args.task}")
        for seed in seeds:
            nominal[seed] = task_push_episode(session, 0.0, 0.1, seed, args.push_at_s)
            bar.update()
        base_rate = sum(r["success"] for r in nominal.values()) / len(seeds)
        series = None
        for f in forces:
            for d in durations:
                runs = []
                for seed in seeds:
                    runs.append(task_push_episode(session, f, d, seed, args.push_at_s))
                    bar.update()
                rate = sum(r["success"] for r in runs) / len(runs)
                cells.append({"force_n": f, "duration_s": d, "successes": sum(r["success"] for r in runs), "trials": len(runs),
                              "success_rate": rate, "drop": base_rate - rate,
                              "failures": dict(Counter(r["reason"] for r in runs if not r["success"]))})
                if f == 100.0 and d == 0.2:
                    pushed, ref = runs[0], nominal[seeds[0]]
                    n = min(len(pushed["t"]), len(ref["t"]))
                    series = {
                        "seed": seeds[0], "t": pushed["t"][:n],
                        "ee_dev_m": np.linalg.norm(np.subtract(pushed["ee"][:n], ref["ee"][:n]), axis=1).tolist(),
                        "base_dev_m": np.linalg.norm(np.subtract(pushed["base"][:n], ref["base"][:n])[:, :2], axis=1).tolist(),
                    }
        bar.close()
    finally:
        session.close()
    return {"task": args.task, "push_at_s": args.push_at_s, "seeds": seeds, "unperturbed_success_rate": base_rate,
            "unperturbed_failures": dict(Counter(r["reason"] for r in nominal.values() if not r["success"])),
            "cells": cells, "series_100n_0p2s": series}


def _task_push_figures(task: dict, forces, durations, out: Path) -> list[str]:
    plt = _plt()
    drop = np.full((len(durations), len(forces)), np.nan)
    for c in task["cells"]:
        drop[durations.index(c["duration_s"]), forces.index(c["force_n"])] = 100 * c["drop"]
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    im = ax.imshow(drop, origin="lower", cmap="magma_r", aspect="auto", vmin=0, vmax=100)
    ax.set_xticks(range(len(forces)), [f"{f:.0f}" for f in forces])
    ax.set_yticks(range(len(durations)), [f"{d:.1f}" for d in durations])
    ax.set_xlabel("push force [N]")
    ax.set_ylabel("duration [s]")
    ax.set_title(f"{task['task']}: success-rate drop [%] (unperturbed {100 * task['unperturbed_success_rate']:.0f} %)")
    for (a, b), v in np.ndenumerate(drop):
        ax.text(b, a, f"{v:.0f}", ha="center", va="center", color="c", fontsize=9)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(out / "push_task_heatmap.png", dpi=110)
    plt.close(fig)
    figures = [str(out / "push_task_heatmap.png")]
    series = task["series_100n_0p2s"]
    if series is not None:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(series["t"], np.array(series["ee_dev_m"]) * 100, label="EE deviation from the unpushed run")
        ax.plot(series["t"], np.array(series["base_dev_m"]) * 100, label="base deviation from the unpushed run")
        ax.axvspan(task["push_at_s"], task["push_at_s"] + 0.2, color="red", alpha=0.15, label="100 N push, 0.2 s")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("deviation [cm]")
        ax.set_title(f"{task['task']}, seed {series['seed']}: robot A")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "push_task_timeseries.png", dpi=110)
        plt.close(fig)
        figures.append(str(out / "push_task_timeseries.png"))
    return figures


def run_push(args) -> dict:
    forces = PUSH_FORCES_N if not args.quick else (50.0, 100.0)
    durations = PUSH_DURATIONS_S if not args.quick else (0.2,)
    results = []
    for f in progress(forces, desc="push"):
        for d in durations:
            results.append(push_trial(f, d, args.seed, locomotion=args.locomotion, wbc=_wbc(args)))
    baseline = push_trial(0.0, 0.2, args.seed, locomotion=args.locomotion, wbc=_wbc(args))
    plt = _plt()
    out = args.output_dir
    out.mkdir(parents=True, exist_ok=True)
    task = None
    if args.task_trials > 0:
        task_forces = forces if not args.quick else (100.0,)
        task = run_task_push(args, task_forces, durations)
        task_figures = _task_push_figures(task, task_forces, durations, out)
    grid = {k: np.full((len(durations), len(forces)), np.nan) for k in ("ee_dev_max_m", "base_dev_max_m", "fallen")}
    for r in results:
        i, j = durations.index(r["duration_s"]), forces.index(r["force_n"])
        for k in grid:
            grid[k][i, j] = float(r[k])
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
    for ax, (key, title) in zip(axes, (("ee_dev_max_m", "peak EE deviation [cm]"), ("base_dev_max_m", "peak base deviation [cm]"), ("fallen", "fell (1) / stood (0)"))):
        data = grid[key] * (100 if key != "fallen" else 1)
        im = ax.imshow(data, origin="lower", cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(forces)), [f"{f:.0f}" for f in forces])
        ax.set_yticks(range(len(durations)), [f"{d:.1f}" for d in durations])
        ax.set_xlabel("push force [N]")
        ax.set_ylabel("duration [s]")
        ax.set_title(title)
        for (a, b), v in np.ndenumerate(data):
            ax.text(b, a, f"{v:.1f}" if key != "fallen" else f"{v:.0f}", ha="center", va="center", color="w", fontsize=8)
        fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(out / "push_heatmap.png", dpi=110)
    plt.close(fig)
    ref = next((r for r in results if r["force_n"] == 100.0 and r["duration_s"] == 0.2), results[0])
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(ref["t"], np.array(ref["ee_dev_m"]) * 100, label="EE deviation (pushed robot)")
    ax.plot(ref["t"], np.array(ref["base_dev_m"]) * 100, label="base deviation (pushed robot)")
    ax.plot(baseline["t"], np.array(baseline["ee_dev_m"]) * 100, "--", label="EE, no push")
    ax.axvspan(1.0, 1.0 + ref["duration_s"], color="red", alpha=0.15, label=f"{ref['force_n']:.0f} N push")
    ax.axhline(2.0, color="k", lw=0.8, ls=":", label="2 cm")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("deviation [cm]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "push_timeseries.png", dpi=110)
    plt.close(fig)
    summary = {
        "experiment": "push", "locomotion": args.locomotion, "seed": args.seed,
        "grid": [{k: r[k] for k in ("force_n", "duration_s", "fallen", "ee_dev_max_m", "base_dev_max_m")} for r in results],
        "no_push": {k: baseline[k] for k in ("ee_dev_max_m", "base_dev_max_m", "fallen")},
        "at_100n_0p2s": {k: ref[k] for k in ("ee_dev_max_m", "base_dev_max_m", "fallen")},
        "figures": [str(out / "push_heatmap.png"), str(out / "push_timeseries.png")],
    }
    if task is not None:
        summary["task"] = task
        summary["figures"] += task_figures
    _write_json(out / "push.json", summary)
    return summary


# -------------------------------------------------------------------------------------- obstacle
OBSTACLE_BEHIND_M = 0.45  # post centre behind robot A's start line [m]
OBSTACLE_RADIUS_M = 0.15
def obstacle_trial(seed: int, locomotion: str, t_appear_s: float, wbc=None) -> dict:
    """One carrying episode by the expert with a post appearing next to robot A's path at ``t_appear_s``.

    Returns the figures of the episode (``success``, ``min_barrier_value_m2``: the smallest
    ``h = d² − (r_post + ρ)²`` of robot A's base while the post stands, ρ the footprint radius plus
    the safety margin, *without* the locomotion tube; ``min_base_obstacle_distance_m``, EE tracking
    error, MPC failures) and the trajectories the figure draws (``base_xy``, ``centre``, ``rho``).
    """
    from hclm_lerobot.tasks.perturbations import SuddenObstacle
    from hclm_lerobot.tasks.session import Session, SessionConfig

    session = Session(SessionConfig(task="carrying", locomotion=locomotion, render_cameras=False, wbc=wbc))
    session.reset(seed)
    layout = session.layout
    # Robot A walks sideways (+y of the layout) while carrying: a post appears half way along its
    # path, just behind it, intruding into its barrier so the base must detour towards the rod.
    a_xy = np.array(layout.base_xy_yaw[0][:2])
    side = layout.transform.direction(np.array([0.0, 1.0, 0.0]))[:2]
    forward = layout.transform.direction(np.array([1.0, 0.0, 0.0]))[:2]
    centre = a_xy + 0.6 * side - OBSTACLE_BEHIND_M * forward
    session.reset(seed, perturbations=[SuddenObstacle(tuple(centre), OBSTACLE_RADIUS_M, t_appear_s)])
    base_xy, ee_err, h_min = [], [], float("inf")
    rho = session.controller.config.mpc.robot_radius_m + session.controller.config.mpc.margin_m
    bar = progress(total=round(session.time_limit_s * 20), desc=f"obstacle seed {seed}")
    while not session.outcome.done:
        act = session.expert_action()
        session.step(act.pos, act.quat, act.gripper)
        o = session.observe(render=False)
        base_xy.append(o.base_pos[:, :2].copy())
        ee_err.append(np.linalg.norm(o.ee_pos - act.pos, axis=1))
        if session.perturbation_state.get("obstacle_on"):
            d = np.linalg.norm(o.base_pos[0, :2] - centre)
            h_min = min(h_min, d * d - (OBSTACLE_RADIUS_M + rho) ** 2)
        bar.update(1)
    bar.close()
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


def run_obstacle(args) -> dict:
    t_appear = 9.0 if not args.quick else 8.0
    trials = 1 if args.quick else args.trials
    runs = [obstacle_trial(args.seed + k, args.locomotion, t_appear, wbc=_wbc(args)) for k in range(trials)]
    first = runs[0]
    base_xy, centre, rho = first["base_xy"], first["centre"], first["rho"]
    plt = _plt()
    out = args.output_dir
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5, 5))
    for i, name in enumerate(("robot A", "robot B")):
        ax.plot(base_xy[:, i, 0], base_xy[:, i, 1], label=f"{name} base")
    ax.add_patch(plt.Circle(centre, OBSTACLE_RADIUS_M, color="orange", label="obstacle"))
    ax.add_patch(plt.Circle(centre, OBSTACLE_RADIUS_M + rho, color="orange", fill=False, ls="--", label="barrier h=0"))
    ax.set_aspect("equal")
    ax.set_title(f"seed {first['seed']}", fontsize=9)
    ax.legend(fontsize=8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    fig.savefig(out / "obstacle_trajectory.png", dpi=110)
    plt.close(fig)
    per_trial = [{k: v for k, v in r.items() if k not in ("base_xy", "centre", "rho")} for r in runs]
    summary = {
        "experiment": "obstacle", "locomotion": args.locomotion, "seed": args.seed,
        # the first seed's figures, as before --trials existed
        **{k: per_trial[0][k] for k in ("success", "failure", "min_barrier_value_m2", "min_base_obstacle_distance_m",
                                        "ee_tracking_error_m", "mpc_failures", "barrier_tube_m")},
        # over all trials
        "trials": len(runs), "successes": sum(r["success"] for r in runs),
        "min_barrier_value_m2_all": min(r["min_barrier_value_m2"] for r in runs),
        "min_base_obstacle_distance_m_all": min(r["min_base_obstacle_distance_m"] for r in runs),
        "per_trial": per_trial,
        "figures": [str(out / "obstacle_trajectory.png")],
    }
    _write_json(out / "obstacle.json", summary)
    return summary


# ------------------------------------------------------------------------------------ compliance
COMPLIANCE_CASES = {
    # task: (segment during which both hold the object, drift duration [s])
    "carrying": ("carry", 4.0),
    "handover_kitchen": ("B_close", 0.8),
}


def run_drifted_expert(session, task: str, rate_m_s: float, on_step=None) -> None:
    """Run ``session`` (already reset) by its expert to the episode's end, attaching a
    :class:`~hclm_lerobot.tasks.perturbations.ReferenceDrift` of ``rate_m_s`` when the expert enters
    ``task``'s shared-object segment (``COMPLIANCE_CASES``); ``on_step()`` after every step."""
    from hclm_lerobot.tasks.perturbations import ReferenceDrift

    segment, duration = COMPLIANCE_CASES[task]
    drift_started = False
    while not session.outcome.done:
        if not drift_started and session.expert.segment.name == segment:
            drift = ReferenceDrift(rate_m_s=rate_m_s, start_s=session.time_s, duration_s=duration)
            drift.attach(session)
            session.perturbations.append(drift)
            drift_started = True
        act = session.expert_action()
        session.step(act.pos, act.quat, act.gripper)
        if on_step is not None:
            on_step()


def compliance_trial(task: str, admittance: bool, seed: int, rate_m_s: float, locomotion: str, wbc=None) -> dict:
    """One expert episode of ``task`` with reference drift in its shared-object segment; ``wbc``: a
    :class:`~hclm_lerobot.wbc.controller.WBCConfig` (None: the default)."""
    from hclm_lerobot.tasks.session import Session, SessionConfig

    session = Session(SessionConfig(task=task, locomotion=locomotion, render_cameras=False, admittance=admittance, wbc=wbc))
    session.reset(seed)
    t, f = [], []

    def record() -> None:
        t.append(session.time_s)
        f.append(session.controller.internal_force_now())

    run_drifted_expert(session, task, rate_m_s, on_step=record)
    out = {
        "task": task, "admittance": admittance, "success": bool(session.outcome.success),
        "failure": session.outcome.reason, "peak_internal_force_n": float(max(f)), "t": t, "f_int_n": f,
    }
    session.close()
    return out


def compliance_chains(text: str) -> tuple[str, ...]:
    """``--closed-chain`` of ``compliance``: a preset of :data:`CLOSED_CHAINS` or ``both``."""
    from hclm_lerobot.wbc.controller import CLOSED_CHAINS

    if text == "both":
        return CLOSED_CHAINS
    if text not in CLOSED_CHAINS:
        raise ConfigError(f"--closed-chain {text!r}: give one of {CLOSED_CHAINS} or both.")
    return (text,)


def run_compliance(args) -> dict:
    """Peak ‖f_int‖ with and without admittance, per task and closed-chain preset."""
    tasks = ("carrying", "handover_kitchen") if not args.quick else ("carrying",)
    chains = compliance_chains(args.closed_chain)
    runs = []
    for task in progress(tasks, desc="compliance"):
        for chain in chains:
            wbc = _wbc(args, chain)
            if args.servo_kp_scale is not None:
                wbc = replace(wbc, closed_chain_servo_kp_scale=args.servo_kp_scale)
            if args.servo_kv_scale is not None:
                wbc = replace(wbc, closed_chain_servo_kv_scale=args.servo_kv_scale)
            for adm in (True, False):
                r = compliance_trial(task, adm, args.seed, args.drift_rate, args.locomotion, wbc=wbc)
                runs.append({**r, "closed_chain": chain, "closed_chain_servo_kp_scale": wbc.closed_chain_servo_kp_scale,
                             "closed_chain_servo_kv_scale": wbc.closed_chain_servo_kv_scale,
                             "admittance_damping_n_s_per_m": wbc.admittance.damping_n_s_per_m})
    plt = _plt()
    out = args.output_dir
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for r in runs:
            if r["task"] == task:
                label = f"{r['closed_chain']}, " + ("with" if r["admittance"] else "without") + " admittance"
                ax.plot(r["t"], r["f_int_n"], label=label, lw=0.9, ls="-" if r["closed_chain"] == "compliant" else "--")
        ax.axhline(15, color="g", ls=":", lw=0.8)
        ax.axhline(50, color="r", ls=":", lw=0.8)
        ax.set_title(f"{task}: drift {args.drift_rate * 100:.0f} cm/s")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("‖f_int‖ [N]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "compliance_internal_force.png", dpi=110)
    plt.close(fig)
    keys = ("task", "closed_chain", "admittance", "success", "failure", "peak_internal_force_n", "closed_chain_servo_kp_scale",
            "closed_chain_servo_kv_scale", "admittance_damping_n_s_per_m")
    summary = {
        "experiment": "compliance", "locomotion": args.locomotion, "seed": args.seed, "drift_rate_m_s": args.drift_rate,
        "runs": [{k: r[k] for k in keys} for r in runs],
        "figures": [str(out / "compliance_internal_force.png")],
    }
    _write_json(out / "compliance.json", summary)
    return summary


# -------------------------------------------------------------------------------------- openloop
def open_loop_errors(
    policy_path: Path, dataset_root: Path, frames: int, seed: int, batch_size: int = 64, samples: int | None = None
) -> dict:
    """Open-loop error of a checkpoint's executed actions on ``frames`` random frames of a dataset.

    For each sampled frame ``t`` the policy gets the dataset's observation window (``T_o`` steps,
    through its own preprocessor, so a "W" policy sees the world-frame copies) and predicts the
    ``T_a`` actions it would execute from ``t``; they are compared with the dataset's actions
    ``t .. t + T_a − 1`` in the policy's frame, after both went through the postprocessor (metric
    positions, binary grippers): per action and robot, the position error ``‖p̂ − p‖`` [m] and
    whether the gripper command differs. Padded actions (past an episode's end) are skipped.

    The actions come from the policy's sampling model (the weight average, if it has one) with
    ``samples`` chunks per observation reduced to one (``num_action_samples``; None: the
    checkpoint's). A second, independent draw for the same frames gives the sampling spread
    ``‖p̂_a − p̂_b‖ / √2`` per action and robot (``E‖a − b‖² = 2 tr Σ`` for two independent draws of
    covariance Σ, so it estimates ``√(tr Σ)``: how far one executed target scatters around the
    policy's mean for that observation).
    """
    import torch
    from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.factory import resolve_delta_timestamps

    from hclm_lerobot.datasets.schema import GRIPPER_INDICES, POS_SLICES
    from hclm_lerobot.rollout.evaluation import AsyncChunkPolicy

    controller = AsyncChunkPolicy(policy_path, num_action_samples=samples)
    cfg, model = controller.config, controller.policy.sampling_model
    n_samples = cfg.num_action_samples
    repo_id = f"local/{Path(dataset_root).name}"
    delta = resolve_delta_timestamps(cfg, LeRobotDatasetMetadata(repo_id, root=dataset_root))
    ds = LeRobotDataset(repo_id, root=dataset_root, delta_timestamps=delta)
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(ds), size=min(frames, len(ds)), replace=False)
    generator = torch.Generator().manual_seed(seed)
    start = cfg.n_obs_steps - 1  # the chunk's action for "now" (generate_actions' first)
    pos_err, grip_wrong, spread = [], [], []
    for b in range(0, len(idx), batch_size):
        items = [ds[int(i)] for i in idx[b : b + batch_size]]
        batch = {k: torch.stack([it[k] for it in items]) for k in items[0] if isinstance(items[0][k], torch.Tensor)}
        batch = controller.pre(batch)
        model_in = dict(batch)
        if cfg.image_features:
            model_in["observation.images"] = torch.stack([batch[k] for k in cfg.image_features], dim=-4)
        shape = (len(items) * n_samples, cfg.horizon, batch["action"].shape[-1])
        noise, noise_b = torch.randn(shape, generator=generator), torch.randn(shape, generator=generator)
        with torch.inference_mode():
            pred = controller.post(model.generate_actions(model_in, noise=noise)).numpy()
            pred_b = controller.post(model.generate_actions(model_in, noise=noise_b)).numpy()
            truth = controller.post(batch["action"][:, start : start + cfg.n_action_steps]).numpy()
        valid = ~batch["action_is_pad"][:, start : start + cfg.n_action_steps].numpy()
        for sl, g in zip(POS_SLICES, GRIPPER_INDICES, strict=True):
            pos_err.append(np.linalg.norm(pred[..., sl] - truth[..., sl], axis=-1)[valid])
            spread.append((np.linalg.norm(pred[..., sl] - pred_b[..., sl], axis=-1) / np.sqrt(2.0))[valid])
            grip_wrong.append((pred[..., g] != truth[..., g])[valid])
    controller.close()
    e, g, sp = np.concatenate(pos_err), np.concatenate(grip_wrong), np.concatenate(spread)
    return {
        "frames": int(len(idx)), "actions_compared": int(e.size), "frame": cfg.frame, "num_action_samples": n_samples,
        "position_error_median_m": float(np.median(e)), "position_error_p90_m": float(np.quantile(e, 0.9)),
        "position_error_max_m": float(e.max()), "gripper_mismatch_rate": float(g.mean()),
        "sampling_spread_median_m": float(np.median(sp)), "sampling_spread_p90_m": float(np.quantile(sp, 0.9)),
        "sampling_spread_mean_m": float(sp.mean()),
    }


def run_openloop(args) -> dict:
    if args.policy is None or args.dataset_root is None:
        raise SystemExit("hclm-experiment openloop needs --policy CHECKPOINT and --dataset-root DATASET")
    frames = 8 if args.quick else args.frames
    res = open_loop_errors(args.policy, args.dataset_root, frames, args.seed, samples=args.samples)
    print(
        f"openloop (K={res['num_action_samples']}): median {100 * res['position_error_median_m']:.2f} cm, "
        f"p90 {100 * res['position_error_p90_m']:.2f} cm, spread {100 * res['sampling_spread_median_m']:.2f} cm, "
        f"gripper mismatch {100 * res['gripper_mismatch_rate']:.1f} % over {res['actions_compared']} actions",
        file=sys.stderr,
    )
    summary = {"experiment": "openloop", "policy": str(args.policy), "dataset_root": str(args.dataset_root),
               "seed": args.seed, **res}
    args.output_dir.mkdir(parents=True, exist_ok=True)
    _write_json(args.output_dir / "openloop.json", summary)
    return summary


# ---------------------------------------------------------------------------------------- table1
def _train_table1_policy(args, task: str, frame: str, root: Path, run_dir: Path) -> None:
    _run_module("hclm_lerobot.scripts.train", [
        "--frame", frame, "--in-memory", f"--dataset.repo_id=local/hclm_{task}", f"--dataset.root={root}",
        f"--output_dir={run_dir}", f"--steps={args.train_steps}", f"--batch_size={args.batch_size}",
        "--policy.use_images=false", "--policy.device=cpu", "--num_workers=0",
        f"--save_freq={args.train_steps}", "--log_freq=100", f"--seed={args.seed}",
        f"--policy.scheduler_warmup_steps={min(500, args.train_steps // 10)}",
        f"--policy.prediction_type={args.prediction_type}", f"--policy.optimizer_lr={args.lr}",
        f"--policy.use_ema={'true' if args.ema else 'false'}",
        *([f"--policy.down_dims=[{','.join(map(str, args.down_dims))}]"] if args.down_dims else []),
        *([f"--policy.diffusion_step_embed_dim={args.step_embed_dim}"] if args.step_embed_dim else []),
        *([f"--policy.n_obs_steps={args.n_obs_steps}"] if args.n_obs_steps else []),
    ], threads=args.threads, parse_json=False)


def _table1_frame(args, task: str, frame: str, root: Path) -> list[dict]:
    """Train one policy in ``frame`` on ``root`` (or reuse it) and evaluate it under both orientations."""
    run_dir = args.output_dir / "policies" / f"{task}_{frame}"
    ckpt = run_dir / "checkpoints" / "last" / "pretrained_model"
    t0 = time.perf_counter()
    if args.reuse_policies and (ckpt / "model.safetensors").is_file():
        print(f"table1: reusing {ckpt}", file=sys.stderr)
    else:
        if run_dir.exists():  # this command's own output, from an earlier run: lerobot-train will not overwrite it
            print(f"table1: replacing {run_dir}", file=sys.stderr)
            shutil.rmtree(run_dir)
        _train_table1_policy(args, task, frame, root, run_dir)
    train_s = time.perf_counter() - t0
    cells = []
    for orientation in ("nominal", "arbitrary"):
        res = _run_module("hclm_lerobot.scripts.eval", [
            "--task", task, "--orientation", orientation, "--frame", frame, "--policy", str(ckpt),
            "--trials", str(args.trials), "--seed", str(args.seed + 1000), "--locomotion", args.locomotion, "--json",
            *_eval_wbc_args(args),
            *(["--samples", str(args.samples)] if args.samples is not None else []),
        ], threads=args.threads)
        cells.append({"task": task, "frame": frame, "orientation": orientation, "successes": res["successes"],
                      "num_action_samples": res.get("num_action_samples"),
                      "trials": res["trials"], "failures": res.get("failures", {}), "seeds": res.get("seeds"),
                      "failure_modes": res.get("failure_modes"),
                      "train_wall_s": round(train_s, 1), "eval_wall_s": res.get("wall_s")})
    return cells


def table1_frames(text: str) -> tuple[str, ...]:
    """``--frames``: "W", "BW" or both, comma-separated -> the frames in order (ConfigError otherwise)."""
    frames = tuple(f.strip() for f in text.split(","))
    if not frames or any(f not in ("W", "BW") for f in frames) or len(set(frames)) != len(frames):
        raise ConfigError(f"--frames {text!r}: give W, BW or both (comma-separated).")
    return frames


def demo_attempts(demos: int) -> int:
    """Seeds ``table1`` may try for ``demos`` successful demonstrations: ceil(1.25 * demos).

    The recording stops at the ``demos``-th success (``hclm-record --until-kept``), so a task whose
    expert drops a few episodes still gets the issue's 50 demonstrations, from the first successful seeds.
    """
    return -(-5 * demos // 4)


def run_table1(args) -> dict:
    from concurrent.futures import ThreadPoolExecutor

    out = args.output_dir
    tasks = args.tasks.split(",")
    frames = table1_frames(args.frames)
    cells, demos = [], {}
    for task in tasks:
        root = out / "data" / task
        if not (args.reuse_data and (root / "meta" / "info.json").is_file()):
            rec = _run_module("hclm_lerobot.scripts.record", [
                "--task", task, "--episodes", str(demo_attempts(args.demos)), "--until-kept", str(args.demos),
                "--root", str(root), "--repo-id", f"local/hclm_{task}",
                "--orientation", "nominal", "--seed", str(args.seed), "--locomotion", args.locomotion,
                "--closed-chain", args.closed_chain,
                "--no-images", "--no-video", "--demo-noise-m", str(args.demo_noise_m), "--json",
            ], threads=args.threads)
            demos[task] = rec.get("episodes_recorded")
        else:
            demos[task] = json.loads((root / "meta" / "info.json").read_text())["total_episodes"]
        # W and BW train and evaluate side by side (one process each; --jobs 1 runs them in turn).
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            for frame_cells in pool.map(lambda f: _table1_frame(args, task, f, root), frames):
                cells += [{**c, "demos": demos[task]} for c in frame_cells]
    lines = ["| task | W nominal | W arbitrary | BW nominal | BW arbitrary |", "|---|---|---|---|---|"]
    for task in tasks:
        row = {(c["frame"], c["orientation"]): f"{c['successes']}/{c['trials']}" for c in cells if c["task"] == task}
        cols = [row.get((f, o), "—") for f in ("W", "BW") for o in ("nominal", "arbitrary")]
        lines.append(f"| {task} | " + " | ".join(cols) + " |")
    table = "\n".join(lines)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table1.md").write_text(table + "\n")
    print(table, file=sys.stderr)
    summary = {"experiment": "table1", "cells": cells, "table_markdown": table, "locomotion": args.locomotion,
               "demos": demos, "train_steps": args.train_steps, "batch_size": args.batch_size, "lr": args.lr,
               "prediction_type": args.prediction_type, "trials": args.trials, "seed": args.seed,
               "demo_noise_m": args.demo_noise_m, "down_dims": args.down_dims, "step_embed_dim": args.step_embed_dim,
               "n_obs_steps": args.n_obs_steps}
    _write_json(out / "table1.json", summary)
    return summary


def max_tolerated_latency(rows: list[dict], tolerance: float) -> float | None:
    """The largest latency [ms] up to which no row's success rate fell more than ``tolerance``
    below the first row's (rows in increasing latency); None for no rows.

    Rates are counts over trials, so the comparison allows 1e-9 of rounding (0.4 - 0.1 < 0.3 in
    floating point, and one trial in ten lost is exactly a 0.1 drop).
    """
    if not rows:
        return None
    base = rows[0]["success_rate"]
    tolerated = None
    for r in rows:
        if r["success_rate"] < base - tolerance - 1e-9:
            break
        tolerated = r["latency_ms"]
    return tolerated


def run_latency(args) -> dict:
    """Success of one trained policy against simulated inference latency (asynchronous chunks)."""
    from concurrent.futures import ThreadPoolExecutor

    if args.policy is None:
        raise SystemExit("hclm-experiment latency: --policy CHECKPOINT is required")
    try:
        latencies = [float(x) for x in args.latencies.split(",")]
    except ValueError:
        raise SystemExit(f"hclm-experiment latency: --latencies must be comma-separated numbers [ms], got {args.latencies!r}") from None
    if not all(np.isfinite(x) and x >= 0 for x in latencies):
        raise SystemExit(f"hclm-experiment latency: latencies must be finite and >= 0 ms, got {latencies}")
    if args.quick:
        latencies = latencies[:1] + latencies[-1:] if len(latencies) > 1 else latencies

    def one(latency_ms: float) -> dict:
        res = _run_module("hclm_lerobot.scripts.eval", [
            "--task", args.task, "--orientation", args.orientation, "--policy", str(args.policy),
            "--trials", str(args.trials), "--seed", str(args.seed), "--locomotion", args.locomotion,
            *_eval_wbc_args(args),
            "--latency-ms", str(latency_ms), "--json",
        ], threads=args.threads)
        return {"latency_ms": latency_ms, "latency_steps": res["latency_steps"], "successes": res["successes"],
                "trials": res["trials"], "success_rate": res["success_rate"], "failures": res["failures"]}

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        rows = list(pool.map(one, latencies))
    out = args.output_dir
    out.mkdir(parents=True, exist_ok=True)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.4))
    ax.plot([r["latency_ms"] for r in rows], [100 * r["success_rate"] for r in rows], "o-")
    ax.axvline(50.0 * args.n_action_steps / 2, color="k", lw=0.8, ls=":", label="d = T_a / 2 (latency fully hidden below)")
    ax.set_xlabel("inference latency [ms]")
    ax.set_ylabel("success rate [%]")
    ax.set_ylim(-5, 105)
    ax.set_title(f"{args.task}, {args.orientation}: {args.trials} trials per point")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "latency.png", dpi=110)
    plt.close(fig)
    max_tolerated = max_tolerated_latency(rows, args.tolerance)
    summary = {"experiment": "latency", "policy": str(args.policy), "task": args.task, "orientation": args.orientation,
               "locomotion": args.locomotion, "seed": args.seed, "rows": rows, "tolerance": args.tolerance,
               "max_tolerated_latency_ms": max_tolerated,
               "figures": [str(out / "latency.png")]}
    _write_json(out / "latency.json", summary)
    return summary


def _run_module(module: str, argv: list[str], threads: int | None = None, parse_json: bool = True) -> dict:
    """Run ``python -m module argv`` (an hclm CLI) in a subprocess; its JSON line, stderr passed on."""
    import os
    import subprocess

    env = dict(os.environ)
    if threads:
        env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    proc = subprocess.run([sys.executable, "-m", module, *argv], stdout=subprocess.PIPE, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{module} failed ({proc.returncode}): {proc.stdout[-2000:]}")
    if not parse_json:
        return {}
    last = [line for line in proc.stdout.strip().splitlines() if line.startswith("{")][-1]
    return json.loads(last)


def _positive_int(text: str) -> int:
    """``"64"`` -> ``64``; not an integer, or < 1, is an argparse error (before anything is recorded)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: widths must be >= 1")
    return value


def _int_list(text: str) -> tuple[int, ...]:
    """``"128,256"`` -> ``(128, 256)``, each as :func:`_positive_int`."""
    return tuple(_positive_int(t) for t in text.split(","))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hclm-experiment", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="experiment", required=True)
    for name in ("push", "obstacle", "compliance", "table1", "latency", "openloop"):
        s = sub.add_parser(name)
        s.add_argument("--output-dir", type=Path, default=Path(f"outputs/experiments/{name}"))
        s.add_argument("--seed", type=int, default=0)
        s.add_argument("--quick", action="store_true", help="the smallest size (for tests)")
        s.add_argument("--json", action="store_true")
        s.add_argument("--no-qp-band-release", dest="qp_band_release", action="store_false",
                       help="an infeasible velocity QP holds at once instead of being re-solved without the base band "
                            "(WBCConfig.qp_release_band; the controller before session 15; hclm-record has no such flag)")
        s.add_argument("--locomotion", choices=("legged", "ideal"), default="legged")
        if name == "push":
            s.add_argument("--task", default="carrying", help="scenario for the success-rate part")
            s.add_argument("--task-trials", type=int, default=5, help="seeded expert episodes per push cell (0: skip)")
            s.add_argument("--push-at-s", type=float, default=12.0, help="push time in the episode [s] (carrying: mid-carry)")
        if name == "latency":
            s.add_argument("--policy", type=Path, default=None, help="hclm_diffusion checkpoint (pretrained_model folder)")
            s.add_argument("--task", default="carrying")
            s.add_argument("--orientation", choices=("nominal", "arbitrary"), default="nominal")
            s.add_argument("--latencies", default="0,100,200,300,400,600", help="comma-separated, ms")
            s.add_argument("--trials", type=int, default=10)
            s.add_argument("--tolerance", type=float, default=0.1, help="success-rate drop that counts as a drop")
            s.add_argument("--n-action-steps", type=int, default=8, help="T_a of the policy (for the figure's marker)")
            s.add_argument("--jobs", type=int, choices=(1, 2), default=2)
            s.add_argument("--threads", type=int, default=1)
        if name == "openloop":
            s.add_argument("--policy", type=Path, default=None, help="hclm_diffusion checkpoint (pretrained_model folder)")
            s.add_argument("--dataset-root", type=Path, default=None, help="a dataset recorded by hclm-record")
            s.add_argument("--frames", type=int, default=512, help="random frames to predict from")
            s.add_argument("--samples", type=int, default=None, help="chunks per observation reduced to one, K (default: the policy's)")
        if name == "obstacle":
            s.add_argument("--trials", type=int, default=1, help="seeded episodes (seed, seed + 1, ...); --quick: 1")
        if name == "compliance":
            s.add_argument("--drift-rate", type=float, default=0.03, help="reference drift speed per arm [m/s]")
            s.add_argument("--closed-chain", default="both",
                           help="closed-chain preset(s) to compare: compliant, stiff or both (WBCConfig.with_closed_chain)")
            s.add_argument("--servo-kp-scale", type=float, default=None,
                           help="override the preset's arm servo stiffness scale while the chain is closed")
            s.add_argument("--servo-kv-scale", type=float, default=None,
                           help="override the preset's arm servo damping scale while the chain is closed")
        else:
            s.add_argument("--closed-chain", choices=("compliant", "stiff"), default="compliant",  # = CLOSED_CHAINS (tested)
                           help="closed-chain controller: compliant (default) or stiff (before session 10)")
        if name == "table1":
            s.add_argument("--tasks", default="carrying", help="comma-separated scenarios")
            s.add_argument("--demos", type=int, default=50,
                           help="successful expert demonstrations per task (tries up to ceil(1.25 x) seeds)")
            s.add_argument("--train-steps", type=int, default=3000)
            s.add_argument("--batch-size", type=int, default=64)
            s.add_argument("--lr", type=float, default=2e-4, help="learning rate (cosine schedule)")
            s.add_argument("--jobs", type=int, choices=(1, 2), default=2, help="train/evaluate W and BW side by side")
            s.add_argument("--threads", type=int, default=1, help="torch/OpenMP threads per process")
            s.add_argument("--trials", type=int, default=20)
            s.add_argument("--demo-noise-m", type=float, default=0.015,
                           help="DART execution noise on the recorded demonstrations [m] (hclm-record --demo-noise-m; "
                                "0: clean demonstrations)")
            s.add_argument("--reuse-data", action="store_true", help="keep an already recorded dataset under OUTPUT_DIR/data")
            s.add_argument("--frames", default="W,BW", help="policies to train and evaluate: W, BW or both")
            s.add_argument("--ema", action=argparse.BooleanOptionalAction, default=True,
                           help="train with an EMA of the weights (--policy.use_ema; --no-ema: the session-4 runs)")
            s.add_argument("--samples", type=int, default=None,
                           help="chunks sampled per inference and averaged, K (hclm-eval --samples; default: the policy's)")
            s.add_argument("--reuse-policies", action="store_true", help="evaluate the checkpoints already under OUTPUT_DIR/policies instead of training")
            s.add_argument("--prediction-type", choices=("epsilon", "sample"), default="sample",
                           help="diffusion target; 'sample' learns much faster from few CPU steps")
            s.add_argument("--down-dims", type=_int_list, default=None,
                           help="U-Net stage widths, e.g. 128,256 (--policy.down_dims; default: the policy's 64,128)")
            s.add_argument("--step-embed-dim", type=_positive_int, default=None,
                           help="diffusion-step embedding width (--policy.diffusion_step_embed_dim; default: the policy's 32)")
            s.add_argument("--n-obs-steps", type=_positive_int, default=None,
                           help="observation frames per inference (--policy.n_obs_steps; default: the policy's 2)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.experiment == "table1":
        try:
            table1_frames(args.frames)  # before anything is recorded or trained
        except ConfigError as exc:
            parser.error(str(exc))
    if args.experiment == "push" and args.quick:
        args.task_trials = min(args.task_trials, 1)
    if args.experiment == "table1" and args.quick:
        args.demos, args.train_steps, args.trials, args.batch_size = 2, 2, 1, 2
    if args.experiment == "obstacle" and args.trials < 1:
        parser.error(f"--trials must be >= 1, got {args.trials}")
    start = time.perf_counter()
    if args.experiment == "latency" and args.quick:
        args.trials = 1
    runner = {"push": run_push, "obstacle": run_obstacle, "compliance": run_compliance, "table1": run_table1,
              "latency": run_latency, "openloop": run_openloop}[args.experiment]
    summary = runner(args)
    summary["wall_s"] = round(time.perf_counter() - start, 1)
    emit(summary, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
