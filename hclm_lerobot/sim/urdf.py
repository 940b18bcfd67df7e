"""Generate the URDF that PlaCo loads from the same table as the MJCF (``arx5_params``).

The URDF's root link ``trunk`` is the Go2 trunk frame (MuJoCo body ``base``); PlaCo puts it on a
floating base. Frames added for the controller: ``arm_base``, each ``link*``, ``gripper`` and
``ee`` (the end-effector frame, identical to the MJCF's ``ee`` site).
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

from hclm_lerobot.sim import arx5_params as arx

TRUNK_LINK = "trunk"
EE_FRAME = "ee"
# Mass of the trunk link in the kinematic model (only kinematics are used by the controller).
_TRUNK_MASS_KG = 6.5


def _fmt(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in values)


def _inertial(inertial: arx.LinkInertial) -> str:
    ixx, iyy, izz, ixy, ixz, iyz = inertial.inertia_kgm2
    return (
        f'<inertial><origin xyz="{_fmt(inertial.com_m)}" rpy="0 0 0"/><mass value="{inertial.mass_kg:.12g}"/>'
        f'<inertia ixx="{ixx:.12g}" ixy="{ixy:.12g}" ixz="{ixz:.12g}" iyy="{iyy:.12g}" iyz="{iyz:.12g}" izz="{izz:.12g}"/>'
        "</inertial>"
    )


def _tiny_inertial() -> str:
    return (
        '<inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.001"/>'
        '<inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>'
    )


def arm_urdf_string(robot_name: str = "go2_arx5") -> str:
    """The URDF text: trunk -> fixed mount -> arm base -> 6 revolute joints -> gripper -> ee."""
    trunk_inertial = arx.LinkInertial(_TRUNK_MASS_KG, (0.0, 0.0, 0.0), (0.1, 0.1, 0.03, 0.0, 0.0, 0.0))
    parts = [f'<?xml version="1.0"?>\n<robot name="{robot_name}">']
    parts.append(f'<link name="{TRUNK_LINK}">{_inertial(trunk_inertial)}</link>')
    parts.append(f'<link name="{arx.BASE_LINK}">{_inertial(arx.BASE_INERTIAL)}</link>')
    parts.append(
        f'<joint name="mount" type="fixed"><parent link="{TRUNK_LINK}"/><child link="{arx.BASE_LINK}"/>'
        f'<origin xyz="{_fmt(arx.MOUNT_POS_M)}" rpy="0 0 0"/></joint>'
    )
    parent = arx.BASE_LINK
    for joint in arx.ARM_JOINTS:
        parts.append(f'<link name="{joint.child}">{_inertial(joint.inertial)}</link>')
        parts.append(
            f'<joint name="{joint.name}" type="revolute"><parent link="{parent}"/><child link="{joint.child}"/>'
            f'<origin xyz="{_fmt(joint.origin_xyz_m)}" rpy="{_fmt(joint.origin_rpy_rad)}"/>'
            f'<axis xyz="{_fmt(joint.axis)}"/>'
            f'<limit lower="{joint.lower_rad:.12g}" upper="{joint.upper_rad:.12g}" '
            f'effort="{joint.effort_limit_nm:.12g}" velocity="{joint.velocity_limit_rad_s:.12g}"/></joint>'
        )
        parent = joint.child
    parts.append(f'<link name="{arx.GRIPPER_BODY}">{_inertial(arx.GRIPPER_INERTIAL)}</link>')
    parts.append(
        f'<joint name="gripper_fixed" type="fixed"><parent link="{parent}"/><child link="{arx.GRIPPER_BODY}"/>'
        f'<origin xyz="{_fmt(arx.GRIPPER_OFFSET_M)}" rpy="0 0 0"/></joint>'
    )
    parts.append(f'<link name="{EE_FRAME}">{_tiny_inertial()}</link>')
    parts.append(
        f'<joint name="ee_fixed" type="fixed"><parent link="{parent}"/><child link="{EE_FRAME}"/>'
        f'<origin xyz="{_fmt(arx.EE_OFFSET_M)}" rpy="0 0 0"/></joint>'
    )
    parts.append("</robot>\n")
    return "\n".join(parts)


@functools.cache
def arm_urdf_path() -> Path:
    """Write the URDF once per process into a private temporary directory and return its path."""
    directory = Path(tempfile.mkdtemp(prefix="hclm_urdf_"))
    path = directory / "go2_arx5.urdf"
    path.write_text(arm_urdf_string())
    return path
