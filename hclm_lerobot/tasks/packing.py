"""Cooperative Packing (paper §IV): A lifts and holds a container mid-air, B inserts a bottle into it.

Nominal layout (before the global transform; A = robot1, B = robot2), metres:

* A at (0, 0) facing +x; table A at (0.95, 0) with the container on it, its handle (a vertical
  bar 0.11 m from the container's centre) towards A; A grasps it ``HANDLE_GRASP_DEPTH_M`` behind
  the EE site (3 cm inside the fingertips, which then stop 9 mm short of the container's wall);
* B at (0, 2.0) facing +x; table B at (0.95, 2.0) with the bottle 0.2 m before its centre;
* A lifts the container by its handle and holds it at P = (0.5, 1.0, 0.62) (tool +y), B picks the
  bottle, brings it over the container from the +y side (tool −y), lowers it in and lets go.

Randomisation (``nominal``): bases ±5 cm / ±0.1 rad, tables ±3 cm, props ±2 cm on their tables.
Success: the bottle's centre inside the container's inner box (in the container frame), the bottle
released by B, the container still held by A off the table (no drop), at the end of the script.
"""

from __future__ import annotations

import math

import numpy as np

from hclm_lerobot.geometry import quat_rotate
from hclm_lerobot.sim import arena as arena_lib
from hclm_lerobot.sim.scene import DualRobotScene
from hclm_lerobot.tasks.base import Layout, Orientation, Pose, ScriptedExpert, Segment, sample_transform
from hclm_lerobot.tasks.scenario import Scenario, tool_quat

TABLE_H = arena_lib.TABLE_HEIGHT_M
BOTTLE_Z = TABLE_H + arena_lib.BOTTLE_HALF_HEIGHT_M + 0.002
CONTAINER_Z = TABLE_H + arena_lib.CONTAINER_HALF_HEIGHT_M + 0.002
HANDLE_DZ = 0.01  # handle centre above the container centre
BOTTLE_GRASP_DZ = 0.055  # B holds the bottle's upper part
APPROACH_M = 0.12
TABLE_INSET_M = 0.2
HOLD_POINT = np.array([0.5, 1.0, 0.62])
# A's EE stops this far past the handle's axis [m], so the handle sits this far behind the EE site,
# towards the finger root: a policy that closes 1-2 cm short of the demonstrated pose still has the
# handle between the pads (with the handle at the EE site, 2 cm inside the fingertips, such closes put
# it at the tip's edge, and the squeeze pushes it out within 15-45 s: docs/RESULTS.md §2.4). Bounded
# by the wall: the fingertips end FINGERTIP_BEYOND_EE_M + depth past the handle's axis, the wall
# CONTAINER_HANDLE_OFFSET_M - CONTAINER_HALF_INNER_M - CONTAINER_WALL_M = 3.9 cm.
HANDLE_GRASP_DEPTH_M = 0.01
RIM_CLEARANCE_M = 0.06  # bottle bottom above the rim while moving over the container


