"""The dual quadruped-manipulator scene: two ``Go2ArxRobot`` entities, an arena and props.

Rates (DESIGN.md): physics 1 ms; a control tick (the WBC) runs ``substeps_per_tick`` physics
steps. Whatever must run at the physics rate (the legs' PD torques, a push) registers a
substep callback. All poses are world-frame; quaternions are (w, x, y, z).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Callable, Sequence  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from dm_control import mjcf  # noqa: E402

from hclm_lerobot.errors import ConfigError, SimulationError  # noqa: E402
from hclm_lerobot.sim import arena as arena_lib  # noqa: E402
from hclm_lerobot.sim import arx5_params as arx  # noqa: E402
from hclm_lerobot.sim import robot as robot_lib  # noqa: E402
from hclm_lerobot.sim import render_meshes  # noqa: E402
from hclm_lerobot.sim.camera import FisheyeConfig, fisheye_remap  # noqa: E402
from hclm_lerobot.sim.render import OffscreenView, RenderQuality, fixed_camera  # noqa: E402

ROBOT_NAMES = ("robot1", "robot2")
IDEAL_TARGET_SUFFIX = "ideal_target"
IDEAL_WELD_SUFFIX = "ideal_weld"
# Default standing leg pose of the Go2 walking policy, per leg (hip, thigh, calf) [rad].
LEG_DEFAULT_POSE = (0.0, 0.8, -1.5)
# Geom groups drawn by the wrist cameras (low poly: no Go2 meshes) and the third-person view.
WRIST_GEOMGROUP = (1, 1, 0, 1, 0, 0)
THIRD_PERSON_GEOMGROUP = (1, 1, 1, 0, 0, 0)
# The wrist views: no MSAA (the fisheye remap filters), 16 x 8 segments per sphere/cylinder/capsule
# (MuJoCo's 28 x 16 adds vertices that a 192-pixel render cannot resolve). The third-person view
# keeps MuJoCo's tessellation without MSAA: a software rasteriser spends about 3x the frame on 4x
# MSAA (THIRD_PERSON_ANTIALIASED, ``hclm-demo --antialias``).
WRIST_RENDER_QUALITY = RenderQuality(multisamples=0, num_slices=16, num_stacks=8)
THIRD_PERSON_RENDER_QUALITY = RenderQuality(multisamples=0, num_slices=28, num_stacks=16)
THIRD_PERSON_ANTIALIASED = RenderQuality(multisamples=4, num_slices=28, num_stacks=16)
# Fraction of the Go2 visual meshes' triangles the model keeps (sim.render_meshes; 1.0: the originals).
RENDER_MESH_KEEP_FRACTION = 0.1
MAX_ABS_QVEL = 200.0
_INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADCTRL,
)  # [rad/s or m/s] beyond this the simulation is considered blown up


@dataclass(frozen=True)
class SceneConfig:
    """What to build and how fast to step it."""

    arena: str = "kitchen"
    physics_dt_s: float = 0.001
    control_dt_s: float = 0.01
    camera: FisheyeConfig = field(default_factory=FisheyeConfig)
    robot: robot_lib.RobotModelConfig = field(default_factory=robot_lib.RobotModelConfig)
    third_person_hw: tuple[int, int] = (360, 640)
    wrist_quality: RenderQuality = WRIST_RENDER_QUALITY
    third_person_quality: RenderQuality = THIRD_PERSON_RENDER_QUALITY
    render_mesh_keep_fraction: float = RENDER_MESH_KEEP_FRACTION  # of the Go2 visual meshes' triangles
    # MuJoCo's native convex collider (its default). In MuJoCo 4.0.1 it lets a cylinder whose body
    # centre of mass is off the geom's centre fall through another cylinder when the two lie
    # crosswise: the bottle (its cap moves the centre of mass 3.9 mm up the axis) toppled onto a
    # round table top sinks 0.26–0.51 m into it and is thrown off at 4.6–8.6 m/s
    # (tests/test_contact_physics.py). False: the libccd collider (mjDSBL_NATIVECCD), with which it
    # rests on the top. Upright props, grasps (box fingers) and the rod (one capsule, centre of mass on it) are unaffected;
    # the default stays True because every recorded figure and checkpoint ran with it.
    native_ccd: bool = True

    def __post_init__(self) -> None:
        arena_lib.check_arena_name(self.arena)
        if not 0 < self.physics_dt_s <= 0.005:
            raise ConfigError(f"{self.physics_dt_s=} must be in (0, 0.005] s")
        ratio = self.control_dt_s / self.physics_dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(f"{self.control_dt_s=} must be a whole multiple of {self.physics_dt_s=}")
        if abs(self.camera.render_fovy_deg - self.robot.camera_render_fovy_deg) > 1e-9:
            raise ConfigError(
                f"{self.camera.render_fovy_deg=} must equal {self.robot.camera_render_fovy_deg=} (the MJCF camera)"
            )
        h, w = self.third_person_hw
        if not (16 <= h <= 2048 and 16 <= w <= 2048):
            raise ConfigError(f"{self.third_person_hw=} must be within [16, 2048] pixels")
        if not 0.0 < self.render_mesh_keep_fraction <= 1.0:
            raise ConfigError(f"{self.render_mesh_keep_fraction=} must be in (0, 1]")

    @property
    def substeps_per_tick(self) -> int:
        return round(self.control_dt_s / self.physics_dt_s)


@dataclass(frozen=True)
class RobotHandles:
    """Indices of one robot in the compiled model (never index a robot's arrays by hand)."""

    name: str
    base_qpos: int  # free joint: qpos[base_qpos : base_qpos + 7] = (x, y, z, qw, qx, qy, qz)
    base_dof: int  # qvel[base_dof : +6] = (v world, ω body)
    trunk_body: int
    leg_qpos: np.ndarray  # (12,) MJCF order FL, FR, RL, RR x (hip, thigh, calf)
    leg_dof: np.ndarray
    leg_actuators: np.ndarray
    leg_torque_limit: np.ndarray
    leg_joint_names: tuple[str, ...]
    arm_qpos: np.ndarray  # (6,)
    arm_dof: np.ndarray
    arm_actuators: np.ndarray
    gripper_actuators: np.ndarray  # (2,) left, right finger servos
    finger_qpos: np.ndarray  # (2,)
    ee_site: int
    ft_site: int
    imu_site: int
    force_sensor_adr: int
    torque_sensor_adr: int
    camera: int
    ideal_mocap: int  # mocap index of the ideal-locomotion target
    ideal_weld: int  # equality id welding that target to the trunk
    gripper_body: int
    finger_bodies: tuple[int, int]
    body_ids: np.ndarray  # every body of this robot
    foot_geoms: np.ndarray


class DualRobotScene:
    """Two Go2+ARX5 robots in an arena with props, stepped at the physics rate."""

    def __init__(self, config: SceneConfig | None = None) -> None:
        self.config = config or SceneConfig()
        cfg = self.config
        root = arena_lib.build_arena(cfg.arena, offscreen_hw=cfg.third_person_hw)
        root.option.timestep = cfg.physics_dt_s
        root.option.integrator = "Euler"
        root.option.cone = "elliptic"
        root.option.impratio = 100.0
        self._arena_root = root
        self.robots_entities = [robot_lib.Go2ArxRobot(name=n, config=cfg.robot) for n in ROBOT_NAMES]
        for entity in self.robots_entities:
            render_meshes.reduce_meshes(entity.mjcf_model, cfg.render_mesh_keep_fraction)
            frame = root.attach(entity.mjcf_model)
            frame.add("freejoint")
            # A mocap target welded to the trunk, inactive unless the 'ideal' locomotion servo
            # uses it (a physical constraint, so contacts on the arm stay consistent).
            root.worldbody.add("body", name=f"{entity.mjcf_model.model}_{IDEAL_TARGET_SUFFIX}", mocap="true", pos=[0, 0, -1])
            root.equality.add(
                "weld", name=f"{entity.mjcf_model.model}_{IDEAL_WELD_SUFFIX}",
                body1=f"{entity.mjcf_model.model}_{IDEAL_TARGET_SUFFIX}",
                body2=entity.mjcf_model.find("body", robot_lib.TRUNK_BODY), relpose=[0, 0, 0, 1, 0, 0, 0],
                active="false", solref=[0.004, 1.0],
            )
        self.physics = mjcf.Physics.from_mjcf_model(root)
        self.model: mujoco.MjModel = self.physics.model.ptr
        self.data: mujoco.MjData = self.physics.data.ptr
        if not cfg.native_ccd:
            self.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)
        self.robots = tuple(self._handles(n) for n in ROBOT_NAMES)
        self._substep_callbacks: list[Callable[[], None]] = []
        self._wrist_view: OffscreenView | None = None
        self._third_view: OffscreenView | None = None
        self._wrist_cams = [fixed_camera(h.camera) for h in self.robots]
        self._third_cam = mujoco.MjvCamera()
        self._prop_qpos = {p: int(self.model.jnt_qposadr[self.model.joint(f"{p}_free").id]) for p in arena_lib.PROPS}
        self._prop_dof = {p: int(self.model.jnt_dofadr[self.model.joint(f"{p}_free").id]) for p in arena_lib.PROPS}
        self._prop_body = {p: self.model.body(p).id for p in arena_lib.PROPS}
        self._obstacle_body = self.model.body(arena_lib.OBSTACLE_BODY).id
        self._obstacle_geom = self.model.geom(f"{arena_lib.OBSTACLE_BODY}_geom").id
        self._target_mark_mocap = int(self.model.body_mocapid[self.model.body(arena_lib.TARGET_MARK_BODY).id])
        self._table_body = {t: self.model.body(t).id for t in arena_lib.TASK_TABLES}
        self._scenery_geoms = [self.model.geom(g).id for g in arena_lib.scenery_geoms(cfg.arena)]
        self._scenery_pos0 = self.model.geom_pos[self._scenery_geoms].copy()
        self._scenery_quat0 = self.model.geom_quat[self._scenery_geoms].copy()
        self.time_s = 0.0

    # -- model bookkeeping ---------------------------------------------------------------------
    def _handles(self, name: str) -> RobotHandles:
        m = self.model

        def jid(j: str) -> int:
            return m.joint(f"{name}/{j}").id

        legs = [jid(j) for j in robot_lib.LEG_JOINT_NAMES]
        arm = [jid(j) for j in arx.ARM_JOINT_NAMES]
        act_of_joint = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)}
        free = m.joint(f"{name}/").id  # the attachment frame's free joint
        trunk = m.body(f"{name}/{robot_lib.TRUNK_BODY}").id
        root_body = m.body_rootid[trunk]
        body_ids = np.array([b for b in range(m.nbody) if m.body_rootid[b] == root_body])
        leg_act = np.array([act_of_joint[j] for j in legs])
        return RobotHandles(
            name=name,
            base_qpos=int(m.jnt_qposadr[free]),
            base_dof=int(m.jnt_dofadr[free]),
            trunk_body=trunk,
            leg_qpos=m.jnt_qposadr[legs].copy(),
            leg_dof=m.jnt_dofadr[legs].copy(),
            leg_actuators=leg_act,
            leg_torque_limit=m.actuator_ctrlrange[leg_act, 1].copy(),
            leg_joint_names=robot_lib.LEG_JOINT_NAMES,
            arm_qpos=m.jnt_qposadr[arm].copy(),
            arm_dof=m.jnt_dofadr[arm].copy(),
            arm_actuators=np.array([act_of_joint[j] for j in arm]),
            gripper_actuators=np.array([m.actuator(f"{name}/{robot_lib.GRIPPER_ACTUATOR}_{side}").id for side in ("left", "right")]),
            finger_qpos=m.jnt_qposadr[[jid(j) for j in robot_lib.FINGER_JOINTS]].copy(),
            ee_site=m.site(f"{name}/{robot_lib.EE_SITE}").id,
            ft_site=m.site(f"{name}/{robot_lib.FT_SITE}").id,
            imu_site=m.site(f"{name}/{robot_lib.IMU_SITE}").id,
            force_sensor_adr=int(m.sensor_adr[m.sensor(f"{name}/wrist_force").id]),
            torque_sensor_adr=int(m.sensor_adr[m.sensor(f"{name}/wrist_torque").id]),
            camera=m.camera(f"{name}/{robot_lib.WRIST_CAMERA}").id,
            ideal_mocap=int(m.body_mocapid[m.body(f"{name}_{IDEAL_TARGET_SUFFIX}").id]),
            ideal_weld=m.equality(f"{name}_{IDEAL_WELD_SUFFIX}").id,
            gripper_body=m.body(f"{name}/{arx.GRIPPER_BODY}").id,
            finger_bodies=tuple(m.body(f"{name}/{j}_link").id for j in robot_lib.FINGER_JOINTS),
            body_ids=body_ids,
            foot_geoms=np.array([m.geom(f"{name}/{g}").id for g in robot_lib.FOOT_GEOMS]),
        )

    # -- episode set-up ------------------------------------------------------------------------
    def reset(
        self,
        base_poses_xy_yaw: Sequence[tuple[float, float, float]] = ((0.0, 0.0, 0.0), (1.5, 0.0, np.pi)),
        arm_q: Sequence[np.ndarray] | None = None,
    ) -> None:
        """Stand both robots on the floor at ``(x, y, yaw)`` in the default leg pose, at rest.

        Props and task tables are parked out of the way (8 m away in -y); tasks place them.
        """
        if len(base_poses_xy_yaw) != len(self.robots):
            raise ConfigError(f"need {len(self.robots)} base poses, got {len(base_poses_xy_yaw)}")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        arm_q = arm_q if arm_q is not None else [arx.Q_NOMINAL] * len(self.robots)
        for h, (x, y, yaw), q in zip(self.robots, base_poses_xy_yaw, arm_q, strict=True):
            d.qpos[h.base_qpos : h.base_qpos + 3] = [x, y, 0.5]
            d.qpos[h.base_qpos + 3 : h.base_qpos + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
            d.qpos[h.leg_qpos] = np.tile(LEG_DEFAULT_POSE, 4)
            d.qpos[h.arm_qpos] = q
            d.ctrl[h.arm_actuators] = q
            d.qpos[h.finger_qpos] = arx.FINGER_STROKE_M
            d.ctrl[h.gripper_actuators] = arx.FINGER_STROKE_M
        for i, prop in enumerate(arena_lib.PROPS):
            self.set_prop_pose(prop, np.array([-6.0 + 1.0 * i, -8.0, 0.2]), np.array([1.0, 0, 0, 0]))
        for i, table in enumerate(arena_lib.TASK_TABLES):
            self.set_table_pose(table, 4.0 + 1.0 * i, -8.0, 0.0)
        self.place_obstacle(None)
        self.place_target_mark(None)
        mujoco.mj_forward(m, d)
        for h in self.robots:
            lowest = min(float(d.geom_xpos[g][2] - m.geom_size[g][0]) for g in h.foot_geoms)
            d.qpos[h.base_qpos + 2] -= lowest
        mujoco.mj_forward(m, d)
        self.time_s = 0.0

    def set_prop_pose(self, prop: str, pos: np.ndarray, quat: np.ndarray) -> None:
        if prop not in self._prop_qpos:
            raise ConfigError(f"unknown prop {prop!r}; choose one of {arena_lib.PROPS}")
        a, v = self._prop_qpos[prop], self._prop_dof[prop]
        self.data.qpos[a : a + 3] = pos
        self.data.qpos[a + 3 : a + 7] = quat
        self.data.qvel[v : v + 6] = 0.0

    def prop_pose(self, prop: str) -> tuple[np.ndarray, np.ndarray]:
        a = self._prop_qpos[prop]
        return self.data.qpos[a : a + 3].copy(), self.data.qpos[a + 3 : a + 7].copy()

    def prop_velocity(self, prop: str) -> np.ndarray:
        v = self._prop_dof[prop]
        return self.data.qvel[v : v + 6].copy()

    def set_table_pose(self, table: str, x: float, y: float, yaw: float) -> None:
        """Move a static task table (takes effect at the next kinematics pass)."""
        if table not in self._table_body:
            raise ConfigError(f"unknown table {table!r}; choose one of {arena_lib.TASK_TABLES}")
        b = self._table_body[table]
        self.model.body_pos[b] = [x, y, 0.0]
        self.model.body_quat[b] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]

    def set_scenery_transform(self, yaw_rad: float, translation_m: Sequence[float]) -> None:
        """Move the floor and decorative furniture (``arena.scenery_geoms``) from their built pose
        by the planar transform ``p' = Rz(yaw) p + t``, ``q' = q_z(yaw) ⊗ q`` (``(0, (0, 0))``: back
        in place; takes effect at the next kinematics pass). The floor stays the plane z = 0.

        Raises:
            ConfigError: a non-finite yaw or translation, or a translation that is not 2 floats.
        """
        t = np.asarray(translation_m, dtype=float)
        if t.shape != (2,) or not (np.all(np.isfinite(t)) and np.isfinite(yaw_rad)):
            raise ConfigError(f"scenery transform yaw {yaw_rad!r} rad, translation {translation_m!r} m: "
                              "finite, with a 2-float translation")
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        p0 = self._scenery_pos0
        pos = p0.copy()
        pos[:, 0] = c * p0[:, 0] - s * p0[:, 1] + t[0]
        pos[:, 1] = s * p0[:, 0] + c * p0[:, 1] + t[1]
        turn = np.array([np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)])
        for k, g in enumerate(self._scenery_geoms):
            # The compiler marks a world geom at the origin (or unrotated) as sharing the world's
            # frame and skips its own pose then: make kinematics read geom_pos/geom_quat.
            self.model.geom_sameframe[g] = mujoco.mjtSameFrame.mjSAMEFRAME_NONE
            self.model.geom_pos[g] = pos[k]
            mujoco.mju_mulQuat(self.model.geom_quat[g], turn, self._scenery_quat0[k])

    def table_pose(self, table: str) -> tuple[np.ndarray, np.ndarray]:
        b = self._table_body[table]
        return self.data.xpos[b].copy(), self.data.xquat[b].copy()

    # -- stepping --------------------------------------------------------------------------------
    def add_substep_callback(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` before every physics step (e.g. a leg PD loop at 1 kHz)."""
        self._substep_callbacks.append(fn)

    def remove_substep_callback(self, fn: Callable[[], None]) -> None:
        if fn in self._substep_callbacks:
            self._substep_callbacks.remove(fn)

    def place_obstacle(self, center_xy_m: np.ndarray | None, radius_m: float = 0.15) -> None:
        """Put the (mocap) cylinder obstacle at ``center_xy_m`` with ``radius_m``; None parks it."""
        m, d = self.model, self.data
        mocap = int(m.body_mocapid[self._obstacle_body])
        if center_xy_m is None:
            d.mocap_pos[mocap] = [6.0, -6.0, arena_lib.OBSTACLE_HALF_HEIGHT_M]
            return
        if not 0.02 <= radius_m <= 1.0:
            raise ConfigError(f"{radius_m=} must be in [0.02, 1] m")
        m.geom_size[self._obstacle_geom, 0] = radius_m
        m.geom_rbound[self._obstacle_geom] = float(np.hypot(radius_m, arena_lib.OBSTACLE_HALF_HEIGHT_M))
        d.mocap_pos[mocap] = [center_xy_m[0], center_xy_m[1], arena_lib.OBSTACLE_HALF_HEIGHT_M]

    def place_target_mark(self, center_xy_m: np.ndarray | None, surface_z_m: float = 0.0) -> None:
        """Lay the visual-only target mark (``arena.TARGET_MARK_BODY``, a flat disc) with its centre
        at ``center_xy_m`` on the surface at height ``surface_z_m``; None parks it under the floor.

        Raises:
            ConfigError: a centre that is not 2 finite floats, or a non-finite height.
        """
        d = self.data
        if center_xy_m is None:
            d.mocap_pos[self._target_mark_mocap] = arena_lib.TARGET_MARK_PARKED_POS_M
            return
        try:
            c, z = np.asarray(center_xy_m, dtype=float), float(surface_z_m)
        except (TypeError, ValueError):
            c, z = np.full(1, np.nan), np.nan
        if c.shape != (2,) or not (np.all(np.isfinite(c)) and np.isfinite(z)):
            raise ConfigError(f"target mark at {center_xy_m!r}, surface {surface_z_m!r} m: 2 finite floats and a finite height")
        d.mocap_pos[self._target_mark_mocap] = [c[0], c[1], z + arena_lib.TARGET_MARK_HALF_THICKNESS_M]

    def target_mark_pos(self) -> np.ndarray:
        """The target mark's centre [m] in the world (under the floor while parked)."""
        return self.data.mocap_pos[self._target_mark_mocap].copy()

    def clear_substep_callbacks(self) -> None:
        self._substep_callbacks.clear()

    def step(self, n_physics_steps: int | None = None) -> None:
        """Advance ``n_physics_steps`` (default: one control tick), running substep callbacks.

        Raises :class:`SimulationError` if the state becomes non-finite or explodes.
        """
        n = self.config.substeps_per_tick if n_physics_steps is None else int(n_physics_steps)
        m, d = self.model, self.data
        bad_before = sum(int(d.warning[w].number) for w in _INSTABILITY_WARNINGS)
        for _ in range(n):
            for fn in self._substep_callbacks:
                fn()
            mujoco.mj_step(m, d)
        self.time_s += n * self.config.physics_dt_s
        bad_after = sum(int(d.warning[w].number) for w in _INSTABILITY_WARNINGS)
        # MuJoCo resets the state itself when it meets NaN: its warning counters tell.
        if bad_after > bad_before or not np.all(np.isfinite(d.qpos)) or np.max(np.abs(d.qvel)) > MAX_ABS_QVEL:
            raise SimulationError(
                f"simulation blew up at t={self.time_s:.3f} s (non-finite or |qvel| > {MAX_ABS_QVEL}); "
                "check the actions and the physics time step"
            )

    # -- robot state -----------------------------------------------------------------------------
    def base_pose(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Trunk position [m] and quaternion (w, x, y, z) in the world."""
        h = self.robots[i]
        q = self.data.qpos
        return q[h.base_qpos : h.base_qpos + 3].copy(), q[h.base_qpos + 3 : h.base_qpos + 7].copy()

    def base_twist(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Trunk linear velocity (world) [m/s] and angular velocity (body frame) [rad/s]."""
        h = self.robots[i]
        v = self.data.qvel
        return v[h.base_dof : h.base_dof + 3].copy(), v[h.base_dof + 3 : h.base_dof + 6].copy()

    def ee_pose(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """End-effector site position [m] and quaternion (w, x, y, z) in the world."""
        h = self.robots[i]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[h.ee_site])
        return self.data.site_xpos[h.ee_site].copy(), quat

    def arm_q(self, i: int) -> np.ndarray:
        return self.data.qpos[self.robots[i].arm_qpos].copy()

    def arm_qd(self, i: int) -> np.ndarray:
        return self.data.qvel[self.robots[i].arm_dof].copy()

    def leg_q(self, i: int) -> np.ndarray:
        return self.data.qpos[self.robots[i].leg_qpos].copy()

    def gripper_opening(self, i: int) -> float:
        """Each finger's opening [m] (0 closed .. FINGER_STROKE_M open), averaged."""
        return float(np.mean(self.data.qpos[self.robots[i].finger_qpos]))

    def wrist_wrench_sensor(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Raw wrist F/T reading (force [N], torque [N m]) in the sensor (gripper) frame.

        MuJoCo's force/torque sensors report the interaction between the gripper subtree and
        link 6: it includes the gripper's own weight and inertia (compensate downstream).
        """
        h = self.robots[i]
        s = self.data.sensordata
        return s[h.force_sensor_adr : h.force_sensor_adr + 3].copy(), s[h.torque_sensor_adr : h.torque_sensor_adr + 3].copy()

    def ft_frame(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """World position and rotation matrix of the wrist F/T site."""
        h = self.robots[i]
        return self.data.site_xpos[h.ft_site].copy(), self.data.site_xmat[h.ft_site].reshape(3, 3).copy()

    def gripper_subtree_mass(self, i: int) -> float:
        return float(self.model.body_subtreemass[self.robots[i].gripper_body])

    # -- commands ----------------------------------------------------------------------------------
    def set_arm_targets(self, i: int, q: np.ndarray) -> None:
        h = self.robots[i]
        q = np.asarray(q, dtype=float)
        if q.shape != (arx.N_ARM,) or not np.all(np.isfinite(q)):
            raise ConfigError(f"arm target must be {arx.N_ARM} finite joint angles, got {q!r}")
        self.data.ctrl[h.arm_actuators] = np.clip(q, arx.Q_LOWER, arx.Q_UPPER)

    def set_arm_servo_scale(self, i: int, kp_scale: float, kv_scale: float) -> None:
        """Robot ``i``'s arm position servos with ``k_p = kp_scale · k_p0``, ``k_v = kv_scale · k_v0``.

        A MuJoCo position actuator is ``τ = k_p (q* − q) − k_v q̇`` (``gainprm[0] = k_p``,
        ``biasprm[1:3] = (−k_p, −k_v)``); the nominal gains are those of ``arx5_params``.
        """
        if not (0.0 < kp_scale <= 1.0 and 0.0 < kv_scale <= 1.0):
            raise ConfigError(f"servo scales must lie in (0, 1], got {kp_scale=}, {kv_scale=}")
        act = self.robots[i].arm_actuators
        kp = np.array([j.kp_nm_per_rad for j in arx.ARM_JOINTS]) * kp_scale
        kv = np.array([j.kv_nms_per_rad for j in arx.ARM_JOINTS]) * kv_scale
        self.model.actuator_gainprm[act, 0] = kp
        self.model.actuator_biasprm[act, 1] = -kp
        self.model.actuator_biasprm[act, 2] = -kv

    def set_gripper(self, i: int, command: float) -> None:
        """Gripper command in [0, 1]: 0 open, 1 closed."""
        self.data.ctrl[self.robots[i].gripper_actuators] = robot_lib.gripper_command_to_ctrl(command)

    def apply_base_force(self, i: int, force_world_n: np.ndarray) -> None:
        """External force on the trunk's centre of mass (stays until changed)."""
        self.data.xfrc_applied[self.robots[i].trunk_body, :3] = force_world_n

    # -- contacts --------------------------------------------------------------------------------
    def grasping(self, i: int, prop: str) -> bool:
        """Whether both fingers of robot ``i`` touch ``prop``."""
        m, d = self.model, self.data
        if prop not in self._prop_body:
            raise ConfigError(f"unknown prop {prop!r}; choose one of {arena_lib.PROPS}")
        fingers = self.robots[i].finger_bodies
        target = self._prop_body[prop]
        touching = set()
        for k in range(d.ncon):
            c = d.contact[k]
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            if b1 == target and b2 in fingers:
                touching.add(b2)
            elif b2 == target and b1 in fingers:
                touching.add(b1)
        return len(touching) == 2

    def fallen(self, i: int, min_height_m: float = 0.15, max_tilt_rad: float = 1.0) -> bool:
        pos, quat = self.base_pose(i)
        w, x, y, z = quat
        up_z = 1 - 2 * (x * x + y * y)  # z component of the body z axis
        return bool(pos[2] < min_height_m or up_z < np.cos(max_tilt_rad))

    # -- rendering -------------------------------------------------------------------------------
    def _wrist(self) -> OffscreenView:
        if self._wrist_view is None:
            rh, rw = self.config.camera.render_hw
            self._wrist_view = OffscreenView(self.model, rh, rw, WRIST_GEOMGROUP, self.config.wrist_quality, n_views=len(self.robots))
        return self._wrist_view

    def render_wrists(self) -> tuple[np.ndarray, ...]:
        """Every robot's wrist fisheye image, (h, w, 3) uint8 each, drawn with low-poly geometry.

        One pass: the scene is built once, the pinhole views are drawn side by side and read back
        together, and one remap makes all the fisheye images (:class:`~hclm_lerobot.sim.camera.FisheyeRemap`).
        """
        pinhole = self._wrist().render(self.data, self._wrist_cams)
        return tuple(fisheye_remap(self.config.camera, len(self._wrist_cams))(pinhole))

    def render_wrist(self, i: int) -> np.ndarray:
        """Robot ``i``'s wrist fisheye image (h, w, 3) uint8 alone (:meth:`render_wrists` draws both for less)."""
        pinhole = self._wrist().render(self.data, [self._wrist_cams[i]])
        return fisheye_remap(self.config.camera, 1)(pinhole)[0]

    def render_third_person(self, lookat: np.ndarray | None = None, distance_m: float = 3.2,
                            azimuth_deg: float = 135.0, elevation_deg: float = -30.0,
                            quality: RenderQuality | None = None) -> np.ndarray:
        """A third-person view (h, w, 3) uint8 with the Go2 meshes, tracking the robots' midpoint by default.

        ``quality``: the view's render quality (default ``SceneConfig.third_person_quality``).
        """
        quality = quality or self.config.third_person_quality
        if self._third_view is not None and self._third_view.quality != quality:
            self._third_view.close()
            self._third_view = None
        if self._third_view is None:
            h, w = self.config.third_person_hw
            self._third_view = OffscreenView(self.model, h, w, THIRD_PERSON_GEOMGROUP, quality)
        cam = self._third_cam
        if lookat is None:
            lookat = np.mean([self.base_pose(i)[0] for i in range(len(self.robots))], axis=0)
        cam.lookat[:] = lookat
        cam.distance, cam.azimuth, cam.elevation = distance_m, azimuth_deg, elevation_deg
        return np.flipud(self._third_view.render(self.data, [cam])).copy()

    def close(self) -> None:
        for view in (self._wrist_view, self._third_view):
            if view is not None:
                view.close()
        self._wrist_view = self._third_view = None
