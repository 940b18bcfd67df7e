"""``hclm-experiment openloop``: a checkpoint's open-loop action error on a dataset's own frames.

Is the network fitting the expert? The counterpart of ``table1``'s closed-loop success: from
random frames of the dataset the policy predicts the actions it would execute, compared with the
dataset's (:func:`open_loop_errors`).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.datasets.factory import resolve_delta_timestamps

from hclm_lerobot.datasets.schema import GRIPPER_INDICES, POS_SLICES
from hclm_lerobot.errors import ConfigError
from hclm_lerobot.experiments.common import write_json
from hclm_lerobot.rollout.chunk_policy import AsyncChunkPolicy

__all__ = ["OpenLoopStudy", "open_loop_errors", "run"]

QUICK_FRAMES = 8


@dataclass(frozen=True)
class OpenLoopStudy:
    """``frames`` random frames of the dataset at ``dataset_root``; ``samples`` chunks per observation
    reduced to one (K; None: the checkpoint's)."""

    output_dir: Path
    policy: Path
    dataset_root: Path
    seed: int = 0
    frames: int = 512
    samples: int | None = None
    quick: bool = False

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ConfigError(f"{self.frames=} must be >= 1.")
        if self.samples is not None and self.samples < 1:
            raise ConfigError(f"{self.samples=} must be >= 1 (or None).")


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
    controller = AsyncChunkPolicy(policy_path, num_action_samples=samples)
    cfg, model = controller.config, controller.policy.sampling_model
    n_samples = cfg.num_action_samples
    repo_id = f"local/{Path(dataset_root).name}"
    delta = resolve_delta_timestamps(cfg, LeRobotDatasetMetadata(repo_id, root=dataset_root))
    ds = LeRobotDataset(repo_id, root=dataset_root, delta_timestamps=delta, video_backend="pyav")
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


def run(study: OpenLoopStudy) -> dict:
    """The errors (``quick``: on 8 frames) and ``openloop.json``."""
    frames = QUICK_FRAMES if study.quick else study.frames
    res = open_loop_errors(study.policy, study.dataset_root, frames, study.seed, samples=study.samples)
    print(
        f"openloop (K={res['num_action_samples']}): median {100 * res['position_error_median_m']:.2f} cm, "
        f"p90 {100 * res['position_error_p90_m']:.2f} cm, spread {100 * res['sampling_spread_median_m']:.2f} cm, "
        f"gripper mismatch {100 * res['gripper_mismatch_rate']:.1f} % over {res['actions_compared']} actions",
        file=sys.stderr,
    )
    summary = {"experiment": "openloop", "policy": str(study.policy), "dataset_root": str(study.dataset_root),
               "seed": study.seed, **res}
    write_json(study.output_dir / "openloop.json", summary)
    return summary
