"""End to end through the public CLIs, offline on the CPU: hclm-record -> hclm-train -> hclm-eval / lerobot-eval.

The only stand-in is ``LeRobotDataset.push_to_hub`` (it needs the network): the ``--push-to-hub``
path is checked up to that call. Episodes are short (``--max-steps``, ideal locomotion, 32x32).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lerobot.datasets import LeRobotDataset

from hclm_lerobot.datasets import schema
from hclm_lerobot.scripts import eval as eval_cli
from hclm_lerobot.scripts import record as record_cli

BIN = Path(sys.executable).parent
REPO_ID = "local/hclm_cli"
STEPS = 30
CAM = 32
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}


def _run(args: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout, cwd=cwd, env=ENV)


def _last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


def _record_args(root: Path, repo_id: str, episodes: int, *extra: str) -> list[str]:
    return [
        "--task", "handover_kitchen", "--episodes", str(episodes), "--root", str(root), "--repo-id", repo_id,
        "--locomotion", "ideal", "--no-video", "--camera-size", str(CAM), "--max-steps", str(STEPS),
        "--seed", "2", "--json", *extra,
    ]  # fmt: skip


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def recorded(workdir) -> tuple[Path, dict]:
    root = workdir / "dataset"
    out = _run([str(BIN / "hclm-record"), *_record_args(root, REPO_ID, 2)], workdir)
    assert out.returncode == 0, out.stderr[-4000:]
    assert "hclm-record" in out.stderr  # the progress bar is on stderr
    return root, _last_json(out.stdout)


@pytest.fixture(scope="module")
def checkpoint(recorded, workdir) -> Path:
    root, _ = recorded
    out_dir = workdir / "train"
    cmd = [
        str(BIN / "hclm-train"),
        f"--dataset.repo_id={REPO_ID}",
        f"--dataset.root={root}",
        f"--output_dir={out_dir}",
        "--policy.use_images=false",
        "--policy.use_env_state=true",
        "--policy.device=cpu",
        "--policy.down_dims=[32,64]",
        "--policy.num_inference_steps=2",
        "--steps=2",
        "--batch_size=2",
        "--num_workers=0",
        "--save_freq=2",
        "--log_freq=1",
        "--frame",
        "BW",
        "--json",
    ]
    out = _run(cmd, workdir)
    assert out.returncode == 0, out.stderr[-4000:]
    result = _last_json(out.stdout)
    assert result["returncode"] == 0 and result["frame"] == "BW"
    assert "--policy.type=hclm_diffusion" in result["lerobot_train_args"]
    assert result["checkpoint"] is not None
    ckpt = Path(result["checkpoint"])
    assert json.loads((ckpt / "config.json").read_text())["type"] == "hclm_diffusion"
    return ckpt


# --- hclm-record ------------------------------------------------------------------------------------
def test_record_reports_counts(recorded):
    root, result = recorded
    assert result["root"] == str(root) and result["repo_id"] == REPO_ID
    assert result["episodes_attempted"] == 2 and result["episodes_recorded"] == 2
    assert result["episodes_truncated"] == 2 and result["failures"] == {}
    assert result["frames"] == 2 * STEPS and result["fps"] == 20
    assert result["seeds"] == [2, 3]
    assert result["wall_s"] > 0 and result["frames_per_s"] > 0
    assert set(result) >= {"root", "repo_id", "episodes_recorded", "episodes_attempted", "frames", "fps", "wall_s", "frames_per_s"}


def test_recorded_dataset_follows_the_dual_frame_schema(recorded):
    """Loads with LeRobotDataset; the world copies are T_world_ref · canonical (scipy); quaternions
    are unit and sign-continuous within an episode; T_world_ref is robot 1's first base pose."""
    root, _ = recorded
    ds = LeRobotDataset(REPO_ID, root=root)
    assert ds.num_episodes == 2 and len(ds) == 2 * STEPS and ds.fps == 20
    assert ds.meta.robot_type == "hclm_dual_sim"
    schema.validate_dataset_features(ds.meta.features)
    assert ds.meta.features[schema.OBS_ENV_STATE]["names"] == [  # the bottle, then the place target
        f"{name}.{f}" for name in ("bottle", "place") for f in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    item = ds[0]
    assert item["task"] == "handover_kitchen"
    assert tuple(item[schema.IMAGE_KEYS[0]].shape) == (3, CAM, CAM)

    cols = ds.hf_dataset.with_format("numpy")
    data = {k: np.stack(cols[k]) for k in (schema.OBS_STATE, schema.ACTION, schema.OBS_STATE_WORLD, schema.ACTION_WORLD, schema.OBS_T_WORLD_REF, schema.OBS_BASE_POSE_WORLD, schema.OBS_ENV_STATE, schema.OBS_ENV_STATE_WORLD, "episode_index")}  # fmt: skip
    for ep in range(2):
        m = data["episode_index"] == ep
        T = data[schema.OBS_T_WORLD_REF][m].reshape(-1, 4, 4)
        assert np.allclose(T, T[0], atol=0)  # one reference per episode
        R, t = Rotation.from_matrix(T[0, :3, :3].astype(np.float64)), T[0, :3, 3]
        base0 = data[schema.OBS_BASE_POSE_WORLD][m][0]
        np.testing.assert_allclose(base0[:3], t, atol=1e-5)
        assert (R.inv() * Rotation.from_quat(base0[3:7], scalar_first=True)).magnitude() < 1e-4
        for bw_key, w_key in ((schema.OBS_STATE, schema.OBS_STATE_WORLD), (schema.ACTION, schema.ACTION_WORLD)):
            bw, w = data[bw_key][m].astype(np.float64), data[w_key][m].astype(np.float64)
            for pos, quat in zip(schema.POS_SLICES, schema.QUAT_SLICES, strict=True):
                np.testing.assert_allclose(w[:, pos], R.apply(bw[:, pos]) + t, atol=1e-4)
                composed = (R * Rotation.from_quat(bw[:, quat], scalar_first=True)).as_quat(scalar_first=True)
                np.testing.assert_allclose(np.abs(np.sum(composed * w[:, quat], axis=1)), 1.0, atol=1e-5)
                for q in (bw[:, quat], w[:, quat]):
                    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
                    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)  # sign-continuous
        env_bw, env_w = data[schema.OBS_ENV_STATE][m].astype(np.float64), data[schema.OBS_ENV_STATE_WORLD][m]
        np.testing.assert_allclose(env_w[:, :3], R.apply(env_bw[:, :3]) + t, atol=1e-4)
    first = [data[schema.OBS_STATE][data["episode_index"] == ep][0] for ep in range(2)]
    assert np.abs(first[0] - first[1]).max() > 1e-3  # two seeds, two layouts


