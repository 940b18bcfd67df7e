"""What every study shares: its run options, its JSON output, and running an ``hclm-*`` command.

The studies that train or evaluate policies (``table1``, ``latency``) run ``hclm-record``,
``hclm-train`` and ``hclm-eval`` as subprocesses (:func:`run_command`): one process per job, each
with its own simulation, and the same command line a user would type.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from hclm_lerobot.tasks.session import wbc_config
from hclm_lerobot.wbc.controller import WBCConfig
from hclm_lerobot.wbc.locomotion import LocomotionMode

__all__ = ["RunOptions", "run_command", "write_json"]


@dataclass(frozen=True)
class RunOptions:
    """The simulation and controller options of a study: ``locomotion`` (``SessionConfig.locomotion``)
    and ``qp_fallback`` (``WBCConfig.qp_fallback``; None: the controller's default)."""

    locomotion: str = "legged"
    qp_fallback: str | None = None

    def __post_init__(self) -> None:
        LocomotionMode.parse(self.locomotion)  # ConfigError naming the modes
        self.wbc()  # validates qp_fallback

    def wbc(self) -> WBCConfig:
        """The whole-body controller's config of these options."""
        return wbc_config(self.qp_fallback)

    def argv(self) -> list[str]:
        """These options as ``hclm-eval`` / ``hclm-record`` arguments."""
        return ["--locomotion", self.locomotion, *([] if self.qp_fallback is None else ["--qp-fallback", self.qp_fallback])]

    @classmethod
    def from_args(cls, args) -> "RunOptions":
        """From parsed ``hclm-*`` options (``--locomotion``, ``--qp-fallback``)."""
        return cls(locomotion=args.locomotion, qp_fallback=getattr(args, "qp_fallback", None))


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` to ``path`` (indented; numpy scalars as floats), creating its folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=float))


def run_command(module: str, argv: list[str], threads: int | None = None, parse_json: bool = True) -> dict:
    """Run ``python -m module argv`` (an ``hclm-*`` command) in a subprocess and return its last JSON
    line (``{}`` with ``parse_json=False``); its stderr is passed on. ``threads`` caps OpenMP/MKL.

    Raises:
        SystemExit: the command failed (its exit status and the tail of its stdout).
    """
    env = dict(os.environ)
    if threads:
        env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    proc = subprocess.run([sys.executable, "-m", module, *argv], stdout=subprocess.PIPE, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{module} failed ({proc.returncode}): {proc.stdout[-2000:]}")
    if not parse_json:
        return {}
    last = [line for line in proc.stdout.strip().splitlines() if line.startswith("{")][-1]
    return json.loads(last)
