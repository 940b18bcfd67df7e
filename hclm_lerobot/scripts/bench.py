"""``hclm-bench``: timings of every layer of the stack, measured on the real code.

Sections (each printed on stderr as it runs; ``--json`` prints one JSON object as the last
stdout line):

* **wbc**: both robots in legged mode walk forward while their arms move, driven through the
  100 Hz :class:`~hclm_lerobot.wbc.controller.WholeBodyController` (MPC every
  ``mpc_period_ticks``, horizon ``N``, partner + two :class:`~hclm_lerobot.wbc.barriers.CircleObstacle`
  beside the path) for ``--seconds`` of simulated time, no rendering. Gives

  - ``wbc_tick_ms``: the reactive layer of one tick, both robots (kinematics + admittance + QP +
    execution: :attr:`TickInfo.reactive_ms`), ``{"median", "p99"}``;
  - ``mpc_solve_ms``: one MPC solve of both robots together (:attr:`TickInfo.mpc_ms` on the ticks
    that solve), ``{"median", "p99"}``; ``mpc_solve_ms_per_robot`` one robot's solve;
  - ``sim_realtime_factor``: simulated seconds / wall seconds of the whole loop (physics at
    1 kHz, locomotion policies, WBC incl. MPC).

* **render**: ``render_ms_per_frame``, the median time of one wrist fisheye frame
  (:meth:`DualRobotScene.render_wrist`).
* **policy**: ``policy_chunk_ms`` ``{"median"}``, one ``predict_action_chunk`` of the default
  :class:`HCLMDiffusionConfig` (two wrist cameras at 128x128, resnet18 without weights, DDIM
  steps as configured) on the CPU, history queues filled, after a warm-up.
* **dataset**: ``dataset_frames_per_s``, frames of the dual-robot schema written to a
  ``LeRobotDataset`` in a temporary directory per second, ``save_episode`` and ``finalize``
  included.

Timings are medians over the run; other processes on the machine move them. ``cores``,
``machine`` and the library versions are part of the output so numbers can be compared.
"""

from __future__ import annotations

import argparse
import os
import platform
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hclm-bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer samples everywhere (finishes in < 60 s)")
    p.add_argument("--seconds", type=float, default=None,
                   help="simulated seconds of the WBC run (default 10, or 3 with --quick)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last stdout line")
    return p


def _log(msg: str) -> None:
    sys.stderr.write(f"[hclm-bench] {msg}\n")
    sys.stderr.flush()


def _stats(samples_ms) -> dict[str, float]:
    a = np.asarray(samples_ms, dtype=float)
    return {"median": round(float(np.median(a)), 4), "p99": round(float(np.percentile(a, 99)), 4), "n": int(a.size)}


def _median_ms(fn: Callable[[], object], n: int) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


# ------------------------------------------------------------------------------------------ wbc
def _timed(fn: Callable, sink: list[float]) -> Callable:
    """``fn`` that also appends its wall time [ms] to ``sink``."""

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        sink.append((time.perf_counter() - t0) * 1e3)
        return out

    return wrapper


