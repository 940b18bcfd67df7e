"""``hclm-experiment table1``: W against BW policies from the same demonstrations (the paper's Table I).

Per scenario, with its recipe (:mod:`hclm_lerobot.experiments.recipes`): record the scripted
expert's demonstrations (``hclm-record``, nominal orientation, seeds ``seed ..``), train a W and a
BW policy on them for each of the recipe's training seeds (``hclm-train``), and evaluate each
policy under the nominal and the arbitrary orientation (``hclm-eval``, ``trials`` seeds from
``seed + 1000``). Writes ``table1.md`` (the table), ``table1.json`` (every cell, its recipe and
its per-trial details), ``data/TASK`` (the datasets) and ``policies/TASK_FRAME_sSEED`` (the
checkpoints).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.experiments.common import QUICK_EVAL_MAX_STEPS, RunOptions, kept_command, run_command, write_json
from hclm_lerobot.experiments.recipes import TABLE1_EVAL_SEED_OFFSET, TABLE1_RECIPES, TABLE1_TRIALS, Table1Recipe, recipe_for

__all__ = ["FRAMES", "ORIENTATIONS", "Table1Study", "run", "table1_frames", "table_markdown"]

FRAMES = ("W", "BW")
ORIENTATIONS = ("nominal", "arbitrary")
QUICK_RECIPE = {"demos": 2, "train_steps": 2, "batch_size": 2}  # --quick: the smallest run (tests)


def table1_frames(text: str) -> tuple[str, ...]:
    """``--frames``: "W", "BW" or both, comma-separated -> the frames in order (ConfigError otherwise)."""
    frames = tuple(f.strip() for f in text.split(","))
    if not frames or any(f not in FRAMES for f in frames) or len(set(frames)) != len(frames):
        raise ConfigError(f"--frames {text!r}: give W, BW or both (comma-separated).")
    return frames


@dataclass(frozen=True)
class Table1Study:
    """The table's scenarios, frames and size. ``recipe_overrides`` replaces recipe fields for every
    scenario (e.g. ``{"train_steps": 3000}``); ``samples`` overrides the policies' K at evaluation;
    ``options.jobs`` policies train / evaluate at a time (one process each, sharing the cores);
    ``privileged`` runs the state-only ablation's recipes; ``trials`` (None: each recipe's, 20 per
    BW cell and ``w_trials`` per W cell) sets every cell's evaluation trials; ``target_mark=True``
    records and evaluates with the tasks' targets marked (``SessionConfig.target_mark``)."""

    output_dir: Path
    seed: int = 0
    options: RunOptions = RunOptions()
    tasks: tuple[str, ...] = tuple(TABLE1_RECIPES)
    frames: tuple[str, ...] = FRAMES
    trials: int | None = None
    privileged: bool = False
    target_mark: bool = False
    recipe_overrides: dict[str, Any] = field(default_factory=dict)
    samples: int | None = None
    reuse_data: bool = False
    reuse_policies: bool = False
    threads: int = 1
    quick: bool = False

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ConfigError("Table1Study.tasks is empty.")
        table1_frames(",".join(self.frames))
        if self.trials is not None and self.trials < 1:
            raise ConfigError(f"{self.trials=} must be >= 1.")
        unknown = set(self.recipe_overrides) - set(Table1Recipe.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"recipe overrides {sorted(unknown)} are no Table1Recipe fields.")
        for task in self.tasks:
            self.recipe(task)  # validates the task and the overridden recipe

    def recipe(self, task: str) -> Table1Recipe:
        """``task``'s recipe with the overrides (``quick``: 2 demos, 2 steps, batch 2, one training)."""
        overrides = dict(self.recipe_overrides)
        if "train_seeds" in overrides:  # --train-seeds: every frame's trainings
            overrides.setdefault("w_train_seeds", None)
        recipe = replace(recipe_for(task, self.privileged), **overrides)
        if self.quick:
            recipe = replace(recipe, **QUICK_RECIPE, train_seeds=recipe.train_seeds[:1],
                             w_train_seeds=recipe.seeds("W")[:1])
        return recipe

    def eval_trials(self, task: str, frame: str) -> int:
        """Evaluation trials of one ``frame`` cell of ``task`` (``quick``: 1)."""
        if self.quick:
            return 1
        if self.trials is not None:
            return self.trials
        w_trials = self.recipe(task).w_trials
        return w_trials if frame == "W" and w_trials is not None else TABLE1_TRIALS


def policy_dir(out: Path, task: str, frame: str, train_seed: int) -> Path:
    return out / "policies" / f"{task}_{frame}_s{train_seed}"


def train_argv(study: Table1Study, task: str, frame: str, train_seed: int, root: Path, run_dir: Path) -> list[str]:
    """The ``hclm-train`` command line of one Table I policy (in memory, on the CPU)."""
    return ["--frame", frame, "--in-memory", f"--dataset.repo_id=local/hclm_{task}", f"--dataset.root={root}",
            f"--output_dir={run_dir}", "--policy.device=cpu", "--num_workers=0", "--log_freq=100",
            *study.recipe(task).train_argv(train_seed)]


def record_argv(study: Table1Study, task: str, root: Path) -> list[str]:
    """The ``hclm-record`` command line of ``task``'s demonstrations."""
    return ["--task", task, "--root", str(root), "--repo-id", f"local/hclm_{task}", "--orientation", "nominal",
            "--seed", str(study.seed), *study.options.argv(), *study.recipe(task).record_argv(),
            *(["--target-mark"] if study.target_mark else []), "--json"]


