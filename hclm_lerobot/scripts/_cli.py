"""Shared CLI plumbing: every entry point prints one JSON object as its last stdout line with --json."""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def emit(result: dict, as_json: bool) -> None:
    """Print ``result``: one JSON line on stdout with ``as_json``, else readable key: value lines."""
    if as_json:
        sys.stdout.write(json.dumps(result, default=_default) + "\n")
    else:
        for key, value in result.items():
            sys.stdout.write(f"{key}: {json.dumps(value, default=_default)}\n")
    sys.stdout.flush()


def progress(iterable=None, **kwargs: Any):
    """A ``tqdm`` bar on stderr that also reports when stderr is a log file, not a terminal.

    (``tqdm(disable=None)`` switches itself off without a TTY, so a long run redirected to a file
    printed nothing until its end.) Off a terminal it redraws at most every 10 s.
    """
    from tqdm import tqdm

    kwargs.setdefault("file", sys.stderr)
    if not kwargs["file"].isatty():
        kwargs.setdefault("mininterval", 10.0)
    return tqdm(iterable, **kwargs)
