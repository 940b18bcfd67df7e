"""HCLM joint diffusion policy (LeRobot policy type ``hclm_diffusion``).

Importing this package registers the config (``@PreTrainedConfig.register_subclass``) and the
processor steps (``@ProcessorStepRegistry.register``); the latter must be registered before a saved
pre/post-processor is loaded. The model module is left to LeRobot's lazy ``get_policy_class``.
"""

from .configuration_hclm_diffusion import HCLMDiffusionConfig
from .processor_hclm_diffusion import (
    HCLMBinarizeGripperProcessorStep,
    HCLMNormalizeQuaternionsProcessorStep,
    HCLMSelectFrameProcessorStep,
    make_hclm_diffusion_pre_post_processors,
)

__all__ = [
    "HCLMBinarizeGripperProcessorStep",
    "HCLMDiffusionConfig",
    "HCLMNormalizeQuaternionsProcessorStep",
    "HCLMSelectFrameProcessorStep",
    "make_hclm_diffusion_pre_post_processors",
]
