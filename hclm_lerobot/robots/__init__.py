"""LeRobot robot plugins of hclm_lerobot.

Importing this package registers robot type ``hclm_dual_sim`` (``--robot.type=hclm_dual_sim`` with
``--robot.discover_packages_path=hclm_lerobot``). The import is cheap: the simulation is only built
when a robot connects.
"""

from .config_hclm_dual_sim import HCLMDualSimConfig
from .hclm_dual_sim import HCLMDualSim, RobotExtras, connected_robot

__all__ = ["HCLMDualSim", "HCLMDualSimConfig", "RobotExtras", "connected_robot"]
