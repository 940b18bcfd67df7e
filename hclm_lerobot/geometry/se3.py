"""Quaternion, rotation and rigid-transform helpers (numpy, vectorised over leading dims).

Conventions (the package's, stated in :mod:`hclm_lerobot.geometry`):

* a quaternion is ``q = (w, x, y, z)``, Hamilton product, ``q ⊗ v ⊗ q*`` rotates ``v``;
  ``q`` and ``-q`` are the same rotation;
* ``R`` is a 3x3 rotation matrix with ``v_a = R_a_b v_b``;
* ``T_a_b`` (4x4 homogeneous) is the pose of frame ``b`` in frame ``a``:
  ``T_a_b = [[R_a_b, p_a_b], [0, 1]]`` and ``T_a_c = T_a_b @ T_b_c``;
* rotation vectors ``r = θ n`` [rad] (axis-angle), ``exp(r)`` their quaternion;
* roll-pitch-yaw is ZYX: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

Every function validates its input: a wrong trailing shape or a non-finite value raises
:class:`~hclm_lerobot.errors.GeometryError`; functions that need a *unit* quaternion raise it
when ``| |q| - 1 | > 1e-6`` (call :func:`quat_normalize` first). Inputs within that tolerance
are renormalised silently so the outputs are exact rotations.

Speed: the functions on the 100 Hz control path (:func:`check_quat`, :func:`quat_to_rotvec`,
:func:`quat_error_rotvec`, :func:`slerp`, :func:`quat_to_rpy`, :func:`quat_to_matrix`,
:func:`matrix_to_quat`) take a
scalar path for a single quaternion ``(4,)`` / matrix ``(3, 3)`` — the same formulas on Python
floats, about 10x faster than numpy on tiny arrays — and the vectorised path for anything else
(batches, and every input that must be rejected, so the error messages are the same).
"""

from __future__ import annotations

import math

import numpy as np

from hclm_lerobot.errors import GeometryError

__all__ = [
    "UNIT_QUAT_ATOL",
    "ROTATION_ATOL",
    "as_finite_array",
    "check_quat",
    "check_rotation_matrix",
    "check_transform",
    "quat_normalize",
    "quat_mul",
    "quat_conj",
    "quat_inv",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_from_axis_angle",
    "quat_from_rotvec",
    "quat_to_rotvec",
    "quat_from_yaw",
    "yaw_of_quat",
    "quat_rotate",
    "quat_error_rotvec",
    "slerp",
    "quat_sign_continuous",
    "pose_to_matrix",
    "matrix_to_pose",
    "invert_transform",
    "skew",
    "rpy_to_quat",
    "quat_to_rpy",
]

UNIT_QUAT_ATOL = 1e-6
"""Largest accepted deviation ``| |q| - 1 |`` of a quaternion that must be unit."""

ROTATION_ATOL = 1e-6
"""Largest accepted entry of ``|R^T R - I|`` (and of the bottom row of ``T`` off ``[0,0,0,1]``)."""

_SMALL_ANGLE = 1e-6  # [rad] below it, exp/log use their Taylor series (error O(θ^4) ~ 1e-24)


# --------------------------------------------------------------------------- scalar kernels
# One quaternion as 4 Python floats. Each kernel uses the vectorised function's formula, in the
# same order of operations; the public functions fall back to the vectorised path whenever a
# kernel returns None (not a single plain input, or an input the vectorised path must reject).


def _floats(x, size: int) -> list[float] | None:
    """The ``size`` entries of a 1-D float array / list / tuple as Python floats, else None."""
    if isinstance(x, np.ndarray):
        if x.shape != (size,) or x.dtype.kind != "f":
            return None
        return x.tolist()
    if isinstance(x, (list, tuple)) and len(x) == size and all(type(v) is float for v in x):
        return list(x)
    return None


def _unit4(q, atol: float = UNIT_QUAT_ATOL) -> tuple[float, float, float, float] | None:
    """``q / |q|`` of one quaternion (as :func:`check_quat`); None if not single, finite and unit."""
    f = _floats(q, 4)
    if f is None:
        return None
    w, x, y, z = f
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(norm) or abs(norm - 1.0) > atol:
        return None
    return w / norm, x / norm, y / norm, z / norm


