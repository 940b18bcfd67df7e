"""Where the container's handle sits in robot A's gripper when A's gripper is first commanded closed (packing).

    python docs/tools/grasp_depth_at_close.py --policy POLICY|expert --orientation nominal --seeds 1000-1019 [--json]

Runs each seeded legged trial until one second after A's first close command and prints the handle
axis's position in A's gripper frame at the command, ``R_gᵀ (p_handle − p_g)`` [m]: x along the
fingers (the EE site is at x = ``EE_IN_GRIPPER_X_M`` = 0.105, the fingertips 2 cm further, the
finger root at 0.05), y along the squeeze, z up. The expert closes at ``EE_IN_GRIPPER_X_M −
HANDLE_GRASP_DEPTH_M``; a policy's spread around that is what this measures (docs/RESULTS.md §3.13).
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = (int(x) for x in text.split("-"))
        return list(range(a, b + 1))
    return [int(x) for x in text.split(",")]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="a pretrained_model directory, or 'expert'")
    p.add_argument("--orientation", default="nominal")
    p.add_argument("--seeds", default="1000-1019", help="'A-B' (inclusive) or 'a,b,c'")
    p.add_argument("--json", action="store_true", help="print the per-seed list as JSON (last line)")
    args = p.parse_args()

    from hclm_lerobot.envs.rollout import AsyncChunkPolicy, ExpertController
    from hclm_lerobot.tasks.session import Session, SessionConfig

    seeds = _seeds(args.seeds)
    controller = ExpertController() if args.policy == "expert" else AsyncChunkPolicy(args.policy)
    s = Session(SessionConfig(task="packing", orientation=args.orientation, seed=seeds[0], locomotion="legged", render_cameras=False))
    m, d = s.scene.model, s.scene.data
    handle, gripper = m.geom("container_handle").id, s.scene.robots[0].gripper_body
    rows = []
    try:
        for seed in seeds:
            s.reset(seed)
            controller.begin(s, seed)
            step, t_close, rel = 0, None, None
            while not s.outcome.done:
                targets = controller.act(s, step, s.observe(render=False))
                s.step(targets.pos, targets.quat, targets.gripper)
                step += 1
                if t_close is None and targets.gripper[0] > 0.5:
                    R, pg = d.xmat[gripper].reshape(3, 3), d.xpos[gripper]
                    t_close, rel = s.time_s, R.T @ (d.geom_xpos[handle] - pg)
                if t_close is not None and s.time_s > t_close + 1.0:
                    break
            row = {"seed": seed, "t_close_s": None if t_close is None else round(t_close, 2),
                   "handle_in_gripper_m": None if rel is None else np.round(rel, 4).tolist()}
            rows.append(row)
            print(row, flush=True)
    finally:
        controller.close()
        s.close()
    x = np.array([r["handle_in_gripper_m"][0] for r in rows if r["handle_in_gripper_m"] is not None])
    if len(x):
        print(f"handle x at the close: median {np.median(x):.4f} m, mean {x.mean():.4f}, std {x.std():.4f}, "
              f"min {x.min():.4f}, max {x.max():.4f} (fingertips at 0.125; n = {len(x)})")
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
