"""``hclm-bench``: timings of every layer of the stack, measured on the real code.

Sections (``--sections``, all by default; each printed on stderr as it runs; ``--json`` prints
one JSON object as the last stdout line). Every timing is ``{"median", "p99", "n"}`` in ms unless
it is a rate:

* **wbc**: both robots in legged mode walk forward while their arms move, driven through the
  100 Hz :class:`~hclm_lerobot.wbc.controller.WholeBodyController` (MPC every
  ``mpc_period_ticks``, horizon ``N``, partner + two :class:`~hclm_lerobot.wbc.barriers.CircleObstacle`
  beside the path) for ``--seconds`` of simulated time, no rendering. Gives

  - ``wbc_tick_ms``: the reactive layer of one tick, both robots (kinematics + admittance + QP +
    execution: :attr:`TickInfo.reactive_ms`);
  - ``mpc_solve_ms``: one MPC solve of both robots together (:attr:`TickInfo.mpc_ms` on the ticks
    that solve); ``mpc_solve_ms_per_robot`` one robot's solve;
  - ``sim_realtime_factor``: simulated seconds / wall seconds of the whole loop (physics at
    1 kHz, locomotion policies, WBC incl. MPC).

* **contacts**: ``arm_contacts_rtf_cost``, the real-time factor the arms' contacts with floor,
  furniture and robots cost: the wbc loop on the default model and on one whose arms touch the
  props only, in alternated blocks (:func:`bench_contacts`).
* **render**: ``render_ms_per_frame``, one 128x128 wrist fisheye frame as observations make them:
  :meth:`DualRobotScene.render_wrists` (both cameras in one pass, remap included) divided by the
  number of cameras; ``render_ms_single_camera``, :meth:`DualRobotScene.render_wrist` of one
  camera alone; ``render_third_person_ms``, the 640x360 view of ``hclm-demo``.
* **images**: ``wrist_arena_mean_abs_diff``, the mean absolute difference [grey levels] between the
  wrist images of the same states of a legged expert handover rendered in the kitchen and in the
  warehouse; with ``--against``, ``wrist_images_against`` (PSNR, mean absolute difference) of this
  tree's images against REV's for the same states (:mod:`hclm_lerobot.scripts._bench_images`).
* **policy**: ``policy_chunk_ms``, one ``predict_action_chunk`` of the state-only policy (the
  privileged one, ``use_images=False, use_env_state=True``) at the config's default K
  (``num_action_samples``) and DDIM steps; ``policy_chunk_ms_image``, the same for the default
  config (wrist images). CPU, B = 1, after a warm-up.
* **train**: ``policy_train_step_ms`` / ``policy_train_step_ms_image``: one optimiser step at batch
  64 (forward, backward, AdamW, EMA) of the same two configs, the image policy's frames at its
  ``resize_shape`` as ``hclm-train --in-memory`` serves them; ``policy_train_step_ratio_image`` is
  the image step over the state-only one. ``policy_train_step_ms_image_camera_hw`` (and its ratio)
  feeds 128 px camera frames, as ``LeRobotDataset`` serves them, resized inside the step.
* **dataset**: ``dataset_frames_per_s``, frames of the dual-robot schema written to a
  ``LeRobotDataset`` (``save_episode`` and ``finalize`` included).
* **record**: ``record_frames_per_s``, ``hclm-record``'s recorder on one legged expert episode
  with both wrist cameras stored as video, everything included.
* **jobs**: ``eval_jobs_speedup``, ``hclm-eval --policy expert`` wall time with ``--jobs 1`` over
  ``--jobs 2`` on the same seeds (and whether the outcomes are the same); skipped in ``--quick``.

* **mink**: a comparison with mink's ``solve_ik`` runs only where mink is installed (it is not a
  dependency); otherwise ``mink.skipped`` says so.

``--markdown FILE`` writes the figures as a Markdown table (median [p99], and REV's figure and the
speed-up with ``--against``), the form of the README's speed table.

``--against REV`` runs the same bench of the git revision ``REV`` (checked out in a temporary
worktree, run with this interpreter and ``PYTHONPATH`` at that tree) in the same run, then this
tree's, and reports ``against.speedup``: for each figure both revisions report, how many times
faster this tree is (REV's time / this time, or this rate / REV's rate).

Timings are medians over the run; other processes on the machine move them, so compare revisions
side by side with ``--against``. ``cores``, ``machine`` and the library versions are part of the
output.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hclm_lerobot.scripts._cli import emit, progress

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

WARMUP_TICKS = 50  # standing still, excluded from every statistic (first MPC/QP solves are cold)
WALK_SPEED_M_S = 0.25  # forward speed of the EE targets [m/s]; the MPC moves the base to follow
ARM_SWING_M = 0.06  # amplitude of the EE target's lateral/vertical oscillation [m]
ARM_SWING_HZ = 0.4
ARM_YAW_SWING_RAD = 0.25  # amplitude of the EE target's rotation about world z
ROBOT_START = ((0.0, 0.0, 0.0), (0.0, 1.5, 0.0))  # (x, y, yaw) per robot
# Two obstacles beside the robots' paths (in the MPC's and the QP's barrier lists, not in physics).
OBSTACLES = (((1.2, -0.8), 0.2), ((1.2, 2.3), 0.2))
SECTIONS = ("wbc", "contacts", "render", "images", "policy", "train", "dataset", "record", "jobs")
# (figure, True when larger is better); figures both revisions report are compared by --against.
FIGURES = (
    ("render_ms_per_frame", False), ("render_ms_single_camera", False), ("render_third_person_ms", False),
    ("wbc_tick_ms", False), ("mpc_solve_ms", False), ("mpc_solve_ms_per_robot", False), ("sim_realtime_factor", True),
    ("sim_realtime_factor_arms_props_only", True),
    ("policy_chunk_ms", False), ("policy_chunk_ms_image", False), ("policy_train_step_ms", False),
    ("policy_train_step_ms_image", False), ("policy_train_step_ms_image_camera_hw", False),
    ("dataset_frames_per_s", True), ("record_frames_per_s", True),
)
# A figure REV does not report under its own name is compared with the one it measured the same way.
FIGURE_FALLBACK = {"render_ms_single_camera": "render_ms_per_frame"}


def _sizes(quick: bool) -> dict[str, float]:
    if quick:
        return {"render_frames": 30, "third_person_frames": 2, "policy_chunks": 2, "train_steps": 1, "dataset_frames": 10,
                "record_steps": 4, "contact_blocks": 2, "contact_block_s": 0.5, "jobs_trials": 0, "jobs_steps": 0,
                "images_every": 20, "images_max_steps": 40}
    return {"render_frames": 100, "third_person_frames": 10, "policy_chunks": 10, "train_steps": 5, "dataset_frames": 200,
            "record_steps": 100, "contact_blocks": 10, "contact_block_s": 2.0, "jobs_trials": 4, "jobs_steps": 150,
            "images_every": 30, "images_max_steps": 0}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hclm-bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer samples everywhere, no --jobs run (about a minute)")
    p.add_argument("--seconds", type=float, default=None,
                   help="simulated seconds of the WBC run (default 10, or 3 with --quick)")
    p.add_argument("--sections", default=",".join(SECTIONS),
                   help=f"comma-separated sections to run (default all: {','.join(SECTIONS)})")
    p.add_argument("--against", default=None, metavar="REV",
                   help="also bench git revision REV (temporary worktree, this interpreter) and report the speed-ups")
    p.add_argument("--markdown", type=Path, default=None, metavar="FILE", help="also write the figures as a Markdown table")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last stdout line")
    return p


def _num(x: float) -> str:
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def _cell(value) -> str:
    if isinstance(value, dict) and "median" in value:
        return _num(value["median"]) + (f" [{_num(value['p99'])}]" if "p99" in value else "")
    return "–" if value is None else _num(value)


def markdown_table(result: dict) -> str:
    """The figures of ``result`` as Markdown rows (timings: median [p99] ms; rates as they are)."""
    against = result.get("against")
    head = "| figure | this tree |" + (f" {against['rev']} | speed-up |" if against else "")
    rule = "|---|---|" + ("---|---|" if against else "")
    rows = [head, rule]
    for name, _ in FIGURES:
        if name not in result:
            continue
        row = f"| `{name}` | {_cell(result[name])} |"
        if against:
            other = against["figures"].get(name, against["figures"].get(FIGURE_FALLBACK.get(name, ""), None))
            speed = against["speedup"].get(name)
            row += f" {_cell(other)} | {'–' if speed is None else f'x{speed:.2f}'} |"
        rows.append(row)
    return "\n".join(rows) + "\n"


def _log(msg: str) -> None:
    sys.stderr.write(f"[hclm-bench] {msg}\n")
    sys.stderr.flush()


def _stats(samples_ms) -> dict[str, float]:
    a = np.asarray(samples_ms, dtype=float)
    return {"median": round(float(np.median(a)), 4), "p99": round(float(np.percentile(a, 99)), 4), "n": int(a.size)}


# ------------------------------------------------------------------------------------------ wbc
def _timed(fn: Callable, sink: list[float]) -> Callable:
    """``fn`` that also appends its wall time [ms] to ``sink``."""

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        sink.append((time.perf_counter() - t0) * 1e3)
        return out

    return wrapper


class _WalkingArms:
    """The bench's motion on one scene: both robots walk forward (legged, full WBC, MPC on) while
    their EE targets swing; ``waypoints(n)`` advances it by ``n`` 20 Hz waypoints."""

    def __init__(self, scene_config=None) -> None:
        from hclm_lerobot.sim.scene import DualRobotScene
        from hclm_lerobot.wbc.barriers import CircleObstacle
        from hclm_lerobot.wbc.controller import WBCConfig, WholeBodyController
        from hclm_lerobot.wbc.locomotion import LocomotionConfig

        self.scene = DualRobotScene(scene_config)
        self.scene.reset(ROBOT_START)
        self.cfg = WBCConfig(locomotion=LocomotionConfig(mode="legged"))
        self.ctrl = WholeBodyController(self.scene, self.cfg)
        self.ctrl.set_obstacles([CircleObstacle(c, r) for c, r in OBSTACLES])
        for _ in range(WARMUP_TICKS):
            self.ctrl.tick()
        self.p0 = np.array([self.scene.ee_pose(i)[0] for i in range(2)])
        self.q0 = np.array([self.scene.ee_pose(i)[1] for i in range(2)])
        self.done = 0  # waypoints run

    def waypoints(self, n: int, bar: bool = False):
        """Run ``n`` waypoints; yields every tick's :class:`TickInfo`."""
        from hclm_lerobot.geometry import quat_mul, rpy_to_quat

        steps = progress(range(n), desc="hclm-bench wbc") if bar else range(n)
        for _ in steps:
            self.done += 1
            t = self.done * self.cfg.waypoint_dt_s
            phase = 2 * np.pi * ARM_SWING_HZ * t
            pos = self.p0 + np.array([WALK_SPEED_M_S * t, ARM_SWING_M * np.sin(phase), ARM_SWING_M * np.sin(2 * phase)])
            dq = rpy_to_quat(np.array([0.0, 0.0, ARM_YAW_SWING_RAD * np.sin(phase)]))
            quat = np.stack([quat_mul(dq, self.q0[i]) for i in range(2)])
            self.ctrl.set_targets(pos, quat, np.array([float(np.sin(phase) > 0)] * 2))
            yield from self.ctrl.run_waypoint()


