"""The arena's bottle let go onto table B's round top, with MuJoCo's native collider and with libccd.

    python docs/analysis/collider_drop.py [box]

``box``: table B's top made a 0.56 m square box of the same height instead (cylinder on box: the
pair the fingers and the container use) — both colliders keep the bottle on it.

For each tilt from upright [deg], drop height above the top [m] and initial spin about the world y
axis [rad/s], prints the deepest bottle contact [mm] (negative: penetration), the bottle's top speed
[m/s] and its final centre height [m] after 1.5 s (a bottle lying on the top rests at 0.388 m, one
standing at 0.45 m). Session 11 (MuJoCo 4.0.1): with the native collider the lying bottle sinks
0.26–0.51 m and leaves at 4.6–8.6 m/s; with libccd it rests, 3–14 mm transient penetration
(docs/RESULTS.md §3.10; the checks are tests/test_contact_physics.py).
"""

from __future__ import annotations

import math
import sys

import mujoco
import numpy as np

from hclm_lerobot.sim import arena as arena_lib
from hclm_lerobot.sim.scene import DualRobotScene, SceneConfig

CASES = ((90.0, 0.04, 0.0), (80.0, 0.06, -2.0), (60.0, 0.12, -1.8), (0.0, 0.095, -1.8))  # tilt, height, spin


def drop(scene: DualRobotScene, tilt_deg: float, height_m: float, spin_rad_s: float) -> tuple[float, float, float]:
    m, d = scene.model, scene.data
    mujoco.mj_resetData(m, d)
    scene.reset(((-3.0, -3.0, 0.0), (-3.0, 3.0, 0.0)))
    scene.set_table_pose("table_a", 3.0, 3.0, 0.0)
    scene.set_table_pose("table_b", 0.0, 0.0, 0.0)
    t = math.radians(tilt_deg)
    scene.set_prop_pose("bottle", np.array([0.1, 0.0, arena_lib.TABLE_HEIGHT_M + height_m]), np.array([math.cos(t / 2), 0.0, math.sin(t / 2), 0.0]))
    mujoco.mj_forward(m, d)
    bottle = m.body("bottle").id
    dof = m.jnt_dofadr[m.body_jntadr[bottle]]
    d.qvel[dof + 4] = spin_rad_s
    deepest, top_speed = 0.0, 0.0
    for _ in range(round(1.5 / m.opt.timestep)):
        mujoco.mj_step(m, d)
        for k in range(d.ncon):
            c = d.contact[k]
            if bottle in (m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]):
                deepest = min(deepest, float(c.dist))
        top_speed = max(top_speed, float(np.linalg.norm(d.qvel[dof : dof + 3])))
    return deepest, top_speed, float(scene.prop_pose("bottle")[0][2])


def main() -> None:
    for native in (True, False):
        scene = DualRobotScene(SceneConfig(native_ccd=native))
        if sys.argv[1:] == ["box"]:
            top = scene.model.geom("table_b_top").id
            scene.model.geom_type[top] = mujoco.mjtGeom.mjGEOM_BOX
            scene.model.geom_size[top] = [arena_lib.TABLE_RADIUS_M, arena_lib.TABLE_RADIUS_M, arena_lib.TABLE_HEIGHT_M / 2]
            scene.model.geom_rbound[top] = float(np.linalg.norm(scene.model.geom_size[top]))
        for tilt, height, spin in CASES:
            deepest, speed, z = drop(scene, tilt, height, spin)
            print(f"{'native' if native else 'libccd'}  tilt {tilt:4.0f} deg  height {height:.3f} m  spin {spin:+.1f} rad/s:"
                  f"  deepest {1000 * deepest:7.1f} mm  top speed {speed:5.2f} m/s  final z {z:.3f} m")
        scene.close()


if __name__ == "__main__":
    main()
