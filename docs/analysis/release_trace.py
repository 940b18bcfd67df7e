"""Tick-by-tick trace of the bottle around B's release in one policy-driven handover trial.

    python docs/analysis/release_trace.py POLICY SEED T0_S T1_S [nominal|arbitrary] [compliant|stiff]

Prints, at every policy step between ``T0_S`` and ``T1_S`` [s], the gripper commands and openings
[m], B's EE position, the bottle's position, its up-axis z component (1 = upright), its linear
[m/s] and angular [rad/s] velocity, and each contact of the bottle (other geom, distance [m] —
negative = penetration —, normal force [N]). Session 11 (the ``n_obs_steps`` 8 handover policy,
seed 1009, nominal, compliant chain): B releases the bottle 4 cm from the target with its palm
moving +x at ~0.1 m/s; the bottle leaves the fingers with 0.18 m/s and -1.8 rad/s of tip, falls
flat on table B within 0.5 s, sinks 1.6 cm into the table top and is thrown off at 3.8 m/s — the
first half is the policy's, the launch is MuJoCo's native collider (docs/RESULTS.md §3.10; tests/test_contact_physics.py).
"""

from __future__ import annotations

import sys

import mujoco
import numpy as np

from hclm_lerobot.envs.rollout import AsyncChunkPolicy, run_trial
from hclm_lerobot.tasks.scenario import up_axis
from hclm_lerobot.tasks.session import Session, SessionConfig
from hclm_lerobot.wbc.controller import WBCConfig


def main() -> None:
    policy, seed, t0, t1 = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
    orientation = sys.argv[5] if len(sys.argv) > 5 else "nominal"
    chain = sys.argv[6] if len(sys.argv) > 6 else "compliant"
    controller = AsyncChunkPolicy(policy)
    session = Session(SessionConfig(task="handover_kitchen", orientation=orientation, locomotion="legged",
                                    render_cameras=False, wbc=WBCConfig().with_closed_chain(chain)))
    m = session.scene.model
    bottle = m.body("bottle").id
    step = session.step

    def logged_step(pos, quat, gripper, *args, **kwargs):
        out = step(pos, quat, gripper, *args, **kwargs)
        t = session.time_s
        if t0 <= t <= t1:
            d = session.scene.data
            p, q = session.scene.prop_pose("bottle")
            v = session.scene.prop_velocity("bottle")
            contacts = []
            for k in range(d.ncon):
                c = d.contact[k]
                b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
                if bottle in (b1, b2):
                    f = np.zeros(6)
                    mujoco.mj_contactForce(m, d, k, f)
                    other = m.geom(c.geom2 if b1 == bottle else c.geom1).name
                    contacts.append((other, round(float(c.dist), 4), round(float(f[0]), 1)))
            openings = [round(session.scene.gripper_opening(i), 3) for i in range(2)]
            print(f"{t:6.2f} s  grip {np.round(gripper, 2).tolist()} open {openings}  B {np.round(session.scene.ee_pose(1)[0], 3).tolist()}"
                  f"  bottle {np.round(p, 3).tolist()} up {up_axis(q)[2]:.3f}  v {np.round(v[:3], 2).tolist()}"
                  f"  w {np.round(v[3:], 1).tolist()}  {contacts}")
        return out

    session.step = logged_step
    result = run_trial(session, controller, seed)
    print(f"seed {seed} {orientation} {chain}: success {result.success} ({result.reason})")
    controller.close()
    session.close()


if __name__ == "__main__":
    main()