def test_record_push_to_hub_calls_lerobot_push(tmp_path, monkeypatch, capsys):
    """--push-to-hub finalises, then calls LeRobotDataset.push_to_hub once (stubbed: no network)."""
    calls = []
    monkeypatch.setattr(LeRobotDataset, "push_to_hub", lambda self, *a, **k: calls.append(self.root))
    root = tmp_path / "pushed"
    args = _record_args(root, "user/hclm_push", 1, "--push-to-hub", "--no-images")
    args[args.index("--max-steps") + 1] = "5"
    assert record_cli.main(args) == 0
    result = _last_json(capsys.readouterr().out)
    assert calls == [root] and result["pushed_to_hub"] is True and result["frames"] == 5
    ds = LeRobotDataset("user/hclm_push", root=root)
    assert ds.num_episodes == 1 and not any(k in ds.meta.features for k in schema.IMAGE_KEYS)


def test_interrupted_recording_keeps_finished_episodes(workdir):
    """Ctrl+C (SIGINT) after the first episode: exit 130, the JSON summary, and a loadable dataset
    holding exactly the episodes the summary reports (>= 1: the first was finished)."""
    root = workdir / "interrupted"
    # Many episodes: on a loaded machine the reader may see "1/N" late, and the recorder must
    # still be running when the signal arrives.
    n_episodes = 20
    proc = subprocess.Popen(
        [str(BIN / "hclm-record"), *_record_args(root, "local/hclm_int", n_episodes)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=workdir, env=ENV, bufsize=1,
        # A shell's background job starts with SIGINT ignored, and Python then keeps it ignored:
        # give the recorder the default disposition, as an interactive Ctrl+C would find it.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    seen = ""
    deadline = time.monotonic() + 240
    try:
        while f"1/{n_episodes}" not in seen:  # the progress bar after episode 0 is saved
            assert time.monotonic() < deadline and proc.poll() is None, seen[-2000:]
            seen += proc.stderr.read(1)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == record_cli.INTERRUPTED_EXIT_CODE, stderr[-3000:]
    result = _last_json(stdout)
    assert result["interrupted"] is True and 1 <= result["episodes_recorded"] < n_episodes
    ds = LeRobotDataset("local/hclm_int", root=root)
    assert ds.num_episodes == result["episodes_recorded"] and len(ds) == result["frames"]


# --- hclm-eval ----------------------------------------------------------------------------------------
def test_eval_policy_checkpoint_with_latency_and_rerun(checkpoint, workdir):
    rrd = workdir / "eval.rrd"
    cmd = [
        str(BIN / "hclm-eval"), "--task", "handover_kitchen", "--orientation", "arbitrary", "--policy", str(checkpoint),
        "--trials", "1", "--seed", "7", "--locomotion", "ideal", "--max-steps", "12", "--latency-ms", "100",
        "--camera-size", str(CAM), "--rerun", str(rrd), "--samples", "3", "--qp-fallback", "relax", "--json",
    ]  # fmt: skip
    out = _run(cmd, workdir)
    assert out.returncode == 0, out.stderr[-4000:]
    result = _last_json(out.stdout)
    assert json.loads(out.stdout) == result  # --json: stdout is the JSON document alone (LeRobot's load message goes to stderr)
    for key in ("task", "orientation", "frame", "policy", "trials", "successes", "success_rate", "failures", "seeds"):
        assert key in result
    assert result["task"] == "handover_kitchen" and result["frame"] == "BW" and result["trials"] == 1
    assert result["seeds"] == [7] and result["latency_steps"] == 2 and 0.0 <= result["success_rate"] <= 1.0
    assert sum(result["failures"].values()) + result["successes"] == 1
    # Two chunks at least: requested at 0 and 6 (n_action_steps 8 - 2 steps of latency).
    assert result["inference_ms"] is not None and result["steps"][0] <= 12
    assert result["n_action_steps"] == 8 and result["num_action_samples"] == 3
    assert result["qp_fallback"] == "relax"  # the shared controller option reaches the controller
    assert [d["seed"] for d in result["trial_details"]] == [7]

    import rerun as rr

    with pytest.warns(DeprecationWarning):
        recording = rr.recording.load_recording(str(rrd))
    paths = {c.entity_path for c in recording.schema().component_columns()}
    for path in ("world/robot1/base", "world/robot2/ee", "world/robot1/target", "robot1/wrist", "wbc/internal_force_n"):
        assert f"/trial_0/{path}" in paths, sorted(paths)


def test_eval_expert_in_process(capsys):
    assert eval_cli.main(["--task", "handover_kitchen", "--policy", "expert", "--trials", "2", "--seed", "1",
                          "--locomotion", "ideal", "--max-steps", "4", "--json"]) == 0  # fmt: skip
    result = _last_json(capsys.readouterr().out)
    assert result["policy"] == "expert" and result["seeds"] == [1, 2] and result["failures"] == {"max_steps": 2}
    assert result["qp_fallback"] == "hold" and result["qp_failures"] == sum(d["qp_failures"] for d in result["trial_details"])
    assert result["qp_band_released"] == sum(d["qp_band_released"] for d in result["trial_details"]) <= result["qp_failures"]


def test_eval_trial_details_show_the_experts_two_holding_grasps(capsys):
    """The expert's carrying grasp: two closes, both on the rod, nothing knocked before it."""
    assert eval_cli.main(["--task", "carrying", "--policy", "expert", "--trials", "1", "--seed", "3",
                          "--locomotion", "ideal", "--max-steps", "140", "--json"]) == 0  # fmt: skip
    detail = _last_json(capsys.readouterr().out)["trial_details"][0]
    assert sorted(c["robot"] for c in detail["closes"]) == [0, 1], detail
    assert all(c["holding"] for c in detail["closes"]), detail
    assert all(c["lost_t_s"] is None for c in detail["closes"]), detail  # held to the end (7 s)
    assert all(abs(c["dz_m"]) < 0.005 for c in detail["closes"]), detail  # at the rod's centre height
    assert detail["prop_shift_before_grasp_m"] < 0.005 and detail["longest_still_s"] > 0.0


def test_failure_modes_count_failed_trials_only():
    from hclm_lerobot.rollout.evaluation import TrialResult

    def trial(success, closes=(), shift=None, still=0.0, lost=None):
        ev = {"closes": [{"t_s": 1.0, "robot": r, "holding": h, "dz_m": 0.0, "lost_t_s": lost if h else None}
                         for r, h in closes],
              "prop_shift_before_grasp_m": shift, "longest_still_s": still}
        return TrialResult(0, success, None if success else "drop", 10, 0.5, 0.1, ev)

    results = [
        trial(True, [(0, False)], 0.5, 9.0),  # a success counts for nothing
        trial(False, [(0, True), (1, False)], 0.001, 0.5),  # missed grasp
        trial(False, [], None, 4.0),  # stalled before any close
        trial(False, [(0, True), (1, None)], 0.03, 3.0),  # knocked, and stalled
        trial(False, [(0, True), (1, True)], 0.001, 0.5, lost=2.0),  # both held, then slipped
    ]
    assert eval_cli.failure_modes(results) == {"missed_grasp": 1, "prop_knocked_before_grasp": 1, "slipped": 1, "stalled": 2}


def test_trial_events_flag_an_empty_close_a_knocked_prop_and_a_stall():
    from types import SimpleNamespace

    from hclm_lerobot.rollout.evaluation import CLOSE_CHECK_S, TrialEvents

    dt = 0.05
    ev = TrialEvents(n_props=1, dt_s=dt)
    prop = np.array([0.5, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0, 9.0, 9.0, 9.0, 1.0, 0.0, 0.0, 0.0])  # prop, then a target
    ee = np.zeros((2, 3))
    for k in range(40):
        t = k * dt
        env = prop.copy()
        if t >= 0.5:
            env[0] += 0.05  # knocked 5 cm along x before the close at 1.0 s (the target never moves)
        if t >= 1.5:
            env[2] += 0.1  # lifted 10 cm
        if t < 0.5:
            ee = ee + 0.02  # 0.4 m/s, then still (within 1 cm: sway) from 0.5 s on
        else:
            ee = np.full((2, 3), 0.2) + 0.005 * (-1) ** k
        closing = t >= 1.0
        opening = np.array([0.014, 0.0]) if t >= 1.0 + 0.1 else np.array([0.04, 0.04])  # robot 2 closes on nothing
        if t >= 1.6 - 1e-9:
            opening[0] = 0.001  # robot 1's prop slips out at 1.6 s
        obs = SimpleNamespace(ee_pos=ee.copy(), env_state=env, gripper_opening_m=opening)
        ev.observe(t, obs, np.array([1.0, 1.0]) if closing else np.zeros(2))
    d = ev.as_dict()
    assert [(c["robot"], c["holding"], c["t_s"]) for c in d["closes"]] == [(0, True, 1.0), (1, False, 1.0)]
    assert [c["lost_t_s"] for c in d["closes"]] == [1.6, None]  # robot 2 never held, so lost nothing
    assert [c["dz_m"] for c in d["closes"]] == [pytest.approx(0.2 + 0.005 * (-1) ** 20 - 0.4)] * 2  # EE z - prop z
    assert d["prop_shift_before_grasp_m"] == pytest.approx(0.05)
    assert d["longest_still_s"] == pytest.approx(39 * dt - 0.45, abs=1e-9)  # arrived at 0.45 s, still to 1.95 s
    assert CLOSE_CHECK_S < 39 * dt - 1.0
    assert d["prop_rise_max_m"] == pytest.approx(0.1)
    assert d["target_distance_min_m"] == pytest.approx(np.hypot(9.0 - 0.55, 9.0), abs=1e-4)  # nearest after the knock
    assert d["target_distance_final_m"] == pytest.approx(np.hypot(9.0 - 0.55, 9.0), abs=1e-4)
    assert TrialEvents(n_props=2, dt_s=dt).as_dict()["target_distance_min_m"] is None  # no targets: None


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--task", "juggling"], "unknown task"),
        (["--task", "handover_kitchen", "--policy", "/nonexistent/ckpt"], "not a policy checkpoint"),
        (["--task", "handover_kitchen", "--trials", "0"], "--trials"),
        (["--task", "handover_kitchen", "--latency-ms", "-5"], "latency_ms"),
        (["--task", "handover_kitchen", "--orientation", "sideways"], "invalid choice"),
        # the shared options are checked by the configs they build, which name them
        (["--task", "handover_kitchen", "--qp-fallback", "pray"], "qp_fallback"),
        (["--task", "handover_kitchen", "--locomotion", "hover"], "locomotion"),
    ],
)
def test_eval_rejects_bad_arguments(args, message, capsys):
    with pytest.raises(SystemExit) as exc:
        eval_cli.main(args)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("n", [0, 16])
