"""Legged locomotion layer: base twist in, leg torques out (see ``base.Locomotion``)."""

from hclm_lerobot.wbc.locomotion.base import Locomotion, LocomotionConfig, LocomotionMode
from hclm_lerobot.wbc.locomotion.factory import make_locomotion, make_locomotions

__all__ = ["Locomotion", "LocomotionConfig", "LocomotionMode", "make_locomotion", "make_locomotions"]
