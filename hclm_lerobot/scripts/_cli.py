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
