"""Every script in examples/ runs at its tiny size, as a user would run it (a subprocess, real code),
and prints a last JSON line whose figures say it did its job."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}

pytestmark = pytest.mark.slow


def _run(name: str, *args: str, cwd: Path) -> dict:
    out = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True, timeout=600, cwd=cwd, env=ENV)
    assert out.returncode == 0, out.stderr[-4000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_every_example_has_a_test():
    tested = {"wbc_tracking.py", "expert_episode_video.py", "record_train_eval.py", "new_scenario.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_wbc_tracking(tmp_path):
    r = _run("wbc_tracking.py", "--tiny", cwd=tmp_path)
    assert r["fallen"] == [False, False]
    assert r["tracking_error_median_m"] < 0.02 and r["tracking_error_p95_m"] < 0.04
    assert all(x > 0.05 for x in r["base_forward_m"])  # the legs walked after the moving targets


def test_expert_episode_video(tmp_path):
    video = tmp_path / "episode.mp4"
    r = _run("expert_episode_video.py", "--tiny", "--out", str(video), cwd=tmp_path)
    assert video.stat().st_size > 0 and r["video"] == str(video)
    assert r["steps"] == 40 and r["frames"] == 10  # every 4th of 40 steps, read back from the file
    assert r["frame_hw"][0] == 360 and r["frame_hw"][1] > 640  # third-person view + the wrist column
    assert r["failure"] is None and r["sim_seconds"] == pytest.approx(2.0)


def test_record_train_eval(tmp_path):
    r = _run("record_train_eval.py", "--tiny", "--out", str(tmp_path / "rte"), cwd=tmp_path)
    assert r["recorded_episodes"] == 2 and r["recorded_frames"] == 60
    ckpt = Path(r["checkpoint"])
    assert json.loads((ckpt / "config.json").read_text())["type"] == "hclm_diffusion"
    assert (ckpt / "model.safetensors").is_file()
    assert r["policy"]["use_images"] is False and r["policy"]["inference_chunks"] >= 1
    (trial,) = r["trials"]
    assert trial["seed"] == 1000 and trial["steps"] == 30 and trial["reason"] == "max_steps"  # the policy drove all 30 steps


def test_new_scenario(tmp_path):
    r = _run("new_scenario.py", "--tiny", cwd=tmp_path)
    assert r["task"] == "rod_lift" and r["env_state_dim"] == 7
    assert r["success"] is True and r["failure"] is None
    assert r["rod_lifted_m"] > 0.2
