"""Bad input, one row each: the error type, and a message that names the culprit (file or flag).

Command-line rows run the real ``main()`` of the command and expect argparse's exit status 2 with
one ``<prog>: error: ...`` line on stderr (no traceback); API rows expect the typed error.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets import LeRobotDataset
from safetensors.torch import save_file

from hclm_lerobot.datasets.schema import ACTION_NAMES
from hclm_lerobot.errors import ActionError, CheckpointError, DatasetError
from hclm_lerobot.rollout.integrity import check_checkpoint, check_dataset
from hclm_lerobot.rollout.locks import WriterLock
from hclm_lerobot.scripts import demo, eval as eval_cli, record, train


def _usage_error(capsys, main, argv: list[str]) -> str:
    """Run ``main(argv)``; it must exit 2 with one error line and no traceback. Returns that line."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if ": error: " in line]
    assert len(lines) == 1, err
    return lines[0]


# ------------------------------------------------------------------------------------ datasets
@pytest.fixture()
def dataset(tmp_path) -> Path:
    """A real two-episode LeRobotDataset (state and action only), finalised."""
    root = tmp_path / "ds"
    features = {"observation.state": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
                "action": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]}}
    ds = LeRobotDataset.create("local/bad", 20, features=features, root=root, use_videos=False,
                               video_backend="pyav", data_files_size_in_mb=0)  # one data file per episode
    for _ in range(2):
        for k in range(3):
            ds.add_frame({"observation.state": np.full(2, k, np.float32), "action": np.zeros(2, np.float32), "task": "t"})
        ds.save_episode()
    ds.finalize()
    check_dataset(root)  # intact
    return root


def test_a_dataset_load_prints_no_torchcodec_traceback(dataset):
    """LeRobot picks its default video decoder on every load: torchcodec either loads (a system
    FFmpeg is there) or is absent, so the fallback to PyAV is one line, not a page of tracebacks."""
    import subprocess
    import sys

    code = f"from lerobot.datasets import LeRobotDataset; LeRobotDataset('local/bad', root={str(dataset)!r})"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "HF_HUB_OFFLINE": "1"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert "Traceback" not in out.stderr and "libavutil" not in out.stderr, out.stderr[-2000:]


def test_train_on_a_dataset_with_a_deleted_parquet_names_the_file(capsys, dataset, tmp_path):
    victim = sorted((dataset / "data").rglob("*.parquet"))[-1]
    victim.unlink()
    line = _usage_error(capsys, train.main, [f"--dataset.root={dataset}", "--dataset.repo_id=local/bad",
                                             f"--output_dir={tmp_path / 'out'}", "--json"])
    assert victim.name in line and "missing" in line


def test_train_on_a_truncated_parquet_names_the_file(capsys, dataset, tmp_path):
    victim = sorted((dataset / "data").rglob("*.parquet"))[0]
    victim.write_bytes(victim.read_bytes()[:200])
    line = _usage_error(capsys, train.main, [f"--dataset.root={dataset}", "--dataset.repo_id=local/bad",
                                             f"--output_dir={tmp_path / 'out'}"])
    assert victim.name in line and "truncated" in line


def test_check_dataset_names_a_broken_info_json(dataset):
    (dataset / "meta/info.json").write_text("{ not json")
    with pytest.raises(DatasetError, match="info.json"):
        check_dataset(dataset)


def test_train_json_into_an_existing_output_dir_is_refused(capsys, dataset, tmp_path):
    out = tmp_path / "out"
    old = out / "checkpoints" / "last" / "pretrained_model"
    old.mkdir(parents=True)
    (old / "model.safetensors").write_bytes(b"previous run")
    line = _usage_error(capsys, train.main, [f"--dataset.root={dataset}", "--dataset.repo_id=local/bad",
                                             f"--output_dir={out}", "--json"])
    assert "--output_dir" in line and str(out) in line
    assert capsys.readouterr().out == ""  # no JSON, so no checkpoint reported
    # a checkpoint older than the run is never reported as the run's
    os.utime(old / "model.safetensors", (time.time() - 3600, time.time() - 3600))
    assert not train._written_since(old, time.time())
    (old / "model.safetensors").write_bytes(b"this run")
    assert train._written_since(old, time.time() - 5)


# --------------------------------------------------------------------------------- checkpoints
@pytest.fixture()
def checkpoint(tmp_path) -> Path:
    """A checkpoint folder's file set: config, weights, processors and their normaliser statistics."""
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "config.json").write_text(json.dumps({"type": "hclm_diffusion"}))
    save_file({"w": torch.arange(64, dtype=torch.float32)}, str(ckpt / "model.safetensors"))
    for name, state in (("policy_preprocessor", "policy_preprocessor_step_4_normalizer_processor.safetensors"),
                        ("policy_postprocessor", "policy_postprocessor_step_0_unnormalizer_processor.safetensors")):
        steps = [{"registry_name": "normalizer_processor", "config": {}, "state_file": state}]
        (ckpt / f"{name}.json").write_text(json.dumps({"name": name, "steps": steps}))
        save_file({"action.min": torch.zeros(16), "action.max": torch.ones(16)}, str(ckpt / state))
    check_checkpoint(ckpt)  # intact
    return ckpt


def test_eval_with_a_truncated_model_safetensors_names_the_file(capsys, checkpoint):
    weights = checkpoint / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-40])
    line = _usage_error(capsys, eval_cli.main, ["--policy", str(checkpoint), "--task", "carrying", "--trials", "1"])
    assert "model.safetensors" in line and "truncated" in line