def bench_wbc(sim_seconds: float) -> dict:
    """Walk both robots with moving arms through the full WBC (legged, MPC on); see the module doc."""
    run = _WalkingArms()
    scene, cfg, ctrl = run.scene, run.cfg, run.ctrl
    per_robot: list[float] = []  # [ms] each robot's KinematicMPC.solve, timed around the call
    for solver in ctrl.mpc:
        solver.solve = _timed(solver.solve, per_robot)

    n_waypoints = max(1, int(round(sim_seconds / cfg.waypoint_dt_s)))
    reactive_ms, mpc_ms = [], []
    t_wall = time.perf_counter()
    for info in run.waypoints(n_waypoints, bar=True):
        reactive_ms.append(info.reactive_ms)
        if info.mpc_ms > 0:
            mpc_ms.append(info.mpc_ms)
    wall = time.perf_counter() - t_wall
    sim = n_waypoints * cfg.waypoint_dt_s
    fallen = [scene.fallen(i) for i in range(2)]
    walked = [float(scene.base_pose(i)[0][0] - ROBOT_START[i][0]) for i in range(2)]
    scene.close()
    blocks = getattr(cfg.mpc, "blocks", None)  # move-blocked inputs, if the MPC has them
    return {
        "wbc_tick_ms": _stats(reactive_ms),
        "mpc_solve_ms": _stats(mpc_ms),
        "mpc_solve_ms_per_robot": _stats(per_robot),
        "sim_realtime_factor": round(sim / wall, 3),
        "wbc": {
            "sim_seconds": round(sim, 3),
            "wall_seconds": round(wall, 3),
            "mpc_horizon": cfg.mpc.horizon,
            "mpc_input_blocks": list(blocks) if blocks is not None else None,
            "mpc_period_ticks": cfg.mpc_period_ticks,
            "obstacles": len(OBSTACLES),
            "qp_failures": int(ctrl.stats["qp_failures"]),
            "mpc_failures": int(ctrl.stats["mpc_failures"]),
            "fallen": fallen,
            "base_forward_m": [round(x, 3) for x in walked],
        },
    }


