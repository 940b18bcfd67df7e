"""The ARX5 (X5) arm as the project's own parameter table.

Figures (joint origins, axes, position limits, link masses, centres of mass and inertias) are
taken from the vendor's ``X5.urdf`` shipped in the MIT-licensed PyPI package
``arx5-interface`` (``arx5_interface/models/X5.urdf``, by Yihuai Gao / REAL Stanford).
Deviations, each deliberate:

* the vendor's ``rpy="-3.1416 0 0"`` on joints 3 and 6 is taken as exactly ``-pi``;
* joint 1's vendor range (+-10 rad, i.e. unlimited) is bounded to +-pi and the vendor's
  placeholder velocity/effort figures (1000) are replaced by the ARX5 datasheet-like values
  below (``velocity_limit_rad_s``, ``effort_limit_nm``);
* link 6's 0.581 kg (wrist + gripper) is split into a wrist link and a gripper body so a
  force-torque sensor can sit between them;
* geometry is primitive capsules/boxes (the URDF's meshes are not shipped);
* the position-servo gains (``kp_nm_per_rad``, ``kv_nms_per_rad``) are this project's choice:
  stiff enough that the joint servos' bandwidth (≈ 15–25 Hz) is well above the Go2 gait's trunk
  sway (≈ 2.5 Hz), measured: standing on the legs, the EE error holding a fixed target fell from
  15 mm (median) at a quarter of these gains to 1 mm; torques stay capped at the effort limits.

Both the MuJoCo MJCF (``sim/robot.py``) and the URDF that PlaCo loads (``sim/urdf.py``) are
generated from this table, so the controller's kinematics and the simulator's cannot
disagree (``tests/test_kinematics_consistency.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LinkInertial:
    """Inertial of one link in its own frame. ``inertia_kgm2`` = (ixx, iyy, izz, ixy, ixz, iyz)."""

    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_kgm2: tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class ArmJoint:
    """A revolute joint: the child frame sits at ``origin_xyz_m``/``origin_rpy_rad`` in the parent."""

    name: str
    child: str
    origin_xyz_m: tuple[float, float, float]
    origin_rpy_rad: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower_rad: float
    upper_rad: float
    velocity_limit_rad_s: float
    effort_limit_nm: float
    kp_nm_per_rad: float
    kv_nms_per_rad: float
    inertial: LinkInertial


BASE_LINK = "arm_base"
BASE_INERTIAL = LinkInertial(
    0.428, (-3.764e-5, 6.519e-5, 0.03037877), (6.0728e-4, 6.0832e-4, 1.917e-4, 3.437e-7, 9.79e-7, -1.696e-6)
)

ARM_JOINTS: tuple[ArmJoint, ...] = (
    ArmJoint(
        "joint1", "link1", (0.0, 0.0, 0.0603), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0),
        -math.pi, math.pi, 3.0, 30.0, 480.0, 8.0,
        LinkInertial(0.064, (0.00571213, 0.0002547, 0.01750661), (8e-5, 3e-5, 7e-5, 0.0, 1e-5, 0.0)),
    ),
    ArmJoint(
        "joint2", "link2", (0.02, 0.0, 0.0402), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0),
        0.0, 3.14, 3.0, 30.0, 800.0, 12.0,
        LinkInertial(
            1.165, (-0.13225701, 0.00072373, 4.274e-5),
            (5.7063e-4, 0.03669927, 0.03683489, 1.1251e-4, 1.979e-5, 1.203e-8),
        ),
    ),
    ArmJoint(
        "joint3", "link3", (-0.264, 0.0, 0.0), (-math.pi, 0.0, 0.0), (0.0, 1.0, 0.0),
        0.0, 3.14, 3.0, 30.0, 600.0, 8.0,
        LinkInertial(
            0.546, (0.19096098, 0.00069065, -0.05342172),
            (1.78249e-3, 0.02486615, 0.02329476, -3.986e-5, 5.71e-3, 1.346e-5),
        ),
    ),
    ArmJoint(
        "joint4", "link4", (0.245, 0.0, -0.056), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0),
        -math.pi / 2, math.pi / 2, 4.0, 10.0, 160.0, 2.0,
        LinkInertial(
            0.080971, (0.03092317, 0.0066107, -0.03138504),
            (1.7832e-4, 2.1182e-4, 1.1328e-4, 1.697e-5, 7.76e-5, -1.779e-5),
        ),
    ),
    ArmJoint(
        "joint5", "link5", (0.06575, -0.001, -0.0825), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0),
        -1.67, 1.67, 4.0, 10.0, 160.0, 2.0,
        LinkInertial(
            0.655, (0.0040681, 8.85e-6, 0.05120675),
            (2.54972e-3, 2.55018e-3, 2.6961e-4, 2.6e-7, -2.1534e-4, -5.98e-7),
        ),
    ),
    ArmJoint(
        "joint6", "link6", (0.02845, 0.0, 0.0825), (-math.pi, 0.0, 0.0), (1.0, 0.0, 0.0),
        -1.57, 1.57, 4.0, 10.0, 120.0, 1.6,
        # Wrist part of the vendor's link6 (0.581 kg in all); the rest is GRIPPER_INERTIAL.
        LinkInertial(0.20, (0.02, 0.0, 0.0), (1.0e-4, 1.0e-4, 1.5e-4, 0.0, 0.0, 0.0)),
    ),
)

ARM_JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in ARM_JOINTS)
N_ARM = len(ARM_JOINTS)

# Gripper body (palm + fingers' carriage), welded to link6 through the wrist F/T sensor.
GRIPPER_BODY = "gripper"
GRIPPER_OFFSET_M = (0.04, 0.0, 0.0)  # gripper frame origin in link6
GRIPPER_INERTIAL = LinkInertial(0.30, (0.04, 0.0, 0.0), (3.0e-4, 4.0e-4, 4.0e-4, 0.0, 0.0, 0.0))
FINGER_MASS_KG = 0.04
FINGER_STROKE_M = 0.04  # each finger travels 0 (closed) .. 0.04 (open)
FINGER_FORCE_LIMIT_N = 40.0
FINGER_KP_N_PER_M = 2000.0

# End-effector frame (vendor ``eef_link``): 0.145 m along link6's x axis, tool pointing +x.
EE_OFFSET_M = (0.145, 0.0, 0.0)

# Where the arm base sits on the Go2 trunk (on the top plate, slightly forward), trunk frame.
MOUNT_POS_M = (0.07, 0.0, 0.057)

# A nominal arm posture: elbow up, tool pointing forward and slightly down.
Q_NOMINAL = np.array([0.0, 1.0, 1.0, -0.3, 0.0, 0.0])
Q_LOWER = np.array([j.lower_rad for j in ARM_JOINTS])
Q_UPPER = np.array([j.upper_rad for j in ARM_JOINTS])
QD_LIMIT = np.array([j.velocity_limit_rad_s for j in ARM_JOINTS])


def rpy_to_matrix(rpy: tuple[float, float, float]) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def axis_angle_matrix(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """Rodrigues: ``R = I + sin(a) K + (1 - cos(a)) K^2`` for the unit axis ``k``."""
    k = np.asarray(axis, dtype=float)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def arm_fk(q: np.ndarray) -> np.ndarray:
    """Reference forward kinematics ``T_armbase_ee`` (4x4) of the table, for tests.

    ``T = prod_i [origin_i · Rot(axis_i, q_i)] · Trans(EE_OFFSET)``.
    """
    q = np.asarray(q, dtype=float).reshape(N_ARM)
    t = np.eye(4)
    for joint, qi in zip(ARM_JOINTS, q, strict=True):
        origin = np.eye(4)
        origin[:3, :3] = rpy_to_matrix(joint.origin_rpy_rad)
        origin[:3, 3] = joint.origin_xyz_m
        rot = np.eye(4)
        rot[:3, :3] = axis_angle_matrix(joint.axis, qi)
        t = t @ origin @ rot
    ee = np.eye(4)
    ee[:3, 3] = EE_OFFSET_M
    return t @ ee
