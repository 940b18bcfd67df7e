"""LeRobot teleoperator plugins of hclm_lerobot.

Importing this package registers teleoperator type ``hclm_expert`` (``--teleop.type=hclm_expert``
with ``--teleop.discover_packages_path=hclm_lerobot``); cheap, no side effects.
"""

from .config_hclm_expert import HCLMExpertConfig
from .hclm_expert import HCLMExpert

__all__ = ["HCLMExpert", "HCLMExpertConfig"]
