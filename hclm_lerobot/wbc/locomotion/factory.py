"""Build the locomotion controller a :class:`LocomotionConfig` asks for."""

from __future__ import annotations

from collections.abc import Sequence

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


def make_locomotions(scene: DualRobotScene, robots: Sequence[int], config: LocomotionConfig | None = None) -> list[Locomotion]:
    """The controllers of ``robots``; legged ones share one substep callback (their leg PD loops in
    one vectorised pass, :class:`~hclm_lerobot.wbc.locomotion.go2_policy.LeggedGroup`), ideal ones
    are registered one by one as :func:`make_locomotion` does."""
    config = config or LocomotionConfig()
    if config.mode is LocomotionMode.IDEAL:
        return [make_locomotion(scene, i, config) for i in robots]
    from hclm_lerobot.wbc.locomotion.go2_policy import LeggedGroup, LeggedPolicyLocomotion

    locos = [LeggedPolicyLocomotion(scene, i, config) for i in robots]
    scene.add_substep_callback(LeggedGroup(locos).substep)
    return list(locos)
