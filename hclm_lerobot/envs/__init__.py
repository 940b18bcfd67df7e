"""LeRobot env plugin ``hclm``.

Importing this package registers env type ``hclm`` (``lerobot-eval --env.type=hclm`` with
``--env.discover_packages_path=hclm_lerobot``). Cheap and free of side effects: the simulation is
built when an env is made. The seeded expert / policy trials of ``hclm-eval`` are
:mod:`hclm_lerobot.rollout.evaluation`.
"""

from .config_hclm_env import HCLMEnvConfig
from .hclm_env import HCLMEnv

__all__ = ["HCLMEnv", "HCLMEnvConfig"]
