"""Ctrl+C and SIGTERM around durable writes: SIGTERM raised as KeyboardInterrupt, both held back
while an episode is written (:mod:`hclm_lerobot.rollout.recorder`)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["INTERRUPT_SIGNALS", "deferred_interrupt", "raise_interrupt", "sigterm_as_interrupt"]

INTERRUPT_SIGNALS = (signal.SIGINT, signal.SIGTERM)  # Ctrl+C and SIGTERM: both end a run cleanly


def raise_interrupt(signum: int, _frame) -> None:
    """A signal handler: ``signum`` raised as KeyboardInterrupt (handled like Ctrl+C)."""
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt (handled like Ctrl+C) inside the block; main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Hold back Ctrl+C (SIGINT) and SIGTERM while an episode is written; re-raise right after.

    A KeyboardInterrupt inside ``save_episode`` or the commit would leave a half-written episode
    behind; deferred, it lands between episodes. Outside the main thread this is a no-op.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = {s: signal.signal(s, lambda signum, _frame: received.append(signum)) for s in INTERRUPT_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if received:
        raise KeyboardInterrupt(signal.Signals(received[0]).name)
