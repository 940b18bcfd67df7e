"""The canonical frame of an episode (DESIGN.md, "High level").

The joint policy sees and predicts every pose in the frame ``ref`` whose pose in the world is
``T_world_ref = T_wb1(0)``, the base pose of robot 1 at the first step of the episode:

    obs_i(t) = T_ref⁻¹ · T_we_i(t)        (pose of EE i in ref)

A rigid transform ``g`` applied to the whole world maps ``T_ref -> g T_ref`` and
``T_we -> g T_we``, so ``obs`` is unchanged: the "BW" frame. The baseline "W" uses raw world
poses, i.e. ``T_ref = I``.

Quaternion signs: single-pose methods compose quaternions (``q_ref* ⊗ q``) and keep the sign
of their input, so they are exact inverses of each other. Trajectory methods return
sign-continuous quaternions with ``w >= 0`` on the first sample: their output is a function of
the rotations only, hence the same for ``T`` and ``g·T`` whatever signs the inputs carry.
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from hclm_lerobot.errors import ConfigError, GeometryError
from hclm_lerobot.geometry.se3 import (
    as_finite_array,
    check_quat,
    check_transform,
    matrix_to_quat,
    quat_conj,
    quat_mul,
    quat_sign_continuous,
)
from hclm_lerobot.geometry.transform import invert_transform, pose_to_matrix

__all__ = ["Frame", "CanonicalFrame", "frame_transform"]


class Frame(str, Enum):
    """Frame the policy's poses are expressed in."""

    BW = "bw"
    """Canonical: base of robot 1 at t = 0 (``T_ref = T_wb1(0)``); invariant to world transforms."""
    W = "w"
    """World (baseline): ``T_ref = I``."""

    def __str__(self) -> str:
        return self.value

    @classmethod
    def parse(cls, s: "str | Frame") -> "Frame":
        """``Frame`` from a case-insensitive name ``"bw"`` / ``"w"`` (or a Frame); else ConfigError."""
        if isinstance(s, cls):
            return s
        if isinstance(s, str):
            key = s.strip().lower()
            for member in cls:
                if member.value == key:
                    return member
        choices = ", ".join(repr(m.value) for m in cls)
        raise ConfigError(f"unknown frame {s!r}: expected one of {choices} (case-insensitive)")


def _check_traj(pos, quat) -> tuple[np.ndarray, np.ndarray]:
    p = as_finite_array(pos, "pos", (3,))
    q = check_quat(quat, name="quat")
    if p.ndim != 2 or q.ndim != 2 or p.shape[0] != q.shape[0]:
        raise GeometryError(
            f"trajectory must be pos (N, 3) and quat (N, 4) with the same N, got {p.shape} and {q.shape}"
        )
    return p, q