def _mul4(a, b) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _log4(q) -> tuple[float, float, float] | None:
    """:func:`quat_to_rotvec` of one quaternion (renormalised first, as there)."""
    a = _unit4(q)
    if a is None:
        return None
    w, x, y, z = a
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < _SMALL_ANGLE:
        scale = 2.0 / w - 2.0 * s * s / (3.0 * w**3)
    else:
        scale = 2.0 * math.atan2(s, w) / s
    return scale * x, scale * y, scale * z


def _exp4(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """:func:`quat_from_rotvec` of one rotation vector."""
    theta = math.sqrt(rx * rx + ry * ry + rz * rz)
    k = 0.5 - theta * theta / 48.0 if theta < _SMALL_ANGLE else math.sin(0.5 * theta) / theta
    return math.cos(0.5 * theta), k * rx, k * ry, k * rz


# --------------------------------------------------------------------------- validation


def as_finite_array(x, name: str, tail: tuple[int, ...], *, exact: bool = False) -> np.ndarray:
    """``x`` as a float64 array of shape ``(..., *tail)`` (``exact``: exactly ``tail``) with finite
    entries, else GeometryError."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} must be a numeric array, got {type(x).__name__}") from exc
    k = len(tail)
    if a.ndim < k or a.shape[a.ndim - k :] != tail or (exact and a.ndim != k):
        want = ", ".join(([] if exact else ["..."]) + [str(d) for d in tail])
        raise GeometryError(f"{name} must have shape ({want}{',' if exact and k == 1 else ''}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise GeometryError(f"{name} contains non-finite values (nan or inf)")
    return a


def _broadcast_lead(*shapes: tuple[int, ...], what: str) -> tuple[int, ...]:
    try:
        return np.broadcast_shapes(*shapes)
    except ValueError as exc:
        raise GeometryError(f"{what}: leading shapes {shapes} do not broadcast") from exc


def check_quat(q, atol: float = UNIT_QUAT_ATOL, name: str = "q") -> np.ndarray:
    """Validate unit quaternions ``q`` (..., 4) and return them as float64.

    Raises GeometryError for a wrong shape, non-finite entries, or ``| |q| - 1 | > atol``
    (the message says to call :func:`quat_normalize`). The returned array is ``q / |q|``,
    i.e. exactly unit, so within-tolerance drift does not propagate.
    """
    single = _unit4(q, atol)
    if single is not None:
        return np.array(single)
    a = as_finite_array(q, name, (4,))
    norm = np.linalg.norm(a, axis=-1)
    dev = np.abs(norm - 1.0)
    if np.any(dev > atol):
        worst = float(np.max(dev))
        raise GeometryError(
            f"{name} is not a unit quaternion (w, x, y, z): | |q| - 1 | = {worst:.3g} > {atol=}; "
            "call quat_normalize(q) first"
        )
    return a / norm[..., None]


def check_rotation_matrix(R, atol: float = ROTATION_ATOL, name: str = "R") -> np.ndarray:
    """Validate rotation matrices ``R`` (..., 3, 3): ``max|R^T R - I| <= atol`` and ``det R > 0``."""
    a = as_finite_array(R, name, (3, 3))
    err = np.abs(np.swapaxes(a, -1, -2) @ a - np.eye(3))
    if a.size and float(np.max(err)) > atol:
        raise GeometryError(
            f"{name} is not orthonormal: max|R^T R - I| = {float(np.max(err)):.3g} > {atol=}; "
            "re-orthonormalise it (e.g. via SVD, or matrix_to_quat of a clean source)"
        )
    if np.any(np.linalg.det(a) <= 0.0):
        raise GeometryError(f"{name} has det <= 0: it is a reflection, not a rotation")
    return a


def check_transform(T, atol: float = ROTATION_ATOL, name: str = "T") -> np.ndarray:
    """Validate rigid transforms ``T`` (..., 4, 4): rotation block, bottom row ``[0, 0, 0, 1]``."""
    a = as_finite_array(T, name, (4, 4))
    bottom_err = np.abs(a[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0]))
    if a.size and float(np.max(bottom_err)) > atol:
        raise GeometryError(f"{name} is not homogeneous: its bottom row must be [0, 0, 0, 1]")
    check_rotation_matrix(a[..., :3, :3], atol=atol, name=f"{name}[..., :3, :3]")
    return a


# --------------------------------------------------------------------------- quaternions


def quat_normalize(q) -> np.ndarray:
    """``q / |q|`` for quaternions (..., 4); zero-norm (``|q| < 1e-12``) raises GeometryError."""
    a = as_finite_array(q, "q", (4,))
    norm = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise GeometryError("cannot normalise a zero quaternion (|q| < 1e-12)")
    return a / norm


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` (..., 4), broadcast over leading dims (any norm).

    ``(a ⊗ b)_w = a_w b_w - a_v·b_v``, ``(a ⊗ b)_v = a_w b_v + b_w a_v + a_v × b_v``;
    for rotations ``R(a ⊗ b) = R(a) R(b)``.
    """
    a = as_finite_array(a, "a", (4,))
    b = as_finite_array(b, "b", (4,))
    _broadcast_lead(a.shape[:-1], b.shape[:-1], what="quat_mul")
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q) -> np.ndarray:
    """Conjugate ``q* = (w, -x, -y, -z)`` (..., 4) (any norm)."""
    a = as_finite_array(q, "q", (4,))
    return a * np.array([1.0, -1.0, -1.0, -1.0])