def bench_wbc(sim_seconds: float) -> dict:
    """Walk both robots with moving arms through the full WBC (legged, MPC on); see the module doc."""
    from hclm_lerobot.geometry import quat_mul, rpy_to_quat
    from hclm_lerobot.sim.scene import DualRobotScene
    from hclm_lerobot.wbc.controller import WBCConfig, WholeBodyController
    from hclm_lerobot.wbc.locomotion import LocomotionConfig
    from hclm_lerobot.wbc.barriers import CircleObstacle

    scene = DualRobotScene()
    scene.reset(ROBOT_START)
    cfg = WBCConfig(locomotion=LocomotionConfig(mode="legged"))
    ctrl = WholeBodyController(scene, cfg)
    ctrl.set_obstacles([CircleObstacle(c, r) for c, r in OBSTACLES])
    per_robot: list[float] = []  # [ms] each robot's KinematicMPC.solve, timed around the call
    for solver in ctrl.mpc:
        solver.solve = _timed(solver.solve, per_robot)
    for _ in range(WARMUP_TICKS):
        ctrl.tick()
    per_robot.clear()
    p0 = np.array([scene.ee_pose(i)[0] for i in range(2)])
    q0 = np.array([scene.ee_pose(i)[1] for i in range(2)])

    n_waypoints = max(1, int(round(sim_seconds / cfg.waypoint_dt_s)))
    reactive_ms, mpc_ms = [], []
    t_wall = time.perf_counter()
    for w in progress(range(n_waypoints), desc="hclm-bench wbc"):
        t = (w + 1) * cfg.waypoint_dt_s
        phase = 2 * np.pi * ARM_SWING_HZ * t
        pos = p0 + np.array([WALK_SPEED_M_S * t, ARM_SWING_M * np.sin(phase), ARM_SWING_M * np.sin(2 * phase)])
        dq = rpy_to_quat(np.array([0.0, 0.0, ARM_YAW_SWING_RAD * np.sin(phase)]))
        quat = np.stack([quat_mul(dq, q0[i]) for i in range(2)])
        ctrl.set_targets(pos, quat, np.array([float(np.sin(phase) > 0)] * 2))
        for info in ctrl.run_waypoint():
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


# --------------------------------------------------------------------------------------- render
def bench_render(n_frames: int) -> dict:
    from hclm_lerobot.sim.scene import DualRobotScene

    scene = DualRobotScene()
    scene.reset(ROBOT_START)
    img = scene.render_wrist(0)  # creates the renderer (not timed)
    times = []
    for k in range(n_frames):
        t0 = time.perf_counter()
        scene.render_wrist(k % 2)
        times.append((time.perf_counter() - t0) * 1e3)
    scene.close()
    return {"render_ms_per_frame": round(float(np.median(times)), 3), "render_hw": list(img.shape[:2])}


# --------------------------------------------------------------------------------------- policy
def bench_policy(n_chunks: int) -> dict:
    import torch

    from lerobot.configs import FeatureType, PolicyFeature

    from hclm_lerobot.datasets import schema
    from hclm_lerobot.policies.hclm_diffusion import HCLMDiffusionConfig
    from hclm_lerobot.policies.hclm_diffusion.modeling_hclm_diffusion import HCLMDiffusionPolicy

    h, w = schema.DEFAULT_IMAGE_HW
    cfg = HCLMDiffusionConfig(device="cpu")
    cfg.input_features = {
        schema.OBS_STATE: PolicyFeature(FeatureType.STATE, (schema.STATE_DIM,)),
        **{key: PolicyFeature(FeatureType.VISUAL, (3, h, w)) for key in schema.IMAGE_KEYS},
    }
    cfg.output_features = {schema.ACTION: PolicyFeature(FeatureType.ACTION, (schema.STATE_DIM,))}
    torch.manual_seed(0)
    unit = {"min": -torch.ones(schema.STATE_DIM), "max": torch.ones(schema.STATE_DIM)}  # normalised = metric
    policy = HCLMDiffusionPolicy(cfg, dataset_stats={schema.OBS_STATE: unit, schema.ACTION: unit}).eval()
    # The model sees normalised tensors (the preprocessor's job): synthetic ones of the right shapes,
    # with the n_obs_steps history axis the online queues would stack (B=1, n_obs, ...).
    gen = torch.Generator().manual_seed(0)
    n_obs = cfg.n_obs_steps
    obs = {schema.OBS_STATE: torch.rand(1, n_obs, schema.STATE_DIM, generator=gen) * 2 - 1}
    for key in schema.IMAGE_KEYS:
        obs[key] = torch.rand(1, n_obs, 3, h, w, generator=gen)
    policy.reset()  # empty queues: predict_action_chunk uses the batch as given
    with torch.inference_mode():
        chunk = policy.predict_action_chunk(dict(obs))  # warm-up
        policy.predict_action_chunk(dict(obs))
        ms = _median_ms(lambda: policy.predict_action_chunk(dict(obs)), n_chunks)
    return {
        "policy_chunk_ms": {"median": round(ms, 2), "n": n_chunks},
        "policy": {
            "chunk_shape": list(chunk.shape),
            "num_inference_steps": cfg.num_inference_steps,
            "vision_backbone": cfg.vision_backbone,
            "image_hw": [h, w],
            "torch_threads": torch.get_num_threads(),
        },
    }


