"""Cooperative Carrying (paper §IV): both robots grasp the ends of a rigid rod and carry it to a goal.

Nominal layout (before the global transform), metres:

* table A at (0, 0); the rod (0.9 m) lies on it along x, its ends overhanging the table by 0.2 m;
* A = robot1 at (−1.0, 0) facing +x, B = robot2 at (1.0, 0) facing −x; each grasps the rod 2.5 cm
  from its end (tool along the rod, fingers closing horizontally);
* both lift the rod by 0.15 m and walk sideways (+y) 1.2 m, carrying it to the goal region
  (a disc of radius 0.15 m around (0, 1.2)), and hold it there.

While both hold the rod the cooperative admittance is active (the rod is the shared object).
Randomisation (``nominal``): bases ±5 cm / ±0.1 rad, table ±3 cm, rod ±2 cm along its axis.
Success: the rod's centre inside the goal disc, still held by both grippers (its centre above the
table height), at the end of the expert's script.
"""

from __future__ import annotations

import math

import numpy as np

from hclm_lerobot.sim import arena as arena_lib
from hclm_lerobot.sim.scene import DualRobotScene
from hclm_lerobot.tasks.base import Layout, Orientation, Pose, ScriptedExpert, Segment, sample_transform
from hclm_lerobot.tasks.scenario import Scenario, tool_quat

ROD_Z = arena_lib.TABLE_HEIGHT_M + arena_lib.ROD_RADIUS_M + 0.002
GRASP_INSET_M = 0.025  # EE this far inside the rod's nominal half-length: the end cap (r) stays 1.7 cm clear of the palm
APPROACH_M = 0.12
LIFT_M = 0.15
GOAL_OFFSET = np.array([0.0, 1.2, 0.0])
GOAL_RADIUS_M = 0.15


class CooperativeCarrying(Scenario):
    name = "carrying"
    arena = "warehouse"
    env_state_props = ("rod",)
    # Where the rod must go: nothing in the rod's or the EEs' poses says it (a canonical frame
    # follows robot 1's random start, so the goal moves by ~10 cm in it from episode to episode).
    env_state_targets = ("goal",)
    time_limit_s = 40.0

    def sample_layout(self, rng: np.random.Generator, orientation: Orientation) -> Layout:
        g = sample_transform(rng, orientation)
        j = lambda s, n=2: rng.uniform(-s, s, size=n)  # noqa: E731
        table = np.array([0.0, 0.0]) + j(0.03)
        a = np.array([-1.0, 0.0]) + j(0.05)
        b = np.array([1.0, 0.0]) + j(0.05)
        rod = np.array([table[0] + float(rng.uniform(-0.02, 0.02)), table[1], ROD_Z])
        base = (
            (*g.point(a).tolist(), g.yaw(float(rng.uniform(-0.1, 0.1)))),
            (*g.point(b).tolist(), g.yaw(math.pi + float(rng.uniform(-0.1, 0.1)))),
        )
        tables = {"table_a": (*g.point(table).tolist(), g.yaw(0.0))}
        props = {"rod": Pose(g.point(rod), g.quat(np.array([1.0, 0, 0, 0])))}
        targets = {"goal": g.point(np.array([table[0], table[1], ROD_Z]) + GOAL_OFFSET)}
        return Layout(g, base, tables, props, targets)  # type: ignore[arg-type]

    def make_expert(self, layout: Layout, time_scale: float = 1.0) -> ScriptedExpert:
        g = layout.transform
        x_dir = g.direction(np.array([1.0, 0.0, 0.0]))
        z = np.array([0.0, 0.0, 1.0])
        half = arena_lib.ROD_HALF_LENGTH_M
        qa, qb = tool_quat(g.yaw(0.0)), tool_quat(g.yaw(math.pi))
        goal = layout.targets["goal"]

        def rod_axis(ctx) -> np.ndarray:
            from hclm_lerobot.geometry import quat_rotate

            return quat_rotate(ctx.props["rod"].quat, np.array([1.0, 0.0, 0.0]))

        def grasp(ctx, back: float, dz: float = 0.0) -> tuple[Pose, Pose]:
            c, ax = ctx.props["rod"].pos, rod_axis(ctx)
            if float(ax @ x_dir) < 0:
                ax = -ax
            pa = c - (half - GRASP_INSET_M) * ax - back * x_dir + dz * z
            pb = c + (half - GRASP_INSET_M) * ax + back * x_dir + dz * z
            return Pose(pa, qa), Pose(pb, qb)

        def shifted(ctx, offset: np.ndarray) -> tuple[Pose, Pose]:
            return tuple(Pose(p.pos + offset, p.quat) for p in ctx.prev)  # type: ignore[return-value]

        def carry(ctx) -> tuple[Pose, Pose]:
            centre = 0.5 * (ctx.prev[0].pos + ctx.prev[1].pos)
            offset = np.array([goal[0] - centre[0], goal[1] - centre[1], 0.0])
            return shifted(ctx, offset)

        open_, closed = 0.0, 1.0
        segs = [
            Segment("pregrasp", 3.0, lambda c: grasp(c, APPROACH_M), (open_, open_), settle_tol_m=0.015),
            Segment("grasp", 1.5, lambda c: grasp(c, 0.0), (open_, open_), settle_tol_m=0.012),
            Segment("close", 0.8, lambda c: c.prev, (closed, closed), shared="rod"),
            Segment("lift", 1.5, lambda c: shifted(c, LIFT_M * z), (closed, closed), shared="rod"),
            Segment("carry", 7.0, carry, (closed, closed), shared="rod", hold_s=0.5),
            Segment("hold", 1.0, lambda c: c.prev, (closed, closed), shared="rod"),
        ]
        return ScriptedExpert(segs, time_scale=time_scale)

    def success(self, scene: DualRobotScene, layout: Layout, expert_finished: bool) -> bool:
        if not expert_finished:
            return False
        pos, _ = scene.prop_pose("rod")
        goal = layout.targets["goal"]
        inside = float(np.linalg.norm(pos[:2] - goal[:2])) < GOAL_RADIUS_M
        held = pos[2] > arena_lib.TABLE_HEIGHT_M + 0.05 and all(0.005 < scene.gripper_opening(i) < 0.035 for i in range(2))
        return bool(inside and held)