def test_eval_rejects_an_impossible_n_action_steps(checkpoint, capsys, n):
    """T_a must lie in [1, horizon - n_obs_steps + 1]: a clear message, nothing run."""
    with pytest.raises(SystemExit) as exc:
        eval_cli.main(["--task", "handover_kitchen", "--policy", str(checkpoint), "--n-action-steps", str(n)])
    assert exc.value.code == 2 and "n_action_steps" in capsys.readouterr().err


def test_eval_rejects_zero_samples(checkpoint, capsys):
    with pytest.raises(SystemExit) as exc:
        eval_cli.main(["--task", "handover_kitchen", "--policy", str(checkpoint), "--samples", "0"])
    assert exc.value.code == 2 and "num_action_samples" in capsys.readouterr().err


def test_eval_rejects_a_frame_the_policy_was_not_trained_in(checkpoint, capsys):
    with pytest.raises(SystemExit) as exc:
        eval_cli.main(["--task", "handover_kitchen", "--policy", str(checkpoint), "--frame", "W"])
    assert exc.value.code == 2 and "trained in frame BW" in capsys.readouterr().err


def test_record_until_kept_stops_at_n_kept_episodes(tmp_path):
    """--until-kept 1 of 3 attempts: the first (truncated, so kept) episode ends the recording."""
    root = tmp_path / "until"
    assert record_cli.main(_record_args(root, "local/until", 3, "--until-kept", "1", "--no-images")) == 0
    assert LeRobotDataset("local/until", root=root).meta.total_episodes == 1


