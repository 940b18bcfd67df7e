"""``hclm-record``: scripted-expert episodes into a dual-frame LeRobotDataset v3.

Each episode runs the task's scripted expert (teleoperator ``hclm_expert``) on the simulated robot
(``hclm_dual_sim``, frame BW) through the whole-body controller at 20 Hz. Episode k uses seed
SEED + k. Before writing, both robots' EE pose trajectories (states and actions) are low-pass
filtered (zero-phase Butterworth, 4 Hz); the frames hold the canonical (BW) state/action/environment
state on the standard keys, their world-frame copies, both base poses, T_world_ref and the wrist
images. Only successful episodes are kept unless --keep-failures; --max-steps truncates episodes
(and keeps them). Every written episode is durable the moment it ends: Ctrl+C, SIGTERM, SIGKILL or a
power cut lose the episode in progress only; --resume repairs a root left by a killed run and
continues with the next seed. Two runs on one --root are refused.

Example:
    hclm-record --task handover_kitchen --episodes 20 --root data/handover --repo-id local/handover
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from hclm_lerobot.errors import HclmError
from hclm_lerobot.scripts._cli import (
    add_controller_options,
    add_json_option,
    add_parallel_options,
    add_scenery_option,
    add_sim_options,
    emit,
)

INTERRUPTED_EXIT_CODE = 130  # the shell's convention for SIGINT


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hclm-record", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default=None, help="task name (handover_kitchen, handover_warehouse, carrying, packing)")
    p.add_argument("--episodes", type=int, default=None, help="episodes to attempt (seeds SEED .. SEED+N-1)")
    p.add_argument("--root", type=Path, required=True, help="dataset directory to create (must be new or empty)")
    p.add_argument("--repo-id", default=None, help="dataset repo id, e.g. local/handover or user/handover")
    p.add_argument("--resume", action="store_true",
                   help="continue the recording at --root (repaired first if a run was killed) with its stored "
                        "settings; --episodes / --until-kept may raise the totals")
    p.add_argument("--orientation", default="nominal", help="nominal or arbitrary (random global yaw + shift)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    p.add_argument("--video", action=argparse.BooleanOptionalAction, default=True, help="store wrist cameras as MP4 (else PNG)")
    p.add_argument("--camera-size", type=int, default=128, help="wrist image height = width [px]")
    p.add_argument("--no-images", action="store_true", help="record no wrist images (state + environment state only)")
    p.add_argument("--keep-failures", action="store_true", help="also keep unsuccessful episodes")
    p.add_argument("--until-kept", type=int, default=None, metavar="N",
                   help="stop once N episodes are kept (e.g. 50 successful demonstrations); --episodes caps the attempts")
    p.add_argument("--max-steps", type=int, default=None, help="truncate every episode at this many 20 Hz steps (kept)")
    p.add_argument("--demo-noise-m", type=float, default=0.0,
                   help="DART: execution noise on the expert's approaches [m, per-axis std]; actions stay the expert's")
    p.add_argument("--push-to-hub", action="store_true", help="upload the dataset with LeRobotDataset.push_to_hub()")
    add_sim_options(p)
    add_scenery_option(p)
    add_controller_options(p)
    add_parallel_options(p)
    add_json_option(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from hclm_lerobot.rollout.recorder import Recorder, RecorderConfig

    if args.resume:
        try:
            cfg = _resumed_config(parser, args, RecorderConfig)
        except HclmError as exc:
            parser.error(str(exc))
        return _run(Recorder(cfg), args)
    missing = [f"--{k.replace('_', '-')}" for k in ("task", "episodes", "repo_id") if getattr(args, k) is None]
    if missing:
        parser.error(f"the following arguments are required (unless --resume): {', '.join(missing)}")
    try:
        cfg = RecorderConfig(
            task=args.task,
            episodes=args.episodes,
            root=args.root,
            repo_id=args.repo_id,
            orientation=args.orientation,
            seed=args.seed,
            use_videos=args.video,
            camera_size=args.camera_size,
            use_images=not args.no_images,
            locomotion=args.locomotion,
            keep_failures=args.keep_failures,
            max_steps=args.max_steps,
            until_kept=args.until_kept,
            push_to_hub=args.push_to_hub,
            demo_noise_m=args.demo_noise_m,
            qp_fallback=args.qp_fallback,
            scenery=args.scenery,
            target_mark=args.target_mark,
        )
    except HclmError as exc:
        parser.error(str(exc))
    return _run(Recorder(cfg), args)


# Options a resumed recording takes from its journal; given explicitly they must agree with it.
_STORED = {"task": "task", "repo_id": "repo_id", "orientation": "orientation", "seed": "seed", "video": "use_videos",
           "camera_size": "camera_size", "locomotion": "locomotion", "keep_failures": "keep_failures",
           "max_steps": "max_steps", "demo_noise_m": "demo_noise_m", "qp_fallback": "qp_fallback",
           "scenery": "scenery", "target_mark": "target_mark"}


def _resumed_config(parser, args, config_cls):
    """The stored config of --root with --episodes / --until-kept / --push-to-hub from the command line."""
    from hclm_lerobot.rollout.journal import load_journal

    stored = load_journal(args.root)["config"]
    for opt, key in _STORED.items():
        given = getattr(args, opt)
        if given != parser.get_default(opt) and given != stored.get(key, parser.get_default(opt)):
            raise HclmError(f"--{opt.replace('_', '-')} {given} differs from the resumed recording's {stored.get(key)!r} "
                            f"({args.root}); leave it out with --resume")
    if args.no_images and stored["use_images"]:
        raise HclmError(f"--no-images differs from the resumed recording at {args.root}; leave it out with --resume")
    overrides = {k: v for k, v in (("episodes", args.episodes), ("until_kept", args.until_kept)) if v is not None}
    return config_cls.from_journal(args.root, push_to_hub=args.push_to_hub, **overrides)


def _ignore_interrupts() -> None:
    """Once the recording has ended, a late Ctrl+C or SIGTERM no longer cuts the summary short."""
    from hclm_lerobot.rollout.interrupts import INTERRUPT_SIGNALS

    for sig in INTERRUPT_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


def _run(recorder, args) -> int:
    from hclm_lerobot.rollout.interrupts import raise_interrupt

    # SIGTERM is Ctrl+C for the whole run (the recorder's writes defer both); once the recording has
    # ended, both are ignored until exit, so a late signal does not cut the summary short.
    signal.signal(signal.SIGTERM, raise_interrupt)
    code = 0
    try:
        recorder.run(progress=True, jobs=args.jobs, ray_address=args.ray_address)
        _ignore_interrupts()
    except KeyboardInterrupt:
        _ignore_interrupts()
        print("hclm-record: interrupted; every finished episode is saved (continue with --resume)", file=sys.stderr)
        code = INTERRUPTED_EXIT_CODE
    except HclmError as exc:
        print(f"hclm-record: {exc}", file=sys.stderr)
        return 2
    emit(recorder.summary.as_dict(), args.json)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
