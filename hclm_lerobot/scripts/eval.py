"""``hclm-eval``: N seeded trials of a task x orientation x frame, with the expert or a policy.

Trial k uses seed SEED + k (the layout, and with --orientation arbitrary the global yaw and shift).
``--policy expert`` runs the scripted expert; ``--policy PATH`` loads an ``hclm_diffusion``
checkpoint (a pretrained_model folder, or a training output folder: its checkpoints/last is used)
and runs it with asynchronous inference: a background thread computes the next action chunk from
the latest observation while the 20 Hz loop keeps executing the current chunk through the
whole-body controller. ``--latency-ms L`` delays every chunk by ceil(L / 50 ms) policy steps of
*simulated* time (results are deterministic); the actions whose time has passed are dropped.

The policy's frame (BW or W) comes from its config; ``--frame`` must agree with it when given.
With --json the last stdout line is one JSON object:
{"task", "orientation", "frame", "policy", "trials", "successes", "success_rate", "failures", "seeds", ...,
 "qp_fallback", "qp_failures", "qp_band_released", "qp_relaxed" (velocity-QP solves that failed /
 were solved without the base band / were rescued by the relaxed QP),
 "trial_details": [per trial: seed, success, reason, closes, prop_shift_before_grasp_m, longest_still_s, qp_failures, qp_band_released,
 qp_relaxed],
 "failure_modes": {"missed_grasp", "prop_knocked_before_grasp", "slipped", "stalled"}}  (counts over failed trials)

Example:
    hclm-eval --task handover_kitchen --orientation arbitrary --policy outputs/train/handover \\
        --trials 20 --seed 100 --json
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from contextlib import closing
from functools import partial
from pathlib import Path

import numpy as np

from hclm_lerobot.errors import HclmError
from hclm_lerobot.scripts._cli import (
    add_controller_options,
    add_json_option,
    add_parallel_options,
    add_scenery_option,
    add_sim_options,
    emit,
    progress,
    wbc_config,
)
from hclm_lerobot.tasks.base import Orientation

EXPERT = "expert"
DEFAULT_CAMERA_SIZE = 128  # [px], as recorded by default


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hclm-eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, help="handover_kitchen, handover_warehouse, carrying or packing")
    p.add_argument("--orientation", choices=Orientation.values(), default="nominal")
    p.add_argument("--frame", type=str.upper, choices=("BW", "W"), default=None, help="policy frame (default: the policy's; BW for the expert)")
    p.add_argument("--policy", default=EXPERT, help="'expert' or a checkpoint folder")
    p.add_argument("--trials", type=int, default=20, help="number of trials (trial k: seed SEED + k)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--latency-ms", type=float, default=0.0, help="artificial inference latency [ms, simulated time]")
    p.add_argument("--n-action-steps", type=int, default=None, help="actions executed per chunk, T_a (default: the policy's)")
    p.add_argument("--samples", type=int, default=None,
                   help="chunks sampled per inference and averaged into one, K (1: a single sample; default: the policy's)")
    p.add_argument("--max-steps", type=int, default=None, help="end each trial after this many 20 Hz steps (a failure: max_steps)")
    p.add_argument("--camera-size", type=int, default=None, help="wrist image size [px] (default: the policy's; 128)")
    p.add_argument("--device", default=None, help="torch device for the policy (default: the checkpoint's if available, else cpu)")
    p.add_argument("--rerun", type=Path, default=None, help="write a rerun recording (.rrd) of all trials")
    p.add_argument("--no-native-ccd", dest="native_ccd", action="store_false",
                   help="collide convex pairs with libccd instead of MuJoCo's native collider (SceneConfig.native_ccd)")
    add_scenery_option(p)
    add_sim_options(p)
    add_controller_options(p)
    add_parallel_options(p)
    add_json_option(p)
    return p


def _percentiles(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    return {"median": round(float(np.median(values)), 3), "p99": round(float(np.percentile(values, 99)), 3)}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error(f"--trials must be >= 1, got {args.trials}")
    if args.max_steps is not None and args.max_steps < 1:
        parser.error(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0 (trial k uses seed SEED + k), got {args.seed}")
    if args.camera_size is not None and args.camera_size < 8:
        parser.error(f"--camera-size must be >= 8 px, got {args.camera_size}")

    from hclm_lerobot.rollout.chunk_schedule import latency_steps
    from hclm_lerobot.rollout.evaluation import EvalSpec, EvalWorker, ExpertController, eval_trial
    from hclm_lerobot.rollout.evaluation import make_eval_worker
    from hclm_lerobot.rollout.parallel import ordered_map, worker_count
    from hclm_lerobot.tasks.session import SessionConfig
    from hclm_lerobot.tasks.target_filter import CLIP_KINDS

    if args.rerun is not None and (args.ray_address is not None or (args.jobs or 1) > 1):
        parser.error("--rerun records every trial in this process: use it with --jobs 1 (its default) and no --ray-address")
    rerun_lock = None
    if args.rerun is not None:
        from hclm_lerobot.rollout.locks import claim_output

        try:
            rerun_lock = claim_output(args.rerun, "--rerun")  # one writer per .rrd; writable before any trial runs
        except HclmError as exc:
            parser.error(str(exc))

    try:
        delay = latency_steps(args.latency_ms)
        wbc = wbc_config(args)
        SessionConfig(task=args.task, orientation=args.orientation, locomotion=args.locomotion)  # validates names
        size = args.camera_size or DEFAULT_CAMERA_SIZE
        camera_hw = (size, size)  # rendered for --rerun, or for a policy with cameras
        if args.policy == EXPERT:
            controller = ExpertController()
            frame = args.frame or "BW"
        else:
            from hclm_lerobot.rollout.chunk_policy import AsyncChunkPolicy  # torch and LeRobot: a policy's eval only

            controller = AsyncChunkPolicy(
                args.policy,
                latency_ms=args.latency_ms,
                device=args.device,
                n_action_steps=args.n_action_steps,
                num_action_samples=args.samples,
            )
            frame = controller.frame.name
            if args.frame is not None and args.frame != frame:
                raise HclmError(f"--frame {args.frame} disagrees with the policy, which was trained in frame {frame}.")
            if controller.image_hw is not None:
                if args.camera_size is not None and (size, size) != controller.image_hw:
                    raise HclmError(f"--camera-size {size} disagrees with the policy's cameras {controller.image_hw}.")
                camera_hw = controller.image_hw
        jobs = 1 if args.rerun is not None else worker_count(args.jobs, args.trials)
    except HclmError as exc:
        parser.error(str(exc))

    spec = EvalSpec(
        session=SessionConfig(
            task=args.task,
            orientation=args.orientation,
            seed=args.seed,
            locomotion=args.locomotion,
            camera_height=camera_hw[0],
            camera_width=camera_hw[1],
            render_cameras=controller.needs_images or args.rerun is not None,
            wbc=wbc,
            native_ccd=args.native_ccd,
            scenery=args.scenery,
            target_mark=args.target_mark,
        ),
        policy=args.policy, latency_ms=args.latency_ms, device=args.device, n_action_steps=args.n_action_steps,
        num_action_samples=args.samples, max_steps=args.max_steps,
    )
    seeds = [args.seed + k for k in range(args.trials)]
    start = time.perf_counter()
    runs = []
    bar = progress(total=len(seeds), desc="hclm-eval", unit="trial")
    try:
        if jobs == 1 and args.ray_address is None:  # in this process, with the controller built above
            logger = None
            if args.rerun is not None:
                from hclm_lerobot.viz.rerun_log import RerunLogger

                logger = RerunLogger(args.rerun)
            worker = EvalWorker(spec, controller)
            try:
                for k, seed in enumerate(seeds):
                    runs.append(worker.trial(seed, logger, log_prefix=f"trial_{k}"))
                    bar.update(1)
                    bar.set_postfix(successes=sum(r.result.success for r in runs))
            finally:
                worker.close()
                if logger is not None:
                    logger.close()
                if rerun_lock is not None:
                    rerun_lock.release()
        else:
            controller.close()  # each worker loads its own
            trials = ordered_map(eval_trial, seeds, jobs, setup=partial(make_eval_worker, spec), ray_address=args.ray_address)
            with closing(trials):  # Ctrl+C / SIGTERM / an error: the workers end now
                for run in trials:
                    runs.append(run)
                    bar.update(1)
                    bar.set_postfix(successes=sum(r.result.success for r in runs))
    finally:
        bar.close()
    results = [r.result for r in runs]

    successes = sum(r.success for r in results)
    result = {
        "task": args.task,
        "orientation": args.orientation,
        "frame": frame,
        "policy": args.policy if args.policy == EXPERT else str(controller.path),
        "trials": len(results),
        "successes": successes,
        "success_rate": successes / len(results),
        "failures": dict(Counter(r.reason for r in results if not r.success)),
        "seeds": [r.seed for r in results],
        "locomotion": args.locomotion,
        "latency_ms": args.latency_ms,
        "qp_fallback": wbc.qp_fallback,
        "native_ccd": args.native_ccd,
        "scenery": args.scenery,
        "target_mark": args.target_mark,
        "qp_failures": sum((r.events or {}).get("qp_failures", 0) for r in results),
        "qp_band_released": sum((r.events or {}).get("qp_band_released", 0) for r in results),
        "qp_relaxed": sum((r.events or {}).get("qp_relaxed", 0) for r in results),
        "mpc_failures": sum((r.events or {}).get("mpc_failures", 0) for r in results),
        # what the target safety filter changed (tasks.target_filter), summed over the trials
        "target_filter": {k: sum((r.events or {}).get("target_filter", {}).get(k, 0) for r in results) for k in CLIP_KINDS},
        "n_action_steps": controller.n_action_steps if args.policy != EXPERT else None,
        "num_action_samples": controller.config.num_action_samples if args.policy != EXPERT else None,
        "latency_steps": delay,
        "steps": [r.steps for r in results],
        "wall_s": round(time.perf_counter() - start, 3),
        "jobs": jobs,
        "ray_address": args.ray_address,
        # per trial: seed, outcome and what happened (closes, a prop knocked before the grasp, stalls)
        "trial_details": [{"seed": r.seed, "success": r.success, "reason": r.reason, **(r.events or {})} for r in results],
        "failure_modes": failure_modes(results),
    }
    if args.policy != EXPERT:
        result["inference_ms"] = _percentiles([ms for r in runs for ms in r.inference_ms])
        result["inference_wait_ms"] = round(sum(r.wait_ms for r in runs), 3)
    if args.rerun is not None:
        result["rerun"] = str(args.rerun)
    emit(result, args.json)
    return 0


# failure_modes: a prop moved this far before the first close was knocked; a stall is this long.
KNOCKED_PROP_M = 0.02
STALL_S = 3.0


def failure_modes(results) -> dict[str, int]:
    """Counts over the *failed* trials (one trial may show several): ``missed_grasp`` (a close
    with nothing between the fingers), ``prop_knocked_before_grasp`` (a prop moved more than
    ``KNOCKED_PROP_M`` before the first close), ``slipped`` (a holding grasp lost while still
    closed), ``stalled`` (both EEs still for ``STALL_S`` or more)."""
    counts = {"missed_grasp": 0, "prop_knocked_before_grasp": 0, "slipped": 0, "stalled": 0}
    for r in results:
        ev = r.events
        if r.success or not ev:
            continue
        counts["missed_grasp"] += any(c["holding"] is False for c in ev["closes"])
        shift = ev["prop_shift_before_grasp_m"]
        counts["prop_knocked_before_grasp"] += shift is not None and shift > KNOCKED_PROP_M
        counts["slipped"] += any(c.get("lost_t_s") is not None for c in ev["closes"])
        counts["stalled"] += ev["longest_still_s"] >= STALL_S
    return counts


if __name__ == "__main__":
    raise SystemExit(main())
