"""LeRobot policies of hclm_lerobot.

Importing this package registers them: ``lerobot-* --policy.discover_packages_path=hclm_lerobot``
imports ``hclm_lerobot`` and its direct submodules (this package among them) but not deeper ones,
so the import below is what makes ``--policy.type=hclm_diffusion`` known.
"""

from . import hclm_diffusion  # noqa: F401  (registers policy type "hclm_diffusion")
