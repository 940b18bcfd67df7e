"""Configuration of the HCLM joint diffusion policy (both robots, one chunk of absolute EE targets).

``HCLMDiffusionConfig`` is LeRobot's ``DiffusionConfig`` with CPU-sized defaults and the HCLM
fields: the frame the policy lives in (``frame``), what it observes (``use_images``: the wrist
cameras; ``use_env_state``: the simulator's prop poses, the privileged ablation), the residual
parametrisation, the K-sample consensus, the weight average and the gripper binarisation applied by
the postprocessor. It is registered as
policy type ``hclm_diffusion``; LeRobot finds ``HCLMDiffusionPolicy`` in the sibling
``modeling_hclm_diffusion`` module and ``make_hclm_diffusion_pre_post_processors`` in
``processor_hclm_diffusion`` by naming convention.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

from hclm_lerobot.datasets.schema import ACTION, OBS_ENV_STATE, OBS_STATE, STATE_DIM
from hclm_lerobot.errors import ConfigError
from hclm_lerobot.geometry.canonical import Frame

# vision_backbone naming the small CNN of vision.HCLMRgbEncoder (any other value: a torchvision ResNet).
CNN_BACKBONE = "cnn"

@PreTrainedConfig.register_subclass("hclm_diffusion")
@dataclass
class HCLMDiffusionConfig(DiffusionConfig):
    """Joint diffusion policy for the two quadruped manipulators.

    Inputs, by default what the paper's policy observes: ``observation.state`` (16: per robot EE
    pos [m], quat (w, x, y, z), gripper) and the two wrist fisheye images, both over the
    ``n_obs_steps`` history, in ``frame``. ``use_env_state=True`` adds ``observation.environment_state``
    (the simulator's exact prop and goal poses): the *privileged* ablation, which no real robot can
    run; with ``use_images=False`` it is the privileged state-only policy. Output: ``action`` (16, same layout: absolute EE targets and
    gripper commands; with ``relative_actions`` the network denoises the position part as a
    residual from the current EE position, see ``HCLMDiffusionModel``), all in ``frame`` ("BW":
    canonical, relative to robot 1's base at the episode
    start; "W": world). Any other dataset feature (the other frame's copies, base poses,
    ``T_world_ref``, the environment state unless ``use_env_state``) is dropped from
    ``input_features`` by :meth:`validate_features`, so a dataset recorded without an environment
    state trains and evaluates the default policy.

    The postprocessor returns unit quaternions with ``w >= 0`` and, if ``binarize_gripper``,
    grippers in {0, 1} (``>= gripper_threshold`` -> 1).
    """

    # Inputs / output structure. At 20 Hz: 0.1 s of history, 0.8 s predicted, 0.4 s executed.
    n_obs_steps: int = 2
    # The wrist images condition the U-Net at the last image_obs_steps of the n_obs_steps window
    # (None: at every step); the EE poses (and any environment state) at every step. The encoder's
    # cost grows with the images it encodes, so a long window of poses with a short one of images
    # costs about what the short window does (HCLMDiffusionModel._prepare_global_conditioning).
    image_obs_steps: int | None = None
    horizon: int = 16
    n_action_steps: int = 8
    # Frames at each episode end not used to start a training sample; None: the diffusion-policy
    # rule horizon - n_action_steps - n_obs_steps + 1 (7 with the defaults), set in __post_init__.
    drop_n_last_frames: int | None = None

    # Wrist-image encoder (vision.HCLMRgbEncoder), sized so that a training step at batch 64 costs
    # about twice the state-only one on a 2-core CPU (docs/RESULTS.md): the 128x128 recordings are
    # resized to resize_shape, cropped to crop_ratio of it (a random window per image in training,
    # the centre in eval) and encoded by a small stride-2 CNN with GroupNorm, then 32 spatial-softmax
    # keypoints. vision_backbone="resnet18" (or another torchvision ResNet, from scratch: nothing is
    # downloaded) is the larger encoder for GPU training, e.g. with resize_shape=(128, 128).
    vision_backbone: str = "cnn"
    vision_cnn_channels: tuple[int, ...] = (8, 16, 32, 32)
    vision_cnn_strides: tuple[int, ...] = (2, 2, 2, 1)
    vision_cnn_groups: int = 8
    resize_shape: tuple[int, int] | None = (64, 64)
    crop_ratio: float = 0.875
    crop_shape: tuple[int, int] | None = None
    pretrained_backbone_weights: str | None = None
    use_group_norm: bool = True
    spatial_softmax_num_keypoints: int = 32
    use_separate_rgb_encoder_per_camera: bool = True  # one encoder per wrist: same step time as a shared one

    # A small U-Net (two downsampling stages, so horizon must be a multiple of 4).
    down_dims: tuple[int, ...] = (64, 128)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 32

    # DDIM: trained on 100 noise levels, sampled in 10 steps.
    noise_scheduler_type: str = "DDIM"
    num_train_timesteps: int = 100
    num_inference_steps: int | None = 10

    # HCLM.
    frame: str = "BW"
    # Residual position targets: the network denoises dp = (p_target - p_now) / relative_position_scale_m
    # for both EE positions (p_now: the last observed EE position), and the model adds p_now back, so
    # the action it returns stays the absolute target. With clip_sample, |dp| <= the scale per axis.
    relative_actions: bool = True
    # With an environment state: also condition on every prop's position relative to every EE,
    # (p_prop - p_ee) / relative_position_scale_m (HCLMDiffusionModel).
    object_relative_features: bool = True
    # Also condition on where robot 2's EE is from robot 1's, (p_ee_2 - p_ee_1) / relative_position_scale_m
    # per observation step: proprioception only (no privileged input), the geometry a mid-air
    # exchange or a shared grasp needs (HCLMDiffusionModel.ee_relative).
    ee_relative_features: bool = False
    relative_position_scale_m: float = 0.2  # carrying: |dp| <= 0.18 m over a chunk (99.9 %: 0.17)
    use_images: bool = True
    # The privileged ablation: also condition on observation.environment_state (exact prop and goal
    # poses from the simulator). Off: the policy sees only the wrist images and the EE poses.
    use_env_state: bool = False
    binarize_gripper: bool = True
    gripper_threshold: float = 0.5
    # Inference-time consensus over K sampled chunks (HCLMDiffusionModel.generate_actions): the U-Net
    # denoises K chunks from K independent noises for the same observation, in one batched pass of
    # batch B K over one encoding of the observation, and the policy returns their elementwise mean
    # (the per-entry sample noise shrinks by 1/sqrt(K); grippers become a majority vote through the
    # binarisation). 1 turns it off (one sample, as trained). Training is unchanged. Default 8: the
    # sampled targets scatter by ~5 mm (p90 of sqrt(tr Sigma), open loop) around the policy's own
    # mean, about the grasps' clearance; with K = 8 handover_warehouse went from 3/20 and 4/20 to
    # 12/20 and 14/20 on the same checkpoint (docs/RESULTS.md).
    num_action_samples: int = 8

    # Exponential moving average of the weights (as in Chi et al.'s Diffusion Policy): after
    # optimiser step k = 0, 1, ... (``lerobot-train`` calls ``policy.update()``)
    # theta_ema <- d_k theta_ema + (1 - d_k) theta, d_k = min(ema_max_decay, 1 - (1 + k) ** -ema_power),
    # and sampling uses theta_ema (HCLMDiffusionPolicy.update). On by default: over the three Table I
    # tasks it gave BW 48/120 against 38/120 without (docs/RESULTS.md). A checkpoint saved without
    # the average samples with its trained weights.
    use_ema: bool = True
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999

    def __post_init__(self) -> None:
        self.frame = Frame.parse(self.frame).name  # "BW" | "W"; ConfigError for anything else
        if not 0.0 < self.gripper_threshold < 1.0:
            raise ConfigError(f"{self.gripper_threshold=} must lie in (0, 1): 0 is open, 1 is closed.")
        if not (self.relative_position_scale_m > 0.0 and self.relative_position_scale_m < float("inf")):
            raise ConfigError(f"{self.relative_position_scale_m=} must be a positive length [m].")
        if self.n_obs_steps < 1:
            raise ConfigError(f"{self.n_obs_steps=} must be >= 1.")
        if self.image_obs_steps is not None and not 1 <= self.image_obs_steps <= self.n_obs_steps:
            raise ConfigError(f"{self.image_obs_steps=} must lie in [1, {self.n_obs_steps=}] (or be None: every step).")
        if self.n_action_steps < 1:
            raise ConfigError(f"{self.n_action_steps=} must be >= 1.")
        if self.n_action_steps > self.horizon:
            raise ConfigError(f"{self.n_action_steps=} must be <= {self.horizon=}.")
        if self.n_action_steps > self.horizon - self.n_obs_steps + 1:
            raise ConfigError(
                f"{self.n_action_steps=} must be <= {self.horizon=} - {self.n_obs_steps=} + 1: "
                "the executed actions start at the current observation, the last of the history."
            )
        if not 0.0 < self.ema_power <= 1.0:
            raise ConfigError(f"{self.ema_power=} must lie in (0, 1].")
        if not 0.0 <= self.ema_max_decay < 1.0:
            raise ConfigError(f"{self.ema_max_decay=} must lie in [0, 1).")
        if self.num_action_samples < 1:
            raise ConfigError(f"{self.num_action_samples=} must be >= 1 (1: one sample, no consensus).")
        if self.drop_n_last_frames is None:
            self.drop_n_last_frames = self.horizon - self.n_action_steps - self.n_obs_steps + 1
        if self.drop_n_last_frames < 0:
            raise ConfigError(f"{self.drop_n_last_frames=} must be >= 0.")
        if self.num_train_timesteps < 1:
            raise ConfigError(f"{self.num_train_timesteps=} must be >= 1.")
        steps = self.num_inference_steps
        if steps is not None and not 1 <= steps <= self.num_train_timesteps:
            raise ConfigError(
                f"{self.num_inference_steps=} must lie in [1, {self.num_train_timesteps=}] (or be None)."
            )
        if not self.down_dims:
            raise ConfigError(f"{self.down_dims=} must name at least one U-Net stage.")
        bad_groups = [d for d in self.down_dims if d % self.n_groups != 0]
        if bad_groups:
            raise ConfigError(f"{self.down_dims=} must all be divisible by {self.n_groups=} (GroupNorm).")
        if self.diffusion_step_embed_dim < 1:
            raise ConfigError(f"{self.diffusion_step_embed_dim=} must be >= 1.")
        if self.use_group_norm and self.pretrained_backbone_weights:
            raise ConfigError(
                f"{self.use_group_norm=} replaces BatchNorm, which ruins "
                f"{self.pretrained_backbone_weights=}; set pretrained_backbone_weights=None "
                "(no download) or use_group_norm=False."
            )
        if self.vision_backbone != CNN_BACKBONE and not self.vision_backbone.startswith("resnet"):
            raise ConfigError(f"{self.vision_backbone=} must be {CNN_BACKBONE!r} or a torchvision ResNet ('resnet18', ...).")
        if not self.vision_cnn_channels or len(self.vision_cnn_channels) != len(self.vision_cnn_strides):
            raise ConfigError(f"{self.vision_cnn_channels=} and {self.vision_cnn_strides=} must be non-empty and of one length.")
        if any(c < 1 for c in self.vision_cnn_channels) or any(s not in (1, 2) for s in self.vision_cnn_strides):
            raise ConfigError(f"{self.vision_cnn_channels=} must be positive and {self.vision_cnn_strides=} 1 or 2.")
        if self.vision_cnn_groups < 1:
            raise ConfigError(f"{self.vision_cnn_groups=} must be >= 1.")
        backbone, self.vision_backbone = self.vision_backbone, "resnet18"  # DiffusionConfig admits ResNets only
        try:
            super().__post_init__()
        except ValueError as e:  # DiffusionConfig's own checks (prediction type, horizon, crop, ...)
            raise ConfigError(str(e)) from e
        finally:
            self.vision_backbone = backbone

    @property
    def image_steps(self) -> int:
        """How many of the latest observation steps the wrist images are encoded at (``image_obs_steps``
        or, when None, ``n_obs_steps``)."""
        return self.n_obs_steps if self.image_obs_steps is None else self.image_obs_steps

    @property
    def image_features(self) -> dict[str, PolicyFeature]:
        """The camera inputs the model encodes: none when ``use_images`` is false."""
        if not self.use_images:
            return {}
        return super().image_features

    def validate_features(self) -> None:
        """Keep only the features the model consumes, then check them against the 16-float layout.

        ``make_policy`` fills ``input_features`` with every dataset feature; the dual-frame extras
        would otherwise be normalised and saved as inputs the deployed policy expects.
        """
        if self.input_features:
            self.input_features = {
                key: ft
                for key, ft in self.input_features.items()
                if key == OBS_STATE
                or (key == OBS_ENV_STATE and self.use_env_state)
                or (ft.type is FeatureType.VISUAL and self.use_images)
            }
        if self.output_features:
            self.output_features = {key: ft for key, ft in self.output_features.items() if key == ACTION}

        state = self.robot_state_feature
        if state is None:
            raise ConfigError(f"The policy needs '{OBS_STATE}' among its input features.")
        if tuple(state.shape) != (STATE_DIM,):
            raise ConfigError(f"'{OBS_STATE}' must have shape ({STATE_DIM},), got {tuple(state.shape)}.")
        action = self.action_feature
        if action is None:
            raise ConfigError(f"The policy needs '{ACTION}' among its output features.")
        if tuple(action.shape) != (STATE_DIM,):
            raise ConfigError(f"'{ACTION}' must have shape ({STATE_DIM},), got {tuple(action.shape)}.")
        if self.use_env_state and self.env_state_feature is None:
            raise ConfigError(
                f"use_env_state=True (the privileged ablation) needs '{OBS_ENV_STATE}' in the dataset; "
                "record it, or train the default policy (use_env_state=False)."
            )
        if not self.image_features and self.env_state_feature is None:
            reason = "use_images=False" if not self.use_images else "the dataset has no camera"
            raise ConfigError(
                f"With {reason} and use_env_state=False the policy sees only the EE poses: train with "
                f"the wrist images, or set use_env_state=True (privileged, needs '{OBS_ENV_STATE}')."
            )
        try:
            super().validate_features()
        except ValueError as e:
            raise ConfigError(str(e)) from e
