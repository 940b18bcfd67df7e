"""The HCLM joint diffusion policy: LeRobot's Diffusion Policy on the dual-robot layout.

The network is LeRobot's ``DiffusionPolicy`` (a 1-D conditional U-Net denoising a chunk of
``horizon`` 16-float actions, conditioned on ``n_obs_steps`` of state, wrist-camera features and
environment state). What is HCLM-specific lives in the config (sizes, frame, which inputs), in the
processors (frame selection, unit quaternions, binary grippers; ``processor_hclm_diffusion``) and,
with ``config.relative_actions``, in :class:`HCLMDiffusionModel`: the U-Net denoises both EE
positions as residuals from the current EE positions, and the model adds them back, so
``select_action`` / ``predict_action_chunk`` keep returning (normalised) absolute targets and every
caller — ``lerobot-eval``'s per-step queue included — sees the same action space as the dataset.
Always run the model between the preprocessor and postprocessor made by
``make_pre_post_processors``; its raw output is a normalised action.

Two more, in :class:`HCLMDiffusionPolicy` / :class:`HCLMDiffusionModel`: an exponential
moving average of the weights that samples the actions (``config.use_ema``, updated through
LeRobot's ``policy.update()`` hook), and a consensus over ``config.num_action_samples`` chunks
sampled for the same observation, in one batched U-Net pass over one encoding of the observation
(their mean; :meth:`HCLMDiffusionModel.generate_actions`).
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from torch import Tensor, nn

from lerobot.configs import NormalizationMode
from lerobot.utils.constants import OBS_IMAGES
from lerobot.policies.diffusion.modeling_diffusion import DiffusionConditionalUnet1d, DiffusionModel, DiffusionPolicy
from lerobot.policies.pretrained import PreTrainedPolicy

from hclm_lerobot.datasets.schema import ACTION, OBS_ENV_STATE, OBS_STATE, POS_SLICES
from hclm_lerobot.errors import ConfigError, DatasetError

from .configuration_hclm_diffusion import HCLMDiffusionConfig
from .sampling import ddim_sample, supports_fast_ddim
from .vision import HCLMRgbEncoder

__all__ = ["HCLMDiffusionModel", "HCLMDiffusionPolicy", "position_affine"]

# The 6 position entries of a 16-float state/action: robot 1 xyz, robot 2 xyz.
POSITION_INDICES: tuple[int, ...] = tuple(i for sl in POS_SLICES for i in range(sl.start, sl.stop))
PROP_POSE_DIM = 7  # observation.environment_state: per prop position (3) + quaternion (4)
_EPS = 1e-8  # LeRobot's normaliser epsilon


def position_affine(
    stats: dict[str, Any] | None, mode: NormalizationMode | str, indices: tuple[int, ...] = POSITION_INDICES
) -> tuple[Tensor, Tensor]:
    """``(offset, scale)`` of the entries ``indices`` such that ``x = offset + scale * x_normalised``.

    The inverse of LeRobot's normaliser (``lerobot.processor.normalize_processor``) restricted to
    those entries (by default the 6 EE positions of a state/action): MIN_MAX ``x_n = 2 (x - min) / (max - min) - 1`` gives
    ``offset = (max + min) / 2``, ``scale = (max - min) / 2`` (``max - min`` replaced by 1e-8 where
    it is 0); MEAN_STD ``x_n = (x - mean) / (std + 1e-8)`` gives ``offset = mean``,
    ``scale = std + 1e-8``; IDENTITY gives ``(0, 1)``.

    Raises:
        ConfigError: another normalisation mode.
        DatasetError: the statistics lack the entries the mode needs, or have the wrong length.
    """
    mode = NormalizationMode(mode)
    idx = list(indices)

    def get(key: str) -> Tensor:
        if stats is None or key not in stats:
            raise DatasetError(f"relative actions with {mode.value} normalisation need the '{key}' statistic.")
        value = torch.as_tensor(stats[key], dtype=torch.float32).reshape(-1)
        if value.numel() <= max(idx):
            raise DatasetError(f"the '{key}' statistic has {value.numel()} entries; expected more than {max(idx)}.")
        return value[idx]

    if mode is NormalizationMode.IDENTITY:
        return torch.zeros(len(idx)), torch.ones(len(idx))
    if mode is NormalizationMode.MIN_MAX:
        lo, hi = get("min"), get("max")
        denom = torch.where(hi - lo == 0, torch.full_like(hi, _EPS), hi - lo)
        return lo + denom / 2, denom / 2
    if mode is NormalizationMode.MEAN_STD:
        return get("mean"), get("std") + _EPS
    raise ConfigError(f"relative actions support MIN_MAX, MEAN_STD and IDENTITY normalisation, not {mode.value}.")


class HCLMDiffusionModel(DiffusionModel):
    """LeRobot's ``DiffusionModel`` whose U-Net sees EE positions as residuals from "now".

    With ``p_now`` the last observed EE position of a robot (``observation.state[:, -1]``) and
    ``s = config.relative_position_scale_m``, every position entry of the action chunk is replaced
    in the diffusion target by ``dp = (p - p_now) / s``; quaternions and grippers stay as they are
    (normalised absolute values). :meth:`generate_actions` inverts it, ``p = p_now + s * dp``, and
    re-normalises, so the chunk it returns is the same normalised absolute action as without
    residuals. Normalised <-> metric uses the dataset statistics of state and action (buffers,
    saved with the weights; :func:`position_affine`).

    With ``config.object_relative_features`` and an environment state (7 floats per prop: position,
    quaternion), the U-Net's conditioning also gets, per observation step, every prop's position
    relative to every EE, ``(p_prop_k - p_ee_i) / s``: where the rod is *from the gripper* is what
    a reach needs, and the network then does not have to form that difference from two inputs
    on different scales.

    Why: min-max normalisation over a whole task squeezes a centimetre into 0.01 of the [-1, 1]
    range (the carry spans 1.4 m); the residual over one 0.8 s chunk spans a few tens of
    centimetres, so the same network error costs several times less, and the target is anchored
    on where the arm actually is.
    """

    def __init__(self, config: HCLMDiffusionConfig):
        # LeRobot's DiffusionModel.__init__ without its ResNet encoder: the cameras go through
        # HCLMRgbEncoder (vision.py), and the U-Net's conditioning width counts the HCLM features.
        nn.Module.__init__(self)
        self.config = config
        n = len(POSITION_INDICES)
        self.register_buffer("position_index", torch.tensor(POSITION_INDICES), persistent=False)
        for name in ("state_pos_offset", "state_pos_scale", "action_pos_offset", "action_pos_scale"):
            self.register_buffer(name, torch.full((n,), float("nan")))
        dim = config.robot_state_feature.shape[0]  # conditioning floats per observation step
        image_dim = 0  # per image step
        if config.image_features:
            n_cameras = len(config.image_features)
            if config.use_separate_rgb_encoder_per_camera:
                self.rgb_encoder = nn.ModuleList([HCLMRgbEncoder(config) for _ in range(n_cameras)])
                image_dim = self.rgb_encoder[0].feature_dim * n_cameras
            else:
                self.rgb_encoder = HCLMRgbEncoder(config)
                image_dim = self.rgb_encoder.feature_dim * n_cameras
        env = config.env_state_feature
        self.n_props = 0
        if env is not None:
            dim += env.shape[0]
        if config.object_relative_features and env is not None:
            if env.shape[0] % PROP_POSE_DIM:
                raise ConfigError(
                    f"object_relative_features reads '{OBS_ENV_STATE}' as {PROP_POSE_DIM} floats per prop "
                    f"(pos, quat); its length {env.shape[0]} is not a multiple."
                )
            self.n_props = env.shape[0] // PROP_POSE_DIM
            prop_index = tuple(PROP_POSE_DIM * k + j for k in range(self.n_props) for j in range(3))
            self.register_buffer("prop_index", torch.tensor(prop_index), persistent=False)
            for name in ("env_pos_offset", "env_pos_scale"):
                self.register_buffer(name, torch.full((len(prop_index),), float("nan")))
            # The U-Net's conditioning grows by (prop - EE) / s for every robot and prop, per step.
            dim += len(POSITION_INDICES) * self.n_props
        if config.ee_relative_features:
            dim += 3
        self.unet = DiffusionConditionalUnet1d(
            config, global_cond_dim=dim * config.n_obs_steps + image_dim * config.image_steps
        )
        if config.compile_model:
            self.unet = torch.compile(self.unet, mode=config.compile_mode)
        scheduler = {"DDPM": DDPMScheduler, "DDIM": DDIMScheduler}[config.noise_scheduler_type]
        self.noise_scheduler = scheduler(
            num_train_timesteps=config.num_train_timesteps,
            beta_start=config.beta_start,
            beta_end=config.beta_end,
            beta_schedule=config.beta_schedule,
            clip_sample=config.clip_sample,
            clip_sample_range=config.clip_sample_range,
            prediction_type=config.prediction_type,
        )
        self.num_inference_steps = config.num_inference_steps or config.num_train_timesteps

    def set_position_stats(self, stats: dict[str, dict[str, Any]]) -> None:
        """Store the position statistics of ``observation.state``, ``action`` and (with object-relative
        features) ``observation.environment_state``, all of the policy's frame."""
        mapping = self.config.normalization_mapping
        for key, feature_type, prefix in ((OBS_STATE, "STATE", "state"), (ACTION, "ACTION", "action")):
            if key not in stats:
                raise DatasetError(f"relative actions need the dataset statistics of '{key}'.")
            offset, scale = position_affine(stats[key], mapping[feature_type])
            getattr(self, f"{prefix}_pos_offset").copy_(offset)
            getattr(self, f"{prefix}_pos_scale").copy_(scale)
        if self.n_props:
            mode = mapping.get("ENV", NormalizationMode.IDENTITY)
            offset, scale = position_affine(stats.get(OBS_ENV_STATE), mode, tuple(self.prop_index.tolist()))
            self.env_pos_offset.copy_(offset)
            self.env_pos_scale.copy_(scale)

    def _check_stats(self) -> None:
        buffers = [self.state_pos_offset, self.action_pos_scale] + ([self.env_pos_offset] if self.n_props else [])
        if not all(torch.isfinite(b).all() for b in buffers):
            raise ConfigError(
                "relative actions need the dataset's position statistics: build the policy with "
                "dataset_stats (make_policy does) or load a checkpoint that saved them (a checkpoint "
                "trained without them needs relative_actions=false and object_relative_features=false "
                "in its config.json)."
            )

    def _ee_pos_m(self, state_n: Tensor) -> Tensor:
        """Metric EE positions ``p = offset + scale * x`` [m], ``(..., 6)``, of a normalised state ``(..., 16)``."""
        return self.state_pos_offset + self.state_pos_scale * state_n[..., self.position_index]

    def _now(self, state_n: Tensor) -> Tensor:
        """Metric EE positions ``(B, 6)`` at the last observation step of ``(B, T, 16)``."""
        return self._ee_pos_m(state_n[:, -1])

    def to_relative(self, action_n: Tensor, state_n: Tensor) -> Tensor:
        """Normalised absolute chunk ``(B, H, 16)`` -> the U-Net's target (positions as ``dp``)."""
        self._check_stats()
        p = self.action_pos_offset + self.action_pos_scale * action_n[..., self.position_index]
        out = action_n.clone()
        out[..., self.position_index] = (p - self._now(state_n)[:, None]) / self.config.relative_position_scale_m
        return out

    def to_absolute(self, chunk: Tensor, state_n: Tensor) -> Tensor:
        """Inverse of :meth:`to_relative`: U-Net output ``(B, H, 16)`` -> normalised absolute chunk."""
        self._check_stats()
        p = self._now(state_n)[:, None] + self.config.relative_position_scale_m * chunk[..., self.position_index]
        out = chunk.clone()
        out[..., self.position_index] = (p - self.action_pos_offset) / self.action_pos_scale
        return out

    def object_relative(self, state_n: Tensor, env_n: Tensor) -> Tensor:
        """``(p_prop_k - p_ee_i) / s`` [-] for every robot i and prop k: ``(B, T, 2 * n_props * 3)``."""
        self._check_stats()
        B, T = state_n.shape[:2]
        ee = self._ee_pos_m(state_n).reshape(B, T, -1, 1, 3)
        props = (self.env_pos_offset + self.env_pos_scale * env_n[..., self.prop_index]).reshape(B, T, 1, -1, 3)
        return ((props - ee) / self.config.relative_position_scale_m).reshape(B, T, -1)

    def ee_relative(self, state_n: Tensor) -> Tensor:
        """``(p_ee_2 - p_ee_1) / s`` [-] per observation step: ``(B, T, 3)``, from the normalised state."""
        self._check_stats()
        ee = self._ee_pos_m(state_n)
        return (ee[..., 3:6] - ee[..., 0:3]) / self.config.relative_position_scale_m

    def _prepare_global_conditioning(self, batch: dict[str, Tensor]) -> Tensor:
        """The U-Net's conditioning vector ``(B, global_cond_dim)``.

        With images at every step (``image_obs_steps`` None or ``n_obs_steps``) it is LeRobot's,
        ``concat_t [s_t, f_t, e_t, r_t]`` over the ``T`` steps (``s`` state, ``f`` both cameras'
        features, ``e`` environment state, ``r`` the object-relative and EE-relative features, each
        present only if used). With images at the last ``k < T`` steps only the latest ``k`` image steps are encoded:
        ``[concat_t [s_t, e_t, r_t] for t in 1..T, concat_t f_t for t in T-k+1..T]``.
        """
        B, T = batch[OBS_STATE].shape[:2]
        k = self.config.image_steps
        extra = []  # per-step features after LeRobot's: prop - EE, EE 2 - EE 1
        if self.n_props:
            extra.append(self.object_relative(batch[OBS_STATE], batch[OBS_ENV_STATE]))
        if self.config.ee_relative_features:
            extra.append(self.ee_relative(batch[OBS_STATE]))
        if not self.config.image_features or k == T:
            cond = super()._prepare_global_conditioning(batch)
            if not extra:
                return cond
            return torch.cat([cond.reshape(B, T, -1), *extra], dim=-1).flatten(start_dim=1)
        per_step = [batch[OBS_STATE]]
        if self.config.env_state_feature:
            per_step.append(batch[OBS_ENV_STATE])
        per_step += extra
        images = batch[OBS_IMAGES][:, -k:]  # (B, k, n_cameras, C, H, W)
        if self.config.use_separate_rgb_encoder_per_camera:
            per_camera = [encoder(images[:, :, i].flatten(0, 1)).reshape(B, k, -1) for i, encoder in enumerate(self.rgb_encoder)]
            features = torch.cat(per_camera, dim=-1)  # (B, k, n_cameras * f), camera-major as LeRobot's
        else:
            features = self.rgb_encoder(images.flatten(0, 2)).reshape(B, k, -1)
        return torch.cat([torch.cat(per_step, dim=-1).flatten(start_dim=1), features.flatten(start_dim=1)], dim=-1)

    def compute_loss(self, batch: dict[str, Tensor]) -> Tensor:
        if self.config.relative_actions:
            batch = {**batch, ACTION: self.to_relative(batch[ACTION], batch[OBS_STATE])}
        return super().compute_loss(batch)

    def conditional_sample(
        self,
        batch_size: int,
        global_cond: Tensor | None = None,
        generator: torch.Generator | None = None,
        noise: Tensor | None = None,
    ) -> Tensor:
        """LeRobot's ``conditional_sample``: ``batch_size`` chunks denoised from ``noise`` (or noise
        drawn from ``generator``). Outside training, with DDIM, through :func:`~.sampling.ddim_sample`
        (the same chunks, the per-step conditioning work done once); otherwise LeRobot's loop."""
        if self.training or global_cond is None or not supports_fast_ddim(self.noise_scheduler):
            return super().conditional_sample(batch_size, global_cond=global_cond, generator=generator, noise=noise)
        if noise is None:
            param = next(self.unet.parameters())
            shape = (batch_size, self.config.horizon, self.config.action_feature.shape[0])
            noise = torch.randn(shape, dtype=param.dtype, device=param.device, generator=generator)
        return ddim_sample(self.unet, self.noise_scheduler, self.num_inference_steps, noise, global_cond)

    def generate_actions(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """LeRobot's ``generate_actions`` with ``K = num_action_samples`` chunks per observation.

        The observation is encoded once; the U-Net denoises all ``B K`` chunks in one batched pass
        (``noise``, if given, holds them, those of observation b at ``b K ... b K + K - 1``), and
        their mean ``x_b = (1/K) sum_k x_{b,k}`` is the chunk (per-entry affine, so it commutes with
        the residual-to-absolute map). The ``n_action_steps`` from the current observation are cut
        out and, with relative actions, the residual positions turned back into absolute ones.
        """
        batch_size, n_obs_steps = batch[OBS_STATE].shape[:2]
        if n_obs_steps != self.config.n_obs_steps:
            raise ConfigError(f"the batch holds {n_obs_steps} observation steps; the policy reads {self.config.n_obs_steps}.")
        k = self.config.num_action_samples
        if noise is not None and noise.shape[0] != batch_size * k:
            raise ConfigError(
                f"noise holds {noise.shape[0]} chunks; {batch_size} observations x "
                f"num_action_samples={k} need {batch_size * k}."
            )
        global_cond = self._prepare_global_conditioning(batch)
        if k > 1:  # K chunks per observation: sample (B K, H, D), their mean back to (B, H, D)
            global_cond = global_cond.repeat_interleave(k, dim=0)
        sampled = self.conditional_sample(batch_size * k, global_cond=global_cond, noise=noise)
        actions = sampled.reshape(batch_size, k, *sampled.shape[1:]).mean(dim=1)
        start = n_obs_steps - 1
        actions = actions[:, start:start + self.config.n_action_steps]
        if self.config.relative_actions:
            actions = self.to_absolute(actions, batch[OBS_STATE])
        return actions


class HCLMDiffusionPolicy(DiffusionPolicy):
    """Joint diffusion policy of the two robots (policy type ``hclm_diffusion``)."""

    config_class = HCLMDiffusionConfig
    name = "hclm_diffusion"

    def __init__(self, config: HCLMDiffusionConfig, dataset_stats: dict[str, dict[str, Any]] | None = None, **kwargs):
        """
        Args:
            config: the policy config with ``input_features``/``output_features`` set.
            dataset_stats: ``dataset.meta.stats`` (``make_policy`` passes them). With
                ``config.relative_actions`` the position statistics of state and action (of
                ``config.frame``) are kept in the model; when loading a checkpoint they come from
                its weights instead. Normalisation itself lives in the processors.
            **kwargs: the rest of what ``make_policy`` passes (``dataset_meta``); unused.
        """
        if not isinstance(config, HCLMDiffusionConfig):
            raise ConfigError(
                f"{type(self).__name__} needs an HCLMDiffusionConfig, got {type(config).__name__}."
            )
        # DiffusionPolicy.__init__ without the LeRobot DiffusionModel it would build and discard.
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        self._queues = None
        self.diffusion = HCLMDiffusionModel(config)
        self.reset()
        if (config.relative_actions or config.ee_relative_features or self.diffusion.n_props) and dataset_stats is not None:
            from .processor_hclm_diffusion import frame_dataset_stats

            self.diffusion.set_position_stats(frame_dataset_stats(config, dataset_stats))
        # The averaged copy (config.use_ema): not optimised (get_optim_params returns self.diffusion's
        # parameters), saved with the weights; ema_updates == 0 (never updated, or a checkpoint saved
        # without it) samples with the trained weights themselves.
        self.diffusion_ema: HCLMDiffusionModel | None = None
        if config.use_ema:
            self.diffusion_ema = copy.deepcopy(self.diffusion).requires_grad_(False)
            self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))

    @property
    def sampling_model(self) -> HCLMDiffusionModel:
        """The model that generates actions: the weight average once it has been updated."""
        if self.diffusion_ema is not None and int(self.ema_updates) > 0:
            return self.diffusion_ema
        return self.diffusion

    @torch.no_grad()
    def update(self) -> None:
        """One EMA step (``lerobot-train`` calls it after every optimiser step; no-op without EMA):
        ``theta_ema <- d theta_ema + (1 - d) theta``, ``d = min(ema_max_decay, 1 - (1 + k) ** -ema_power)``
        at update k (so the first update copies the weights); buffers are copied."""
        if self.diffusion_ema is None:
            return
        k = int(self.ema_updates)
        decay = min(self.config.ema_max_decay, 1.0 - (1.0 + k) ** -self.config.ema_power)
        for avg, theta in zip(self.diffusion_ema.parameters(), self.diffusion.parameters(), strict=True):
            avg.mul_(decay).add_(theta.detach(), alpha=1.0 - decay)
        for avg, buf in zip(self.diffusion_ema.buffers(), self.diffusion.buffers(), strict=True):
            avg.copy_(buf)
        self.ema_updates += 1

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """LeRobot's ``predict_action_chunk`` (online from the queues, or offline from a batch), sampled
        by :attr:`sampling_model`."""
        if any(len(q) > 0 for q in self._queues.values()):
            batch = {k: torch.stack(list(self._queues[k]), dim=1) for k in batch if k in self._queues}
        else:
            batch = dict(batch)
            if self.config.image_features:
                for key in self.config.image_features:
                    if batch[key].ndim == 4:
                        batch[key] = batch[key].unsqueeze(1)
                batch[OBS_IMAGES] = torch.stack([batch[key] for key in self.config.image_features], dim=-4)
        return self.sampling_model.generate_actions(batch, noise=noise)
