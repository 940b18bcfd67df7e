"""Pre/post-processors of the HCLM diffusion policy, and its registered processor steps.

Pipelines (mirroring LeRobot's diffusion factory, plus three HCLM steps)::

    pre:  rename -> hclm_select_frame -> batch -> device -> normalize
    post: unnormalize -> cpu -> hclm_normalize_quaternions -> hclm_binarize_gripper

Normalisation lives here, so the model only sees normalised tensors; the two action steps run
*after* unnormalisation, so the action the caller gets is in SI units with unit quaternions
(``w >= 0``) and grippers in {0, 1}.

Frame selection. A dual-frame dataset (``hclm_lerobot.datasets.schema``) stores every quantity in
the canonical frame on the standard keys and a world-frame copy beside it. LeRobot 0.6.1 queries a
chunk of ``horizon`` future frames only for the key ``action`` (``resolve_delta_timestamps``) and
drops any other ``action.*`` key when it builds a transition, so ``action.world`` never reaches a
processor as a chunk. A "W" policy therefore gets its world-frame action chunk by composing the
canonical chunk with the episode's reference pose::

    p_W = R_W_ref p_BW + t_W_ref,   q_W = q_W_ref ⊗ q_BW

with ``(R, t)`` from ``observation.T_world_ref`` and ``q_W_ref`` from the recorded state pair
``q_W_ee ⊗ conj(q_BW_ee)`` of the same robot (so its sign follows the recorded world state's).
Its observation comes from ``observation.world.state`` / ``observation.world.environment_state``,
and the factory hands the normaliser the world-frame statistics under the standard keys.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import EnvTransition, PolicyAction, TransitionKey
from lerobot.processor import (
    PolicyProcessorPipeline,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot.processor.pipeline import PolicyActionProcessorStep, ProcessorStep, ProcessorStepRegistry

from hclm_lerobot.datasets.schema import (
    GRIPPER_INDICES,
    OBS_ENV_STATE,
    OBS_ENV_STATE_WORLD,
    OBS_STATE,
    OBS_STATE_WORLD,
    OBS_T_WORLD_REF,
    POS_SLICES,
    QUAT_SLICES,
    STATE_DIM,
    frame_key_map,
)
from hclm_lerobot.errors import ActionError, ConfigError, DatasetError
from hclm_lerobot.geometry.canonical import Frame

from .configuration_hclm_diffusion import HCLMDiffusionConfig

__all__ = [
    "HCLMBinarizeGripperProcessorStep",
    "HCLMNormalizeQuaternionsProcessorStep",
    "HCLMSelectFrameProcessorStep",
    "binarize_grippers",
    "bw_chunk_to_world",
    "frame_dataset_stats",
    "make_hclm_diffusion_pre_post_processors",
    "normalize_quaternions",
]

_QUAT_EPS = 1e-8  # below this norm a predicted quaternion is replaced by the identity
# Max disagreement between the recorded state pair and T_world_ref before the data is rejected.
_FRAME_CONSISTENCY_TOL = 1e-3  # [m] for positions, [-] for rotation-matrix entries


# --- Quaternion helpers on torch tensors, batched over leading dims. ---------------------------
# Same conventions as hclm_lerobot.geometry.se3 (w, x, y, z; Hamilton), which works on numpy;
# these run inside the pipelines on (possibly GPU) tensors.
def _quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a ⊗ b``; ``(..., 4)`` x ``(..., 4)`` -> ``(..., 4)``."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        dim=-1,
    )


def _quat_conj(q: Tensor) -> Tensor:
    return q * q.new_tensor((1.0, -1.0, -1.0, -1.0))


def _quat_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrix of a unit quaternion; ``(..., 4)`` -> ``(..., 3, 3)``."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        (
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ),
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def normalize_quaternions(action: Tensor) -> Tensor:
    """Each robot's quaternion of a ``(..., 16)`` action scaled to unit norm with ``w >= 0``.

    ``q`` and ``-q`` are the same rotation; ``w >= 0`` picks one. A quaternion of norm below
    1e-8 becomes the identity (1, 0, 0, 0). Returns a new tensor.
    """
    out = action.clone()
    for sl in QUAT_SLICES:
        q = out[..., sl]
        norm = torch.linalg.vector_norm(q, dim=-1, keepdim=True)
        identity = torch.zeros_like(q)
        identity[..., 0] = 1.0
        q = torch.where(norm > _QUAT_EPS, q / norm.clamp_min(_QUAT_EPS), identity)
        q = torch.where(q[..., :1] < 0, -q, q)
        out[..., sl] = q
    return out


def binarize_grippers(action: Tensor, threshold: float) -> Tensor:
    """Both gripper entries of a ``(..., 16)`` action set to 1.0 if ``>= threshold`` else 0.0."""
    out = action.clone()
    idx = list(GRIPPER_INDICES)
    out[..., idx] = (out[..., idx] >= threshold).to(out.dtype)
    return out


def _check_action(action: Tensor) -> None:
    if action.shape[-1:] != (STATE_DIM,):
        raise ActionError(
            f"A dual-robot action has {STATE_DIM} floats in its last dimension, "
            f"got shape {tuple(action.shape)}."
        )


def bw_chunk_to_world(
    action_bw: Tensor, state_bw: Tensor, state_w: Tensor, t_world_ref: Tensor
) -> Tensor:
    """Express a canonical-frame action (chunk) in the world frame.

    Args:
        action_bw: ``(B, H, 16)`` chunk or ``(B, 16)`` action in the canonical frame BW.
        state_bw: ``(B, T, 16)`` or ``(B, 16)`` observed state in BW; the last of T is "now".
        state_w: the same state in the world frame W (same shape as ``state_bw``).
        t_world_ref: ``(B, T, 16)`` or ``(B, 16)``, row-major 4x4 pose of BW in W.

    Returns:
        The action in W, same shape as ``action_bw``: ``p_W = R p + t``, ``q_W = q_W_ref ⊗ q``,
        grippers unchanged.

    Raises:
        DatasetError: shapes that do not fit, or a state pair that disagrees with ``T_world_ref``
            by more than 1e-3 (the world copies were recorded in another frame than claimed).
    """
    _check_action(action_bw)
    if action_bw.ndim not in (2, 3):
        raise DatasetError(
            f"Expected an action of shape (B, H, 16) or (B, 16), got {tuple(action_bw.shape)}."
        )

    def now(x: Tensor, name: str, width: int) -> Tensor:
        if x.shape[-1] != width or x.ndim not in (2, 3) or x.shape[0] != action_bw.shape[0]:
            raise DatasetError(
                f"'{name}' must have shape (B, T, {width}) or (B, {width}) with B={action_bw.shape[0]}, "
                f"got {tuple(x.shape)}."
            )
        return x[:, -1] if x.ndim == 3 else x

    s_bw = now(state_bw, OBS_STATE, STATE_DIM).to(action_bw.dtype)
    s_w = now(state_w, OBS_STATE_WORLD, STATE_DIM).to(action_bw.dtype)
    T = now(t_world_ref, OBS_T_WORLD_REF, 16).to(action_bw.dtype).reshape(-1, 4, 4)
    R, t = T[:, :3, :3], T[:, :3, 3]  # (B, 3, 3), (B, 3)

    chunk = action_bw.ndim == 3
    out = action_bw.clone()
    for pos_sl, quat_sl in zip(POS_SLICES, QUAT_SLICES, strict=True):
        q_ref = _quat_mul(s_w[:, quat_sl], _quat_conj(s_bw[:, quat_sl]))  # (B, 4)
        q_ref = q_ref / torch.linalg.vector_norm(q_ref, dim=-1, keepdim=True).clamp_min(_QUAT_EPS)
        rot_err = (_quat_to_matrix(q_ref) - R).abs().amax()
        pos_err = (torch.einsum("bij,bj->bi", R, s_bw[:, pos_sl]) + t - s_w[:, pos_sl]).abs().amax()
        if rot_err > _FRAME_CONSISTENCY_TOL or pos_err > _FRAME_CONSISTENCY_TOL:
            raise DatasetError(
                f"'{OBS_STATE_WORLD}' is not '{OBS_T_WORLD_REF}' applied to '{OBS_STATE}' "
                f"(rotation error {float(rot_err):.3g}, position error {float(pos_err):.3g} m); "
                "the world-frame copies must be T_world_ref · (canonical value)."
            )
        p = action_bw[..., pos_sl]
        q = action_bw[..., quat_sl]
        if chunk:
            out[..., pos_sl] = torch.einsum("bij,bhj->bhi", R, p) + t[:, None]
            out[..., quat_sl] = _quat_mul(q_ref[:, None].expand_as(q), q)
        else:
            out[..., pos_sl] = torch.einsum("bij,bj->bi", R, p) + t
            out[..., quat_sl] = _quat_mul(q_ref, q)
    return out


# --- Processor steps -------------------------------------------------------------------------------
@dataclass
@ProcessorStepRegistry.register(name="hclm_select_frame")
class HCLMSelectFrameProcessorStep(ProcessorStep):
    """Put the ``frame``'s state, environment state and action on the standard keys.

    "BW": the identity (the standard keys already hold the canonical frame). "W": the observation's
    ``observation.world.state`` / ``observation.world.environment_state``, when present, replace
    ``observation.state`` / ``observation.environment_state``; a training action (chunk) is
    composed into the world frame with :func:`bw_chunk_to_world`. An observation without world
    copies (a robot that already reports in W) passes through. A canonical environment state
    without a world copy is an error for a policy that reads it (``use_env_state``) and is
    dropped otherwise, so a "W" policy never sees a canonical-frame input. Runs before batching
    and normalisation.
    """

    frame: str = "BW"
    use_env_state: bool = True

    def __post_init__(self) -> None:
        self.frame = Frame.parse(self.frame).name  # "BW" | "W"; ConfigError otherwise

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        if self.frame == Frame.BW.name:
            return transition
        new = transition.copy()
        obs = dict(new.get(TransitionKey.OBSERVATION) or {})
        action = new.get(TransitionKey.ACTION)
        dual_frame = OBS_STATE_WORLD in obs
        if isinstance(action, Tensor):
            missing = [k for k in (OBS_STATE, OBS_STATE_WORLD, OBS_T_WORLD_REF) if k not in obs]
            if missing:
                raise DatasetError(
                    f"Training a 'W' policy needs {missing} beside the action; record the dual-frame "
                    "schema (hclm_lerobot.datasets.schema.dual_robot_features)."
                )
            new[TransitionKey.ACTION] = bw_chunk_to_world(
                action, obs[OBS_STATE], obs[OBS_STATE_WORLD], obs[OBS_T_WORLD_REF]
            )
        if dual_frame:
            obs[OBS_STATE] = obs.pop(OBS_STATE_WORLD)
            if OBS_ENV_STATE_WORLD in obs:
                obs[OBS_ENV_STATE] = obs.pop(OBS_ENV_STATE_WORLD)
            elif OBS_ENV_STATE in obs and not self.use_env_state:
                obs.pop(OBS_ENV_STATE)
            elif OBS_ENV_STATE in obs:
                raise DatasetError(
                    f"'{OBS_ENV_STATE}' has no world-frame copy '{OBS_ENV_STATE_WORLD}'; a 'W' policy "
                    "cannot use the canonical one."
                )
        new[TransitionKey.OBSERVATION] = obs
        return new

    def get_config(self) -> dict[str, Any]:
        return {"frame": self.frame, "use_env_state": self.use_env_state}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features  # the standard keys keep their shapes


@dataclass
@ProcessorStepRegistry.register(name="hclm_normalize_quaternions")
class HCLMNormalizeQuaternionsProcessorStep(PolicyActionProcessorStep):
    """Unit quaternions with ``w >= 0`` for both robots of a ``(..., 16)`` action (after unnormalising)."""

    def action(self, action: PolicyAction) -> PolicyAction:
        _check_action(action)
        return normalize_quaternions(action)

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


@dataclass
@ProcessorStepRegistry.register(name="hclm_binarize_gripper")
class HCLMBinarizeGripperProcessorStep(PolicyActionProcessorStep):
    """Both gripper commands of a ``(..., 16)`` action to {0, 1}: 1 (closed) if ``>= threshold``."""

    threshold: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold < 1.0:
            raise ConfigError(f"{self.threshold=} must lie in (0, 1).")

    def action(self, action: PolicyAction) -> PolicyAction:
        _check_action(action)
        return binarize_grippers(action, self.threshold)

    def get_config(self) -> dict[str, Any]:
        return {"threshold": self.threshold}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


# --- Factory -----------------------------------------------------------------------------------------
def frame_dataset_stats(
    config: HCLMDiffusionConfig, dataset_stats: dict[str, dict[str, Any]] | None
) -> dict[str, dict[str, Any]] | None:
    """Dataset statistics with the ``config.frame``'s statistics on the standard keys.

    For "W" the normaliser must scale ``observation.state`` / ``action`` / the environment state
    with the world-frame copies' statistics, since :class:`HCLMSelectFrameProcessorStep` puts
    world-frame values there.

    Raises:
        DatasetError: a "W" config and statistics without the world-frame keys.
    """
    if dataset_stats is None or config.frame == Frame.BW.name:
        return dataset_stats
    stats = dict(dataset_stats)
    needed = {OBS_STATE, "action"} | ({OBS_ENV_STATE} if config.env_state_feature is not None else set())
    for dst, src in frame_key_map(config.frame).items():
        if src in dataset_stats:
            stats[dst] = dataset_stats[src]
        elif dst in needed:
            raise DatasetError(
                f"The dataset statistics have no '{src}'; a '{config.frame}' policy normalises "
                f"'{dst}' with them."
            )
    return stats


def make_hclm_diffusion_pre_post_processors(
    config: HCLMDiffusionConfig,
    dataset_stats: dict[str, dict[str, Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Pre- and post-processor of :class:`HCLMDiffusionPolicy` (found by LeRobot by name).

    Pre: rename observations (empty map; ``lerobot-train`` overrides it from ``--rename_map``) ->
    :class:`HCLMSelectFrameProcessorStep` -> add batch dim -> device -> normalise inputs and action.
    Post: unnormalise the action -> cpu -> :class:`HCLMNormalizeQuaternionsProcessorStep` ->
    :class:`HCLMBinarizeGripperProcessorStep` (if ``config.binarize_gripper``).

    Args:
        config: the policy config; ``input_features``/``output_features`` must be set (as
            ``make_policy`` does).
        dataset_stats: ``dataset.meta.stats`` of a dual-frame dataset (or None to load later).
    """
    if not isinstance(config, HCLMDiffusionConfig):
        raise ConfigError(f"Expected an HCLMDiffusionConfig, got {type(config).__name__}.")
    s = make_default_policy_processor_steps(config, frame_dataset_stats(config, dataset_stats))
    input_steps: list[ProcessorStep] = [
        s.rename_observations,
        HCLMSelectFrameProcessorStep(frame=config.frame, use_env_state=config.use_env_state),
        s.add_batch_dim,
        s.to_device,
        s.normalize,
    ]
    output_steps: list[ProcessorStep] = [s.unnormalize, s.to_cpu, HCLMNormalizeQuaternionsProcessorStep()]
    if config.binarize_gripper:
        output_steps.append(HCLMBinarizeGripperProcessorStep(threshold=config.gripper_threshold))
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)
