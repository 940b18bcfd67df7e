"""``hclm-bench`` sections beyond the simulator: the policy, its training step, datasets, recording, ``--jobs``.

Policies are built through :class:`HCLMDiffusionConfig` with explicit fields for what differs
between the two measured variants and the config's defaults for the rest, read at run time:

* *state-only*: ``use_images=False, use_env_state=True`` (the privileged state policy);
* *image default*: ``HCLMDiffusionConfig()`` as it is (whatever its defaults observe; the wrist
  cameras at ``schema.DEFAULT_IMAGE_HW``, the environment state if ``use_env_state``).

The model sees normalised tensors (the preprocessor's job), so synthetic ones of the right shapes
stand in for data: state/action/environment statistics are ``[-1, 1]`` (normalised = metric).
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BENCH_TASK = "handover_kitchen"
TRAIN_BATCH = 64


def stats(samples_ms) -> dict[str, float]:
    a = np.asarray(samples_ms, dtype=float)
    return {"median": round(float(np.median(a)), 4), "p99": round(float(np.percentile(a, 99)), 4), "n": int(a.size)}


def _timed_ms(fn, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


# --------------------------------------------------------------------------------------- policy
def _policy(variant: str):
    """(config, policy, env_state_dim) of ``variant`` in {"state_only", "image"}; weights seeded."""
    import torch
    from lerobot.configs import FeatureType, PolicyFeature

    from hclm_lerobot.datasets import schema
    from hclm_lerobot.policies.hclm_diffusion import HCLMDiffusionConfig
    from hclm_lerobot.policies.hclm_diffusion.modeling_hclm_diffusion import HCLMDiffusionPolicy
    from hclm_lerobot.tasks.registry import make_scenario

    cfg = HCLMDiffusionConfig(device="cpu") if variant == "image" else HCLMDiffusionConfig(device="cpu", use_images=False, use_env_state=True)
    env_dim = make_scenario(BENCH_TASK).env_state_dim
    h, w = schema.DEFAULT_IMAGE_HW
    features = {schema.OBS_STATE: PolicyFeature(FeatureType.STATE, (schema.STATE_DIM,))}
    if getattr(cfg, "use_env_state", False):
        features[schema.OBS_ENV_STATE] = PolicyFeature(FeatureType.ENV, (env_dim,))
    if getattr(cfg, "use_images", True):
        features.update({key: PolicyFeature(FeatureType.VISUAL, (3, h, w)) for key in schema.IMAGE_KEYS})
    cfg.input_features = features
    cfg.output_features = {schema.ACTION: PolicyFeature(FeatureType.ACTION, (schema.STATE_DIM,))}

    def unit(dim: int) -> dict:
        return {"min": -torch.ones(dim), "max": torch.ones(dim), "mean": torch.zeros(dim), "std": torch.ones(dim)}

    ds_stats = {schema.OBS_STATE: unit(schema.STATE_DIM), schema.ACTION: unit(schema.STATE_DIM), schema.OBS_ENV_STATE: unit(env_dim)}
    torch.manual_seed(0)
    return cfg, HCLMDiffusionPolicy(cfg, dataset_stats=ds_stats), env_dim


def _observation(cfg, env_dim: int, batch: int, gen, image_hw: tuple[int, int] | None = None) -> dict:
    """Random normalised inputs; images at ``image_hw`` (None: the features' camera size)."""
    import torch

    from hclm_lerobot.datasets import schema

    n_obs = cfg.n_obs_steps
    obs = {schema.OBS_STATE: torch.rand(batch, n_obs, schema.STATE_DIM, generator=gen) * 2 - 1}
    if schema.OBS_ENV_STATE in cfg.input_features:
        obs[schema.OBS_ENV_STATE] = torch.rand(batch, n_obs, env_dim, generator=gen) * 2 - 1
    for key, ft in cfg.image_features.items():
        shape = (ft.shape[0], *image_hw) if image_hw is not None else ft.shape
        obs[key] = torch.rand(batch, n_obs, *shape, generator=gen)
    return obs


def _describe(cfg) -> dict:
    return {
        "use_images": bool(cfg.image_features),
        "use_env_state": schema_env_in(cfg),
        "num_action_samples": getattr(cfg, "num_action_samples", None),
        "num_inference_steps": cfg.num_inference_steps,
        "vision_backbone": cfg.vision_backbone if cfg.image_features else None,
        "crop_shape": list(cfg.crop_shape) if cfg.image_features and cfg.crop_shape else None,
        "resize_shape": list(cfg.resize_shape) if cfg.image_features and cfg.resize_shape else None,
        "n_obs_steps": cfg.n_obs_steps,
        "horizon": cfg.horizon,
    }


def schema_env_in(cfg) -> bool:
    from hclm_lerobot.datasets import schema

    return schema.OBS_ENV_STATE in (cfg.input_features or {})


def bench_policy(n_chunks: int, variant: str) -> dict:
    """One ``predict_action_chunk`` (B = 1, history filled, default K and DDIM steps) after a warm-up."""
    import torch

    cfg, policy, env_dim = _policy(variant)
    policy.eval()
    obs = _observation(cfg, env_dim, 1, torch.Generator().manual_seed(0))
    policy.reset()  # empty queues: predict_action_chunk uses the batch as given
    with torch.inference_mode():
        chunk = policy.predict_action_chunk(dict(obs))  # warm-up
        times = _timed_ms(lambda: policy.predict_action_chunk(dict(obs)), n_chunks)
    key = "policy_chunk_ms" if variant == "state_only" else "policy_chunk_ms_image"
    return {key: {**stats(times), "num_action_samples": getattr(cfg, "num_action_samples", None)},
            f"policy_{variant}": {**_describe(cfg), "chunk_shape": list(chunk.shape), "torch_threads": torch.get_num_threads()}}


def bench_train_step(n_steps: int, variant: str, batch: int = TRAIN_BATCH, frames: str = "in_memory") -> dict:
    """One optimiser step at batch ``batch``: forward (loss), backward, AdamW step, EMA update.

    The batch is resident in memory (data loading is not timed). ``frames="in_memory"`` serves the
    image policy's frames at its ``resize_shape``, as ``hclm-train --in-memory`` (the recipe's
    training) decodes them; ``frames="camera"`` at the camera's 128 px, as ``LeRobotDataset``
    serves them, so the step resizes them first (``policy_train_step_ms_image_camera_hw``). The
    first step (allocation, lazy init) is a warm-up.
    """
    import torch

    from hclm_lerobot.datasets import schema

    if frames not in ("in_memory", "camera"):
        raise ValueError(f"frames={frames!r}: 'in_memory' or 'camera'")
    cfg, policy, env_dim = _policy(variant)
    policy.train()
    gen = torch.Generator().manual_seed(1)
    hw = tuple(cfg.resize_shape) if frames == "in_memory" and cfg.image_features and cfg.resize_shape else None
    data = _observation(cfg, env_dim, batch, gen, image_hw=hw)
    data[schema.ACTION] = torch.rand(batch, cfg.horizon, schema.STATE_DIM, generator=gen) * 2 - 1
    data["action_is_pad"] = torch.zeros(batch, cfg.horizon, dtype=torch.bool)
    optim = torch.optim.AdamW(policy.get_optim_params(), lr=cfg.optimizer_lr, weight_decay=cfg.optimizer_weight_decay)

    def step() -> None:
        loss, _ = policy.forward(dict(data))
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        if hasattr(policy, "update"):
            policy.update()

    step()
    times = _timed_ms(step, n_steps)
    key = "policy_train_step_ms" if variant == "state_only" else "policy_train_step_ms_image"
    if variant != "state_only" and frames == "camera":
        key += "_camera_hw"
    image_hw = list(hw or next(iter(cfg.image_features.values())).shape[1:]) if cfg.image_features else None
    return {key: {**stats(times), "batch": batch, "image_hw": image_hw}}


# -------------------------------------------------------------------------------------- dataset
def bench_dataset(n_frames: int) -> dict:
    """Frames of the dual-robot schema written to a ``LeRobotDataset`` per second (save + finalize included)."""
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
        ds = LeRobotDataset.create("local/hclm_bench", fps=20, features=features, root=Path(tmp) / "ds",
                                   robot_type="hclm_dual_sim", use_videos=use_videos)
        for k in range(n_frames):
            frame = {key: rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8) for key in schema.IMAGE_KEYS}
            moved = state.copy()
            moved[schema.POS_SLICES[0]] += 0.01 * k
            frame.update({schema.OBS_STATE: moved, schema.ACTION: moved, schema.OBS_STATE_WORLD: moved,
                          schema.ACTION_WORLD: moved, schema.OBS_BASE_POSE_WORLD: base, schema.OBS_T_WORLD_REF: t_ref,
                          "task": "bench"})
            ds.add_frame(frame)
        ds.save_episode()
        ds.finalize()
        wall = time.perf_counter() - t0
    return {"dataset_frames_per_s": round(n_frames / wall, 2),
            "dataset": {"frames": n_frames, "use_videos": use_videos, "image_hw": [h, w]}}


