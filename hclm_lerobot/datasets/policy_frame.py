"""The policy's view of a running :class:`~hclm_lerobot.tasks.session.Session`: 16-vectors in a frame.

One object, :class:`PolicyFrame`, converts between the session's world-frame quantities and the
dual-robot 16-vector layout of :mod:`hclm_lerobot.datasets.schema` in the frame a policy lives in:

* ``BW`` (canonical): poses relative to ``T_world_ref = T_wb1(0)``,
  ``T_ref_e = T_world_ref⁻¹ · T_world_e``;
* ``W`` (world): poses as they are (``T_world_ref = I`` for the conversion).

It is shared by the robot plugin (``robots/``), the gymnasium env (``envs/``), the recorder and
``hclm-eval``, so all of them produce the same numbers for the same state.

Quaternion signs (``q`` and ``-q`` are one rotation). Within an episode the observed quaternions are
*sign-continuous*: the first one of each robot gets ``w >= 0``, each later one the sign closest to
its predecessor (``q_k · q_{k-1} >= 0``). Actions made from world targets (:meth:`world_to_action`)
take the sign closest to the latest observed quaternion of the same robot, so state and action agree.
Actions going the other way (:meth:`action_to_world`) keep their sign.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from hclm_lerobot.datasets.schema import (
    GRIPPER_INDICES,
    IMAGE_KEYS,
    NUM_ROBOTS,
    POS_SLICES,
    QUAT_SLICES,
    STATE_DIM,
)
from hclm_lerobot.errors import ActionError
from hclm_lerobot.geometry import CanonicalFrame, Frame

__all__ = ["CAMERA_NAMES", "EE_SIGN_REFERENCE", "PolicyFrame", "WorldTargets", "align_quat_signs", "pack_state", "unpack_state"]

# Camera names of the wrist images as robots and envs report them (LeRobot adds "observation.images.").
CAMERA_NAMES: tuple[str, ...] = tuple(key.removeprefix("observation.images.") for key in IMAGE_KEYS)
POSE_DIM = 7  # pos (3) + quat (4) per object in an environment state
_MIN_QUAT_NORM = 1e-6  # below this an action quaternion cannot be normalised


class WorldTargets(NamedTuple):
    """Both robots' world-frame EE targets: pos (2, 3) [m], unit quat (2, 4) (w, x, y, z), gripper (2,)."""

    pos: np.ndarray
    quat: np.ndarray
    gripper: np.ndarray