def test_recording_videos_forks_no_encoder_process(tmp_path):
    """Both cameras' videos are encoded in the recording process: LeRobot's parallel encoding would
    fork it while the image writer's threads run (Python warns: the child may deadlock)."""
    import warnings

    root = tmp_path / "video"
    args = [a for a in _record_args(root, "local/video", 1, "--max-steps", "6") if a != "--no-video"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert record_cli.main(args) == 0
    assert not [w for w in caught if "fork" in str(w.message)], [str(w.message) for w in caught]
    ds = LeRobotDataset("local/video", root=root)
    assert ds.meta.total_episodes == 1 and len(ds.meta.video_keys) == 2


def test_record_until_kept_must_fit_in_the_attempts(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        record_cli.main(_record_args(tmp_path / "x", "local/x", 2, "--until-kept", "3"))
    assert exc.value.code == 2 and "until_kept" in capsys.readouterr().err


def test_record_rejects_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        record_cli.main(_record_args(tmp_path / "x", "local/x", 1) + ["--task", "juggling"])
    assert exc.value.code == 2 and "unknown task" in capsys.readouterr().err


# --- lerobot-eval ---------------------------------------------------------------------------------------
def test_lerobot_eval_runs_the_checkpoint_on_env_hclm(checkpoint, workdir):
    out_dir = workdir / "lerobot_eval"
    cmd = [
        str(BIN / "lerobot-eval"), "--env.type=hclm", "--env.task=handover_kitchen",
        "--env.discover_packages_path=hclm_lerobot", "--env.locomotion=ideal", "--env.use_images=false",
        f"--env.camera_height={CAM}", f"--env.camera_width={CAM}", "--env.episode_length=5",
        f"--policy.path={checkpoint}", "--policy.device=cpu", "--eval.n_episodes=1", "--eval.batch_size=1",
        f"--output_dir={out_dir}",
    ]  # fmt: skip
    out = _run(cmd, workdir)
    assert out.returncode == 0, out.stderr[-4000:]
    assert "pc_success" in out.stderr + out.stdout
    assert (out_dir / "videos").is_dir()
