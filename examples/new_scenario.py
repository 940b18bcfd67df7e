"""A new cooperative scenario in a few dozen lines: both robots lift a rod off a table and hold it up.

A scenario (:class:`~hclm_lerobot.tasks.scenario.Scenario`) says four things:

* ``sample_layout``: where robots, tables and props start, from a seeded RNG (``nominal``
  jitter, and with ``arbitrary`` one global planar transform ``g`` applied to everything);
* ``make_expert``: the scripted expert, a list of :class:`~hclm_lerobot.tasks.base.Segment`
  (minimum-jerk moves of both EE targets, gripper commands, ``shared`` = the prop both hold,
  which turns the cooperative admittance on);
* ``success``: the goal test (falls, drops and collisions are judged by the base class);
* ``env_state_props``: the props whose poses the policy observes.

Registered by name in :data:`hclm_lerobot.tasks.registry.SCENARIOS`, it works everywhere a task
name does: ``Session``, the recorder, the evaluation and the LeRobot plugins (in this process).

Run:
    python examples/new_scenario.py                     # the expert on the legs, seed 0 (about a minute)
    python examples/new_scenario.py --orientation arbitrary --seed 4
    python examples/new_scenario.py --tiny              # ideal locomotion (kinematic bases), what the test runs

The last stdout line is one JSON object: the episode's outcome and the rod's final height.
"""

from __future__ import annotations

import argparse
import json
import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from hclm_lerobot.sim import arena
from hclm_lerobot.tasks.base import Layout, Orientation, Pose, ScriptedExpert, Segment, sample_transform
from hclm_lerobot.tasks.registry import SCENARIOS
from hclm_lerobot.tasks.scenario import Scenario, tool_quat
from hclm_lerobot.tasks.session import Session, SessionConfig, run_expert_episode

ROD_Z = arena.TABLE_HEIGHT_M + arena.ROD_RADIUS_M + 0.002  # the rod's centre, lying on the table [m]
INSET_M = 0.025  # each EE grasps this far inside its end of the rod [m]
LIFT_M = 0.25  # how high the rod is raised [m]


class RodLift(Scenario):
    """Robots at (-1, 0) and (1, 0) face each other across a table; they grasp the rod's ends,
    raise it by ``LIFT_M`` and hold it. Success: rod at least 0.8 ``LIFT_M`` up, within 10 degrees
    of level, in both grippers, once the script has finished."""

    name, arena, time_limit_s = "rod_lift", "warehouse", 25.0
    env_state_props = ("rod",)

    def sample_layout(self, rng: np.random.Generator, orientation: Orientation) -> Layout:
        g = sample_transform(rng, orientation)  # identity for nominal
        table = rng.uniform(-0.03, 0.03, size=2)
        a, b = np.array([-1.0, 0.0]) + rng.uniform(-0.05, 0.05, 2), np.array([1.0, 0.0]) + rng.uniform(-0.05, 0.05, 2)
        bases = ((*g.point(a), g.yaw(0.0)), (*g.point(b), g.yaw(math.pi)))
        rod = Pose(g.point(np.array([*table, ROD_Z])), g.quat(np.array([1.0, 0.0, 0.0, 0.0])))
        return Layout(g, bases, {"table_a": (*g.point(table), g.yaw(0.0))}, {"rod": rod})

    def make_expert(self, layout: Layout, time_scale: float = 1.0) -> ScriptedExpert:
        g = layout.transform
        along = g.direction(np.array([1.0, 0.0, 0.0]))  # the rod's axis, from robot A towards robot B
        up = np.array([0.0, 0.0, 1.0])
        quats = (tool_quat(g.yaw(0.0)), tool_quat(g.yaw(math.pi)))  # tools along the rod, pointing at each other

        def ends(ctx, back_m: float) -> tuple[Pose, Pose]:  # grasp poses `back_m` outside the rod's ends
            c, r = ctx.props["rod"].pos, arena.ROD_HALF_LENGTH_M - INSET_M + back_m
            return Pose(c - r * along, quats[0]), Pose(c + r * along, quats[1])

        def raised(ctx) -> tuple[Pose, Pose]:
            return tuple(Pose(p.pos + LIFT_M * up, p.quat) for p in ctx.prev)

        open_, closed = (0.0, 0.0), (1.0, 1.0)
        return ScriptedExpert([
            Segment("pregrasp", 3.0, lambda c: ends(c, 0.12), open_, settle_tol_m=0.015),
            Segment("grasp", 1.5, lambda c: ends(c, 0.0), open_, settle_tol_m=0.012),
            Segment("close", 0.8, lambda c: c.prev, closed, shared="rod"),
            Segment("lift", 2.0, raised, closed, shared="rod"),
            Segment("hold", 1.5, lambda c: c.prev, closed, shared="rod"),
        ], time_scale=time_scale)

    def success(self, scene, layout: Layout, expert_finished: bool) -> bool:
        pos, quat = scene.prop_pose("rod")
        axis_z = 2.0 * (quat[1] * quat[3] - quat[0] * quat[2])  # z of the rod's x axis (w, x, y, z)
        held = all(0.005 < scene.gripper_opening(i) < 0.035 for i in range(2))
        return bool(expert_finished and pos[2] > ROD_Z + 0.8 * LIFT_M and abs(axis_z) < math.sin(math.radians(10)) and held)


SCENARIOS["rod_lift"] = RodLift  # now "rod_lift" is a task name like "carrying"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--orientation", default="nominal", help="nominal or arbitrary")
    p.add_argument("--locomotion", default="legged", help="legged (walking policy) or ideal (kinematic bases)")
    p.add_argument("--tiny", action="store_true", help="ideal locomotion (for tests)")
    args = p.parse_args()
    locomotion = "ideal" if args.tiny else args.locomotion

    session = Session(SessionConfig(task="rod_lift", orientation=args.orientation, locomotion=locomotion, render_cameras=False))
    outcome = run_expert_episode(session, args.seed)  # reset(seed), then expert_action() -> step() until done
    rod_z = float(session.scene.prop_pose("rod")[0][2])
    result = {
        "task": session.scenario.name,
        "seed": args.seed,
        "orientation": args.orientation,
        "locomotion": locomotion,
        "success": bool(outcome.success),
        "failure": outcome.reason,
        "sim_seconds": round(session.time_s, 2),
        "rod_lifted_m": round(rod_z - ROD_Z, 3),
        "env_state_dim": session.scenario.env_state_dim,
    }
    session.close()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
