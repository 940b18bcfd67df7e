"""The HCLM joint diffusion policy: LeRobot's Diffusion Policy on the dual-robot layout.

The network is LeRobot's ``DiffusionPolicy`` unchanged (a 1-D conditional U-Net denoising a chunk
of ``horizon`` 16-float actions, conditioned on ``n_obs_steps`` of state, wrist-camera features and
environment state). What is HCLM-specific lives in the config (sizes, frame, which inputs) and in
the processors: the model works in normalised units, so projecting its output onto valid poses
(unit quaternions, ``w >= 0``) and binary grippers happens in the postprocessor, after
unnormalisation (``processor_hclm_diffusion``). Always run ``select_action`` between the
preprocessor and postprocessor made by ``make_pre_post_processors``; the raw output of
``select_action`` is a normalised action.
"""

from __future__ import annotations

from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

from hclm_lerobot.errors import ConfigError

from .configuration_hclm_diffusion import HCLMDiffusionConfig

__all__ = ["HCLMDiffusionPolicy"]


class HCLMDiffusionPolicy(DiffusionPolicy):
    """Joint diffusion policy of the two robots (policy type ``hclm_diffusion``)."""

    config_class = HCLMDiffusionConfig
    name = "hclm_diffusion"

    def __init__(self, config: HCLMDiffusionConfig, **kwargs):
        """
        Args:
            config: the policy config with ``input_features``/``output_features`` set.
            **kwargs: passed on by ``make_policy`` (``dataset_stats``, ``dataset_meta``); unused, as
                normalisation lives in the processors.
        """
        if not isinstance(config, HCLMDiffusionConfig):
            raise ConfigError(
                f"{type(self).__name__} needs an HCLMDiffusionConfig, got {type(config).__name__}."
            )
        super().__init__(config, **kwargs)
