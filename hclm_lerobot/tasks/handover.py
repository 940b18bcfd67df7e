"""Dynamic Handover (paper §IV): A picks a bottle, hands it to B mid-air while both move, B places it.

Nominal layout (before the global transform; A = robot1, B = robot2), metres:

* A at (0, 0) facing +x; table A at (0.95, 0); the bottle stands on it 0.2 m before its centre.
* B at (0.5, 2.5) facing −y; table B at (1.6, 1.9) with the target 0.2 m before its centre
  (unmarked; ``SessionConfig.target_mark`` shows it with the arena's yellow disc, an ablation).
* Handover point M = (0.5, 1.0, 0.70): A brings the bottle there (tool +y, grasping the lower
  part), and keeps moving it along +x during the exchange; B grasps the upper part from the +y side
  (tool −y), A lets go and retreats, B turns and places the bottle upright at the target.

Randomisation (``nominal``): bases ±5 cm and ±0.1 rad, tables ±3 cm, bottle ±2 cm on its table.
Success: the bottle stands upright (tilt < 15°) with its centre within 6 cm of the target, resting
on table B (height within 2 cm, speed < 5 cm/s), released by both grippers.
"""

from __future__ import annotations

import math

import numpy as np

from hclm_lerobot.sim import arena as arena_lib
from hclm_lerobot.sim.scene import DualRobotScene
from hclm_lerobot.tasks.base import Layout, Orientation, Pose, ScriptedExpert, Segment, sample_transform
from hclm_lerobot.tasks.scenario import Scenario, tool_quat, up_axis

BOTTLE_Z = arena_lib.TABLE_HEIGHT_M + arena_lib.BOTTLE_HALF_HEIGHT_M + 0.002
GRASP_LOW_DZ = 0.0  # A grasps at the bottle's centre of mass
GRASP_HIGH_DZ = 0.055  # B grasps its upper part
APPROACH_M = 0.12
TABLE_INSET_M = 0.2  # bottle and target this far from their round table's centre (8 cm from the edge)
HANDOVER_POINT = np.array([0.5, 1.0, 0.72])
HANDOVER_DRIFT_M = 0.12  # M moves this far along +x while the bottle changes hands
SUCCESS_RADIUS_M = 0.06
SUCCESS_TILT_RAD = math.radians(15.0)


