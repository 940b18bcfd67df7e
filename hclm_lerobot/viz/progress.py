"""The progress bar of a run (``tqdm`` on stderr)."""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm

__all__ = ["progress"]


def progress(iterable=None, **kwargs: Any) -> tqdm:
    """A ``tqdm`` bar on stderr that also reports when stderr is a log file, not a terminal.

    ``tqdm(disable=None)`` would switch itself off without a TTY; this bar keeps reporting into a
    log file instead, redrawing there at most every 10 s.
    """
    kwargs.setdefault("file", sys.stderr)
    if not kwargs["file"].isatty():
        kwargs.setdefault("mininterval", 10.0)
    return tqdm(iterable, **kwargs)
