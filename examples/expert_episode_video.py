"""One scripted-expert episode of a cooperative task, written to an mp4.

A :class:`~hclm_lerobot.tasks.session.Session` holds the scene, the whole-body controller and the
scenario. Each 50 ms step asks the scenario's scripted expert for the next pair of EE waypoints
(``session.expert_action()``), applies it (``session.step``) and renders a third-person view with
both wrist fisheye views beside it (:func:`~hclm_lerobot.viz.video.compose_frame`).

Run:
    python examples/expert_episode_video.py                          # full handover, a few minutes on a CPU
    python examples/expert_episode_video.py --task carrying --seed 3 --out outputs/carrying.mp4
    python examples/expert_episode_video.py --tiny                   # 2 s of the episode, what the test runs

The last stdout line is one JSON object: the video's path and frame count (read back from the
file), the episode's outcome and its simulated length.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import imageio.v3 as iio

from hclm_lerobot.tasks.session import Session, SessionConfig
from hclm_lerobot.viz.video import VideoWriter, compose_frame

POLICY_HZ = 20


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="handover_kitchen", help="handover_kitchen, handover_warehouse, carrying or packing")
    p.add_argument("--seed", type=int, default=0, help="layout seed")
    p.add_argument("--out", type=Path, default=Path("outputs/examples/expert_episode.mp4"))
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many 20 Hz steps (default: the whole episode)")
    p.add_argument("--every", type=int, default=1, help="write every k-th step to the video")
    p.add_argument("--tiny", action="store_true", help="40 steps (2 s), every 4th one filmed, 64 px wrist views (for tests)")
    args = p.parse_args()
    max_steps, every, camera_px = (40, 4, 64) if args.tiny else (args.max_steps, args.every, 128)

    session = Session(SessionConfig(task=args.task, seed=args.seed, camera_height=camera_px, camera_width=camera_px))
    session.reset(args.seed)
    wall = time.perf_counter()
    step = 0
    with VideoWriter(args.out, fps=max(1, round(POLICY_HZ / every))) as video:
        while not session.outcome.done and (max_steps is None or step < max_steps):
            action = session.expert_action()  # world-frame EE poses + gripper commands of both robots
            session.step(action.pos, action.quat, action.gripper)
            if step % every == 0:
                obs = session.observe(render=True)  # renders the two wrist cameras
                video.append(compose_frame(session.scene.render_third_person(), list(obs.images)))
            step += 1
    wall = time.perf_counter() - wall
    frames = iio.imread(args.out, plugin="pyav")  # read back: (n, h, w, 3)
    result = {
        "task": args.task,
        "seed": args.seed,
        "video": str(args.out),
        "frames": int(frames.shape[0]),
        "frame_hw": list(frames.shape[1:3]),
        "steps": step,
        "sim_seconds": round(session.time_s, 2),
        "wall_seconds": round(wall, 1),
        "done": bool(session.outcome.done),
        "success": bool(session.outcome.success),
        "failure": session.outcome.reason,
        "expert_segment": session.expert.segment.name,
    }
    session.close()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