def bench_contacts(blocks: int, block_s: float) -> dict:
    """The cost of the arms' contacts: the wbc section's loop on two scenes in one process, the
    default model (arms and grippers collide with the floor, furniture and robots) and
    ``RobotModelConfig(arm_collisions=False)`` (props only), run in ``blocks`` alternated blocks of
    ``block_s`` simulated seconds each (the order swapped every block, so drift in the machine's
    speed falls on both). ``sim_realtime_factor_arms_props_only`` is the second scene's real-time
    factor; ``arm_contacts_rtf_cost`` = 1 - median over block pairs of RTF_default / RTF_props_only."""
    from hclm_lerobot.sim.robot import RobotModelConfig
    from hclm_lerobot.sim.scene import SceneConfig

    runs = {"default": _WalkingArms(), "props_only": _WalkingArms(SceneConfig(robot=RobotModelConfig(arm_collisions=False)))}
    n = max(1, int(round(block_s / runs["default"].cfg.waypoint_dt_s)))
    rtf: dict[str, list[float]] = {k: [] for k in runs}
    for b in range(blocks):
        for name in (("default", "props_only") if b % 2 == 0 else ("props_only", "default")):
            t0 = time.perf_counter()
            for _ in runs[name].waypoints(n):
                pass
            rtf[name].append(n * runs[name].cfg.waypoint_dt_s / (time.perf_counter() - t0))
    ratio = [a / b for a, b in zip(rtf["default"], rtf["props_only"])]
    fallen = {k: [r.scene.fallen(i) for i in range(2)] for k, r in runs.items()}
    for r in runs.values():
        r.scene.close()
    return {
        "sim_realtime_factor_default_model": round(float(np.median(rtf["default"])), 3),
        "sim_realtime_factor_arms_props_only": round(float(np.median(rtf["props_only"])), 3),
        "arm_contacts_rtf_cost": round(1.0 - float(np.median(ratio)), 4),
        "contacts": {"blocks": blocks, "block_sim_s": round(n * runs["default"].cfg.waypoint_dt_s, 3),
                     "rtf_blocks": {k: [round(x, 3) for x in v] for k, v in rtf.items()}, "fallen": fallen},
    }


