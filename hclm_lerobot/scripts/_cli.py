"""Shared CLI plumbing of the ``hclm-*`` entry points.

* the options several commands take, each declared once here: :func:`add_sim_options`
  (``--locomotion``), :func:`add_controller_options` (``--qp-fallback``), :func:`add_parallel_options`
  (``--jobs``, ``--ray-address``) and :func:`add_json_option`;
  :func:`wbc_config` turns the parsed controller options into a ``WBCConfig``;
* :func:`emit`: with ``--json`` every command prints one JSON object as its last stdout line;
* :func:`progress`: the one progress bar of a run, on stderr.

The parsers import nothing heavy (``--help`` is instant); the allowed values are checked by the
configs they build (``SessionConfig``, ``WBCConfig``), whose ``ConfigError`` names them.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from hclm_lerobot.tasks.base import Scenery
from hclm_lerobot.viz.progress import progress

__all__ = ["add_controller_options", "add_json_option", "add_parallel_options", "add_sim_options", "emit", "positive_int", "progress",
           "wbc_config"]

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


def add_sim_options(parser: argparse.ArgumentParser) -> None:
    """``--locomotion``: how the bases move (``SessionConfig.locomotion``)."""
    group = parser.add_argument_group("simulation")
    group.add_argument("--locomotion", default="legged",
                       help="legged (the trained Go2 walking policy, default) or ideal (bases follow the commanded twist exactly)")


def add_scenery_option(parser: argparse.ArgumentParser) -> None:
    """``--scenery``: where each episode puts the floor and furniture (``tasks.base.Scenery``)."""
    group = parser.add_argument_group("simulation")
    group.add_argument("--scenery", default="fixed", type=str.lower, choices=Scenery.values(),
                       help="fixed (the arena's, default), layout (moved with an arbitrary layout's transform, so it "
                            "looks nominal to the wrist cameras: an ablation) or random (a random yaw and shift per "
                            "episode, drawn from its seed: varied surroundings) (SessionConfig.scenery)")
    group.add_argument("--target-mark", action="store_true",
                       help="show the task's marked target with a visual-only disc on its table (an ablation; "
                            "SessionConfig.target_mark)")


def add_controller_options(parser: argparse.ArgumentParser) -> None:
    """``--qp-fallback``: the whole-body controller's options a user picks (``WBCConfig``)."""
    group = parser.add_argument_group("whole-body controller")
    group.add_argument("--qp-fallback", default=None,
                       help="a tick whose velocity QP stays infeasible without the base band: hold (zero base twist, arm "
                            "targets kept; default) or relax (the QP with slack-softened rows) (WBCConfig.qp_fallback)")


def positive_int(text: str) -> int:
    """``"64"`` -> ``64``; not an integer, or < 1, is an argparse error (before anything runs)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return value


def add_parallel_options(parser: argparse.ArgumentParser) -> None:
    """``--jobs`` and ``--ray-address``: where the episodes run (:mod:`hclm_lerobot.rollout.parallel`)."""
    group = parser.add_argument_group("parallel episodes")
    group.add_argument("--jobs", type=positive_int, default=None,
                       help="worker processes, each with its own scene and controller (default: the machine's cores; "
                            "1: this process). Results are seed for seed those of --jobs 1")
    group.add_argument("--ray-address", default=None, metavar="ADDRESS",
                       help="run the episodes as Ray tasks instead: auto (join the running cluster), local (start a local "
                            "Ray runtime) or a cluster address; --jobs actors (needs the 'ray' extra)")


def add_json_option(parser: argparse.ArgumentParser) -> None:
    """``--json``: print one JSON object as the last stdout line."""
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last stdout line")


def wbc_config(args: argparse.Namespace):
    """The ``WBCConfig`` of the parsed controller options (:func:`add_controller_options`); ConfigError
    names a bad value."""
    from hclm_lerobot.tasks.session import wbc_config as make

    return make(getattr(args, "qp_fallback", None))

