"""``hclm-experiment umi``: what the T_ref projection loses when the robot base is unknown.

A human demonstration (a UMI handheld-gripper recording) has gripper poses and no base, so the
import implies T_ref from robot 1's first gripper pose (DESIGN, "Data without a robot base"). This
study measures what that costs, on one scenario's Table I demonstrations (``OUTPUT_DIR/data/TASK``,
recorded with the Table I recipe unless ``reuse_data`` finds them):

1. **export** them as a UMI replay buffer without the robots' bases, as a handheld recording would
   be (``hclm-import-umi --export-to --remove-bases``);
2. **import** the buffer (``hclm-import-umi``, no low-pass: the recording is filtered already), so
   every episode's T_ref is the implied one;
3. **reference offset** per episode: ``T_err = T_W_ref_recorded^-1 T_W_ref_imported`` at t = 0, its
   translation ``|p_err|`` [mm] (in the recorded ref frame) and rotation angle
   ``θ = 2 atan2(|q_err.xyz|, |q_err.w|)`` [deg];
4. **mix**: the first ``mix_imported`` imported episodes and the recording's others (environment
   state dropped; LeRobot's ``remove_feature`` and ``merge_datasets``), so every scene layout
   appears once;
5. **train** the default image BW policy (the scenario's Table I recipe) on the imported and on the
   mixed data for each of ``train_seeds``, and **evaluate** each under both orientations on Table I's
   trial seeds (``seed + 1000 ..``, 20 legged trials).

The recorded baseline is the Table I BW policy of the same training seed: its cells are read from
``OUTPUT_DIR/table1.json`` when that holds them (the same demonstrations, recipe and trial seeds),
else trained and evaluated here. Writes ``umi.md`` and ``umi.json`` under ``OUTPUT_DIR/umi/TASK``.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hclm_lerobot.datasets import schema
from hclm_lerobot.errors import ConfigError, DatasetError
from hclm_lerobot.experiments.common import QUICK_EVAL_MAX_STEPS, RunOptions, kept_command, run_command, write_json
from hclm_lerobot.experiments.recipes import TABLE1_EVAL_SEED_OFFSET, TABLE1_TRIALS, recipe_for
from hclm_lerobot.experiments.table1 import ORIENTATIONS, QUICK_RECIPE, Table1Study, policy_dir, record_argv
from hclm_lerobot.geometry import matrix_to_quat
from hclm_lerobot.rollout.parallel import default_jobs

__all__ = ["SOURCES", "UmiStudy", "pose_offset", "reference_offsets", "run", "table_markdown"]

SOURCES = ("recorded", "imported", "mixed")  # where a policy's demonstrations come from
FRAME = "BW"  # the frame whose T_ref the import implies (a W policy does not use it)


@dataclass(frozen=True)
class UmiStudy:
    """One scenario's study (module docstring). ``mix_imported`` imported episodes in the mix (None:
    half the demonstrations); ``codec`` of the exported images ("raw": uncompressed, which keeps the
    comparison to the missing base alone; "jpegxl": UMI's own, about 3 MB/min on two loaded cores);
    ``options.jobs`` policies train / evaluate at a time, sharing the cores."""

    output_dir: Path
    task: str = "carrying"
    seed: int = 0
    options: RunOptions = RunOptions()
    train_seeds: tuple[int, ...] = (0,)
    mix_imported: int | None = None
    codec: str = "raw"
    trials: int = TABLE1_TRIALS
    reuse_data: bool = False
    quick: bool = False

    def __post_init__(self) -> None:
        recipe = self.recipe  # validates the task
        if not self.train_seeds or len(set(self.train_seeds)) != len(self.train_seeds):
            raise ConfigError(f"UmiStudy.train_seeds={self.train_seeds!r}: give one or more distinct seeds.")
        if self.mix_imported is not None and not 1 <= self.mix_imported < recipe.demos:
            raise ConfigError(f"UmiStudy.mix_imported={self.mix_imported!r} must be in [1, {recipe.demos - 1}] "
                              f"(the mix keeps some of each of the {recipe.demos} demonstrations).")
        if self.codec not in ("raw", "jpegxl"):
            raise ConfigError(f"UmiStudy.codec={self.codec!r} must be 'raw' or 'jpegxl'.")
        if self.trials < 1:
            raise ConfigError(f"UmiStudy.trials={self.trials!r} must be >= 1.")

    @property
    def recipe(self):
        """The scenario's Table I image recipe (``quick``: 2 demos, 2 steps, batch 2)."""
        recipe = recipe_for(self.task)
        return replace(recipe, **QUICK_RECIPE) if self.quick else recipe

    @property
    def n_mix_imported(self) -> int:
        return self.mix_imported if self.mix_imported is not None else self.recipe.demos // 2

    @property
    def eval_trials(self) -> int:
        return 1 if self.quick else self.trials

    @property
    def eval_seeds(self) -> list[int]:
        """Table I's trial seeds: ``seed + 1000 ..``, ``eval_trials`` of them."""
        first = self.seed + TABLE1_EVAL_SEED_OFFSET
        return list(range(first, first + self.eval_trials))

    @property
    def work_dir(self) -> Path:
        return self.output_dir / "umi" / self.task


def pose_offset(T_w_a: np.ndarray, T_w_b: np.ndarray) -> tuple[np.ndarray, float]:
    """Frame ``b`` in frame ``a``: ``T_err = T_w_a^-1 T_w_b``; returns its translation [mm] (in
    ``a``) and rotation angle ``θ = 2 atan2(|q.xyz|, |q.w|)`` [deg] of ``q = quat(R_err)``."""
    err = np.linalg.inv(np.asarray(T_w_a, dtype=np.float64)) @ np.asarray(T_w_b, dtype=np.float64)
    q = matrix_to_quat(err[:3, :3])  # (w, x, y, z)
    return 1e3 * err[:3, 3], float(np.degrees(2.0 * np.arctan2(np.linalg.norm(q[1:]), abs(q[0]))))


def reference_offsets(recorded_root: Path, imported_root: Path) -> dict:
    """Per episode, the imported (implied) T_ref against the recorded one at t = 0 (module docstring,
    step 3): translation [mm] (its vector in the recorded ref frame) and rotation angle [deg]."""
    from lerobot.datasets import LeRobotDataset

    def first_refs(root: Path) -> dict[int, np.ndarray]:
        ds = LeRobotDataset(f"local/{root.name}", root=root, video_backend="pyav")
        hf = ds.hf_dataset.with_format(None)
        first = np.asarray(hf["frame_index"]) == 0
        eps = np.asarray(hf["episode_index"])[first]
        refs = np.asarray(hf[schema.OBS_T_WORLD_REF], dtype=np.float64)[first].reshape(-1, 4, 4)
        return dict(zip(eps.tolist(), refs, strict=True))

    rec, imp = first_refs(recorded_root), first_refs(imported_root)
    if sorted(rec) != sorted(imp):
        raise DatasetError(f"{imported_root} has episodes {sorted(imp)}, {recorded_root} has {sorted(rec)}: "
                           "not an import of that recording")
    per_episode = []
    for ep in sorted(rec):
        translation_mm, angle_deg = pose_offset(rec[ep], imp[ep])
        per_episode.append({"episode": ep, "translation_mm": translation_mm.round(2).tolist(),
                            "distance_mm": round(float(np.linalg.norm(translation_mm)), 2),
                            "rotation_deg": round(angle_deg, 3)})
    dist = np.array([e["distance_mm"] for e in per_episode])
    rot = np.array([e["rotation_deg"] for e in per_episode])
    vec = np.array([e["translation_mm"] for e in per_episode])
    return {"episodes": len(per_episode),
            "distance_mm": {"median": round(float(np.median(dist)), 2), "min": float(dist.min()), "max": float(dist.max())},
            "rotation_deg": {"median": round(float(np.median(rot)), 3), "min": float(rot.min()), "max": float(rot.max())},
            "translation_mm_mean": vec.mean(axis=0).round(2).tolist(), "per_episode": per_episode}


def _mixed_dataset(study: UmiStudy, recorded: Path, imported: Path) -> tuple[Path, list[int]]:
    """The mix (module docstring, step 4): a merged root and the episodes to train on."""
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.dataset_tools import merge_datasets, remove_feature

    work, n_imp = study.work_dir, study.n_mix_imported
    root = work / "mixed"
    if not (root / "meta" / "info.json").is_file():
        for stale in (work / "recorded_without_env_state", root):
            shutil.rmtree(stale, ignore_errors=True)
        rec = LeRobotDataset(f"local/hclm_{study.task}", root=recorded, video_backend="pyav")
        imp = LeRobotDataset(f"local/{imported.name}", root=imported, video_backend="pyav")
        stripped = remove_feature(rec, [schema.OBS_ENV_STATE, schema.OBS_ENV_STATE_WORLD],
                                  output_dir=work / "recorded_without_env_state", repo_id="local/recorded_without_env_state")
        merge_datasets([imp, stripped], output_repo_id="local/mixed", output_dir=root)
    n = json.loads((imported / "meta" / "info.json").read_text())["total_episodes"]
    return root, list(range(n_imp)) + list(range(n + n_imp, 2 * n))  # imported 0..k-1, then the recording's k..n-1


def _train_argv(study: UmiStudy, root: Path, repo_id: str, run_dir: Path, seed: int, episodes: list[int] | None) -> list[str]:
    """The ``hclm-train`` command line of one policy: the recipe, on ``episodes`` of ``root`` (None: all)."""
    sel = [f"--dataset.episodes=[{','.join(map(str, episodes))}]"] if episodes is not None else []
    return ["--frame", FRAME, "--in-memory", f"--dataset.repo_id={repo_id}", f"--dataset.root={root}", *sel,
            f"--output_dir={run_dir}", "--policy.device=cpu", "--num_workers=0", "--log_freq=100",
            *study.recipe.train_argv(seed)]


def _cells(study: UmiStudy, source: str, seed: int, data: tuple[Path, str, list[int] | None], run_dir: Path,
           at_once: int) -> list[dict]:
    """Train one policy (unless its checkpoint is there) and evaluate it under both orientations
    (unless ``run_dir`` holds that evaluation already, by the same command line)."""
    ckpt = run_dir / "checkpoints" / "last" / "pretrained_model"
    threads = max(1, default_jobs() // at_once)
    t0 = time.perf_counter()
    if not (ckpt / "model.safetensors").is_file():
        shutil.rmtree(run_dir, ignore_errors=True)
        root, repo_id, episodes = data
        run_command("hclm_lerobot.scripts.train", _train_argv(study, root, repo_id, run_dir, seed, episodes),
                    threads=threads, parse_json=False)
    train_s = time.perf_counter() - t0
    seeds = study.eval_seeds
    cells = []
    for orientation in ORIENTATIONS:
        res = kept_command(run_dir / f"eval_{orientation}.json", "hclm_lerobot.scripts.eval", [  # a rerun keeps it
            "--task", study.task, "--orientation", orientation, "--frame", FRAME, "--policy", str(ckpt),
            "--trials", str(study.eval_trials), "--seed", str(seeds[0]), *study.options.argv(at_once), "--json",
            *(["--max-steps", str(QUICK_EVAL_MAX_STEPS)] if study.quick else []),
        ], threads=threads)
        cells.append({"source": source, "train_seed": seed, "orientation": orientation, "successes": res["successes"],
                      "trials": res["trials"], "failures": res.get("failures", {}), "seeds": res.get("seeds"),
                      "failure_modes": res.get("failure_modes"), "train_wall_s": round(train_s, 1),
                      "eval_wall_s": res.get("wall_s")})
    return cells


def _table1_cells(study: UmiStudy) -> list[dict]:
    """The recorded baseline's cells from ``OUTPUT_DIR/table1.json`` (same trial seeds), if there."""
    path = study.output_dir / "table1.json"
    if not path.is_file():
        return []
    cells = [{"source": "recorded", "train_seed": c["train_seed"], "orientation": c["orientation"],
              "successes": c["successes"], "trials": c["trials"], "failures": c.get("failures", {}), "seeds": c.get("seeds"),
              "failure_modes": c.get("failure_modes"), "from": str(path)}
             for c in json.loads(path.read_text()).get("cells", [])
             if c.get("task") == study.task and c.get("frame") == FRAME and c.get("train_seed") in study.train_seeds
             and c.get("seeds") == study.eval_seeds]
    have = {(c["train_seed"], c["orientation"]) for c in cells}
    return cells if have == {(s, o) for s in study.train_seeds for o in ORIENTATIONS} else []


def table_markdown(cells: list[dict]) -> str:
    """One row per demonstration source and training seed: ``successes/trials`` per orientation."""
    lines = ["| demonstrations | training seed | BW nominal | BW arbitrary |", "|---|---|---|---|"]
    for source in SOURCES:
        for seed in sorted({c["train_seed"] for c in cells if c["source"] == source}):
            row = {c["orientation"]: f"{c['successes']}/{c['trials']}" for c in cells
                   if c["source"] == source and c["train_seed"] == seed}
            lines.append(f"| {source} | {seed} | " + " | ".join(row.get(o, "—") for o in ORIENTATIONS) + " |")
    return "\n".join(lines)


def run(study: UmiStudy) -> dict:
    """Export, import, mix, train and evaluate (module docstring); ``umi.md`` and ``umi.json``."""
    out, work, task = study.output_dir, study.work_dir, study.task
    recorded = out / "data" / task
    if not (study.reuse_data and (recorded / "meta" / "info.json").is_file()):
        t1 = Table1Study(output_dir=out, seed=study.seed, options=study.options, tasks=(task,), quick=study.quick)
        shutil.rmtree(recorded, ignore_errors=True)
        run_command("hclm_lerobot.scripts.record", record_argv(t1, task, recorded))
    work.mkdir(parents=True, exist_ok=True)
    buffer, imported = work / f"{task}.zarr.zip", work / "imported"
    export = import_ = None
    if not (imported / "meta" / "info.json").is_file():
        buffer.unlink(missing_ok=True)
        export = run_command("hclm_lerobot.scripts.import_umi", [
            "--root", str(recorded), "--repo-id", f"local/hclm_{task}", "--export-to", str(buffer), "--remove-bases",
            "--codec", study.codec, "--json"])
        shutil.rmtree(imported, ignore_errors=True)
        import_ = run_command("hclm_lerobot.scripts.import_umi", [
            "--input", str(buffer), "--root", str(imported), "--repo-id", "local/imported", "--no-lowpass", "--json"])
        buffer.unlink()  # the import holds everything the study uses (the raw buffer is GBs)
    offsets = reference_offsets(recorded, imported)
    mixed, mix_episodes = _mixed_dataset(study, recorded, imported)
    data = {"recorded": (recorded, f"local/hclm_{task}", None), "imported": (imported, "local/imported", None),
            "mixed": (mixed, "local/mixed", mix_episodes)}
    cells = _table1_cells(study)
    sources = [s for s in SOURCES if not (s == "recorded" and cells)]
    jobs = [(s, seed) for s in sources for seed in study.train_seeds]
    at_once = study.options.side_by_side(len(jobs))

    def one(job):
        source, seed = job
        run_dir = (policy_dir(out, task, FRAME, seed) if source == "recorded" else work / "policies" / f"{source}_{FRAME}_s{seed}")
        return _cells(study, source, seed, data[source], run_dir, at_once)

    with ThreadPoolExecutor(max_workers=at_once) as pool:
        for job_cells in pool.map(one, jobs):
            cells += job_cells
    cells.sort(key=lambda c: (SOURCES.index(c["source"]), c["train_seed"], ORIENTATIONS.index(c["orientation"])))
    table = table_markdown(cells)
    (work / "umi.md").write_text(table + "\n")
    print(table, file=sys.stderr)
    summary = {"experiment": "umi", "task": task, "cells": cells, "table_markdown": table,
               "reference_offset": offsets, "mix": {"imported": study.n_mix_imported, "episodes": mix_episodes},
               "codec": study.codec, "export": export, "import": import_, "seed": study.seed,
               "train_seeds": list(study.train_seeds), "locomotion": study.options.locomotion}
    write_json(work / "umi.json", summary)
    return summary