# --------------------------------------------------------------------------------------- render
def bench_render(n_frames: int, n_third: int) -> dict:
    """Wrist frames of the standing robots (both cameras per pass, and one alone), and the third-person view."""
    from hclm_lerobot.sim.scene import DualRobotScene

    scene = DualRobotScene()
    scene.reset(ROBOT_START)
    images = scene.render_wrists()  # creates the context (not timed)
    n_cam = len(images)
    pair_ms = []
    for _ in range(max(1, n_frames // n_cam)):
        t0 = time.perf_counter()
        scene.render_wrists()
        pair_ms.append((time.perf_counter() - t0) * 1e3 / n_cam)
    single_ms = []
    for k in range(n_frames):
        t0 = time.perf_counter()
        scene.render_wrist(k % n_cam)
        single_ms.append((time.perf_counter() - t0) * 1e3)
    third = scene.render_third_person()
    third_ms = []
    for _ in range(n_third):
        t0 = time.perf_counter()
        scene.render_third_person()
        third_ms.append((time.perf_counter() - t0) * 1e3)
    cfg = scene.config
    scene.close()
    return {
        "render_ms_per_frame": _stats(pair_ms),
        "render_ms_single_camera": _stats(single_ms),
        "render_third_person_ms": _stats(third_ms),
        "render": {
            "image_hw": list(images[0].shape[:2]),
            "pinhole_hw": list(cfg.camera.render_hw),
            "cameras_per_pass": n_cam,
            "wrist_quality": dataclasses.asdict(cfg.wrist_quality),
            "third_person_hw": list(third.shape[:2]),
            "third_person_quality": dataclasses.asdict(cfg.third_person_quality),
            "render_mesh_keep_fraction": cfg.render_mesh_keep_fraction,
        },
    }


def bench_mink() -> dict:
    """mink's ``solve_ik`` (a bench-only reference) is compared only where mink is installed."""
    import importlib.util

    if importlib.util.find_spec("mink") is None:
        return {"mink": {"skipped": "mink is not installed (not a dependency; install it to compare)"}}
    return {"mink": {"skipped": "the mink comparison needs the two-robot mink model, which this bench does not build"}}


# -------------------------------------------------------------------------------------- --against
def _figure(result: dict, name: str):
    value = result.get(name, result.get(FIGURE_FALLBACK.get(name, ""), None))
    if isinstance(value, dict):
        value = value.get("median")
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def speedups(this: dict, other: dict) -> dict[str, float]:
    """Per figure both report: how many times faster ``this`` is (other's time / this time, this rate / other's)."""
    out = {}
    for name, higher_is_better in FIGURES:
        a, b = _figure(this, name), _figure(other, name)
        if name not in this or a is None or b is None or a <= 0 or b <= 0:
            continue
        out[name] = round(a / b if higher_is_better else b / a, 3)
    return out


def _repo_root() -> Path:
    root = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=Path(__file__).resolve().parent,
                          capture_output=True, text=True)
    if root.returncode != 0:
        raise SystemExit(f"hclm-bench --against needs a git checkout of hclm_lerobot: {root.stderr.strip()}")
    return Path(root.stdout.strip())


@contextlib.contextmanager
def revision_tree(rev: str):
    """``(tree, commit)``: ``rev`` checked out in a temporary git worktree, removed afterwards."""
    repo = _repo_root()
    sha = subprocess.run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=repo, capture_output=True, text=True)
    if sha.returncode != 0:
        raise SystemExit(f"hclm-bench --against {rev}: not a revision of {repo}: {sha.stderr.strip()}")
    commit = sha.stdout.strip()
    with tempfile.TemporaryDirectory(prefix="hclm_bench_rev_") as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), commit], cwd=repo, check=True, capture_output=True)
        try:
            yield tree, commit
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=repo, capture_output=True)


