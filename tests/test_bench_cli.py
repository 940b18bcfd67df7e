"""``hclm-bench --quick --json``: one JSON object on the last stdout line with the contract's keys.

Only keys, types and the --against arithmetic are checked, never the timings themselves.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hclm_lerobot.scripts.bench import FIGURES, markdown_table, speedups

REPO_ROOT = Path(__file__).resolve().parents[1]


def _bench_command() -> list[str]:
    exe = shutil.which("hclm-bench", path=str(Path(sys.executable).parent))
    if exe is not None:
        return [exe]
    return [sys.executable, "-m", "hclm_lerobot.scripts.bench"]


@pytest.fixture(scope="module")
def bench_result() -> dict:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run(
        [*_bench_command(), "--quick", "--json", "--seconds", "0.5"],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=1200,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    assert lines, f"no stdout; stderr: {proc.stderr[-2000:]}"
    return json.loads(lines[-1])


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def test_bench_json_has_the_contract_keys_and_types(bench_result):
    """Every figure of the speed table: timings as {median, p99}, rates as numbers, the machine description."""
    r = bench_result
    for key in ("wbc_tick_ms", "mpc_solve_ms", "mpc_solve_ms_per_robot", "render_ms_per_frame", "render_ms_single_camera",
                "render_third_person_ms", "policy_chunk_ms", "policy_chunk_ms_image", "policy_train_step_ms",
                "policy_train_step_ms_image", "policy_train_step_ms_image_camera_hw"):
        assert isinstance(r[key], dict), key
        assert _is_number(r[key]["median"]) and _is_number(r[key]["p99"]) and r[key]["median"] > 0, key
    for key in ("sim_realtime_factor", "dataset_frames_per_s", "record_frames_per_s", "policy_train_step_ratio_image",
                "policy_train_step_ratio_image_camera_hw", "wrist_arena_mean_abs_diff"):
        assert _is_number(r[key]) and r[key] > 0, key
    assert r["policy_chunk_ms"]["num_action_samples"] >= 1
    assert r["policy_train_step_ms"]["batch"] == 64 and r["policy_train_step_ms_image"]["batch"] == 64
    # the recipe's frames: decoded at the policy's resize_shape by hclm-train --in-memory; and the camera's
    assert r["policy_train_step_ms_image"]["image_hw"] == list(r["policy_image"]["resize_shape"])
    assert r["policy_train_step_ms_image_camera_hw"]["image_hw"] == [128, 128]
    assert r["policy_state_only"]["use_images"] is False and r["policy_state_only"]["use_env_state"] is True
    assert r["policy_image"]["use_images"] is True
    assert r["render"]["image_hw"] == [128, 128] and r["render"]["cameras_per_pass"] == 2
    assert r["record"]["images"] is True and r["record"]["frames"] >= 2
    assert _is_number(r["sim_realtime_factor_arms_props_only"]) and _is_number(r["arm_contacts_rtf_cost"])
    assert len(r["contacts"]["rtf_blocks"]["default"]) == len(r["contacts"]["rtf_blocks"]["props_only"]) == r["contacts"]["blocks"]
    assert r["eval_jobs_speedup"] is None and r["eval_jobs"]["skipped"] == "--quick"
    assert isinstance(r["cores"], int) and r["cores"] >= 1
    for key in ("machine", "mujoco", "torch"):
        assert isinstance(r[key], str) and r[key], key
    assert r["quick"] is True


def test_speedups_divide_times_and_rates_the_right_way():
    """REV's time / this time for timings, this rate / REV's rate for rates; a figure REV lacks is
    compared with its fallback (one camera alone = REV's per-frame figure) or left out."""
    this = {"render_ms_per_frame": {"median": 2.0}, "render_ms_single_camera": {"median": 4.0},
            "sim_realtime_factor": 6.0, "policy_chunk_ms": {"median": 40.0}, "wbc_tick_ms": {"median": 0.5}}
    other = {"render_ms_per_frame": {"median": 14.0}, "sim_realtime_factor": 3.0, "policy_chunk_ms": {"median": 80.0}}
    s = speedups(this, other)
    assert s == {"render_ms_per_frame": 7.0, "render_ms_single_camera": 3.5, "sim_realtime_factor": 2.0, "policy_chunk_ms": 2.0}
    assert {name for name, _ in FIGURES} >= set(s)
    table = markdown_table({**this, "against": {"rev": "base", "figures": other, "speedup": s}})
    assert "| `render_ms_single_camera` | 4 | 14 | x3.50 |" in table
    assert "| `sim_realtime_factor` | 6 | 3 | x2.00 |" in table
    assert "| `wbc_tick_ms` | 0.5 | – | – |" in table


def test_image_comparison_figures_match_their_definitions():
    """PSNR = 10 log10(255² / MSE): a uniform 16-level offset gives MSE 256, 24.05 dB."""
    import numpy as np

    from hclm_lerobot.scripts._bench_images import compare

    a = np.zeros((3, 2, 8, 8, 3), dtype=np.uint8)
    b = a + 16
    b[0, 0] = 0  # one image identical: its PSNR is infinite, the smallest is the offset ones'
    out = compare(a, b)
    mse = 256 * 5 / 6
    assert out["psnr_db"] == pytest.approx(10 * np.log10(255**2 / mse), abs=0.01)
    assert out["min_image_psnr_db"] == pytest.approx(24.05, abs=0.01)
    assert out["mean_abs_diff"] == pytest.approx(16 * 5 / 6, abs=1e-3) and out["max_abs_diff"] == 16 and out["images"] == 6


def test_states_render_the_same_in_process_and_through_another_tree(tmp_path):
    """The --against path: saved states rendered by a subprocess with PYTHONPATH at a tree (here this
    one) equal the in-process render, so a difference against REV is REV's rendering."""
    import numpy as np

    from hclm_lerobot.scripts._bench_images import _render_in, compare, record_states

    info = record_states("handover_kitchen", 0, every=2, max_steps=3, path=tmp_path / "s.npz")
    assert info["frames"] == 2 and info["steps"] == 3
    here = _render_in(None, tmp_path / "s.npz", "kitchen", tmp_path / "a.npy")
    there = _render_in(REPO_ROOT, tmp_path / "s.npz", "kitchen", tmp_path / "b.npy")
    assert here.shape == (2, 2, 128, 128, 3)
    assert compare(here, there)["max_abs_diff"] <= 1 and np.abs(here.astype(int) - there).mean() < 1e-3


def test_bench_rejects_unknown_sections():
    proc = subprocess.run([*_bench_command(), "--sections", "wbc,nope"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "nope" in proc.stderr


def test_against_an_unknown_revision_fails_before_benching():
    proc = subprocess.run([*_bench_command(), "--sections", "render", "--against", "no-such-revision-xyz"], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "no-such-revision-xyz" in proc.stderr
    assert "render ..." not in proc.stderr


def test_bench_help_exits_cleanly():
    proc = subprocess.run([*_bench_command(), "--help"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0
    for flag in ("--quick", "--json", "--seconds", "--sections", "--against", "--markdown"):
        assert flag in proc.stdout, flag


def test_progress_reports_into_a_log_file_too():
    """The CLIs' progress bar writes when stderr is not a terminal (a log file, CI)."""
    import io

    from hclm_lerobot.scripts._cli import progress

    log = io.StringIO()  # isatty() is False, as for a redirected stderr
    assert list(progress(range(3), desc="runs", file=log)) == [0, 1, 2]
    assert "runs" in log.getvalue() and "3/3" in log.getvalue()