def quat_inv(q) -> np.ndarray:
    """Inverse ``q⁻¹ = q* / |q|²`` (..., 4); equals ``q*`` for unit ``q``. Zero ``q`` raises."""
    a = as_finite_array(q, "q", (4,))
    n2 = np.sum(a * a, axis=-1, keepdims=True)
    if np.any(n2 < 1e-24):
        raise GeometryError("cannot invert a zero quaternion (|q| < 1e-12)")
    return quat_conj(a) / n2


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix ``R(q)`` (..., 3, 3) of unit quaternions (..., 4)."""
    single = _unit4(q)
    if single is not None:
        w, x, y, z = single
        return np.array(
            [
                [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
                [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
                [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
            ]
        )
    w, x, y, z = np.moveaxis(check_quat(q), -1, 0)
    R = np.empty(w.shape + (3, 3))
    R[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[..., 0, 1] = 2.0 * (x * y - w * z)
    R[..., 0, 2] = 2.0 * (x * z + w * y)
    R[..., 1, 0] = 2.0 * (x * y + w * z)
    R[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[..., 1, 2] = 2.0 * (y * z - w * x)
    R[..., 2, 0] = 2.0 * (x * z - w * y)
    R[..., 2, 1] = 2.0 * (y * z + w * x)
    R[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return R


def matrix_to_quat(R) -> np.ndarray:
    """Unit quaternion (..., 4) with ``w >= 0`` of rotation matrices (..., 3, 3).

    Shepperd's method: pick the largest of ``(tr, R00, R11, R22)`` to divide by, so the result
    is accurate for every rotation (no cancellation near 180°).
    """
    single = _matrix_to_quat_single(R)
    if single is not None:
        return single
    R = check_rotation_matrix(R)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    # Each candidate is 4 * (its largest component) * q; rows: w-, x-, y-, z-pivot.
    cand = np.stack(
        [
            np.stack([1.0 + tr, m21 - m12, m02 - m20, m10 - m01], axis=-1),
            np.stack([m21 - m12, 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20], axis=-1),
            np.stack([m02 - m20, m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21], axis=-1),
            np.stack([m10 - m01, m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22], axis=-1),
        ],
        axis=-2,
    )  # (..., 4, 4)
    pivot = np.argmax(np.stack([tr, m00, m11, m22], axis=-1), axis=-1)  # (...)
    q = np.take_along_axis(cand, pivot[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def _matrix_to_quat_single(R) -> np.ndarray | None:
    """:func:`matrix_to_quat` of one plain (3, 3) float rotation; None for anything else."""
    if not (isinstance(R, np.ndarray) and R.shape == (3, 3) and R.dtype.kind == "f"):
        return None
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist()
    cols = ((m00, m10, m20), (m01, m11, m21), (m02, m12, m22))
    worst = 0.0  # max |RᵀR − I|, as check_rotation_matrix
    for i in range(3):
        for j in range(3):
            ci, cj = cols[i], cols[j]
            worst = max(worst, abs(ci[0] * cj[0] + ci[1] * cj[1] + ci[2] * cj[2] - (1.0 if i == j else 0.0)))
    det = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20)
    if not (worst <= ROTATION_ATOL and det > 0.0):  # also False for nan: the vectorised path raises
        return None
    tr = m00 + m11 + m22
    cand = (
        (1.0 + tr, m21 - m12, m02 - m20, m10 - m01),
        (m21 - m12, 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20),
        (m02 - m20, m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21),
        (m10 - m01, m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22),
    )
    keys = (tr, m00, m11, m22)
    pivot = max(range(4), key=keys.__getitem__)  # first of equal maxima, as np.argmax
    w, x, y, z = cand[pivot]
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    sign = -1.0 if w / norm < 0.0 else 1.0
    return np.array([sign * w / norm, sign * x / norm, sign * y / norm, sign * z / norm])


def quat_from_axis_angle(axis, angle_rad) -> np.ndarray:
    """``q = (cos(θ/2), sin(θ/2) n)`` with ``n = axis / |axis|``; axis (..., 3), angle (...) [rad]."""
    ax = as_finite_array(axis, "axis", (3,))
    ang = as_finite_array(angle_rad, "angle_rad", ())
    norm = np.linalg.norm(ax, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise GeometryError("axis must be non-zero (|axis| < 1e-12)")
    lead = _broadcast_lead(ax.shape[:-1], ang.shape, what="quat_from_axis_angle")
    half = 0.5 * ang[..., None]
    w = np.broadcast_to(np.cos(half), lead + (1,))
    v = np.broadcast_to(np.sin(half) * (ax / norm), lead + (3,))
    return np.concatenate([w, v], axis=-1)


def quat_from_rotvec(rv) -> np.ndarray:
    """Exponential map ``exp(r) = (cos(θ/2), sin(θ/2)/θ · r)``, ``θ = |r|``; rv (..., 3) [rad]."""
    r = as_finite_array(rv, "rv", (3,))
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    k = np.where(small, 0.5 - theta * theta / 48.0, np.sin(0.5 * theta) / safe)
    return np.concatenate([np.cos(0.5 * theta), k * r], axis=-1)


def quat_to_rotvec(q) -> np.ndarray:
    """Logarithm ``r = θ n`` (..., 3) of unit quaternions, shortest: ``θ = 2 atan2(|v|, |w|) ∈ [0, π]``."""
    single = _log4(q)
    if single is not None:
        return np.array(single)
    a = check_quat(q)
    a = np.where(a[..., :1] < 0.0, -a, a)  # q ≡ -q: take the w >= 0 representative
    w = a[..., :1]
    v = a[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    small = s < _SMALL_ANGLE
    safe = np.where(small, 1.0, s)
    # θ/s with θ = 2 atan2(s, w); series for s -> 0 (then w ≈ 1): 2/w - 2 s²/(3 w³)
    scale = np.where(small, 2.0 / w - 2.0 * s * s / (3.0 * w**3), 2.0 * np.arctan2(s, w) / safe)
    return scale * v


def quat_from_yaw(yaw_rad) -> np.ndarray:
    """Rotation about world z: ``q = (cos(ψ/2), 0, 0, sin(ψ/2))``; yaw (...) [rad] -> (..., 4)."""
    y = as_finite_array(yaw_rad, "yaw_rad", ())
    z = np.zeros_like(y)
    return np.stack([np.cos(0.5 * y), z, z, np.sin(0.5 * y)], axis=-1)


def yaw_of_quat(q) -> np.ndarray:
    """ZYX yaw ``ψ = atan2(2(wz + xy), 1 - 2(y² + z²))`` ∈ (-π, π] of unit quaternions (..., 4)."""
    w, x, y, z = np.moveaxis(check_quat(q), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_rotate(q, v) -> np.ndarray:
    """``R(q) v`` for unit q (..., 4) and vectors v (..., 3), broadcast over leading dims.

    Uses ``t = 2 u × v``, ``v' = v + w t + u × t`` with ``q = (w, u)``.
    """
    a = check_quat(q)
    vv = as_finite_array(v, "v", (3,))
    _broadcast_lead(a.shape[:-1], vv.shape[:-1], what="quat_rotate")
    w = a[..., :1]
    u = a[..., 1:]
    t = 2.0 * np.cross(u, vv)
    return vv + w * t + np.cross(u, t)


def quat_error_rotvec(q_target, q_current) -> np.ndarray:
    """World-frame rotation vector ``r`` (..., 3) with ``exp(r) ⊗ q_current = q_target``.

    ``r = log(q_target ⊗ q_current*)``, shortest path (``|r| <= π``); unit quaternions (..., 4).
    """
    t, c = _unit4(q_target), _unit4(q_current)
    if t is not None and c is not None:
        single = _log4(_mul4(t, (c[0], -c[1], -c[2], -c[3])))
        if single is not None:
            return np.array(single)
    qt = check_quat(q_target, name="q_target")
    qc = check_quat(q_current, name="q_current")
    return quat_to_rotvec(quat_mul(qt, quat_conj(qc)))


def slerp(q0, q1, t) -> np.ndarray:
    """Spherical interpolation ``q(t) = q0 ⊗ exp(t · log(q0* ⊗ q1))`` along the shortest arc.

    q0, q1: unit quaternions (..., 4); t: (...) broadcast with their leading dims (values
    outside [0, 1] extrapolate). ``q(0) = q0``; ``q(1) = ±q1`` (same rotation; the sign
    of ``q0`` is kept, so a sweep over t is sign-continuous).
    """
    a1, b1 = _unit4(q0), _unit4(q1)
    if a1 is not None and b1 is not None and isinstance(t, (float, int, np.floating, np.integer)) and math.isfinite(t):
        rel = _log4(_mul4((a1[0], -a1[1], -a1[2], -a1[3]), b1))
        if rel is not None:
            tt = float(t)
            return np.array(_mul4(a1, _exp4(tt * rel[0], tt * rel[1], tt * rel[2])))
    a = check_quat(q0, name="q0")
    b = check_quat(q1, name="q1")
    tt = as_finite_array(t, "t", ())
    _broadcast_lead(a.shape[:-1], b.shape[:-1], tt.shape, what="slerp")
    rel = quat_to_rotvec(quat_mul(quat_conj(a), b))
    return quat_mul(a, quat_from_rotvec(tt[..., None] * rel))


def quat_sign_continuous(qs, *, positive_first_w: bool = False) -> np.ndarray:
    """Flip signs along a trajectory (..., N, 4) so that ``q_k · q_{k-1} >= 0`` for every k.

    The first sample keeps its sign, unless ``positive_first_w`` (then it gets ``w >= 0``, and
    the result depends only on the rotations, not on the signs of the input). Norms are
    unchanged; the rotations are unchanged.
    """
    a = as_finite_array(qs, "qs", (4,))
    if a.ndim < 2:
        raise GeometryError(f"qs must be a trajectory of shape (..., N, 4), got {a.shape}")
    if a.shape[-2] == 0:
        return a.copy()
    dots = np.sum(a[..., 1:, :] * a[..., :-1, :], axis=-1)  # (..., N-1)
    step = np.where(dots < 0.0, -1.0, 1.0)
    first = np.ones(a.shape[:-2] + (1,))
    if positive_first_w:
        first = np.where(a[..., :1, 0] < 0.0, -1.0, 1.0)
    sign = np.cumprod(np.concatenate([first, step], axis=-1), axis=-1)
    return a * sign[..., None]


def rpy_to_quat(rpy) -> np.ndarray:
    """ZYX Euler angles rpy = (roll, pitch, yaw) (..., 3) [rad] -> q (..., 4).

    ``R = Rz(yaw) Ry(pitch) Rx(roll)``, i.e. ``q = q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll)``.
    """
    a = as_finite_array(rpy, "rpy", (3,))
    cr, sr = np.cos(0.5 * a[..., 0]), np.sin(0.5 * a[..., 0])
    cp, sp = np.cos(0.5 * a[..., 1]), np.sin(0.5 * a[..., 1])
    cy, sy = np.cos(0.5 * a[..., 2]), np.sin(0.5 * a[..., 2])
    return np.stack(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ],
        axis=-1,
    )


def quat_to_rpy(q) -> np.ndarray:
    """Unit q (..., 4) -> ZYX (roll, pitch, yaw) (..., 3) [rad], pitch ∈ [-π/2, π/2].

    ``roll = atan2(2(wx + yz), 1 - 2(x² + y²))``, ``pitch = asin(2(wy - xz))``,
    ``yaw = atan2(2(wz + xy), 1 - 2(y² + z²))``. At pitch = ±π/2 (gimbal lock) only
    ``roll ∓ yaw`` is determined.
    """
    single = _unit4(q)
    if single is not None:
        w, x, y, z = single
        return np.array(
            [
                math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
                math.asin(min(max(2.0 * (w * y - x * z), -1.0), 1.0)),
                math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
            ]
        )
    w, x, y, z = np.moveaxis(check_quat(q), -1, 0)
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - x * z), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)