# -------------------------------------------------------------------------------------- dataset
def bench_dataset(n_frames: int) -> dict:
    from lerobot.datasets import LeRobotDataset

    from hclm_lerobot.datasets import schema

    features = schema.dual_robot_features()
    use_videos = any(spec["dtype"] == "video" for spec in features.values())
    h, w = schema.DEFAULT_IMAGE_HW
    rng = np.random.default_rng(0)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
    state = schema.state_vector(np.zeros((2, 3)), quat, np.zeros(2))
    base = np.concatenate([[0.0, 0.0, 0.0], quat[0], [0.0, 1.5, 0.0], quat[1]]).astype(np.float32)
    t_ref = np.eye(4, dtype=np.float32).ravel()
    with tempfile.TemporaryDirectory(prefix="hclm_bench_ds_") as tmp:
        t0 = time.perf_counter()
        ds = LeRobotDataset.create(
            "local/hclm_bench", fps=20, features=features, root=Path(tmp) / "ds", robot_type="hclm_dual_sim",
            use_videos=use_videos,
        )
        for k in range(n_frames):
            frame = {key: rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8) for key in schema.IMAGE_KEYS}
            moved = state.copy()
            moved[schema.POS_SLICES[0]] += 0.01 * k
            frame.update(
                {
                    schema.OBS_STATE: moved,
                    schema.ACTION: moved,
                    schema.OBS_STATE_WORLD: moved,
                    schema.ACTION_WORLD: moved,
                    schema.OBS_BASE_POSE_WORLD: base,
                    schema.OBS_T_WORLD_REF: t_ref,
                    "task": "bench",
                }
            )
            ds.add_frame(frame)
        ds.save_episode()
        ds.finalize()
        wall = time.perf_counter() - t0
    return {
        "dataset_frames_per_s": round(n_frames / wall, 2),
        "dataset": {"frames": n_frames, "use_videos": use_videos, "image_hw": [h, w]},
    }


# ----------------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    seconds = args.seconds if args.seconds is not None else (3.0 if args.quick else 10.0)
    if not seconds > 0:
        build_parser().error(f"--seconds must be > 0, got {seconds}")
    sizes = {"render_frames": 10 if args.quick else 50, "policy_chunks": 3 if args.quick else 10,
             "dataset_frames": 20 if args.quick else 200}

    import mujoco
    import torch

    result: dict = {}
    sections = [
        ("wbc", lambda: bench_wbc(seconds)),
        ("render", lambda: bench_render(sizes["render_frames"])),
        ("policy", lambda: bench_policy(sizes["policy_chunks"])),
        ("dataset", lambda: bench_dataset(sizes["dataset_frames"])),
    ]
    t_all = time.perf_counter()
    for name, run in sections:
        t0 = time.perf_counter()
        _log(f"{name} ...")
        out = run()
        result.update(out)
        headline = {k: v for k, v in out.items() if not isinstance(v, dict) or "median" in v}
        _log(f"{name} done in {time.perf_counter() - t0:.1f} s: {headline}")
    result.update(
        {
            "cores": os.cpu_count(),
            "machine": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
            "torch": torch.__version__,
            "quick": bool(args.quick),
            "bench_seconds": round(time.perf_counter() - t_all, 1),
        }
    )
    emit(result, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
