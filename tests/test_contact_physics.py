"""A toppled bottle on a round table: MuJoCo 4.0.1's native convex collider lets it fall through.

The bottle is a cylinder with a cap, so its centre of mass sits 3.9 mm up the axis from the
cylinder's centre; the task tables are cylinders. Lying crosswise on a table top, the pair goes
through the general convex collider. With MuJoCo's native one (``SceneConfig.native_ccd``, the
default) the bottle sinks through the top; with libccd (``native_ccd=False``) it rests on it, at
``z = table height + bottle radius``. The same happens in a bare two-geom model with an explicit
off-centre inertial (no project code involved), and not with the centre of mass on the geom's centre.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from hclm_lerobot.sim import arena as arena_lib
from hclm_lerobot.sim.scene import DualRobotScene, SceneConfig

DROP_S = 1.5
REST_Z_M = arena_lib.TABLE_HEIGHT_M + arena_lib.BOTTLE_RADIUS_M  # a lying bottle's centre on the top


def _drop_lying_bottle(native_ccd: bool, tilt_deg: float) -> tuple[float, float, float]:
    """(deepest contact [m], top speed [m/s], final centre height [m]) of the arena's bottle let go
    ``tilt_deg`` from upright, 4 cm above table B's top (robots parked 3 m away)."""
    scene = DualRobotScene(SceneConfig(native_ccd=native_ccd))
    m, d = scene.model, scene.data
    scene.reset(((-3.0, -3.0, 0.0), (-3.0, 3.0, 0.0)))
    scene.set_table_pose("table_a", 3.0, 3.0, 0.0)
    scene.set_table_pose("table_b", 0.0, 0.0, 0.0)
    t = math.radians(tilt_deg)
    scene.set_prop_pose("bottle", np.array([0.1, 0.0, arena_lib.TABLE_HEIGHT_M + 0.04]), np.array([math.cos(t / 2), 0.0, math.sin(t / 2), 0.0]))
    mujoco.mj_forward(m, d)
    bottle = m.body("bottle").id
    dof = m.jnt_dofadr[m.body_jntadr[bottle]]
    deepest, top_speed = 0.0, 0.0
    for _ in range(round(DROP_S / m.opt.timestep)):
        mujoco.mj_step(m, d)
        for k in range(d.ncon):
            c = d.contact[k]
            if bottle in (m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]):
                deepest = min(deepest, float(c.dist))
        top_speed = max(top_speed, float(np.linalg.norm(d.qvel[dof : dof + 3])))
    z = float(scene.prop_pose("bottle")[0][2])
    scene.close()
    return deepest, top_speed, z


@pytest.mark.parametrize("tilt_deg", [90.0, 80.0])
def test_libccd_keeps_a_toppled_bottle_on_the_table(tilt_deg):
    deepest, top_speed, z = _drop_lying_bottle(native_ccd=False, tilt_deg=tilt_deg)
    assert deepest > -0.02  # soft contact: a transient of ~1 cm at most
    assert top_speed < 1.0  # a 4 cm fall reaches 0.9 m/s at the most
    assert z == pytest.approx(REST_Z_M, abs=0.004)


@pytest.mark.xfail(strict=True, reason="MuJoCo 4.0.1 native convex collider: crosswise cylinders with an off-centre COM")
def test_native_ccd_keeps_a_toppled_bottle_on_the_table():
    """Documents the upstream behaviour: passes (and so fails this strict xfail) once MuJoCo's
    native collider keeps the bottle on the top, which is when the default can switch back."""
    deepest, top_speed, z = _drop_lying_bottle(native_ccd=True, tilt_deg=90.0)
    assert deepest > -0.02 and top_speed < 1.0 and z == pytest.approx(REST_Z_M, abs=0.004)


_BARE = """<mujoco><option timestep="0.001"/><worldbody><geom type="plane" size="2 2 .1"/>
<geom name="top" type="cylinder" size="0.28 0.18" pos="0 0 0.18"/>
<body pos="0.1 0 0.40" euler="0 90 0"><freejoint/>
<inertial pos="0 0 {com}" mass="0.26" diaginertia="8e-4 8e-4 1e-4"/>
<geom type="cylinder" size="0.028 0.09"/></body></worldbody></mujoco>"""


@pytest.mark.parametrize(("com_m", "native_ccd", "falls_through"), [(0.0, True, False), (0.004, False, False), (0.004, True, True)])
def test_the_fall_through_needs_only_mujoco(com_m, native_ccd, falls_through):
    """Two geoms and MuJoCo, no project code: the cylinder sinks only with the native collider
    and an off-centre centre of mass."""
    m = mujoco.MjModel.from_xml_string(_BARE.format(com=com_m))
    if not native_ccd:
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d, nstep=1500)
    assert (d.qpos[2] < 0.3) == falls_through, d.qpos[2]
