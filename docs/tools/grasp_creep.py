"""How fast packing's held container creeps out of A's grip: the expert until A holds it at P, then a hold.

    python docs/tools/grasp_creep.py [--locomotion legged] [--seed 3] [--hold-s 30] [--jitter-m 0.002]
        [--finger-solmix W] [--finger-solref TAU] [--finger-solimp D0,DWIDTH] [--finger-condim N]
        [--noslip N] [--old-handle]

During the hold A's target is the expert's last one plus, with ``--jitter-m``, white noise of that
standard deviation per 50 ms step (a diffusion policy's hold jitters like this); B keeps its bottle.
Prints one JSON line: the handle's drift in A's gripper frame [m] (x along the pads, y the squeeze
axis, z along the handle), the mean drift rate [mm/s] and the outcome. The ``--finger-*`` options
change the finger pads' contact parameters (with ``--finger-solmix`` large their solref/solimp win
the mix), ``--noslip`` MuJoCo's noslip iterations, ``--old-handle`` restores the handle contact of
before session 16 (default solref/solimp, equal mix weight). docs/RESULTS.md §3.13.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--locomotion", default="legged")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--hold-s", type=float, default=30.0)
    p.add_argument("--jitter-m", type=float, default=0.0)
    p.add_argument("--finger-solmix", type=float)
    p.add_argument("--finger-solref", type=float, help="time constant [s]")
    p.add_argument("--finger-solimp", help="d0,dwidth")
    p.add_argument("--finger-condim", type=int)
    p.add_argument("--noslip", type=int, default=0)
    p.add_argument("--old-handle", action="store_true")
    args = p.parse_args()

    from hclm_lerobot.tasks.session import Session, SessionConfig

    s = Session(SessionConfig(task="packing", orientation="nominal", seed=args.seed, locomotion=args.locomotion, render_cameras=False))
    m, d = s.scene.model, s.scene.data
    m.opt.noslip_iterations = args.noslip
    for robot in s.scene.robots:
        for g in range(m.ngeom):
            if m.geom_bodyid[g] not in robot.finger_bodies:
                continue
            if args.finger_solmix is not None:
                m.geom_solmix[g] = args.finger_solmix
            if args.finger_solref is not None:
                m.geom_solref[g][0] = args.finger_solref
            if args.finger_solimp:
                m.geom_solimp[g][:2] = [float(v) for v in args.finger_solimp.split(",")]
            if args.finger_condim is not None:
                m.geom_condim[g] = args.finger_condim
    if args.old_handle:
        g = m.geom("container_handle").id
        m.geom_solref[g], m.geom_solmix[g] = (0.02, 1.0), 1.0
        m.geom_solimp[g][:3] = (0.9, 0.95, 0.001)
    s.reset(args.seed)
    handle, gripper = m.geom("container_handle").id, s.scene.robots[0].gripper_body

    def handle_in_gripper() -> np.ndarray:
        R, pg = d.xmat[gripper].reshape(3, 3), d.xpos[gripper]
        return R.T @ (d.geom_xpos[handle] - pg)

    while s.expert.segment.name != "B_over":
        act = s.expert_action()
        s.step(act.pos, act.quat, act.gripper)
    h0, t0, start = handle_in_gripper(), s.time_s, time.perf_counter()
    rng = np.random.default_rng(0)
    while s.time_s < t0 + args.hold_s and not s.outcome.done:
        pos = act.pos.copy()
        if args.jitter_m:
            pos[0] += rng.normal(0.0, args.jitter_m, 3)
        s.step(pos, act.quat, act.gripper)
    drift = handle_in_gripper() - h0
    held_s = s.time_s - t0
    print(json.dumps({
        "locomotion": args.locomotion, "seed": args.seed, "jitter_m": args.jitter_m, "noslip": args.noslip,
        "finger_solmix": args.finger_solmix, "finger_solref": args.finger_solref, "finger_solimp": args.finger_solimp,
        "finger_condim": args.finger_condim, "old_handle": args.old_handle, "hold_s": round(held_s, 2),
        "drift_m": np.round(drift, 4).tolist(), "rate_mm_s": round(1000 * float(np.linalg.norm(drift)) / max(held_s, 1e-9), 3),
        "still_grasped": bool(s.scene.grasping(0, "container")), "outcome": s.outcome.reason, "wall_s": round(time.perf_counter() - start, 1),
    }))
    s.close()


if __name__ == "__main__":
    main()
