"""The scenario contract and shared helpers (layout application, contacts, grasp poses)."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from hclm_lerobot.geometry import quat_from_yaw, quat_rotate
from hclm_lerobot.sim import arena as arena_lib
from hclm_lerobot.sim.scene import DualRobotScene
from hclm_lerobot.tasks.base import ExpertContext, Layout, Orientation, Outcome, Pose, ScriptedExpert
from hclm_lerobot.wbc.barriers import CircleObstacle

# A (round) table seen from above by the MPC and the QP barrier.
TABLE_KEEP_OUT_RADIUS_M = arena_lib.TABLE_RADIUS_M
# A contact counts as a collision when it presses harder than this [N] (a leg brushing a table
# is not one), or when a trunk is involved.
COLLISION_FORCE_N = 20.0
FLOOR_DROP_HEIGHT_M = 0.15  # a prop whose centre is below this lies on the floor


def tool_quat(yaw_rad: float) -> np.ndarray:
    """EE orientation with the tool (x) horizontal along ``yaw``, fingers closing horizontally."""
    return quat_from_yaw(yaw_rad)


def up_axis(quat: np.ndarray) -> np.ndarray:
    return quat_rotate(quat, np.array([0.0, 0.0, 1.0]))


class Scenario(ABC):
    """One cooperative task: layout sampling, expert, success, failure reasons."""

    name: str
    arena: str
    time_limit_s: float
    env_state_props: tuple[str, ...]
    # Named layout targets (``Layout.targets``) appended to the environment state after the props,
    # each as a pose: the point and the layout's heading (so both frames transform it like a prop).
    env_state_targets: tuple[str, ...] = ()
    # The layout target the arena's target mark shows on its table (None: the mark stays parked).
    marked_target: str | None = None

    @abstractmethod
    def sample_layout(self, rng: np.random.Generator, orientation: Orientation) -> Layout: ...

    @abstractmethod
    def make_expert(self, layout: Layout, time_scale: float = 1.0) -> ScriptedExpert: ...

    @abstractmethod
    def success(self, scene: DualRobotScene, layout: Layout, expert_finished: bool) -> bool: ...

    def drop(self, scene: DualRobotScene, layout: Layout) -> bool:
        """Any of the task's props on the floor."""
        return any(scene.prop_pose(p)[0][2] < FLOOR_DROP_HEIGHT_M for p in self.env_state_props)

    def obstacles(self, layout: Layout) -> list[CircleObstacle]:
        return [CircleObstacle(np.array(xy_yaw[:2]), TABLE_KEEP_OUT_RADIUS_M) for xy_yaw in layout.tables.values()]

    @property
    def env_state_entries(self) -> tuple[str, ...]:
        """Names of the environment state's 7-float poses, in order: props, then targets."""
        return (*self.env_state_props, *self.env_state_targets)

    @property
    def env_state_dim(self) -> int:
        return 7 * len(self.env_state_entries)

    def env_state(self, scene: DualRobotScene, layout: Layout) -> np.ndarray:
        """``(7 k,)`` world poses (pos, quat) of :attr:`env_state_entries`."""
        poses = [np.concatenate(scene.prop_pose(p)) for p in self.env_state_props]
        heading = layout.transform.quat(np.array([1.0, 0.0, 0.0, 0.0]))
        poses += [np.concatenate([np.asarray(layout.targets[t], dtype=float), heading]) for t in self.env_state_targets]
        return np.concatenate(poses)

    # -- shared mechanics ----------------------------------------------------------------------
    def apply_layout(self, scene: DualRobotScene, layout: Layout, target_mark: bool = False) -> None:
        """Place robots, tables, props and, with ``target_mark`` (an ablation), the target mark on
        :attr:`marked_target`; the scenery is the session's
        (``Session.reset``)."""
        scene.reset(layout.base_xy_yaw)
        for table, (x, y, yaw) in layout.tables.items():
            scene.set_table_pose(table, x, y, yaw)
        for prop, pose in layout.props.items():
            scene.set_prop_pose(prop, pose.pos, pose.quat)
        if target_mark and self.marked_target is not None:
            scene.place_target_mark(np.asarray(layout.targets[self.marked_target], dtype=float)[:2], arena_lib.TABLE_HEIGHT_M)
        import mujoco

        mujoco.mj_forward(scene.model, scene.data)

    def evaluate(
        self, scene: DualRobotScene, layout: Layout, time_s: float, expert_finished: bool, time_limit_s: float | None = None
    ) -> Outcome:
        if any(scene.fallen(i) for i in range(2)):
            return Outcome(True, False, "fall")
        if self.drop(scene, layout):
            return Outcome(True, False, "drop")
        if robot_collision(scene):
            return Outcome(True, False, "collision")
        if self.success(scene, layout, expert_finished):
            return Outcome(True, True, None)
        if time_s >= (self.time_limit_s if time_limit_s is None else time_limit_s):
            return Outcome(True, False, "timeout")
        return Outcome(False, False, None)

    def context(self, scene: DualRobotScene, layout: Layout, time_s: float) -> ExpertContext:
        ee = tuple(Pose(*scene.ee_pose(i)) for i in range(2))
        base = tuple(Pose(*scene.base_pose(i)) for i in range(2))
        props = {p: Pose(*scene.prop_pose(p)) for p in arena_lib.PROPS}
        return ExpertContext(time_s, ee, base, props, layout)  # type: ignore[arg-type]


def robot_collision(scene: DualRobotScene) -> bool:
    """A trunk touching furniture or the other robot, or a leg, arm or gripper pressing on one.

    Furniture: the tables and the arena's fixed decor (world-body geoms but the floor). A trunk
    contact counts at once; a leg's, an arm's or a gripper's when its normal force exceeds
    ``COLLISION_FORCE_N`` (a leg brushing a table, or two grippers meeting on a handed-over prop,
    is not one). Arms touch these since ``sim.robot``'s collision bits include them.
    """
    m, d = scene.model, scene.data
    furniture = {m.geom(f"{t}_top").id for t in arena_lib.TASK_TABLES}
    furniture |= {g for g in range(m.ngeom) if m.geom_bodyid[g] == 0 and m.geom(g).name != "floor" and m.geom_contype[g]}
    import mujoco

    body_robot = {int(b): i for i, h in enumerate(scene.robots) for b in h.body_ids}
    trunks = {h.trunk_body for h in scene.robots}
    force = np.zeros(6)
    for k in range(d.ncon):
        c = d.contact[k]
        g1, g2 = int(c.geom1), int(c.geom2)
        r1 = body_robot.get(int(m.geom_bodyid[g1]))
        r2 = body_robot.get(int(m.geom_bodyid[g2]))
        hit = (r1 is not None and g2 in furniture) or (r2 is not None and g1 in furniture) or (
            r1 is not None and r2 is not None and r1 != r2)
        if not hit:
            continue
        if int(m.geom_bodyid[g1]) in trunks or int(m.geom_bodyid[g2]) in trunks:
            return True
        mujoco.mj_contactForce(m, d, k, force)
        if force[0] > COLLISION_FORCE_N:
            return True
    return False


def grasp_yaw_toward(src_xy: np.ndarray, dst_xy: np.ndarray) -> float:
    d = np.asarray(dst_xy) - np.asarray(src_xy)
    return math.atan2(d[1], d[0])