# ------------------------------------------------------------------------------------ recording
def bench_record(max_steps: int) -> dict:
    """``hclm-record``'s recorder on one legged expert episode of ``max_steps`` 20 Hz steps, wrist
    images as video: dataset frames per wall second of the whole run (scene build, rendering,
    control, encoding and finalising included)."""
    from hclm_lerobot.rollout.recorder import Recorder, RecorderConfig

    names = {f.name for f in dataclasses.fields(RecorderConfig)}
    with tempfile.TemporaryDirectory(prefix="hclm_bench_rec_") as tmp:
        wanted = dict(task=BENCH_TASK, episodes=1, root=Path(tmp) / "ds", repo_id="local/hclm_bench_record",
                      use_videos=True, use_images=True, locomotion="legged", keep_failures=True, max_steps=max_steps)
        cfg = RecorderConfig(**{k: v for k, v in wanted.items() if k in names})
        t0 = time.perf_counter()
        summary = Recorder(cfg).run(progress=False)
        wall = time.perf_counter() - t0
    frames = int(summary.frames)
    return {"record_frames_per_s": round(frames / wall, 3),
            "record": {"task": BENCH_TASK, "locomotion": "legged", "images": True, "frames": frames, "wall_s": round(wall, 2)}}


# --------------------------------------------------------------------------------------- --jobs
def eval_has_jobs() -> bool:
    from hclm_lerobot.scripts import eval as eval_cli

    return "--jobs" in eval_cli.build_parser().format_help()


