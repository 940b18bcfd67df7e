"""``hclm-experiment latency``: one trained policy under simulated inference latency.

``hclm-eval`` runs the policy with asynchronous chunks (:mod:`hclm_lerobot.rollout.evaluation`)
at each latency ``d`` of the sweep: the success rate against latency (``latency.png``) and the
largest latency before the rate drops by more than ``tolerance``. Latency is simulated time, so the
result does not depend on the machine.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.experiments.common import QUICK_EVAL_MAX_STEPS, RunOptions, run_command, write_json
from hclm_lerobot.rollout.chunk_schedule import POLICY_PERIOD_MS
from hclm_lerobot.viz import plots

__all__ = ["LatencyStudy", "max_tolerated_latency", "run"]


@dataclass(frozen=True)
class LatencyStudy:
    """``trials`` seeded episodes of ``task`` per latency in ``latencies_ms`` (increasing);
    ``options.jobs`` latencies evaluated at a time (one ``hclm-eval`` process each, sharing the cores)."""

    output_dir: Path
    policy: Path
    seed: int = 0
    options: RunOptions = RunOptions()
    task: str = "carrying"
    orientation: str = "nominal"
    latencies_ms: tuple[float, ...] = (0.0, 100.0, 200.0, 300.0, 400.0, 600.0)
    trials: int = 10
    tolerance: float = 0.1
    threads: int = 1
    quick: bool = False

    def __post_init__(self) -> None:
        if not self.latencies_ms or not all(math.isfinite(x) and x >= 0 for x in self.latencies_ms):
            raise ConfigError(f"latencies must be finite and >= 0 ms, got {self.latencies_ms}")
        if self.trials < 1:
            raise ConfigError(f"{self.trials=} must be >= 1.")
        if not 0 <= self.tolerance < 1:
            raise ConfigError(f"{self.tolerance=} must lie in [0, 1).")


def max_tolerated_latency(rows: list[dict], tolerance: float) -> float | None:
    """The largest latency [ms] up to which no row's success rate fell more than ``tolerance``
    below the first row's (rows in increasing latency); None for no rows.

    Rates are counts over trials, so the comparison allows 1e-9 of rounding (0.4 - 0.1 < 0.3 in
    floating point, and one trial in ten lost is exactly a 0.1 drop).
    """
    if not rows:
        return None
    base = rows[0]["success_rate"]
    tolerated = None
    for r in rows:
        if r["success_rate"] < base - tolerance - 1e-9:
            break
        tolerated = r["latency_ms"]
    return tolerated


def run(study: LatencyStudy) -> dict:
    """The sweep (``quick``: its first and last latency, one trial of 2 s), the figure and ``latency.json``."""
    latencies = study.latencies_ms
    trials = 1 if study.quick else study.trials
    if study.quick and len(latencies) > 1:
        latencies = (latencies[0], latencies[-1])

    at_once = study.options.side_by_side(len(latencies))

    def one(latency_ms: float) -> dict:
        res = run_command("hclm_lerobot.scripts.eval", [
            "--task", study.task, "--orientation", study.orientation, "--policy", str(study.policy),
            "--trials", str(trials), "--seed", str(study.seed), *study.options.argv(at_once),
            "--latency-ms", str(latency_ms), "--json",
            *(["--max-steps", str(QUICK_EVAL_MAX_STEPS)] if study.quick else []),
        ], threads=study.threads)
        return {"latency_ms": latency_ms, "latency_steps": res["latency_steps"], "successes": res["successes"],
                "trials": res["trials"], "success_rate": res["success_rate"], "failures": res["failures"],
                "n_action_steps": res["n_action_steps"]}

    with ThreadPoolExecutor(max_workers=at_once) as pool:
        rows = list(pool.map(one, latencies))
    hidden_ms = POLICY_PERIOD_MS * rows[0]["n_action_steps"] / 2
    figure = plots.latency_success([r["latency_ms"] for r in rows], [r["success_rate"] for r in rows], hidden_ms,
                                   f"{study.task}, {study.orientation}: {trials} trials per point",
                                   study.output_dir / "latency.png")
    summary = {"experiment": "latency", "policy": str(study.policy), "task": study.task, "orientation": study.orientation,
               "locomotion": study.options.locomotion, "seed": study.seed, "rows": rows, "tolerance": study.tolerance,
               "max_tolerated_latency_ms": max_tolerated_latency(rows, study.tolerance), "figures": [figure]}
    write_json(study.output_dir / "latency.json", summary)
    return summary