def _policy_cells(study: Table1Study, task: str, frame: str, train_seed: int, root: Path, at_once: int) -> list[dict]:
    """Train one policy (or reuse it) and evaluate it under both orientations."""
    run_dir = policy_dir(study.output_dir, task, frame, train_seed)
    ckpt = run_dir / "checkpoints" / "last" / "pretrained_model"
    t0 = time.perf_counter()
    if study.reuse_policies and (ckpt / "model.safetensors").is_file():
        print(f"table1: reusing {ckpt}", file=sys.stderr)
    else:
        if run_dir.exists():  # this command's own output, from an earlier run: lerobot-train will not overwrite it
            print(f"table1: replacing {run_dir}", file=sys.stderr)
            shutil.rmtree(run_dir)
        run_command("hclm_lerobot.scripts.train", train_argv(study, task, frame, train_seed, root, run_dir),
                    threads=study.threads, parse_json=False)
    train_s = time.perf_counter() - t0
    cells = []
    for orientation in ORIENTATIONS:
        argv = [
            "--task", task, "--orientation", orientation, "--frame", frame, "--policy", str(ckpt),
            "--trials", str(study.eval_trials(task, frame)), "--seed", str(study.seed + TABLE1_EVAL_SEED_OFFSET),
            *study.options.argv(at_once), "--json", *(["--target-mark"] if study.target_mark else []),
            *(["--samples", str(study.samples)] if study.samples is not None else []),
            *(["--max-steps", str(QUICK_EVAL_MAX_STEPS)] if study.quick else []),
        ]
        # kept beside its checkpoint: a rerun with --reuse-policies takes it back when its command line is the same
        res = kept_command(run_dir / f"eval_{orientation}.json", "hclm_lerobot.scripts.eval", argv, threads=study.threads)
        cells.append({"task": task, "frame": frame, "train_seed": train_seed, "orientation": orientation,
                      "successes": res["successes"], "trials": res["trials"],
                      "num_action_samples": res.get("num_action_samples"), "failures": res.get("failures", {}),
                      "seeds": res.get("seeds"), "failure_modes": res.get("failure_modes"),
                      "steps": res.get("steps"), "trial_details": res.get("trial_details"),
                      "train_wall_s": round(train_s, 1), "eval_wall_s": res.get("wall_s")})
    return cells


def table_markdown(cells: list[dict], tasks: tuple[str, ...]) -> str:
    """The Table I layout: one row per scenario and training seed, ``successes/trials`` per
    frame × orientation (``—``: not run)."""
    lines = ["| task | W nominal | W arbitrary | BW nominal | BW arbitrary |", "|---|---|---|---|---|"]
    for task in tasks:
        seeds = sorted({c["train_seed"] for c in cells if c["task"] == task})
        for seed in seeds:
            row = {(c["frame"], c["orientation"]): f"{c['successes']}/{c['trials']}"
                   for c in cells if c["task"] == task and c["train_seed"] == seed}
            cols = [row.get((f, o), "—") for f in FRAMES for o in ORIENTATIONS]
            label = task if len(seeds) == 1 else f"{task} (training seed {seed})"
            lines.append(f"| {label} | " + " | ".join(cols) + " |")
    return "\n".join(lines)


def run(study: Table1Study) -> dict:
    """Record, train and evaluate every scenario; ``table1.md`` and ``table1.json``."""
    out = study.output_dir
    cells, demos, recordings = [], {}, {}
    for task in study.tasks:
        root = out / "data" / task
        summary_json = out / "data" / f"{task}_record.json"  # hclm-record's summary, kept beside its data
        if not (study.reuse_data and (root / "meta" / "info.json").is_file()):
            argv = record_argv(study, task, root)
            record = run_command("hclm_lerobot.scripts.record", argv, threads=study.threads)
            write_json(summary_json, {"argv": argv, "result": record})
            demos[task] = record.get("episodes_recorded")
        else:
            demos[task] = json.loads((root / "meta" / "info.json").read_text())["total_episodes"]
        recordings[task] = json.loads(summary_json.read_text())["result"] if summary_json.is_file() else None
        recipe = study.recipe(task)
        jobs = [(frame, s) for frame in study.frames for s in recipe.seeds(frame)]
        at_once = study.options.side_by_side(len(jobs))
        with ThreadPoolExecutor(max_workers=at_once) as pool:  # the policies train / evaluate side by side
            for policy_cells in pool.map(lambda job: _policy_cells(study, task, *job, root, at_once), jobs):
                cells += [{**c, "demos": demos[task]} for c in policy_cells]
    table = table_markdown(cells, study.tasks)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table1.md").write_text(table + "\n")
    print(table, file=sys.stderr)
    summary = {"experiment": "table1", "cells": cells, "table_markdown": table, "locomotion": study.options.locomotion,
               "demos": demos, "recordings": recordings, "privileged": study.privileged, "target_mark": study.target_mark,
               "trials": {t: {f: study.eval_trials(t, f) for f in study.frames} for t in study.tasks}, "seed": study.seed,
               "recipes": {task: asdict(study.recipe(task)) for task in study.tasks}}
    write_json(out / "table1.json", summary)
    return summary
