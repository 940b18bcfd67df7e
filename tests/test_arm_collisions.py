"""Arms and grippers collide with the floor, the tables and the other robot, and pressing counts.

Each case poses the standing robots so that robot 1's gripper penetrates one thing (the robots are
teleported, no control runs), computes the contacts with ``mj_forward`` and compares the model
with arm collisions (the default) against ``RobotModelConfig(arm_collisions=False)``.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hclm_lerobot.sim import arena as arena_lib
from hclm_lerobot.sim.robot import GROUP_ARM, RobotModelConfig
from hclm_lerobot.sim.scene import DualRobotScene, SceneConfig
from hclm_lerobot.tasks.scenario import robot_collision

FAR = (8.0, 8.0, 0.0)  # robot 2 out of the way


@pytest.fixture(scope="module", params=[True, False], ids=["arm_collisions", "props_only"])
def scene(request):
    s = DualRobotScene(SceneConfig(robot=RobotModelConfig(arm_collisions=request.param)))
    s.arm_collisions = request.param
    yield s
    s.close()


def _arm_contacts_with(scene: DualRobotScene, other_geoms: set[int]) -> int:
    m, d = scene.model, scene.data
    arm1 = {g for g in range(m.ngeom) if m.geom_group[g] == GROUP_ARM and m.geom_bodyid[g] in set(scene.robots[0].body_ids)}
    n = 0
    for k in range(d.ncon):
        g1, g2 = int(d.contact[k].geom1), int(d.contact[k].geom2)
        n += (g1 in arm1 and g2 in other_geoms) or (g2 in arm1 and g1 in other_geoms)
    return n


def _ee(scene) -> np.ndarray:
    return scene.ee_pose(0)[0]


def test_standing_robots_have_no_arm_contact(scene):
    scene.reset(((0.0, 0.0, 0.0), FAR))
    mujoco.mj_forward(scene.model, scene.data)
    m = scene.model
    everything = set(range(m.ngeom)) - {g for g in range(m.ngeom) if m.geom_bodyid[g] in set(scene.robots[0].body_ids)}
    assert _arm_contacts_with(scene, everything) == 0  # nothing at rest, own legs and trunk included
    assert not robot_collision(scene)


def test_gripper_pressing_on_a_table(scene):
    scene.reset(((0.0, 0.0, 0.0), FAR))
    mujoco.mj_forward(scene.model, scene.data)
    m, d = scene.model, scene.data
    ee = _ee(scene)
    table = m.body("table_a").id
    top = m.geom("table_a_top").id
    # table centred 0.25 m ahead of the EE (the trunk stays outside its 0.28 m radius), its top 1 cm above the EE
    m.body_pos[table] = [ee[0] + 0.25, ee[1], ee[2] + 0.01 - arena_lib.TABLE_HEIGHT_M]
    mujoco.mj_forward(m, d)
    contacts = _arm_contacts_with(scene, {top})
    if scene.arm_collisions:
        assert contacts > 0 and robot_collision(scene)
    else:
        assert contacts == 0 and not robot_collision(scene)
    m.body_pos[table] = [0.0, -8.0, 0.0]


def test_gripper_pushed_into_the_partner(scene):
    scene.reset(((0.0, 0.0, 0.0), FAR))
    mujoco.mj_forward(scene.model, scene.data)
    ee = _ee(scene)
    trunk_half_width_m = 0.05
    # robot 2 beside robot 1's EE, facing +x, its trunk's side through the EE (base lifted to the EE's height)
    scene.reset(((0.0, 0.0, 0.0), (ee[0], ee[1] + trunk_half_width_m, 0.0)))
    m, d = scene.model, scene.data
    d.qpos[scene.robots[1].base_qpos + 2] = ee[2]
    mujoco.mj_forward(m, d)
    partner = {g for g in range(m.ngeom) if m.geom_bodyid[g] in set(scene.robots[1].body_ids) and m.geom_contype[g]}
    contacts = _arm_contacts_with(scene, partner)
    if scene.arm_collisions:
        assert contacts > 0 and robot_collision(scene)
    else:
        assert contacts == 0


def test_gripper_below_the_floor_touches_it(scene):
    scene.reset(((0.0, 0.0, 0.0), FAR))
    m, d = scene.model, scene.data
    h = scene.robots[0]
    mujoco.mj_forward(m, d)
    drop = _ee(scene)[2] + 0.01  # lower the whole robot until the EE is 1 cm under the floor
    d.qpos[h.base_qpos + 2] -= drop
    mujoco.mj_forward(m, d)
    floor = {m.geom("floor").id}
    assert (_arm_contacts_with(scene, floor) > 0) == scene.arm_collisions