class CanonicalFrame:
    """Maps poses between the world and the frame ``ref`` with pose ``T_world_ref`` (4x4, rigid).

    ``to_canonical``:   ``T_ref_e = T_world_ref⁻¹ · T_world_e``
    ``from_canonical``: ``T_world_e = T_world_ref · T_ref_e``

    Positions in [m]; quaternions (w, x, y, z). Immutable; the frame is a function of
    ``T_world_ref`` only (its quaternion is stored with ``w >= 0``).
    """

    __slots__ = ("_T_world_ref", "_T_ref_world", "_q_world_ref")

    def __init__(self, T_world_ref) -> None:
        T = check_transform(T_world_ref, name="T_world_ref")
        if T.shape != (4, 4):
            raise GeometryError(f"T_world_ref must be a single (4, 4) transform, got {T.shape}")
        T = T.copy()
        T.flags.writeable = False
        T_inv = invert_transform(T)
        T_inv.flags.writeable = False
        q = matrix_to_quat(T[:3, :3])
        q.flags.writeable = False
        self._T_world_ref = T
        self._T_ref_world = T_inv
        self._q_world_ref = q

    @classmethod
    def from_base_pose(cls, pos, quat) -> "CanonicalFrame":
        """``T_ref = T_wb1(0)`` from robot 1's base position (3,) [m] and unit quaternion (4,)."""
        p = as_finite_array(pos, "pos", (3,))
        q = check_quat(quat, name="quat")
        if p.shape != (3,) or q.shape != (4,):
            raise GeometryError(f"base pose must be pos (3,) and quat (4,), got {p.shape} and {q.shape}")
        return cls(pose_to_matrix(p, q))

    @classmethod
    def identity(cls) -> "CanonicalFrame":
        """The world frame itself (``T_ref = I``), used by the "W" baseline."""
        return cls(np.eye(4))

    @property
    def T_world_ref(self) -> np.ndarray:
        """Pose of ``ref`` in the world (4, 4), read-only."""
        return self._T_world_ref

    @property
    def T_ref_world(self) -> np.ndarray:
        """``T_world_ref⁻¹`` (4, 4), read-only."""
        return self._T_ref_world

    @property
    def is_identity(self) -> bool:
        return bool(np.array_equal(self._T_world_ref, np.eye(4)))

    def __repr__(self) -> str:
        p = np.array2string(self._T_world_ref[:3, 3], precision=4)
        q = np.array2string(self._q_world_ref, precision=4)
        return f"CanonicalFrame(pos={p}, quat_wxyz={q})"

    # ---- single poses (vectorised over leading dims) ----

    def to_canonical(self, pos, quat) -> tuple[np.ndarray, np.ndarray]:
        """World pose -> ref: ``p_ref = R_refᵀ (p - p_ref)``, ``q_ref_e = q_ref* ⊗ q``.

        pos (..., 3) [m], unit quat (..., 4) -> same shapes. The sign of ``quat`` is kept.
        """
        p = as_finite_array(pos, "pos", (3,))
        q = check_quat(quat, name="quat")
        R = self._T_ref_world[:3, :3]
        return p @ R.T + self._T_ref_world[:3, 3], quat_mul(quat_conj(self._q_world_ref), q)

    def from_canonical(self, pos, quat) -> tuple[np.ndarray, np.ndarray]:
        """Ref pose -> world: ``p = R_ref p_ref + p_ref``, ``q = q_ref ⊗ q_ref_e``; shapes as above."""
        p = as_finite_array(pos, "pos", (3,))
        q = check_quat(quat, name="quat")
        R = self._T_world_ref[:3, :3]
        return p @ R.T + self._T_world_ref[:3, 3], quat_mul(self._q_world_ref, q)

    # ---- trajectories ----

    def to_canonical_trajectory(self, pos, quat) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`to_canonical` on pos (N, 3), quat (N, 4); quaternions sign-continuous, first w >= 0."""
        p, q = _check_traj(pos, quat)
        pc, qc = self.to_canonical(p, q)
        return pc, quat_sign_continuous(qc, positive_first_w=True)

    def from_canonical_trajectory(self, pos, quat) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`from_canonical` on pos (N, 3), quat (N, 4); quaternions sign-continuous, first w >= 0."""
        p, q = _check_traj(pos, quat)
        pw, qw = self.from_canonical(p, q)
        return pw, quat_sign_continuous(qw, positive_first_w=True)

    # ---- homogeneous matrices ----

    def to_canonical_matrix(self, T_world_e) -> np.ndarray:
        """``T_ref_e = T_ref_world @ T_world_e`` for rigid (..., 4, 4)."""
        T = check_transform(T_world_e, name="T_world_e")
        return self._T_ref_world @ T

    def from_canonical_matrix(self, T_ref_e) -> np.ndarray:
        """``T_world_e = T_world_ref @ T_ref_e`` for rigid (..., 4, 4)."""
        T = check_transform(T_ref_e, name="T_ref_e")
        return self._T_world_ref @ T


def frame_transform(frame: "Frame | str", T_world_ref) -> CanonicalFrame:
    """The :class:`CanonicalFrame` a policy in ``frame`` uses: ``T_world_ref`` for BW, identity for W.

    ``T_world_ref`` (4, 4) is validated in both cases (it is ignored for W).
    """
    f = Frame.parse(frame)
    cf = CanonicalFrame(T_world_ref)
    return cf if f is Frame.BW else CanonicalFrame.identity()