def pack_state(pos: np.ndarray, quat: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    """pos (2, 3), quat (2, 4), gripper (2,) -> the (16,) float64 layout of ``schema.STATE_NAMES``."""
    out = np.empty(STATE_DIM)
    for r in range(NUM_ROBOTS):
        out[POS_SLICES[r]] = pos[r]
        out[QUAT_SLICES[r]] = quat[r]
        out[GRIPPER_INDICES[r]] = gripper[r]
    return out


def unpack_state(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`pack_state`: (16,) -> pos (2, 3), quat (2, 4), gripper (2,) (float64 copies)."""
    v = np.asarray(v, dtype=np.float64)
    pos = np.stack([v[s] for s in POS_SLICES])
    quat = np.stack([v[s] for s in QUAT_SLICES])
    grip = np.array([v[i] for i in GRIPPER_INDICES])
    return pos, quat, grip


# Sign references for an episode's first EE quaternions (policy frame): robot 1 faces +x, robot 2
# faces it (−x) in every nominal layout, so their EE orientations stay well inside these hemispheres.
# ``w >= 0`` alone would be ambiguous for robot 2 (``q ≈ (0, 0, 0, ±1)``): its sign would differ
# from episode to episode and make the policy's quaternion targets bimodal.
EE_SIGN_REFERENCE = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def align_quat_signs(quat: np.ndarray, reference: np.ndarray | None) -> np.ndarray:
    """Flip each quaternion of ``quat (..., 4)`` so that ``q · q_ref >= 0``; without a reference, ``w >= 0``."""
    q = np.array(quat, dtype=np.float64)
    if reference is None:
        flip = q[..., 0] < 0.0
    else:
        flip = np.sum(q * reference, axis=-1) < 0.0
    q[flip] *= -1.0
    return q


class PolicyFrame:
    """World <-> policy-frame conversions for one episode after another (see the module docstring).

    Call :meth:`begin_episode` with the session's canonical frame at every reset; it also forgets
    the previous episode's quaternion signs.
    """

    def __init__(self, frame: str | Frame = Frame.BW) -> None:
        self.frame = Frame.parse(frame)
        self._canonical = CanonicalFrame.identity()
        self._last_quat: np.ndarray | None = None  # (2, 4) latest observed EE quats, policy frame
        self._last_env_quat: np.ndarray | None = None  # (k, 4) latest env-state quats, policy frame

    @property
    def name(self) -> str:
        """``"BW"`` or ``"W"`` (the spelling configs and datasets use)."""
        return self.frame.name

    @property
    def transform(self) -> CanonicalFrame:
        """The conversion in use: the episode's canonical frame for BW, the identity for W."""
        return self._canonical if self.frame is Frame.BW else CanonicalFrame.identity()

    @property
    def _sign_reference(self) -> np.ndarray:
        """The EE quaternions new ones are sign-aligned with: the latest state, else the references."""
        return EE_SIGN_REFERENCE if self._last_quat is None else self._last_quat

    def begin_episode(self, canonical: CanonicalFrame) -> None:
        """Start an episode whose canonical frame is ``canonical`` (``Session.canonical``)."""
        self._canonical = canonical
        self._last_quat = None
        self._last_env_quat = None

    # -- observations -----------------------------------------------------------------------------
    def state(self, ee_pos: np.ndarray, ee_quat: np.ndarray, gripper: np.ndarray) -> np.ndarray:
        """World EE poses pos (2, 3), quat (2, 4) and gripper (2,) -> (16,) in the policy frame.

        Advances the sign memory: the returned quaternions are continuous with the previous call's.
        """
        pos, quat = self.transform.to_canonical(ee_pos, ee_quat)
        quat = align_quat_signs(quat, self._sign_reference)
        self._last_quat = quat
        return pack_state(pos, quat, np.asarray(gripper, dtype=np.float64))

    def env_state(self, env_state_world: np.ndarray) -> np.ndarray:
        """World environment state (7 k,) (per object pos (3) + quat (4)) -> the same in the policy frame."""
        poses = np.asarray(env_state_world, dtype=np.float64).reshape(-1, POSE_DIM)
        pos, quat = self.transform.to_canonical(poses[:, :3], poses[:, 3:])
        quat = align_quat_signs(quat, self._last_env_quat)
        self._last_env_quat = quat
        return np.concatenate([pos, quat], axis=1).reshape(-1)

    # -- actions ----------------------------------------------------------------------------------
    def action_to_world(self, action: np.ndarray) -> WorldTargets:
        """A (16,) action in the policy frame -> world targets (quaternions normalised, sign kept).

        Raises:
            ActionError: wrong shape, non-finite values or a quaternion of (near) zero norm.
        """
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ActionError(f"an action must be {STATE_DIM} numbers: {exc}") from exc
        if a.shape != (STATE_DIM,):
            raise ActionError(
                f"an action has {STATE_DIM} values (per robot EE pos, quat w x y z, gripper), got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ActionError("the action contains NaN or inf; nothing was applied")
        pos, quat, grip = unpack_state(a)
        norms = np.linalg.norm(quat, axis=1)
        if np.any(norms < _MIN_QUAT_NORM):
            raise ActionError(f"an action quaternion has (near) zero norm {norms}; nothing was applied")
        quat = quat / norms[:, None]
        pos_w, quat_w = self.transform.from_canonical(pos, quat)
        return WorldTargets(pos_w, quat_w, grip)

    def world_to_action(self, pos: np.ndarray, quat: np.ndarray, gripper: np.ndarray) -> np.ndarray:
        """World targets -> a (16,) action in the policy frame, signs aligned with the latest state."""
        p, q = self.transform.to_canonical(pos, quat)
        return pack_state(p, align_quat_signs(q, self._sign_reference), np.asarray(gripper, dtype=np.float64))

    def world_to_action_keep_sign(self, pos: np.ndarray, quat: np.ndarray, gripper: np.ndarray) -> np.ndarray:
        """World targets -> a (16,) action in the policy frame, each quaternion keeping its sign.

        The exact inverse of :meth:`action_to_world` (up to normalisation): use it to report what
        was applied for a given action.
        """
        p, q = self.transform.to_canonical(pos, quat)
        return pack_state(p, q, np.asarray(gripper, dtype=np.float64))
