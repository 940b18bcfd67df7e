"""Crash-safe recording: signals at random moments lose nothing finished; repair; one writer per root.

The fault-injection test runs ``hclm-record`` as a subprocess (ideal locomotion, no images, 8-step
episodes) and kills it with SIGTERM or SIGKILL at seeded random moments after a seeded number of
committed episodes, resumes it with ``--resume`` after each kill, and checks after every kill that
each committed episode loads with ``LeRobotDataset`` frame for frame equal to an uninterrupted
recording of the same seeds.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets import LeRobotDataset

from hclm_lerobot.errors import DatasetError, LockError
from hclm_lerobot.rollout.journal import JOURNAL_RELPATH, load_journal, repair
from hclm_lerobot.rollout.locks import exclusive_writer
from hclm_lerobot.rollout.recorder import Recorder, RecorderConfig

EPISODES = 5
FAST = dict(task="handover_kitchen", episodes=EPISODES, repo_id="local/crash", locomotion="ideal",
            use_images=False, use_videos=False, max_steps=8)
CLI_FAST = ["--task", "handover_kitchen", "--episodes", str(EPISODES), "--repo-id", "local/crash",
            "--locomotion", "ideal", "--no-images", "--no-video", "--max-steps", "8", "--jobs", "1", "--json"]


def _columns(root: Path) -> dict[str, np.ndarray]:
    ds = LeRobotDataset("local/crash", root=root, video_backend="pyav")
    table = ds.hf_dataset.with_format("numpy")[:]
    return {k: np.asarray(v) for k, v in table.items()}


def _episodes(cols: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    mask = cols["episode_index"] < n
    return {k: v[mask] for k, v in cols.items()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, dict[str, np.ndarray]]:
    root = tmp_path_factory.mktemp("ref") / "d"
    summary = Recorder(RecorderConfig(root=root, **FAST)).run(progress=False)
    assert summary.as_dict()["episodes_recorded"] == EPISODES
    return root, _columns(root)


def _committed(root: Path) -> int:
    try:
        return sum(e["kept"] for e in json.loads((root / JOURNAL_RELPATH).read_text())["episodes"])
    except (FileNotFoundError, json.JSONDecodeError):
        return 0


def _start(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1"}
    return subprocess.Popen([sys.executable, "-m", "hclm_lerobot.scripts.record", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _last_json(out: str, err: str) -> dict:
    lines = [line for line in out.splitlines() if line.startswith("{")]
    assert lines, f"no JSON line on stdout: {out[-1000:]!r}; stderr: {err[-3000:]}"
    return json.loads(lines[-1])


def _children(pid: int) -> set[int]:
    kids = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.add(int(stat.parent.name))
    return kids


def _alive(pids: set[int]) -> set[int]:
    return {p for p in pids if Path(f"/proc/{p}").exists() and "Z" not in Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1][:3]}


def _assert_matches(root: Path, ref_cols: dict[str, np.ndarray], n: int) -> None:
    cols = _columns(root)
    assert int(cols["episode_index"].max()) + 1 == n
    want = _episodes(ref_cols, n)
    assert set(cols) == set(want)
    for key in want:
        np.testing.assert_array_equal(cols[key], want[key], err_msg=key)


def test_signals_at_random_moments_lose_no_finished_episode(tmp_path, reference):
    _ref_root, ref_cols = reference
    root = tmp_path / "d"
    rng = np.random.default_rng(26)
    faults = [signal.SIGTERM, signal.SIGKILL, signal.SIGKILL, signal.SIGTERM]
    log = []
    for i, sig in enumerate(faults):
        before = _committed(root)
        if before >= EPISODES - 1:
            break
        wait_for = before + 1
        delay_s = float(rng.uniform(0.0, 2.0))  # an episode takes ~1-2 s here: in the simulation or in the write
        jobs = "2" if i == 1 else "1"  # one SIGKILL hits a run with two worker processes
        proc = _start(["--root", str(root), *(["--resume", "--jobs", jobs, "--json"] if i > 0 else CLI_FAST)])
        deadline = time.monotonic() + 240
        while _committed(root) < wait_for and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(delay_s)
        workers = _children(proc.pid) if jobs == "2" else set()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=180)
        if workers:  # the workers of a killed run end too (they would block forever, ~1.4 GB each)
            deadline = time.monotonic() + 30
            while _alive(workers) and time.monotonic() < deadline:
                time.sleep(0.2)
            assert not _alive(workers)
        if sig == signal.SIGTERM and proc.returncode != 0:
            assert proc.returncode == 130, err[-2000:]
            assert _last_json(out, err)["interrupted"] is True
        n = _committed(root)
        assert n >= wait_for, err[-2000:]
        report = repair(root)  # what --resume does first; a no-op unless the kill hit a write
        log.append((sig.name, wait_for, round(delay_s, 2), n, report.changed))
        _assert_matches(root, ref_cols, n)
    proc = _start(["--root", str(root), "--resume", "--jobs", "1", "--json"])
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    summary = _last_json(out, err)
    assert summary["episodes_recorded"] == EPISODES and summary["seeds"] == list(range(EPISODES))
    _assert_matches(root, ref_cols, EPISODES)
    print("faults (signal, after_episodes, delay_s, committed, repaired):", log)


def test_repair_restores_the_last_commit_after_a_torn_write(tmp_path, reference):
    ref_root, ref_cols = reference
    root = tmp_path / "d"
    shutil.copytree(ref_root, root)
    data = sorted((root / "data").rglob("*.parquet"))
    torn = data[-1].with_name("file-999.parquet")
    torn.write_bytes(data[-1].read_bytes()[: data[-1].stat().st_size // 2])  # a parquet without its footer
    meta_torn = root / "meta/episodes/chunk-000/file-999.parquet"
    meta_torn.write_bytes(b"PAR1")
    (root / "meta/info.json").write_text((root / "meta/info.json").read_text()[:40])  # half-written
    (root / "images/observation.images.a/episode-000005").mkdir(parents=True)
    with pytest.raises(Exception):
        LeRobotDataset("local/crash", root=root, video_backend="pyav")
    report = repair(root)
    assert set(report.deleted) >= {"data/chunk-000/file-999.parquet", "meta/episodes/chunk-000/file-999.parquet", "images/"}
    assert "meta/info.json" in report.restored
    _assert_matches(root, ref_cols, EPISODES)
    assert not repair(root).changed  # idempotent


def test_repair_refuses_when_committed_data_is_gone(tmp_path, reference):
    ref_root, _ = reference
    root = tmp_path / "d"
    shutil.copytree(ref_root, root)
    victim = sorted((root / "data").rglob("*.parquet"))[1]
    victim.write_bytes(victim.read_bytes()[:100])
    with pytest.raises(DatasetError, match=victim.name):
        repair(root)


def test_second_writer_on_a_root_is_refused(tmp_path):
    root = tmp_path / "d"
    with exclusive_writer(root, "dataset"):
        with pytest.raises(LockError, match=str(root)):
            Recorder(RecorderConfig(root=root, **FAST)).run(progress=False)
    assert not root.exists()  # the refused writer created nothing


def test_second_writer_on_an_rrd_is_refused(tmp_path):
    rrd = tmp_path / "eval.rrd"
    with exclusive_writer(rrd, "rerun recording"):
        with pytest.raises(LockError, match="eval.rrd"):
            with exclusive_writer(rrd, "rerun recording"):
                pass
    with exclusive_writer(rrd, "rerun recording"):  # released on exit
        pass


def test_resume_needs_an_hclm_record_root(tmp_path):
    with pytest.raises(DatasetError, match="no meta/hclm_record.json"):
        RecorderConfig(root=tmp_path, resume=True, **FAST)
    with pytest.raises(DatasetError, match="is not a folder"):
        load_journal(tmp_path / "missing")
