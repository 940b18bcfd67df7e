"""``hclm-experiment``: the paper's studies (one module each in :mod:`hclm_lerobot.experiments`).

* ``table1``: W against BW policies trained from the same demonstrations, evaluated under the
  nominal and the arbitrary orientation (the paper's Table I), each scenario with its recipe
  (:mod:`hclm_lerobot.experiments.recipes`): the command without tuning options reproduces it,
  with the paper's policy (wrist images + EE poses); ``--privileged`` runs the state-only ablation;
* ``push``: lateral pushes on robot A's base, standing and during a task (heatmaps, time series);
* ``obstacle``: a post appears in robot A's path while carrying (barrier values, base paths);
* ``compliance``: reference drift while both grippers hold the object, with and without the
  cooperative admittance (internal force);
* ``latency``: one trained policy under simulated inference latency (success against latency);
* ``openloop``: a checkpoint's open-loop action error on a dataset's own frames;
* ``umi``: one scenario's demonstrations exported as base-free UMI recordings and imported, the
  BW image policy trained on them and on a half-and-half mix, against the recorded data's.

Every study takes ``--output-dir``, ``--seed``, ``--quick`` (its smallest size, for tests), prints
progress on stderr and, with ``--json``, its figures as one JSON object on the last stdout line.
The simulated studies take ``--locomotion``, ``--qp-fallback``, ``--jobs`` and ``--ray-address``:
their episodes run in worker processes (or Ray actors), seed for seed as in one process; ``table1``
and ``latency`` run that many ``hclm-record`` / ``hclm-train`` / ``hclm-eval`` commands at once,
sharing the cores.

Example:
    hclm-experiment table1 --output-dir outputs/table1 --json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hclm_lerobot.errors import HclmError
from hclm_lerobot.scripts._cli import (
    add_controller_options,
    add_json_option,
    add_parallel_options,
    add_sim_options,
    emit,
    positive_int,
)
from hclm_lerobot.tasks.base import Orientation, Scenery

STUDIES = ("table1", "push", "obstacle", "compliance", "latency", "openloop", "umi")


def _int_list(text: str) -> tuple[int, ...]:
    """``"128,256"`` -> ``(128, 256)``, each as :func:`positive_int`."""
    return tuple(positive_int(t) for t in text.split(","))


def _nonneg_int_list(text: str) -> tuple[int, ...]:
    """``"0,1"`` -> ``(0, 1)``: seeds, each an integer >= 0."""
    try:
        values = tuple(int(t) for t in text.split(","))
    except ValueError:
        values = (-1,)
    if any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: give comma-separated integers >= 0")
    return values


def _float_list(text: str) -> tuple[float, ...]:
    """``"0,100"`` -> ``(0.0, 100.0)``."""
    try:
        return tuple(float(t) for t in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give comma-separated numbers") from None


def _add_table1(s: argparse.ArgumentParser) -> None:
    s.add_argument("--tasks", default=None, help="comma-separated scenarios (default: all four)")
    s.add_argument("--frames", default="W,BW", help="policies to train and evaluate: W, BW or both")
    s.add_argument("--trials", type=positive_int, default=None,
                   help="evaluation trials per cell (default: the recipe's, 20 per BW cell, 10 per image W cell)")
    s.add_argument("--privileged", action="store_true",
                   help="the state-only ablation: policies read the props' exact poses, no image (PRIVILEGED_RECIPES)")
    s.add_argument("--target-mark", action="store_true",
                   help="record and evaluate with the tasks' targets marked (an ablation; hclm-record --target-mark)")
    s.add_argument("--threads", type=positive_int, default=1, help="torch/OpenMP threads per process")
    s.add_argument("--reuse-data", action="store_true", help="keep an already recorded dataset under OUTPUT_DIR/data")
    s.add_argument("--reuse-policies", action="store_true",
                   help="evaluate the checkpoints already under OUTPUT_DIR/policies instead of training (an "
                        "evaluation already kept beside its checkpoint, eval_ORIENTATION.json, by the same command is reused)")
    s.add_argument("--samples", type=positive_int, default=None,
                   help="chunks sampled per inference and averaged, K (hclm-eval --samples; default: the policy's)")
    recipe = s.add_argument_group("recipe overrides (default: each scenario's Table I recipe, experiments/recipes.py)")
    recipe.add_argument("--demos", type=positive_int, default=None, help="successful demonstrations per task")
    recipe.add_argument("--demo-noise-m", type=float, default=None, help="DART execution noise [m] (0: clean)")
    recipe.add_argument("--train-steps", type=positive_int, default=None)
    recipe.add_argument("--train-seeds", type=_nonneg_int_list, default=None, help="training seeds, comma-separated")
    recipe.add_argument("--batch-size", type=positive_int, default=None)
    recipe.add_argument("--lr", type=float, default=None, help="learning rate (cosine schedule)")
    recipe.add_argument("--down-dims", type=_int_list, default=None, help="U-Net stage widths, e.g. 128,256")
    recipe.add_argument("--step-embed-dim", type=positive_int, default=None, help="diffusion-step embedding width")
    recipe.add_argument("--n-obs-steps", type=positive_int, default=None, help="observation frames per inference")
    recipe.add_argument("--image-obs-steps", type=positive_int, default=None,
                        help="of those, the latest ones whose wrist images the policy encodes")
    recipe.add_argument("--crop-ratio", type=float, default=None,
                        help="the random training crop's side over the resized wrist frame's, in (0, 1] "
                             "(1: no crop; default: the policy's, HCLMDiffusionConfig.crop_ratio)")
    recipe.add_argument("--no-random-crop", dest="random_crop", action="store_const", const=False, default=None,
                        help="train on the centre crop window, as evaluated (default: a random window per image)")
    recipe.add_argument("--scenery", type=str.lower, choices=Scenery.values(), default=None,
                        help="the demonstrations' floor and furniture (hclm-record --scenery; default: the recipe's, "
                             "random for packing, fixed for the others; the evaluations keep the arena's)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hclm-experiment", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="experiment", required=True)
    for name in STUDIES:
        s = sub.add_parser(name)
        s.add_argument("--output-dir", type=Path, default=Path(f"outputs/experiments/{name}"))
        s.add_argument("--seed", type=int, default=0)
        s.add_argument("--quick", action="store_true", help="the smallest size (for tests)")
        add_json_option(s)
        if name != "openloop":
            add_sim_options(s)
            add_controller_options(s)
            add_parallel_options(s)
        if name == "table1":
            _add_table1(s)
        if name == "push":
            s.add_argument("--task", default="carrying", help="scenario for the success-rate part")
            s.add_argument("--task-trials", type=int, default=5, help="seeded expert episodes per push cell (0: skip)")
            s.add_argument("--push-at-s", type=float, default=12.0, help="push time in the episode [s] (carrying: mid-carry)")
        if name == "obstacle":
            s.add_argument("--trials", type=positive_int, default=1, help="seeded episodes (seed, seed + 1, ...)")
        if name == "compliance":
            s.add_argument("--drift-rate", type=float, default=0.03, help="reference drift speed per arm [m/s]")
            s.add_argument("--servo-kp-scale", type=float, default=None,
                           help="arm servo stiffness scale while the chain is closed (default: the controller's; 1: nominal)")
            s.add_argument("--servo-kv-scale", type=float, default=None,
                           help="arm servo damping scale while the chain is closed (default: the controller's; 1: nominal)")
        if name == "latency":
            s.add_argument("--policy", type=Path, required=True, help="hclm_diffusion checkpoint (pretrained_model folder)")
            s.add_argument("--task", default="carrying")
            s.add_argument("--orientation", choices=Orientation.values(), default="nominal")
            s.add_argument("--latencies", type=_float_list, default=(0.0, 100.0, 200.0, 300.0, 400.0, 600.0),
                           help="comma-separated latencies [ms]")
            s.add_argument("--trials", type=positive_int, default=10)
            s.add_argument("--tolerance", type=float, default=0.1, help="success-rate drop that counts as a drop")
            s.add_argument("--threads", type=positive_int, default=1)
        if name == "umi":
            s.add_argument("--task", default="carrying", help="scenario whose Table I demonstrations are exported")
            s.add_argument("--train-seeds", type=_nonneg_int_list, default=(0,), help="BW training seeds, comma-separated")
            s.add_argument("--mix-imported", type=positive_int, default=None,
                           help="imported episodes in the mix, the rest recorded (default: half)")
            s.add_argument("--codec", choices=("raw", "jpegxl"), default="raw",
                           help="exported image codec (raw: the comparison isolates the missing base)")
            s.add_argument("--trials", type=positive_int, default=20, help="evaluation trials per cell")
            s.add_argument("--reuse-data", action="store_true", help="keep an already recorded dataset under OUTPUT_DIR/data")
        if name == "openloop":
            s.add_argument("--policy", type=Path, required=True, help="hclm_diffusion checkpoint (pretrained_model folder)")
            s.add_argument("--dataset-root", type=Path, required=True, help="a dataset recorded by hclm-record")
            s.add_argument("--frames", type=positive_int, default=512, help="random frames to predict from")
            s.add_argument("--samples", type=positive_int, default=None,
                           help="chunks per observation reduced to one, K (default: the policy's)")
    return p


_RECIPE_FLAGS = ("demos", "demo_noise_m", "train_steps", "train_seeds", "batch_size", "lr", "down_dims",
                 "step_embed_dim", "n_obs_steps", "image_obs_steps", "crop_ratio", "random_crop", "scenery")


def study(args: argparse.Namespace):
    """The parsed options as the study's config and its ``run`` (ConfigError: a bad option)."""
    from hclm_lerobot.experiments import common

    common_kw = {"output_dir": args.output_dir, "seed": args.seed, "quick": args.quick}
    if args.experiment != "openloop":
        common_kw["options"] = common.RunOptions.from_args(args)
    if args.experiment == "table1":
        from hclm_lerobot.experiments import table1 as mod
        from hclm_lerobot.experiments.recipes import TABLE1_RECIPES

        overrides = {k: getattr(args, k) for k in _RECIPE_FLAGS if getattr(args, k) is not None}
        tasks = tuple(t.strip() for t in args.tasks.split(",")) if args.tasks else tuple(TABLE1_RECIPES)
        cfg = mod.Table1Study(**common_kw, tasks=tasks, frames=mod.table1_frames(args.frames),
                              trials=args.trials, privileged=args.privileged, target_mark=args.target_mark, recipe_overrides=overrides, samples=args.samples,
                              reuse_data=args.reuse_data, reuse_policies=args.reuse_policies, threads=args.threads)
    elif args.experiment == "push":
        from hclm_lerobot.experiments import push as mod

        cfg = mod.PushStudy(**common_kw, task=args.task, task_trials=args.task_trials, push_at_s=args.push_at_s)
    elif args.experiment == "obstacle":
        from hclm_lerobot.experiments import obstacle as mod

        cfg = mod.ObstacleStudy(**common_kw, trials=args.trials)
    elif args.experiment == "compliance":
        from hclm_lerobot.experiments import compliance as mod

        cfg = mod.ComplianceStudy(**common_kw, drift_rate_m_s=args.drift_rate, servo_kp_scale=args.servo_kp_scale,
                                  servo_kv_scale=args.servo_kv_scale)
    elif args.experiment == "latency":
        from hclm_lerobot.experiments import latency as mod

        cfg = mod.LatencyStudy(**common_kw, policy=args.policy, task=args.task, orientation=args.orientation,
                               latencies_ms=args.latencies, trials=args.trials, tolerance=args.tolerance,
                               threads=args.threads)
    elif args.experiment == "umi":
        from hclm_lerobot.experiments import umi as mod

        cfg = mod.UmiStudy(**common_kw, task=args.task, train_seeds=args.train_seeds, mix_imported=args.mix_imported,
                           codec=args.codec, trials=args.trials, reuse_data=args.reuse_data)
    else:
        from hclm_lerobot.experiments import openloop as mod

        cfg = mod.OpenLoopStudy(**common_kw, policy=args.policy, dataset_root=args.dataset_root, frames=args.frames,
                                samples=args.samples)
    return cfg, mod.run


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg, run = study(args)  # every option checked before anything is recorded or trained
    except HclmError as exc:
        parser.error(str(exc))
    start = time.perf_counter()
    summary = run(cfg)
    summary["wall_s"] = round(time.perf_counter() - start, 1)
    emit(summary, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