class DynamicHandover(Scenario):
    env_state_props = ("bottle",)
    # Where B must place the bottle: table B's ±3 cm jitter and robot 1's ±5 cm start move it by up
    # to ~8 cm in the canonical frame, more than the 6 cm success radius; with SessionConfig.target_mark
    # the arena's target mark on table B shows it to the wrist cameras.
    env_state_targets = ("place",)
    marked_target = "place"
    time_limit_s = 40.0

    def __init__(self, arena: str = "kitchen") -> None:
        self.arena = arena
        self.name = f"handover_{arena}"

    def sample_layout(self, rng: np.random.Generator, orientation: Orientation) -> Layout:
        g = sample_transform(rng, orientation)
        j = lambda s, n=2: rng.uniform(-s, s, size=n)  # noqa: E731
        a = np.array([0.0, 0.0]) + j(0.05)
        b = np.array([0.5, 2.5]) + j(0.05)
        ta = np.array([0.95, 0.0]) + j(0.03)
        tb = np.array([1.6, 1.9]) + j(0.03)
        bottle = np.array([ta[0] - TABLE_INSET_M, ta[1], BOTTLE_Z]) + np.array([*j(0.02), 0.0])
        target = np.array([tb[0] - TABLE_INSET_M, tb[1], BOTTLE_Z])
        base = (
            (*g.point(a).tolist(), g.yaw(float(rng.uniform(-0.1, 0.1)))),
            (*g.point(b).tolist(), g.yaw(-math.pi / 2 + float(rng.uniform(-0.1, 0.1)))),
        )
        tables = {"table_a": (*g.point(ta).tolist(), g.yaw(0.0)), "table_b": (*g.point(tb).tolist(), g.yaw(0.0))}
        props = {"bottle": Pose(g.point(bottle), g.quat(np.array([1.0, 0, 0, 0])))}
        targets = {"place": g.point(target), "handover": g.point(HANDOVER_POINT)}
        return Layout(g, base, tables, props, targets)  # type: ignore[arg-type]

    def make_expert(self, layout: Layout, time_scale: float = 1.0) -> ScriptedExpert:
        g = layout.transform
        yaw_a_pick, yaw_a_hand, yaw_b_hand, yaw_b_place = g.yaw(0.0), g.yaw(math.pi / 2), g.yaw(-math.pi / 2), g.yaw(0.0)
        x_dir = g.direction(np.array([1.0, 0.0, 0.0]))
        y_dir = g.direction(np.array([0.0, 1.0, 0.0]))
        z = np.array([0.0, 0.0, 1.0])
        m0 = layout.targets["handover"]
        place = layout.targets["place"]

        def bottle(ctx) -> np.ndarray:
            return ctx.props["bottle"].pos

        def hold(i):
            return lambda ctx: ctx.prev[i]

        def a_pick(offset_back: float, dz: float):
            return lambda ctx: Pose(bottle(ctx) - offset_back * x_dir + (GRASP_LOW_DZ + dz) * z, tool_quat(yaw_a_pick))

        def a_at_m(drift: float):
            return Pose(m0 + drift * x_dir + (GRASP_LOW_DZ) * z, tool_quat(yaw_a_hand))

        def b_at_bottle(offset: float, dz: float = 0.0):
            return lambda ctx: Pose(bottle(ctx) + offset * y_dir + (GRASP_HIGH_DZ + dz) * z, tool_quat(yaw_b_hand))

        standby_b = Pose(m0 + 0.35 * y_dir + (GRASP_HIGH_DZ + 0.06) * z, tool_quat(yaw_b_hand))
        place_b = lambda dz: Pose(place + (GRASP_HIGH_DZ + dz) * z, tool_quat(yaw_b_place))  # noqa: E731

        open_, closed = 0.0, 1.0
        segs = [
            Segment("A_pregrasp", 3.0, lambda c: (a_pick(APPROACH_M, 0.0)(c), hold(1)(c)), (open_, open_), settle_tol_m=0.015),
            Segment("A_grasp", 1.5, lambda c: (a_pick(0.0, 0.0)(c), hold(1)(c)), (open_, open_), settle_tol_m=0.012),
            Segment("A_close", 0.8, lambda c: c.prev, (closed, open_)),
            Segment("A_lift", 1.0, lambda c: (Pose(c.prev[0].pos + 0.12 * z, c.prev[0].quat), standby_b), (closed, open_)),
            Segment("A_to_M", 4.0, lambda c: (a_at_m(0.0), standby_b), (closed, open_), hold_s=0.5),
            Segment("B_pregrasp", 2.0, lambda c: (a_at_m(0.4 * HANDOVER_DRIFT_M), b_at_bottle(APPROACH_M)(c)), (closed, open_), track=True, settle_tol_m=0.015),
            Segment("B_grasp", 1.5, lambda c: (a_at_m(0.7 * HANDOVER_DRIFT_M), b_at_bottle(0.0)(c)), (closed, open_), track=True, settle_tol_m=0.012),
            Segment("B_close", 0.8, lambda c: c.prev, (closed, closed), shared="bottle"),
            Segment("A_open", 0.6, lambda c: c.prev, (open_, closed)),
            Segment(
                "A_retreat",
                1.5,
                lambda c: (Pose(c.prev[0].pos - 0.15 * y_dir - 0.03 * z, c.prev[0].quat), Pose(c.prev[1].pos + 0.08 * z, c.prev[1].quat)),
                (open_, closed),
            ),
            Segment("B_to_place", 4.5, lambda c: (c.prev[0], place_b(0.08)), (open_, closed), settle_tol_m=0.02),
            Segment("B_lower", 1.5, lambda c: (c.prev[0], place_b(-0.01)), (open_, closed), hold_s=0.3, settle_tol_m=0.02),
            Segment("B_open", 0.6, lambda c: c.prev, (open_, open_)),
            Segment("B_retreat", 1.5, lambda c: (c.prev[0], Pose(c.prev[1].pos - APPROACH_M * x_dir + 0.06 * z, c.prev[1].quat)), (open_, open_), hold_s=0.5),
        ]
        return ScriptedExpert(segs, time_scale=time_scale)

    def success(self, scene: DualRobotScene, layout: Layout, expert_finished: bool) -> bool:
        if not expert_finished:
            return False
        pos, quat = scene.prop_pose("bottle")
        speed = float(np.linalg.norm(scene.prop_velocity("bottle")[:3]))
        target = layout.targets["place"]
        upright = float(up_axis(quat)[2]) > math.cos(SUCCESS_TILT_RAD)
        near = float(np.linalg.norm(pos[:2] - target[:2])) < SUCCESS_RADIUS_M
        resting = abs(pos[2] - BOTTLE_Z) < 0.02 and speed < 0.05
        released = all(scene.gripper_opening(i) > 0.03 for i in range(2))
        return bool(upright and near and resting and released)
