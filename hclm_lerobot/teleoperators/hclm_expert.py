"""LeRobot teleoperator ``hclm_expert``: the scripted expert of an ``hclm_dual_sim`` robot.

``get_action()`` returns the expert's next 20 Hz waypoint (both arms' absolute EE targets and
gripper commands, the 16 names of ``datasets.schema.ACTION_NAMES``) in the robot's frame, and
advances the expert. In ``lerobot-record`` the default (identity) processors hand it unchanged to
``robot.send_action``, and the dataset stores it as ``action``.

The teleoperator holds no simulation of its own: it finds its robot in the process-level registry
of connected robots (:mod:`hclm_lerobot.tasks.connected`), without importing the robot plugin.
"""

from __future__ import annotations

from typing import Any

from lerobot.teleoperators.teleoperator import Teleoperator
from lerobot.utils.errors import DeviceAlreadyConnectedError, DeviceNotConnectedError

from hclm_lerobot.datasets.schema import ACTION_NAMES
from hclm_lerobot.tasks.connected import ExpertSource, connected

from .config_hclm_expert import HCLMExpertConfig

__all__ = ["HCLMExpert"]


class HCLMExpert(Teleoperator):
    """The scripted expert as a LeRobot teleoperator (see the module docstring)."""

    config_class = HCLMExpertConfig
    name = "hclm_expert"

    def __init__(self, config: HCLMExpertConfig) -> None:
        super().__init__(config)
        self.config = config
        self._connected = False

    @property
    def action_features(self) -> dict[str, type]:
        return {name: float for name in ACTION_NAMES}

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def connect(self, calibrate: bool = True) -> None:
        if self._connected:
            raise DeviceAlreadyConnectedError(f"{self} is already connected.")
        self._connected = True

    def calibrate(self) -> None:
        """Nothing to calibrate."""

    def configure(self) -> None:
        """Nothing to configure."""

    @property
    def robot(self) -> ExpertSource:
        """The robot whose expert this plays (looked up now; see :class:`HCLMExpertConfig`)."""
        return connected(self.config.robot_id)

    def get_action(self) -> dict[str, float]:
        """The expert's next waypoint in the robot's frame (16 finite floats)."""
        if not self._connected:
            raise DeviceNotConnectedError(f"{self} is not connected; call connect() first.")
        return self.robot.expert_action()

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        """The expert takes no feedback."""

    def disconnect(self) -> None:
        if not self._connected:
            raise DeviceNotConnectedError(f"{self} is not connected.")
        self._connected = False