def bench_tree(tree: Path, commit: str, rev: str, args: argparse.Namespace) -> dict:
    """Run ``tree``'s own bench (its CLI, the options it knows) with this interpreter; its JSON object."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    cmd = [sys.executable, "-m", "hclm_lerobot.scripts.bench"]
    known = subprocess.run([*cmd, "--help"], cwd=tree, env=env, capture_output=True, text=True).stdout
    opts = ["--json"] + (["--quick"] if args.quick and "--quick" in known else [])
    if args.seconds is not None and "--seconds" in known:
        opts += ["--seconds", str(args.seconds)]
    if "--sections" in known:
        listed = subprocess.run([sys.executable, "-c", "from hclm_lerobot.scripts.bench import SECTIONS; print(','.join(SECTIONS))"],
                                cwd=tree, env=env, capture_output=True, text=True)  # REV's sections: the others are left out
        theirs = set(listed.stdout.strip().split(",")) if listed.returncode == 0 else None
        wanted = [s.strip() for s in args.sections.split(",") if s.strip() and (theirs is None or s.strip() in theirs)]
        opts += ["--sections", ",".join(wanted)]
    _log(f"against {rev} ({commit[:10]}): {' '.join(opts)}")
    proc = subprocess.run([*cmd, *opts], cwd=tree, env=env, stdout=subprocess.PIPE, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"hclm-bench --against {rev}: its bench exited with {proc.returncode}")
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    result = json.loads(lines[-1])
    result["commit"] = commit
    return result


# ----------------------------------------------------------------------------------------- main
def run_sections(names: list[str], seconds: float, sizes: dict[str, float], against_tree: Path | None = None) -> dict:
    from hclm_lerobot.scripts import _bench_images as images
    from hclm_lerobot.scripts import _bench_ml as ml

    table: dict[str, Callable[[], dict]] = {
        "wbc": lambda: {**bench_wbc(seconds), **bench_mink()},
        "contacts": lambda: bench_contacts(sizes["contact_blocks"], sizes["contact_block_s"]),
        "render": lambda: bench_render(sizes["render_frames"], sizes["third_person_frames"]),
        "images": lambda: images.bench_images(sizes["images_every"], sizes["images_max_steps"] or None, against_tree),
        "policy": lambda: {**ml.bench_policy(sizes["policy_chunks"], "state_only"), **ml.bench_policy(sizes["policy_chunks"], "image")},
        "train": lambda: _train(ml, sizes["train_steps"]),
        "dataset": lambda: ml.bench_dataset(sizes["dataset_frames"]),
        "record": lambda: ml.bench_record(sizes["record_steps"]),
        "jobs": lambda: (ml.bench_jobs(sizes["jobs_trials"], sizes["jobs_steps"]) if sizes["jobs_trials"] > 0
                         else {"eval_jobs_speedup": None, "eval_jobs": {"skipped": "--quick"}}),
    }
    result: dict = {}
    for name in names:
        t0 = time.perf_counter()
        _log(f"{name} ...")
        out = table[name]()
        result.update(out)
        headline = {k: (v["median"] if isinstance(v, dict) else v) for k, v in out.items()
                    if not isinstance(v, dict) or "median" in v}
        _log(f"{name} done in {time.perf_counter() - t0:.1f} s: {headline}")
    return result


def _train(ml, n_steps: int) -> dict:
    out = {**ml.bench_train_step(n_steps, "state_only"), **ml.bench_train_step(n_steps, "image"),
           **ml.bench_train_step(n_steps, "image", frames="camera")}
    state_ms = out["policy_train_step_ms"]["median"]
    out["policy_train_step_ratio_image"] = round(out["policy_train_step_ms_image"]["median"] / state_ms, 3)
    out["policy_train_step_ratio_image_camera_hw"] = round(out["policy_train_step_ms_image_camera_hw"]["median"] / state_ms, 3)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else (3.0 if args.quick else 10.0)
    if not seconds > 0:
        parser.error(f"--seconds must be > 0, got {seconds}")
    names = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = [s for s in names if s not in SECTIONS]
    if unknown or not names:
        parser.error(f"--sections {args.sections!r}: unknown {unknown}; choose from {','.join(SECTIONS)}")

    import mujoco
    import torch

    other = None
    with contextlib.ExitStack() as stack:
        tree = None
        if args.against:
            tree, commit = stack.enter_context(revision_tree(args.against))
            other = bench_tree(tree, commit, args.against, args)
        t_all = time.perf_counter()
        result = run_sections(names, seconds, _sizes(args.quick), against_tree=tree)
    result.update(
        {
            "cores": os.cpu_count(),
            "machine": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
            "torch": torch.__version__,
            "quick": bool(args.quick),
            "sections": names,
            "bench_seconds": round(time.perf_counter() - t_all, 1),
        }
    )
    if other is not None:
        result["against"] = {"rev": args.against, "commit": other.get("commit"), "speedup": speedups(result, other),
                             "figures": {name: other[name] for name in {*dict(FIGURES), *FIGURE_FALLBACK.values()} if name in other}}
        _log(f"speed-up against {args.against}: {result['against']['speedup']}")
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(markdown_table(result))
    emit(result, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
