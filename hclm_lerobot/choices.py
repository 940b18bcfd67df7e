"""Named choices: the string enums that configs and command lines select by name."""

from __future__ import annotations

import re
from enum import Enum
from typing import TypeVar

from hclm_lerobot.errors import ConfigError

__all__ = ["Choice"]

C = TypeVar("C", bound="Choice")


class Choice(str, Enum):
    """A ``str`` enum read from its value, case-insensitively.

    A subclass is named after what it chooses (``LocomotionMode`` reads "locomotion mode" in
    its error message); :meth:`parse` takes a member or its value, :meth:`values` lists the
    values for ``argparse`` ``choices``.
    """

    @classmethod
    def label(cls) -> str:
        """The class name in words: ``LocomotionMode`` -> ``"locomotion mode"``."""
        return re.sub(r"(?<!^)(?=[A-Z])", " ", cls.__name__).lower()

    @classmethod
    def values(cls) -> tuple[str, ...]:
        """Every member's value, in definition order."""
        return tuple(m.value for m in cls)

    @classmethod
    def parse(cls: type[C], value: str | C) -> C:
        """The member whose value is ``value`` (any case), or ``value`` itself if it is a member.

        Raises:
            ConfigError: no member has that value; the message lists the values.
        """
        if isinstance(value, cls):
            return value
        try:
            return cls(str(value).lower())
        except ValueError:
            raise ConfigError(f"unknown {cls.label()} {value!r}; choose one of {list(cls.values())}") from None