def bench_jobs(trials: int, max_steps: int, jobs: int = 2, seed: int = 5000) -> dict:
    """``hclm-eval --policy expert`` (legged) on ``trials`` seeds with ``--jobs 1`` and ``--jobs N``:
    the wall-time ratio and whether every seed's outcome is the same."""
    if not eval_has_jobs():
        return {"eval_jobs_speedup": None, "eval_jobs": {"skipped": "hclm-eval has no --jobs option"}}
    runs = {}
    for j in (1, jobs):
        cmd = [sys.executable, "-m", "hclm_lerobot.scripts.eval", "--task", BENCH_TASK, "--policy", "expert",
               "--trials", str(trials), "--seed", str(seed), "--max-steps", str(max_steps), "--jobs", str(j), "--json"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            return {"eval_jobs_speedup": None, "eval_jobs": {"skipped": f"hclm-eval --jobs {j} failed: {proc.stderr[-500:]}"}}
        out = json.loads([line for line in proc.stdout.splitlines() if line.strip()][-1])
        runs[j] = {"wall_s": round(wall, 2), "details": out.get("trial_details")}
    same = runs[1]["details"] == runs[jobs]["details"]
    return {"eval_jobs_speedup": round(runs[1]["wall_s"] / runs[jobs]["wall_s"], 3),
            "eval_jobs": {"jobs": jobs, "trials": trials, "max_steps": max_steps, "seed": seed,
                          "wall_s": {str(k): v["wall_s"] for k, v in runs.items()}, "same_outcomes": same}}
