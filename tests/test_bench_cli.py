"""``hclm-bench --quick --json``: one JSON object on the last stdout line with the contract's keys.

Only keys and types are checked, never the values: timings are not asserted in tests.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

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
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    assert lines, f"no stdout; stderr: {proc.stderr[-2000:]}"
    return json.loads(lines[-1])


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def test_bench_json_has_the_contract_keys_and_types(bench_result):
    """DESIGN.md's contract: wbc_tick_ms and mpc_solve_ms as {median, p99}, the scalar figures,
    policy_chunk_ms as {median}, and the machine description."""
    r = bench_result
    for key in ("wbc_tick_ms", "mpc_solve_ms"):
        assert isinstance(r[key], dict), key
        assert _is_number(r[key]["median"]) and _is_number(r[key]["p99"]), key
    for key in ("sim_realtime_factor", "render_ms_per_frame", "dataset_frames_per_s"):
        assert _is_number(r[key]), key
    assert isinstance(r["policy_chunk_ms"], dict) and _is_number(r["policy_chunk_ms"]["median"])
    assert isinstance(r["cores"], int) and r["cores"] >= 1
    for key in ("machine", "mujoco", "torch"):
        assert isinstance(r[key], str) and r[key], key
    assert r["quick"] is True


def test_bench_help_exits_cleanly():
    proc = subprocess.run([*_bench_command(), "--help"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0
    assert "--quick" in proc.stdout and "--json" in proc.stdout and "--seconds" in proc.stdout


def test_progress_reports_into_a_log_file_too():
    """The CLIs' progress bar writes when stderr is not a terminal (a log file, CI)."""
    import io

    from hclm_lerobot.scripts._cli import progress

    log = io.StringIO()  # isatty() is False, as for a redirected stderr
    assert list(progress(range(3), desc="runs", file=log)) == [0, 1, 2]
    assert "runs" in log.getvalue() and "3/3" in log.getvalue()
