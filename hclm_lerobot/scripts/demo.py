"""``hclm-demo``: the main job on the embedded default.

A full Dynamic Handover (kitchen) by the scripted expert through the whole-body controller
(MPC + DCBF, velocity QP, cooperative admittance) on the legged robots (trained Go2 walking
policy): robot A picks the bottle, both robots move, A hands it to B mid-air, B places it.
Writes an mp4 (third-person view + both wrist fisheye views) and a rerun recording, and prints
success and tracking figures (one JSON object as the last stdout line with ``--json``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from hclm_lerobot.scripts._cli import add_controller_options, add_json_option, add_sim_options, emit, progress, wbc_config


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hclm-demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--output-dir", type=Path, default=Path("outputs/demo"), help="where the video and recording go")
    p.add_argument("--task", default="handover_kitchen", help="scenario name (default: handover_kitchen)")
    p.add_argument("--orientation", default="nominal", help="nominal or arbitrary")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--video-every", type=int, default=1, help="write every k-th 20 Hz step to the video")
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--antialias", action="store_true",
                   help="draw the video's third-person view with 4x MSAA (smoother edges; about 3x its render time on a CPU)")
    p.add_argument("--no-rerun", action="store_true")
    add_sim_options(p)
    add_controller_options(p)
    add_json_option(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from hclm_lerobot.errors import HclmError
    from hclm_lerobot.rollout.locks import claim_output
    from hclm_lerobot.tasks.session import Session, SessionConfig
    from hclm_lerobot.sim.scene import THIRD_PERSON_ANTIALIASED
    from hclm_lerobot.viz.video import VideoWriter, compose_frame

    out_dir = args.output_dir
    video_path = out_dir / "demo.mp4"
    rrd_path = out_dir / "demo.rrd"
    rrd_lock = None
    try:
        if args.video_every < 1:
            raise HclmError(f"--video-every must be >= 1, got {args.video_every}")
        config = SessionConfig(task=args.task, orientation=args.orientation, seed=args.seed, locomotion=args.locomotion,
                               wbc=wbc_config(args))
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise HclmError(f"--output-dir {out_dir}: cannot create it ({exc.strerror}); pick a writable folder") from None
        if not args.no_rerun:
            rrd_lock = claim_output(rrd_path, "hclm-demo recording")  # one writer per .rrd, writable before the run
        if not args.no_video:
            claim_output(video_path, "hclm-demo video").release()
    except HclmError as exc:
        parser.error(str(exc))
    session = Session(config)
    third_quality = THIRD_PERSON_ANTIALIASED if args.antialias else None  # None: SceneConfig.third_person_quality
    logger = None
    if not args.no_rerun:
        from hclm_lerobot.viz.rerun_log import RerunLogger

        logger = RerunLogger(rrd_path, application_id="hclm-demo")
    start = time.perf_counter()
    session.reset(args.seed)
    errors, f_int = [], []
    video = None if args.no_video else VideoWriter(video_path, fps=round(20 / args.video_every))
    bar = progress(total=round(session.time_limit_s * 20), desc="hclm-demo")
    step = 0
    try:
        while not session.outcome.done:
            action = session.expert_action()
            session.step(action.pos, action.quat, action.gripper)
            obs = session.observe(render=video is not None or logger is not None)
            errors.append(np.linalg.norm(obs.ee_pos - action.pos, axis=1))
            f_int.append(session.controller.internal_force_now())
            if logger is not None:
                logger.log_step(session.time_s, obs, action, f_int[-1])
            if video is not None and step % args.video_every == 0:
                video.append(compose_frame(session.scene.render_third_person(quality=third_quality), list(obs.images)))
            step += 1
            bar.update(1)
    finally:
        bar.close()
        if video is not None:
            video.close()
        if logger is not None:
            logger.close()
        if rrd_lock is not None:
            rrd_lock.release()
    wall = time.perf_counter() - start
    err = np.array(errors)
    ticks = session.tick_log
    result = {
        "task": args.task,
        "success": bool(session.outcome.success),
        "failure": session.outcome.reason,
        "video": None if video is None else str(video_path),
        "rerun": None if logger is None else str(rrd_path),
        "sim_seconds": round(session.time_s, 2),
        "wall_seconds": round(wall, 1),
        "locomotion": args.locomotion,
        "ee_tracking_error_m": {"median": [round(float(x), 4) for x in np.median(err, axis=0)],
                                "p95": [round(float(x), 4) for x in np.percentile(err, 95, axis=0)]},
        "peak_internal_force_n": round(float(max(f_int)), 2) if f_int else 0.0,
        "wbc_tick_ms_median": round(float(np.median([t.reactive_ms for t in ticks])), 3) if ticks else None,
        "mpc_failures": session.controller.stats["mpc_failures"],
        "qp_failures": session.controller.stats["qp_failures"],
        "qp_fallback": session.controller.config.qp_fallback,
        "qp_band_released": session.controller.stats["qp_band_released"],
        "qp_relaxed": session.controller.stats["qp_relaxed"],
        "qp_relax_violation_max": session.controller.stats["qp_relax_violation_max"],
    }
    session.close()
    emit(result, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