def test_eval_with_a_broken_config_json_names_the_file(capsys, checkpoint):
    (checkpoint / "config.json").write_text('{"type": "hclm_diff')
    line = _usage_error(capsys, eval_cli.main, ["--policy", str(checkpoint), "--task", "carrying", "--trials", "1"])
    assert "config.json" in line and "not valid JSON" in line


def test_eval_with_a_missing_normaliser_names_the_file(capsys, checkpoint):
    victim = checkpoint / "policy_preprocessor_step_4_normalizer_processor.safetensors"
    victim.unlink()
    line = _usage_error(capsys, eval_cli.main, ["--policy", str(checkpoint), "--task", "carrying", "--trials", "1"])
    assert victim.name in line and "missing" in line


def test_check_checkpoint_error_type(checkpoint):
    (checkpoint / "model.safetensors").write_bytes(b"\x01")
    with pytest.raises(CheckpointError, match="model.safetensors"):
        check_checkpoint(checkpoint)


# ------------------------------------------------------------------------------------ arguments
def test_seed_minus_one(capsys):
    line = _usage_error(capsys, eval_cli.main, ["--policy", "expert", "--task", "carrying", "--seed", "-1"])
    assert "--seed" in line


def test_record_root_is_a_file(capsys, tmp_path):
    afile = tmp_path / "a_file"
    afile.write_text("x")
    line = _usage_error(capsys, record.main, ["--task", "carrying", "--episodes", "1", "--root", str(afile),
                                              "--repo-id", "local/x"])
    assert "--root" in line and "is a file" in line


def test_record_resume_of_a_folder_hclm_record_did_not_write(capsys, tmp_path):
    line = _usage_error(capsys, record.main, ["--root", str(tmp_path), "--resume"])
    assert "hclm_record.json" in line


def test_demo_unknown_task(capsys, tmp_path):
    line = _usage_error(capsys, demo.main, ["--task", "nope", "--output-dir", str(tmp_path)])
    assert "'nope'" in line


@pytest.mark.parametrize("main, argv", [
    (record.main, ["--task", "carrying", "--episodes", "1", "--repo-id", "local/x", "--camera-size", "-5"]),
    (eval_cli.main, ["--policy", "expert", "--task", "carrying", "--camera-size", "-5"]),
])
def test_camera_size_minus_five(capsys, tmp_path, main, argv):
    if main is record.main:
        argv = [*argv, "--root", str(tmp_path / "new")]
    line = _usage_error(capsys, main, argv)
    assert "--camera-size" in line


def test_unwritable_rerun(capsys, tmp_path):
    afile = tmp_path / "a_file"
    afile.write_text("x")
    line = _usage_error(capsys, eval_cli.main, ["--policy", "expert", "--task", "carrying", "--rerun", str(afile / "x.rrd")])
    assert "--rerun" in line and "x.rrd" in line


def test_rerun_written_by_another_process(capsys, tmp_path):
    rrd = tmp_path / "eval.rrd"
    with WriterLock(rrd, "--rerun"):
        line = _usage_error(capsys, eval_cli.main, ["--policy", "expert", "--task", "carrying", "--rerun", str(rrd)])
    assert "eval.rrd" in line and "another process" in line


# ---------------------------------------------------------------------------------------- actions
@pytest.fixture(scope="module")
def robot():
    from hclm_lerobot.robots import HCLMDualSim, HCLMDualSimConfig

    r = HCLMDualSim(HCLMDualSimConfig(id="bad_input", task="carrying", locomotion="ideal", render_cameras=False))
    r.connect()
    yield r
    r.disconnect()


def _action(robot) -> dict:
    return robot.expert_action()


@pytest.mark.parametrize("key, value, culprit", [
    ("robot1.ee.x", "0.3", "'0.3'"),
    ("robot1.gripper", True, "True"),
    ("robot1.ee.x", 1e300, "position"),
])
def test_send_action_rejects_non_numbers_and_absurd_values(robot, key, value, culprit):
    action = _action(robot)
    assert key in ACTION_NAMES
    before = robot.session.time_s
    action[key] = value
    with pytest.raises(ActionError, match=culprit):
        robot.send_action(action)
    assert robot.session.time_s == before  # nothing applied


def test_send_action_quaternion_times_1e300_is_an_action_error(robot):
    action = _action(robot)
    for c in ("qw", "qx", "qy", "qz"):
        action[f"robot2.ee.{c}"] = action[f"robot2.ee.{c}"] * 1e300
    with pytest.raises(ActionError, match="quaternion"):
        robot.send_action(action)


def test_a_target_under_the_floor_is_clipped_and_counted(robot):
    action = _action(robot)
    action["robot1.ee.z"] = -0.5  # 0.5 m under T_ref: under the floor
    before = robot.extras().target_filter["height_clipped"]
    applied = robot.send_action(action)
    assert robot.extras().target_filter["height_clipped"] == before + 1
    assert applied["robot1.ee.z"] > -0.5  # the applied target is the clipped one


def test_send_action_parks_a_blown_up_episode(robot):
    action = _action(robot)
    robot.session.scene.data.qvel[:] = 1e12  # the physics diverges within the period
    applied = robot.send_action(action)
    assert robot.outcome.done and robot.outcome.reason == "sim_error"
    before = robot.session.time_s
    assert robot.send_action(action) == applied  # parked: the held targets, no stepping
    assert robot.session.time_s == before
