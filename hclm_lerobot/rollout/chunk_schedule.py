"""When a policy's action chunks are requested and arrive, in 50 ms policy steps of simulated time.

A chunk requested at step ``r`` (from the observation of step ``r``) becomes available at step
``r + d``, ``d = ceil(latency_ms / 50 ms)`` (:func:`latency_steps`); its action ``j`` is the target
for step ``r + j``, so on arrival the ``d`` actions whose time has passed are dropped. The next
request is issued at ``r + max(T_a - d, d)`` (``T_a = n_action_steps``): early enough that the next
chunk arrives just as this one runs out when ``d <= T_a / 2`` (latency hidden), and as soon as the
inference thread is free otherwise (then the last action of a chunk is held while waiting). Before
the first chunk arrives the robots hold their current EE poses.

Time is simulated, so results do not depend on the machine: the main loop waits for the inference
thread (:class:`~hclm_lerobot.rollout.chunk_policy.AsyncChunkPolicy`) only at an arrival step whose
chunk is not computed yet (wall time); with ``latency_ms = 0`` that is plain synchronous inference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hclm_lerobot.errors import ConfigError

__all__ = ["POLICY_PERIOD_MS", "ChunkSchedule", "latency_steps"]

POLICY_PERIOD_MS = 50.0  # one action per 50 ms (20 Hz)


def latency_steps(latency_ms: float, period_ms: float = POLICY_PERIOD_MS) -> int:
    """Policy periods a chunk takes to arrive: ``ceil(latency_ms / period_ms)`` (0 for no latency)."""
    if not (math.isfinite(latency_ms) and latency_ms >= 0):
        raise ConfigError(f"{latency_ms=} must be finite and >= 0.")
    return math.ceil(latency_ms / period_ms - 1e-9)


@dataclass
class ChunkSchedule:
    """When chunks are requested and arrive, in policy steps (see the module docstring)."""

    n_action_steps: int
    delay: int  # d = latency in steps
    next_request: int = 0
    pending: tuple[int, int] | None = None  # (request step, arrival step)

    @property
    def period(self) -> int:
        return max(self.n_action_steps - self.delay, self.delay, 1)

    def should_request(self, step: int) -> bool:
        return self.pending is None and step >= self.next_request

    def requested(self, step: int) -> None:
        self.pending = (step, step + self.delay)

    def arrives(self, step: int) -> bool:
        return self.pending is not None and step >= self.pending[1]

    def arrived(self) -> int:
        """Mark the pending chunk as arrived; returns its request step."""
        r, _ = self.pending
        self.pending = None
        self.next_request = r + self.period
        return r
