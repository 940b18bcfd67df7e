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
from functools import partial
from pathlib import Path

from hclm_lerobot.rollout.parallel import default_jobs, ordered_map, worker_count
from hclm_lerobot.tasks.session import wbc_config
from hclm_lerobot.viz.progress import progress
from hclm_lerobot.wbc.controller import WBCConfig
from hclm_lerobot.wbc.locomotion import LocomotionMode

__all__ = ["QUICK_EVAL_MAX_STEPS", "RunOptions", "run_command", "write_json"]

QUICK_EVAL_MAX_STEPS = 40  # --quick: each evaluation trial of a study ends after 2 s of 20 Hz steps


@dataclass(frozen=True)
class RunOptions:
    """The simulation, controller and parallel options of a study: ``locomotion``
    (``SessionConfig.locomotion``), ``qp_fallback`` (``WBCConfig.qp_fallback``; None: the
    controller's default), and where its episodes run (``jobs``, ``ray_address``:
    :func:`~hclm_lerobot.rollout.parallel.ordered_map`)."""

    locomotion: str = "legged"
    qp_fallback: str | None = None
    jobs: int | None = 1  # worker processes for the study's episodes (None: the machine's cores)
    ray_address: str | None = None  # run them as Ray actors instead (rollout.parallel)

    def __post_init__(self) -> None:
        LocomotionMode.parse(self.locomotion)  # ConfigError naming the modes
        self.wbc()  # validates qp_fallback

    def wbc(self) -> WBCConfig:
        """The whole-body controller's config of these options."""
        return wbc_config(self.qp_fallback)

    def argv(self, side_by_side: int = 1) -> list[str]:
        """These options as ``hclm-eval`` / ``hclm-record`` arguments, for one of ``side_by_side``
        such commands running at once (each gets its share of the cores as ``--jobs``)."""
        argv = ["--locomotion", self.locomotion, "--jobs", str(max(1, default_jobs() // max(1, side_by_side)))]
        if self.qp_fallback is not None:
            argv += ["--qp-fallback", self.qp_fallback]
        if self.ray_address is not None:
            argv += ["--ray-address", self.ray_address]
        return argv

    def side_by_side(self, items: int) -> int:
        """How many of ``items`` commands run at once: ``jobs`` (None: the cores), at most ``items``."""
        return worker_count(self.jobs, items)

    @classmethod
    def from_args(cls, args) -> "RunOptions":
        """From parsed ``hclm-*`` options (``--locomotion``, ``--qp-fallback``)."""
        return cls(locomotion=args.locomotion, qp_fallback=getattr(args, "qp_fallback", None),
                   jobs=getattr(args, "jobs", 1), ray_address=getattr(args, "ray_address", None))

    def map(self, task, items, setup=None):
        """``task(state, item)`` (``task(item)`` without ``setup``) over ``items`` in item order, on
        this study's workers, with one progress bar; the worker state is ``setup()``."""
        items = list(items)
        name = getattr(getattr(task, "func", task), "__name__", "episodes").strip("_")
        kwargs = {"setup": setup} if setup is not None else {}
        if setup is None:
            task = partial(_stateless, task)
        bar = progress(total=len(items), desc=name)
        try:
            for result in ordered_map(task, items, self.jobs, ray_address=self.ray_address, **kwargs):
                bar.update(1)
                yield result
        finally:
            bar.close()


def _stateless(task, _state, item):
    return task(item)


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` to ``path`` (indented; numpy scalars as floats), creating its folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=float))


def kept_command(saved: Path, module: str, argv: list[str], threads: int | None = None) -> dict:
    """:func:`run_command`'s JSON, kept in ``saved`` (with ``argv``) the moment the command ends, so a
    stopped study loses no finished command; a rerun with the same ``argv`` takes it back unrun."""
    kept = json.loads(saved.read_text()) if saved.is_file() else {}
    if kept.get("argv") == argv:
        return kept["result"]
    res = run_command(module, argv, threads=threads)
    write_json(saved, {"argv": argv, "result": res})
    return res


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
