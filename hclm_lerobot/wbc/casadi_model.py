"""Symbolic (CasADi) whole-body kinematics of one Go2 + ARX5 robot, generated from the table.

Model (one robot)::

    T_w_ee = T_w_b(p_b, Θ_b) · Trans(MOUNT_POS_M) · T_armbase_ee(q)

* ``p_b`` (3,) [m]: base (trunk) origin in the world;
* ``Θ_b = (roll, pitch, yaw)`` (3,) [rad]: ZYX Euler angles, ``R_w_b = Rz(yaw) Ry(pitch) Rx(roll)``;
* ``q`` (6,) [rad]: arm joints; the arm base frame has identity rotation relative to the trunk;
* ``T_armbase_ee(q) = prod_i [origin_i · Rot(axis_i, q_i)] · Trans(EE_OFFSET_M)``, the chain of
  :data:`hclm_lerobot.sim.arx5_params.ARM_JOINTS` (the same product as the numpy reference
  :func:`hclm_lerobot.sim.arx5_params.arm_fk`; no figure is copied here).

Generalised velocity (12,): ``ν = [v_b, ω_b, q̇]`` with ``v_b`` the world-frame linear velocity
of the base origin [m/s], ``ω_b`` the world-frame angular velocity of the trunk [rad/s] and
``q̇`` [rad/s]. The EE twist is world-frame ``[v_ee; ω_ee]`` (linear velocity of the EE origin,
angular velocity), ``[v_ee; ω_ee] = J(p_b, Θ_b, q) ν`` with (all vectors in the world)::

    J = [[I, -S(p_ee - p_b), [z_i × (p_ee - o_i)]_i],
         [0,  I,             [z_i]_i            ]]          # (6, 12)

``z_i``/``o_i``: axis and origin of arm joint ``i``; ``S(a) b = a × b``.

The expressions work with ``casadi.SX`` and ``casadi.MX`` alike; :func:`ee_pose_function` and
:func:`ee_jacobian_function` are compiled once per process (cached) on SX.
"""

from __future__ import annotations

import functools

import casadi as ca

from hclm_lerobot.sim.arx5_params import ARM_JOINTS, EE_OFFSET_M, MOUNT_POS_M, N_ARM

N_BASE_POS = 3
N_BASE_ROT = 3
N_V = N_BASE_POS + N_BASE_ROT + N_ARM  # 12: size of ν and of the MPC state


def _rx(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def _ry(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


def _rz(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def euler_zyx_matrix(theta):
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` (3, 3) for ``theta = (roll, pitch, yaw)`` [rad] (symbolic)."""
    return _rz(theta[2]) @ _ry(theta[1]) @ _rx(theta[0])


def _axis_angle(axis: tuple[float, float, float], angle):
    """Rodrigues ``I + sin(a) K + (1 - cos(a)) K²`` for a unit numeric ``axis`` and symbolic ``angle``."""
    kx, ky, kz = axis
    k = ca.DM([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    return ca.DM.eye(3) + ca.sin(angle) * k + (1 - ca.cos(angle)) * (k @ k)


def _chain(p_b, theta_b, q):
    """World pose of the EE plus the world axis/origin of every arm joint (for the Jacobian)."""
    rot = euler_zyx_matrix(theta_b)  # R_w_frame, (3, 3)
    pos = p_b + rot @ ca.DM(MOUNT_POS_M)  # arm base origin in the world, (3,)
    axes, origins = [], []
    for i, joint in enumerate(ARM_JOINTS):
        pos = pos + rot @ ca.DM(joint.origin_xyz_m)
        rot = rot @ euler_zyx_matrix(ca.DM(joint.origin_rpy_rad))  # URDF rpy = Rz Ry Rx
        axes.append(rot @ ca.DM(joint.axis))  # rotation about the own axis leaves it unchanged
        origins.append(pos)
        rot = rot @ _axis_angle(joint.axis, q[i])
    pos = pos + rot @ ca.DM(EE_OFFSET_M)
    return pos, rot, axes, origins


def ee_pose_casadi(p_b, theta_b, q):
    """World EE pose ``(p_w_ee (3,) [m], R_w_ee (3, 3))`` of ``T_w_b(p_b, Θ_b) · Trans(mount) · arm_fk(q)``.

    ``p_b`` (3,) [m], ``theta_b`` (3,) ZYX Euler (roll, pitch, yaw) [rad], ``q`` (6,) [rad]; CasADi
    SX/MX (or DM) column vectors.
    """
    pos, rot, _, _ = _chain(p_b, theta_b, q)
    return pos, rot


def _skew(a):
    return ca.vertcat(ca.horzcat(0, -a[2], a[1]), ca.horzcat(a[2], 0, -a[0]), ca.horzcat(-a[1], a[0], 0))


def ee_jacobian_casadi(p_b, theta_b, q):
    """World EE twist Jacobian ``J`` (6, 12): ``[v_ee; ω_ee] = J ν``, ``ν = [v_b, ω_b, q̇]`` (module doc)."""
    p_ee, _, axes, origins = _chain(p_b, theta_b, q)
    top_base = ca.horzcat(ca.DM.eye(3), -_skew(p_ee - p_b))
    bottom_base = ca.horzcat(ca.DM.zeros(3, 3), ca.DM.eye(3))
    lin_arm = ca.horzcat(*[ca.cross(z, p_ee - o) for z, o in zip(axes, origins, strict=True)])
    ang_arm = ca.horzcat(*axes)
    return ca.vertcat(ca.horzcat(top_base, lin_arm), ca.horzcat(bottom_base, ang_arm))


@functools.cache
def ee_pose_function() -> ca.Function:
    """Compiled ``ee_pose(p_b (3), theta_b (3), q (6)) -> (pos (3), R (3x3))`` (see :func:`ee_pose_casadi`)."""
    p_b, theta_b, q = ca.SX.sym("p_b", 3), ca.SX.sym("theta_b", 3), ca.SX.sym("q", N_ARM)
    pos, rot = ee_pose_casadi(p_b, theta_b, q)
    return ca.Function("ee_pose", [p_b, theta_b, q], [pos, rot], ["p_b", "theta_b", "q"], ["pos", "R"])


@functools.cache
def ee_jacobian_function() -> ca.Function:
    """Compiled ``ee_jacobian(p_b, theta_b, q) -> J (6x12)`` (see :func:`ee_jacobian_casadi`)."""
    p_b, theta_b, q = ca.SX.sym("p_b", 3), ca.SX.sym("theta_b", 3), ca.SX.sym("q", N_ARM)
    jac = ee_jacobian_casadi(p_b, theta_b, q)
    return ca.Function("ee_jacobian", [p_b, theta_b, q], [jac], ["p_b", "theta_b", "q"], ["J"])
