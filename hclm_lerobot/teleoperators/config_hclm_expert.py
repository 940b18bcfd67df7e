"""Configuration of the scripted-expert teleoperator (LeRobot teleoperator type ``hclm_expert``)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("hclm_expert")
@dataclass
class HCLMExpertConfig(TeleoperatorConfig):
    """The task's scripted expert, acting as the "human" of ``lerobot-record``.

    It plays the expert of a connected ``hclm_dual_sim`` robot in this process: the one whose
    ``--robot.id`` equals ``robot_id``, or, with ``robot_id`` unset (the default), the most recently
    connected one. The robot may connect after the teleoperator (``lerobot-record`` connects the
    teleoperator first); the robot is looked up at every ``get_action``.
    """

    robot_id: str | None = None
