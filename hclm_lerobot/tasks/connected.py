"""Process-level registry of connected simulated robots, looked up by id.

The ``hclm_dual_sim`` robot registers itself on ``connect()`` and leaves on ``disconnect()``; the
``hclm_expert`` teleoperator looks its robot up here to play that robot's scripted expert. The two
plugins meet through this registry and the :class:`ExpertSource` protocol, so neither imports the
other.
"""

from __future__ import annotations

import threading
from typing import Protocol, runtime_checkable

from lerobot.utils.errors import DeviceNotConnectedError

__all__ = ["ExpertSource", "connected", "register", "unregister"]


@runtime_checkable
class ExpertSource(Protocol):
    """A connected robot whose scripted expert a teleoperator can play."""

    @property
    def id(self) -> str | None: ...

    def expert_action(self) -> dict[str, float]:
        """The expert's next waypoint as an action in the robot's frame (advances the expert)."""
        ...


_LOCK = threading.Lock()
_CONNECTED: list[ExpertSource] = []  # in connection order


def register(source: ExpertSource) -> None:
    """Add ``source`` (a robot that has just connected)."""
    with _LOCK:
        _CONNECTED.append(source)


def unregister(source: ExpertSource) -> None:
    """Remove ``source`` (a robot that disconnects); a no-op when it is not registered."""
    with _LOCK:
        if source in _CONNECTED:
            _CONNECTED.remove(source)


def connected(robot_id: str | None = None) -> ExpertSource:
    """The connected robot with ``robot_id``, or the most recently connected one (None).

    Raises:
        DeviceNotConnectedError: no such robot is connected.
    """
    with _LOCK:
        sources = list(_CONNECTED)
    if robot_id is None:
        if not sources:
            raise DeviceNotConnectedError(
                "No hclm_dual_sim robot is connected in this process; connect the robot before asking the "
                "hclm_expert teleoperator for an action."
            )
        return sources[-1]
    for source in reversed(sources):
        if source.id == robot_id:
            return source
    raise DeviceNotConnectedError(
        f"No connected hclm_dual_sim robot has id {robot_id!r}; connected: {[s.id for s in sources]}."
    )
