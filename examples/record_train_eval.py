"""Record -> train -> evaluate a small policy, all through the Python API (no CLI).

1. **Record** scripted-expert episodes into a dual-frame ``LeRobotDataset``
   (:class:`~hclm_lerobot.rollout.recorder.Recorder`; the same code as ``hclm-record``).
2. **Train** an ``hclm_diffusion`` policy on it with LeRobot's own training loop
   (``lerobot.scripts.lerobot_train.train`` with a ``TrainPipelineConfig``; the same code as
   ``hclm-train`` / ``lerobot-train``).
3. **Evaluate** the checkpoint in closed loop on fresh seeds
   (:class:`~hclm_lerobot.rollout.chunk_policy.AsyncChunkPolicy` + ``run_trial``; the same code as ``hclm-eval``).

To stay cheap the policy is the privileged low-dimensional one (``use_images=False,
use_env_state=True``: it sees both EE poses, the grippers and the task's object poses, no
cameras), with a small U-Net and a few DDIM steps. The default policy looks at the wrist images
instead (drop those two fields and record with images: ``RecorderConfig(use_images=True)``).
A handful of training steps teaches it nothing useful: the point is the pipeline. For a real
policy record 50 full episodes and train for thousands of steps (README: the Table I recipe).

Run:
    python examples/record_train_eval.py --out outputs/examples/rte     # 2 episodes x 60 steps, 20 training steps
    python examples/record_train_eval.py --tiny --out /tmp/rte          # what the test runs (about a minute)

The last stdout line is one JSON object: what was recorded, where the checkpoint is, and each
evaluation trial's outcome.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from lerobot.configs.default import DatasetConfig, WandBConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot.scripts.lerobot_train import train

from hclm_lerobot.policies.hclm_diffusion import HCLMDiffusionConfig
from hclm_lerobot.rollout.chunk_policy import AsyncChunkPolicy
from hclm_lerobot.rollout.evaluation import run_trial
from hclm_lerobot.rollout.recorder import Recorder, RecorderConfig
from hclm_lerobot.tasks.session import Session, SessionConfig

REPO_ID = "local/example_rte"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("outputs/examples/record_train_eval"), help="work folder (replaced)")
    p.add_argument("--task", default="handover_kitchen")
    p.add_argument("--episodes", type=int, default=2, help="expert episodes to record")
    p.add_argument("--max-steps", type=int, default=60, help="steps per recorded episode and per evaluation trial")
    p.add_argument("--train-steps", type=int, default=20)
    p.add_argument("--trials", type=int, default=1, help="evaluation trials (fresh seeds)")
    p.add_argument("--locomotion", default="legged", help="legged (walking policy) or ideal (kinematic base, faster)")
    p.add_argument("--tiny", action="store_true", help="30-step episodes, ideal locomotion, 2 training steps (for tests)")
    args = p.parse_args()
    if args.tiny:
        args.episodes, args.max_steps, args.train_steps, args.trials, args.locomotion = 2, 30, 2, 1, "ideal"
    if args.out.exists():
        shutil.rmtree(args.out)
    start = time.perf_counter()

    # 1. Record: episodes cut at max_steps are kept (marked truncated); seeds 0, 1, ...
    rec = Recorder(RecorderConfig(
        task=args.task, episodes=args.episodes, root=args.out / "dataset", repo_id=REPO_ID,
        locomotion=args.locomotion, max_steps=args.max_steps, use_images=False, use_videos=False, seed=0,
    ))
    summary = rec.run(progress=False).as_dict()

    # 2. Train: LeRobot's training loop on the recorded dataset, policy in the canonical frame BW.
    policy = HCLMDiffusionConfig(
        frame="BW", use_images=False, use_env_state=True, device="cpu", down_dims=(32, 64),
        num_inference_steps=2, num_action_samples=1, push_to_hub=False,
    )
    train_dir = args.out / "train"
    train(TrainPipelineConfig(
        dataset=DatasetConfig(repo_id=REPO_ID, root=str(args.out / "dataset"), video_backend="pyav"),
        policy=policy, output_dir=train_dir, steps=args.train_steps, batch_size=4, num_workers=0,
        save_freq=args.train_steps, log_freq=max(1, args.train_steps // 4), wandb=WandBConfig(enable=False),
    ))
    checkpoint = train_dir / "checkpoints" / "last" / "pretrained_model"

    # 3. Evaluate: the policy drives the whole-body controller on seeds the dataset never saw.
    controller = AsyncChunkPolicy(checkpoint, device="cpu")
    session = Session(SessionConfig(task=args.task, locomotion=args.locomotion, render_cameras=controller.needs_images))
    trials = []
    try:
        for seed in range(1000, 1000 + args.trials):
            r = run_trial(session, controller, seed, max_steps=args.max_steps)
            trials.append({"seed": r.seed, "success": r.success, "reason": r.reason, "steps": r.steps})
    finally:
        controller.close()
        session.close()

    result = {
        "task": args.task,
        "recorded_episodes": summary["episodes_recorded"],
        "recorded_frames": summary["frames"],
        "dataset": str(args.out / "dataset"),
        "checkpoint": str(checkpoint),
        "train_steps": args.train_steps,
        "policy": {"type": policy.type, "frame": policy.frame, "use_images": policy.use_images,
                   "inference_chunks": len(controller.stats.inference_ms)},
        "trials": trials,
        "wall_s": round(time.perf_counter() - start, 1),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