class CooperativePacking(Scenario):
    name = "packing"
    arena = "kitchen"
    env_state_props = ("bottle", "container")
    time_limit_s = 45.0

    def sample_layout(self, rng: np.random.Generator, orientation: Orientation) -> Layout:
        g = sample_transform(rng, orientation)
        j = lambda s, n=2: rng.uniform(-s, s, size=n)  # noqa: E731
        a = np.array([0.0, 0.0]) + j(0.05)
        b = np.array([0.0, 2.0]) + j(0.05)
        ta = np.array([0.95, 0.0]) + j(0.03)
        tb = np.array([0.95, 2.0]) + j(0.03)
        container = np.array([ta[0] - 0.1, ta[1], CONTAINER_Z]) + np.array([*j(0.02), 0.0])
        bottle = np.array([tb[0] - TABLE_INSET_M, tb[1], BOTTLE_Z]) + np.array([*j(0.02), 0.0])
        base = (
            (*g.point(a).tolist(), g.yaw(float(rng.uniform(-0.1, 0.1)))),
            (*g.point(b).tolist(), g.yaw(float(rng.uniform(-0.1, 0.1)))),
        )
        tables = {"table_a": (*g.point(ta).tolist(), g.yaw(0.0)), "table_b": (*g.point(tb).tolist(), g.yaw(0.0))}
        props = {
            "container": Pose(g.point(container), g.quat(np.array([1.0, 0, 0, 0]))),
            "bottle": Pose(g.point(bottle), g.quat(np.array([1.0, 0, 0, 0]))),
        }
        return Layout(g, base, tables, props, {"hold": g.point(HOLD_POINT)})  # type: ignore[arg-type]

    def make_expert(self, layout: Layout, time_scale: float = 1.0) -> ScriptedExpert:
        g = layout.transform
        x_dir = g.direction(np.array([1.0, 0.0, 0.0]))
        y_dir = g.direction(np.array([0.0, 1.0, 0.0]))
        z = np.array([0.0, 0.0, 1.0])
        hold = layout.targets["hold"]
        q_pick, q_a_hold, q_b_insert = tool_quat(g.yaw(0.0)), tool_quat(g.yaw(math.pi / 2)), tool_quat(g.yaw(-math.pi / 2))
        off = arena_lib.CONTAINER_HANDLE_OFFSET_M

        def handle(ctx) -> np.ndarray:
            c = ctx.props["container"]
            return c.pos + quat_rotate(c.quat, np.array([-off, 0.0, HANDLE_DZ]))

        def a_pick(back: float):
            return lambda ctx: Pose(handle(ctx) + (HANDLE_GRASP_DEPTH_M - back) * x_dir, q_pick)

        def b_pick(back: float, dz: float = 0.0):
            return lambda ctx: Pose(ctx.props["bottle"].pos + (BOTTLE_GRASP_DZ + dz) * z - back * x_dir, q_pick)

        a_hold = Pose(hold, q_a_hold)

        def over_container(dz: float):
            def f(ctx) -> Pose:
                c = ctx.props["container"]
                top = c.pos[2] + arena_lib.CONTAINER_HALF_HEIGHT_M
                bottle_centre_z = top + arena_lib.BOTTLE_HALF_HEIGHT_M + RIM_CLEARANCE_M + dz
                return Pose(np.array([c.pos[0], c.pos[1], bottle_centre_z + BOTTLE_GRASP_DZ]), q_b_insert)

            return f

        def with_prev(i: int, pose_fn):
            def f(ctx):
                out = [ctx.prev[0], ctx.prev[1]]
                out[i] = pose_fn(ctx)
                return tuple(out)

            return f

        # Lower the bottle until its bottom is 8 cm below the rim (5 cm above the container floor).
        drop_depth = -(RIM_CLEARANCE_M + 0.08)
        open_, closed = 0.0, 1.0
        segs = [
            Segment("A_pregrasp", 3.0, lambda c: (a_pick(APPROACH_M)(c), b_pick(APPROACH_M, 0.05)(c)), (open_, open_), settle_tol_m=0.015),
            Segment("A_grasp", 1.5, lambda c: (a_pick(0.0)(c), b_pick(APPROACH_M)(c)), (open_, open_), settle_tol_m=0.012),
            Segment("A_close", 0.8, with_prev(1, b_pick(0.0)), (closed, open_)),
            Segment("A_lift_B_close", 1.0, lambda c: (Pose(c.prev[0].pos + 0.1 * z, c.prev[0].quat), c.prev[1]), (closed, closed)),
            Segment("B_lift", 1.0, lambda c: (c.prev[0], Pose(c.prev[1].pos + 0.12 * z, c.prev[1].quat)), (closed, closed)),
            Segment("A_to_hold", 4.0, lambda c: (a_hold, Pose(c.prev[1].pos - 0.3 * x_dir + 0.1 * z, q_b_insert)), (closed, closed), hold_s=0.5),
            Segment("B_over", 3.0, lambda c: (a_hold, over_container(0.0)(c)), (closed, closed), track=True, settle_tol_m=0.015),
            Segment("B_lower", 1.5, lambda c: (a_hold, over_container(drop_depth)(c)), (closed, closed), track=True, settle_tol_m=0.015),
            Segment("B_release", 0.6, lambda c: c.prev, (closed, open_)),
            Segment("B_retreat", 1.5, lambda c: (c.prev[0], Pose(c.prev[1].pos + 0.12 * z + 0.1 * y_dir, c.prev[1].quat)), (closed, open_), hold_s=0.5),
        ]
        return ScriptedExpert(segs, time_scale=time_scale)

    def success(self, scene: DualRobotScene, layout: Layout, expert_finished: bool) -> bool:
        if not expert_finished:
            return False
        bottle, _ = scene.prop_pose("bottle")
        c_pos, c_quat = scene.prop_pose("container")
        from hclm_lerobot.geometry import quat_conj

        local = quat_rotate(quat_conj(c_quat), bottle - c_pos)
        inner = arena_lib.CONTAINER_HALF_INNER_M
        inside = abs(local[0]) < inner and abs(local[1]) < inner and local[2] < arena_lib.CONTAINER_HALF_HEIGHT_M + 0.05
        container_held = c_pos[2] > TABLE_H + 0.15 and 0.003 < scene.gripper_opening(0) < 0.035
        released = scene.gripper_opening(1) > 0.03
        return bool(inside and container_held and released)
