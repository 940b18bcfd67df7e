"""The dual-robot LeRobotDataset schema: one source of truth for feature keys, names and layout.

Every frame holds, for both robots ``i in (1, 2)``, the end-effector pose and gripper, packed as
16 floats (robot 1 first, then robot 2)::

    [robot{i}.ee.x, .y, .z [m], robot{i}.ee.qw, .qx, .qy, .qz (unit quaternion w, x, y, z),
     robot{i}.gripper (0 open, 1 closed)]

``observation.state`` and ``action`` (absolute EE targets + gripper command) use this layout in the
*configured* frame (canonical ``BW`` or world ``W``). So that one recording serves both frames, a
frame also carries the world-frame copies ``observation.world.state``, ``action.world``,
``observation.world.environment_state`` (optional), the two base poses
``observation.world.base_pose`` (14: per robot pos (3) + quat (4)) and the canonical reference
``observation.T_world_ref`` (4x4 row-major, 16).

:func:`select_frame_features` maps either frame onto the policy-facing keys (``observation.state``,
``action``, ``observation.environment_state``); :func:`validate_dataset_features` checks a features
dict against this contract. Nothing here imports LeRobot: the keys equal LeRobot's constants
(``OBS_STATE``, ``ACTION``, ``OBS_ENV_STATE``), which a test asserts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from hclm_lerobot.errors import DatasetError, GeometryError
from hclm_lerobot.geometry.canonical import Frame

__all__ = [
    "ACTION",
    "ACTION_NAMES",
    "ACTION_WORLD",
    "BASE_POSE_NAMES",
    "DUAL_ROBOT_TYPE",
    "FRAMES",
    "GRIPPER_INDICES",
    "IMAGE_KEYS",
    "NUM_ROBOTS",
    "OBS_BASE_POSE_WORLD",
    "OBS_ENV_STATE",
    "OBS_ENV_STATE_WORLD",
    "OBS_STATE",
    "OBS_STATE_WORLD",
    "OBS_T_WORLD_REF",
    "PER_ROBOT_DIM",
    "POS_SLICES",
    "QUAT_SLICES",
    "STATE_DIM",
    "STATE_NAMES",
    "T_WORLD_REF_NAMES",
    "SplitState",
    "dual_robot_features",
    "frame_key_map",
    "select_frame_features",
    "split_state",
    "state_vector",
    "validate_dataset_features",
]

# Frame names as written in configs ("BW", "W"); parsing (case-insensitive) is geometry.Frame's.
FRAMES: tuple[str, ...] = tuple(member.name for member in Frame)

# ``robot_type`` of every dual-robot dataset, recorded (hclm-record) or imported (hclm-import-umi):
# one value, so LeRobot's own tools (``lerobot-edit-dataset --operation.type merge``) join them.
DUAL_ROBOT_TYPE = "hclm_dual_sim"

NUM_ROBOTS = 2
PER_ROBOT_DIM = 8  # pos (3) + quat (4) + gripper (1)
STATE_DIM = NUM_ROBOTS * PER_ROBOT_DIM  # 16

# Layout of the 16-vector, per robot r in (0, 1): offset 8 r.
POS_SLICES: tuple[slice, ...] = tuple(slice(8 * r, 8 * r + 3) for r in range(NUM_ROBOTS))
QUAT_SLICES: tuple[slice, ...] = tuple(slice(8 * r + 3, 8 * r + 7) for r in range(NUM_ROBOTS))
GRIPPER_INDICES: tuple[int, ...] = tuple(8 * r + 7 for r in range(NUM_ROBOTS))

_PER_ROBOT_FIELDS = ("ee.x", "ee.y", "ee.z", "ee.qw", "ee.qx", "ee.qy", "ee.qz", "gripper")
STATE_NAMES: tuple[str, ...] = tuple(
    f"robot{i}.{field}" for i in range(1, NUM_ROBOTS + 1) for field in _PER_ROBOT_FIELDS
)
ACTION_NAMES: tuple[str, ...] = STATE_NAMES
BASE_POSE_NAMES: tuple[str, ...] = tuple(
    f"robot{i}.base.{field}"
    for i in range(1, NUM_ROBOTS + 1)
    for field in ("x", "y", "z", "qw", "qx", "qy", "qz")
)
T_WORLD_REF_NAMES: tuple[str, ...] = tuple(f"T_world_ref.r{r}c{c}" for r in range(4) for c in range(4))

# Feature keys (equal to lerobot.utils.constants where LeRobot defines them).
OBS_STATE = "observation.state"
ACTION = "action"
OBS_ENV_STATE = "observation.environment_state"
OBS_STATE_WORLD = "observation.world.state"
ACTION_WORLD = "action.world"
OBS_ENV_STATE_WORLD = "observation.world.environment_state"
OBS_BASE_POSE_WORLD = "observation.world.base_pose"
OBS_T_WORLD_REF = "observation.T_world_ref"
IMAGE_KEYS: tuple[str, ...] = tuple(
    f"observation.images.robot{i}_wrist" for i in range(1, NUM_ROBOTS + 1)
)

DEFAULT_IMAGE_HW: tuple[int, int] = (128, 128)
_IMAGE_NAMES = ["height", "width", "channels"]  # LeRobot turns (h, w, c) into (c, h, w) on this name
_PAD_SUFFIX = "_is_pad"  # LeRobot's padding flag for delta-timestamp queries
_UNIT_QUAT_TOL = 1e-4

# Policy-facing key -> source key, per frame. Keys absent here pass through unchanged, except the
# frame-specific ones in _FRAME_SPECIFIC_KEYS, which are dropped from a frame view.
_FRAME_KEY_MAPS: dict[Frame, dict[str, str]] = {
    Frame.BW: {OBS_STATE: OBS_STATE, ACTION: ACTION, OBS_ENV_STATE: OBS_ENV_STATE},
    Frame.W: {OBS_STATE: OBS_STATE_WORLD, ACTION: ACTION_WORLD, OBS_ENV_STATE: OBS_ENV_STATE_WORLD},
}
_FRAME_SPECIFIC_KEYS = frozenset(
    {
        OBS_STATE,
        ACTION,
        OBS_ENV_STATE,
        OBS_STATE_WORLD,
        ACTION_WORLD,
        OBS_ENV_STATE_WORLD,
        OBS_BASE_POSE_WORLD,
        OBS_T_WORLD_REF,
    }
)
_OPTIONAL_POLICY_KEYS = frozenset({OBS_ENV_STATE})


class SplitState(NamedTuple):
    """One 16-vector split per robot: ``pos (..., 2, 3) [m]``, ``quat (..., 2, 4)`` (w, x, y, z),
    ``gripper (..., 2)`` (0 open, 1 closed)."""

    pos: np.ndarray
    quat: np.ndarray
    gripper: np.ndarray


def _float_feature(names: Sequence[str]) -> dict[str, Any]:
    return {"dtype": "float32", "shape": (len(names),), "names": list(names)}


def dual_robot_features(
    image_hw: tuple[int, int] = DEFAULT_IMAGE_HW,
    use_videos: bool = True,
    env_state_dim: int | None = None,
    env_state_names: Sequence[str] | None = None,
) -> dict[str, dict[str, Any]]:
    """The LeRobot v3 ``features`` dict for :meth:`LeRobotDataset.create`.

    Float features are ``{"dtype": "float32", "shape": (n,), "names": [...]}``; the wrist cameras are
    ``{"dtype": "video" | "image", "shape": (h, w, 3), "names": ["height", "width", "channels"]}``
    (uint8 frames, channel last). Pass ``use_videos`` to ``LeRobotDataset.create`` too: it refuses
    "video" features when ``use_videos=False``. LeRobot adds its own ``timestamp``/``index`` columns.

    Args:
        image_hw: wrist camera image size (height, width) [px].
        use_videos: store the cameras as MP4 ("video") rather than PNG ("image").
        env_state_dim: length of ``observation.environment_state`` (e.g. 7 per object: pos +
            quat); ``None`` leaves the environment state out. Also adds the world-frame copy.
        env_state_names: optional names for the environment state (their count sets the length).
    """
    if len(image_hw) != 2 or any(int(d) != d or d <= 0 for d in image_hw):
        raise DatasetError(f"{image_hw=} must be a pair of positive integers (height, width) [px].")
    if env_state_names is not None:
        env_state_names = list(env_state_names)
        if env_state_dim is not None and env_state_dim != len(env_state_names):
            raise DatasetError(
                f"{env_state_dim=} disagrees with {len(env_state_names)=}; give one or make them match."
            )
        env_state_dim = len(env_state_names)
    if env_state_dim is not None and env_state_dim <= 0:
        raise DatasetError(f"{env_state_dim=} must be positive, or None for no environment state.")

    image_spec = {
        "dtype": "video" if use_videos else "image",
        "shape": (int(image_hw[0]), int(image_hw[1]), 3),
        "names": list(_IMAGE_NAMES),
    }
    features: dict[str, dict[str, Any]] = {
        key: {**image_spec, "names": list(_IMAGE_NAMES)} for key in IMAGE_KEYS
    }
    features[OBS_STATE] = _float_feature(STATE_NAMES)
    features[ACTION] = _float_feature(ACTION_NAMES)
    features[OBS_STATE_WORLD] = _float_feature(STATE_NAMES)
    features[ACTION_WORLD] = _float_feature(ACTION_NAMES)
    features[OBS_BASE_POSE_WORLD] = _float_feature(BASE_POSE_NAMES)
    features[OBS_T_WORLD_REF] = _float_feature(T_WORLD_REF_NAMES)
    if env_state_dim is not None:
        names = env_state_names or [f"env.{k}" for k in range(env_state_dim)]
        features[OBS_ENV_STATE] = _float_feature(names)
        features[OBS_ENV_STATE_WORLD] = _float_feature(names)
    return features


def state_vector(ee_pos: Any, ee_quat: Any, gripper: Any) -> np.ndarray:
    """Pack both robots into the 16-vector layout (float32).

    Args:
        ee_pos: ``(..., 2, 3)`` end-effector positions [m].
        ee_quat: ``(..., 2, 4)`` unit quaternions (w, x, y, z).
        gripper: ``(..., 2)`` gripper states or commands (0 open, 1 closed).

    Returns:
        ``(..., 16)`` float32.

    Raises:
        GeometryError: wrong shapes, non-finite values or a non-unit quaternion.
    """
    pos = np.asarray(ee_pos, dtype=np.float64)
    quat = np.asarray(ee_quat, dtype=np.float64)
    grip = np.asarray(gripper, dtype=np.float64)
    if pos.shape[-2:] != (NUM_ROBOTS, 3):
        raise GeometryError(f"ee_pos must have shape (..., 2, 3), got {pos.shape}.")
    if quat.shape[-2:] != (NUM_ROBOTS, 4):
        raise GeometryError(f"ee_quat must have shape (..., 2, 4) (w, x, y, z), got {quat.shape}.")
    if grip.shape[-1:] != (NUM_ROBOTS,):
        raise GeometryError(f"gripper must have shape (..., 2), got {grip.shape}.")
    lead = pos.shape[:-2]
    if quat.shape[:-2] != lead or grip.shape[:-1] != lead:
        raise GeometryError(
            f"Leading dimensions differ: ee_pos {pos.shape}, ee_quat {quat.shape}, gripper {grip.shape}."
        )
    for name, arr in (("ee_pos", pos), ("ee_quat", quat), ("gripper", grip)):
        if not np.all(np.isfinite(arr)):
            raise GeometryError(f"{name} contains non-finite values.")
    norm_err = np.abs(np.linalg.norm(quat, axis=-1) - 1.0)
    if np.any(norm_err > _UNIT_QUAT_TOL):
        raise GeometryError(
            f"ee_quat must be unit quaternions (w, x, y, z); max |‖q‖ - 1| = {norm_err.max():.3g} "
            f"> {_UNIT_QUAT_TOL}. Normalise them before packing."
        )
    out = np.concatenate([pos, quat, grip[..., None]], axis=-1)  # (..., 2, 8)
    return out.reshape(*lead, STATE_DIM).astype(np.float32)


def split_state(v: Any) -> SplitState:
    """Inverse of :func:`state_vector`: ``(..., 16)`` -> :class:`SplitState` (float32 copies).

    Raises:
        DatasetError: the last dimension is not 16.
    """
    arr = np.asarray(v, dtype=np.float32)
    if arr.ndim == 0 or arr.shape[-1] != STATE_DIM:
        raise DatasetError(
            f"A dual-robot state/action vector has {STATE_DIM} floats in its last dimension, "
            f"got shape {arr.shape}."
        )
    per_robot = arr.reshape(*arr.shape[:-1], NUM_ROBOTS, PER_ROBOT_DIM)
    return SplitState(
        pos=per_robot[..., 0:3].copy(),
        quat=per_robot[..., 3:7].copy(),
        gripper=per_robot[..., 7].copy(),
    )


def frame_key_map(frame: str | Frame) -> dict[str, str]:
    """Policy-facing key -> key that holds it in a dual-frame dataset, for ``frame`` ("BW" or "W",
    case-insensitive; ConfigError otherwise)."""
    return dict(_FRAME_KEY_MAPS[Frame.parse(frame)])


def select_frame_features(batch_or_features: Mapping[str, Any], frame: str | Frame) -> dict[str, Any]:
    """The view of a dual-frame features dict, frame dict or batch that a ``frame`` policy sees.

    Works on anything keyed by feature name (a ``features`` dict of specs, a recorded frame, a
    dataset item or batch): the values of ``frame``'s source keys are put on ``observation.state``,
    ``action`` and ``observation.environment_state`` (for "W" they come from
    ``observation.world.state``, ``action.world``, ``observation.world.environment_state``), with their
    ``*_is_pad`` flags; the other frame-specific keys (the other frame's copies, base poses,
    ``T_world_ref``) are dropped; everything else (images, ``task``, indices) passes through.
    Values are not copied.

    Raises:
        ConfigError: unknown frame.
        DatasetError: a required key (state/action) missing, or only one frame holding an
            environment state.
    """
    frame = Frame.parse(frame)
    key_map = frame_key_map(frame)
    out = {
        k: v
        for k, v in batch_or_features.items()
        if k not in _FRAME_SPECIFIC_KEYS and not _is_pad_of_frame_key(k)
    }
    for dst, src in key_map.items():
        if src not in batch_or_features:
            if dst in _OPTIONAL_POLICY_KEYS:
                other = frame_key_map(Frame.BW if frame is Frame.W else Frame.W)[dst]
                if other in batch_or_features:
                    raise DatasetError(
                        f"'{other}' is present but '{src}' is missing: a dataset serving both frames needs "
                        f"the environment state in both (record '{src}' too, or drop both)."
                    )
                continue
            raise DatasetError(f"'{src}' is missing; a {frame.name}-frame policy reads '{dst}' from it.")
        out[dst] = batch_or_features[src]
        if src + _PAD_SUFFIX in batch_or_features:
            out[dst + _PAD_SUFFIX] = batch_or_features[src + _PAD_SUFFIX]
    return out


def _is_pad_of_frame_key(key: str) -> bool:
    return key.endswith(_PAD_SUFFIX) and key[: -len(_PAD_SUFFIX)] in _FRAME_SPECIFIC_KEYS


def validate_dataset_features(
    features: Mapping[str, Mapping[str, Any]], *, require_images: bool = True
) -> None:
    """Check a LeRobot ``features`` dict (or ``dataset.meta.features``) against the dual-robot schema.

    Checks the presence, float dtype, shape and names of the state/action fields in both frames,
    the base poses and ``T_world_ref``; the wrist cameras (``image``/``video``, ``(h, w, 3)``, equal
    sizes) unless ``require_images=False``; and that an environment state, if any, exists in both
    frames with the same length.

    Raises:
        DatasetError: naming the first offending key and what was expected.
    """
    expected_vectors = {
        OBS_STATE: STATE_NAMES,
        ACTION: ACTION_NAMES,
        OBS_STATE_WORLD: STATE_NAMES,
        ACTION_WORLD: ACTION_NAMES,
        OBS_BASE_POSE_WORLD: BASE_POSE_NAMES,
        OBS_T_WORLD_REF: T_WORLD_REF_NAMES,
    }
    for key, names in expected_vectors.items():
        spec = _require(features, key)
        _check_float(key, spec, len(names))
        if spec.get("names") is not None and list(spec["names"]) != list(names):
            raise DatasetError(f"'{key}' names {list(spec['names'])} differ from the schema's {list(names)}.")

    env_keys = [k for k in (OBS_ENV_STATE, OBS_ENV_STATE_WORLD) if k in features]
    if len(env_keys) == 1:
        missing = ({OBS_ENV_STATE, OBS_ENV_STATE_WORLD} - set(env_keys)).pop()
        raise DatasetError(f"'{missing}' is missing: '{env_keys[0]}' needs its other-frame copy.")
    if env_keys:
        dim = tuple(features[OBS_ENV_STATE]["shape"])
        if len(dim) != 1:
            raise DatasetError(f"'{OBS_ENV_STATE}' must be 1-D, got shape {dim}.")
        for key in env_keys:
            _check_float(key, features[key], dim[0])

    if require_images:
        shapes = {}
        for key in IMAGE_KEYS:
            spec = _require(features, key)
            if spec.get("dtype") not in ("image", "video"):
                raise DatasetError(f"'{key}' must have dtype 'image' or 'video', got {spec.get('dtype')!r}.")
            shape = tuple(spec.get("shape", ()))
            if len(shape) != 3 or shape[2] != 3:
                raise DatasetError(f"'{key}' must have shape (h, w, 3), got {shape}.")
            if list(spec.get("names") or []) != _IMAGE_NAMES:
                raise DatasetError(
                    f"'{key}' names must be {_IMAGE_NAMES} (LeRobot reads the channel axis from them), "
                    f"got {spec.get('names')}."
                )
            shapes[key] = shape
        if len(set(shapes.values())) > 1:
            raise DatasetError(f"All wrist cameras must have the same size, got {shapes}.")


def _require(features: Mapping[str, Mapping[str, Any]], key: str) -> Mapping[str, Any]:
    if key not in features:
        raise DatasetError(
            f"Feature '{key}' is missing from the dataset; build the features with "
            f"hclm_lerobot.datasets.schema.dual_robot_features()."
        )
    return features[key]


def _check_float(key: str, spec: Mapping[str, Any], dim: int) -> None:
    if spec.get("dtype") not in ("float32", "float64"):
        raise DatasetError(f"'{key}' must have a float dtype, got {spec.get('dtype')!r}.")
    shape = tuple(spec.get("shape", ()))
    if shape != (dim,):
        raise DatasetError(f"'{key}' must have shape ({dim},), got {shape}.")
