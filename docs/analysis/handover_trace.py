"""Trace of one policy-driven handover trial: where each robot's EE is while the trial stalls.

    python docs/analysis/handover_trace.py POLICY SEED [nominal|arbitrary] [compliant|stiff] [every_s]

Prints, every ``every_s`` seconds (default 2), the gripper commands, both EE positions [m] (world),
each EE's distance to its commanded target, robot A's distance to the handover point M and robot
B's to the bottle. Session 10 (wide handover_kitchen policy, seed 1010, nominal, stiff chain:
a timeout): A lifts the bottle at 10–14 s and then hovers near the pick for ~14 s before carrying
it to M; it arrives 8 cm short of M (x) and then creeps along +x as the demonstrations do
*while B approaches*, but B stays at its standby pose until the time limit — the two robots' parts
of the joint policy disagree about the phase.
"""

from __future__ import annotations

import sys

import numpy as np

from hclm_lerobot.envs.rollout import AsyncChunkPolicy, run_trial
from hclm_lerobot.tasks.session import Session, SessionConfig
from hclm_lerobot.wbc.controller import WBCConfig


def main() -> None:
    policy, seed = sys.argv[1], int(sys.argv[2])
    orientation = sys.argv[3] if len(sys.argv) > 3 else "nominal"
    chain = sys.argv[4] if len(sys.argv) > 4 else "compliant"
    every_s = float(sys.argv[5]) if len(sys.argv) > 5 else 2.0
    controller = AsyncChunkPolicy(policy)
    session = Session(SessionConfig(task="handover_kitchen", orientation=orientation, locomotion="legged",
                                    render_cameras=False, wbc=WBCConfig().with_closed_chain(chain)))
    rows = []
    step = session.step

    def logged_step(pos, quat, gripper, *args, **kwargs):
        out = step(pos, quat, gripper, *args, **kwargs)
        ee = np.stack([session.scene.ee_pose(i)[0] for i in range(2)])
        rows.append((session.time_s, np.asarray(gripper, float).copy(), ee, np.asarray(pos, float).copy(),
                     session.scene.prop_pose("bottle")[0].copy()))
        return out

    session.step = logged_step
    result = run_trial(session, controller, seed)
    m = np.asarray(session.layout.targets["handover"])
    print(f"seed {seed} {orientation} {chain}: success {result.success} ({result.reason}); M = {np.round(m, 3).tolist()}")
    next_t = 0.0
    for t, grip, ee, target, bottle in rows:
        if t + 1e-9 < next_t:
            continue
        next_t = t + every_s
        err = np.linalg.norm(target - ee, axis=1)
        print(f"{t:5.1f} s  grip {grip.round(0).tolist()}  A {np.round(ee[0], 3).tolist()} (target {err[0]:.3f})"
              f"  B {np.round(ee[1], 3).tolist()} (target {err[1]:.3f})  |A-M| {np.linalg.norm(ee[0] - m):.3f}"
              f"  |B-bottle| {np.linalg.norm(ee[1] - bottle):.3f}")
    controller.close()
    session.close()


if __name__ == "__main__":
    main()
