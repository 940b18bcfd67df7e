"""Build the locomotion controller a :class:`LocomotionConfig` asks for."""

from __future__ import annotations

from hclm_lerobot.sim.scene import DualRobotScene
from hclm_lerobot.wbc.locomotion.base import Locomotion, LocomotionConfig, LocomotionMode


def make_locomotion(scene: DualRobotScene, robot: int, config: LocomotionConfig | None = None) -> Locomotion:
    """One robot's locomotion controller, registered as a substep callback of ``scene``."""
    config = config or LocomotionConfig()
    if config.mode is LocomotionMode.IDEAL:
        from hclm_lerobot.wbc.locomotion.ideal import IdealLocomotion

        loco: Locomotion = IdealLocomotion(scene, robot, config)
    else:
        from hclm_lerobot.wbc.locomotion.go2_policy import LeggedPolicyLocomotion

        loco = LeggedPolicyLocomotion(scene, robot, config)
    scene.add_substep_callback(loco.substep)
    return loco
