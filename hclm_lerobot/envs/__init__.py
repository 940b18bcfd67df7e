"""LeRobot env plugin ``hclm`` and closed-loop rollouts.

Importing this package registers env type ``hclm`` (``lerobot-eval --env.type=hclm`` with
``--env.discover_packages_path=hclm_lerobot``); cheap, no side effects: the gymnasium env
(``hclm_env.HCLMEnv``) and the rollout tools (``rollout``) are imported where they are used.
"""

from .config_hclm_env import HCLMEnvConfig

__all__ = ["HCLMEnvConfig"]
