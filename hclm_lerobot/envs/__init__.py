"""LeRobot env plugin ``hclm`` and closed-loop rollouts.

Importing this package registers env type ``hclm`` (``lerobot-eval --env.type=hclm`` with
``--env.discover_packages_path=hclm_lerobot``). Cheap and free of side effects: the simulation is
built when an env is made. ``rollout`` (expert / async policy trials for ``hclm-eval``) is imported
where it is used.
"""

from .config_hclm_env import HCLMEnvConfig
from .hclm_env import HCLMEnv

__all__ = ["HCLMEnv", "HCLMEnvConfig"]
