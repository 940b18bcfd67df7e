"""``hclm-demo``: the main job on the embedded default.

Builds the dual Go2+ARX5 scene, walks both robots while their arms move through a scripted
motion, and writes an mp4 (third-person view + both wrist fisheye views).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hclm_lerobot.scripts._cli import emit


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hclm-demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--output-dir", type=Path, default=Path("outputs/demo"), help="where the video goes")
    p.add_argument("--seconds", type=float, default=8.0, help="simulated duration [s]")
    p.add_argument("--arena", default="kitchen", help="kitchen or warehouse")
    p.add_argument("--locomotion", default="legged", help="legged (trained Go2 policy) or ideal")
    p.add_argument("--video-fps", type=int, default=20)
    p.add_argument("--json", action="store_true", help="print one JSON object as the last stdout line")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from hclm_lerobot.sim import arx5_params as arx
    from hclm_lerobot.sim.scene import DualRobotScene, SceneConfig
    from hclm_lerobot.viz.video import VideoWriter, compose_frame
    from hclm_lerobot.wbc.locomotion import LocomotionConfig, make_locomotion

    scene = DualRobotScene(SceneConfig(arena=args.arena))
    scene.reset(((0.0, 0.0, 0.0), (0.0, 1.2, 0.0)))
    locos = [make_locomotion(scene, i, LocomotionConfig(mode=args.locomotion)) for i in (0, 1)]
    out_dir = args.output_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    video_path = out_dir / "demo.mp4"
    ticks = int(round(args.seconds / scene.config.control_dt_s))
    frame_every = max(1, round(1.0 / (args.video_fps * scene.config.control_dt_s)))
    start = time.perf_counter()
    with VideoWriter(video_path, fps=args.video_fps) as video:
        for k in tqdm(range(ticks), desc="hclm-demo", file=sys.stderr, disable=None):
            t = k * scene.config.control_dt_s
            for i, loco in enumerate(locos):
                loco.set_twist(np.array([0.3, 0.0, 0.25 * np.sin(0.5 * t + i)]) if t > 1.0 else np.zeros(3))
                swing = np.array([0.6 * np.sin(0.8 * t + i), 0.3 * np.sin(0.6 * t), 0.3 * np.sin(0.6 * t), 0.4 * np.sin(t), 0.5 * np.sin(0.7 * t), 0.8 * np.sin(t)])
                scene.set_arm_targets(i, arx.Q_NOMINAL + swing)
                scene.set_gripper(i, float(np.sin(t) > 0))
            scene.step()
            if k % frame_every == 0:
                video.append(compose_frame(scene.render_third_person(), [scene.render_wrist(0), scene.render_wrist(1)]))
    wall = time.perf_counter() - start
    result = {
        "video": str(video_path),
        "frames": video.frames,
        "sim_seconds": round(ticks * scene.config.control_dt_s, 3),
        "wall_seconds": round(wall, 2),
        "fallen": [scene.fallen(i) for i in (0, 1)],
        "distance_walked_m": [float(np.linalg.norm(scene.base_pose(i)[0][:2] - np.array([0.0, 1.2 * i]))) for i in (0, 1)],
    }
    scene.close()
    emit(result, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
