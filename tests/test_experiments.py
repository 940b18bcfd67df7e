"""Each hclm-experiment study runs end to end at its smallest size and writes its figures."""

import json
import subprocess
import sys

import pytest


def _run(args, tmp_path, timeout=900):
    out = subprocess.run(
        [sys.executable, "-m", "hclm_lerobot.scripts.experiment", *args, "--quick", "--json", "--output-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=timeout,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_push_quick(tmp_path):
    """The push grid reports peak EE/base deviations and falls, and draws both figures."""
    res = _run(["push"], tmp_path)
    assert {r["force_n"] for r in res["grid"]} == {50.0, 100.0}
    for r in res["grid"]:
        assert r["ee_dev_max_m"] >= 0 and r["base_dev_max_m"] >= 0 and isinstance(r["fallen"], bool)
    assert (tmp_path / "push_heatmap.png").stat().st_size > 1000
    assert (tmp_path / "push_timeseries.png").stat().st_size > 1000
    # ... and during a task: success-rate drop against the same seeds unperturbed
    task = res["task"]
    assert task["task"] == "carrying" and len(task["seeds"]) == 1
    (cell,) = task["cells"]
    assert (cell["force_n"], cell["duration_s"], cell["trials"]) == (100.0, 0.2, 1)
    assert cell["drop"] == pytest.approx(task["unperturbed_success_rate"] - cell["success_rate"])
    series = task["series_100n_0p2s"]
    t = series["t"]
    before = [d for ti, d in zip(t, series["base_dev_m"]) if ti < task["push_at_s"]]
    after = [d for ti, d in zip(t, series["base_dev_m"]) if ti > task["push_at_s"] + 0.2]
    # Same seed: the runs agree exactly until the push (legged episodes are bit-reproducible,
    # tests/test_reproducibility.py), then the push moves the base by centimetres.
    assert max(before) == 0.0 and max(after) > 1e-2
    assert (tmp_path / "push_task_heatmap.png").stat().st_size > 1000
    assert (tmp_path / "push_task_timeseries.png").stat().st_size > 1000


def test_obstacle_quick(tmp_path):
    """A sudden post next to robot A's path: on the legs the base (not only its command) stays
    outside the barrier circle (h >= 0, thanks to the tube; without it h = -0.027 m² here), the
    carry succeeds and the trajectory is drawn."""
    res = _run(["obstacle"], tmp_path)
    assert res["locomotion"] == "legged" and res["barrier_tube_m"] > 0
    assert res["mpc_failures"] == 0 and res["per_trial"][0]["success"]
    assert res["min_barrier_value_m2"] >= 0.0 and res["min_base_obstacle_distance_m"] >= 0.60
    assert res["trials"] == res["successes"] == 1
    assert [t["seed"] for t in res["per_trial"]] == [0]
    assert res["per_trial"][0]["min_barrier_value_m2"] == res["min_barrier_value_m2"]
    assert (tmp_path / "obstacle_trajectory.png").is_file()


def test_compliance_quick(tmp_path):
    """Drift while carrying: internal force is measured with and without admittance, and the
    admittance lowers its peak (legged, seed 0; docs/RESULTS.md §5)."""
    res = _run(["compliance"], tmp_path)
    runs = {r["admittance"]: r["peak_internal_force_n"] for r in res["runs"]}
    assert set(runs) == {True, False} and runs[False] > runs[True]
    assert res["closed_chain_servo_kp_scale"] < 1.0  # the compliant closed chain of the default controller
    assert (tmp_path / "compliance_internal_force.png").is_file()


@pytest.fixture(scope="module")
def table1_quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("table1")
    return _run(["table1", "--tasks", "carrying", "--locomotion", "ideal"], out, timeout=1400), out


@pytest.mark.timeout(1500)
def test_table1_quick(table1_quick):
    """Record, train W and BW, evaluate both orientations: the Table I layout is produced."""
    res, out = table1_quick
    assert {(c["frame"], c["orientation"]) for c in res["cells"]} == {
        ("W", "nominal"), ("W", "arbitrary"), ("BW", "nominal"), ("BW", "arbitrary")}
    assert "| carrying |" in res["table_markdown"] and (out / "table1.md").is_file()
    assert res["demos"] == {"carrying": 2}
    for cell in res["cells"]:  # every trial's outcome, for the failure analysis
        assert [t["seed"] for t in cell["trial_details"]] == cell["seeds"] and len(cell["steps"]) == cell["trials"]


@pytest.mark.timeout(1500)
def test_table1_rerun_reuses_data_and_policies(table1_quick):
    """--reuse-data --reuse-policies evaluates the same checkpoints again without recording or training
    (with --samples 2), and a second identical command reuses those evaluations."""
    first, out = table1_quick
    ckpt = out / "policies" / "carrying_BW_s0" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"
    mtime = ckpt.stat().st_mtime_ns
    res = _run(["table1", "--tasks", "carrying", "--locomotion", "ideal", "--reuse-data", "--reuse-policies",
                "--samples", "2"], out, timeout=1400)
    assert ckpt.stat().st_mtime_ns == mtime
    assert all(c["num_action_samples"] == 2 for c in res["cells"]) and all(c["num_action_samples"] == 8 for c in first["cells"])  # the default
    assert res["demos"] == first["demos"]
    # the recording's own summary is kept beside its data and reported again
    kept_record = json.loads((out / "data" / "carrying_record.json").read_text())
    assert kept_record["argv"][:2] == ["--task", "carrying"] and "--until-kept" in kept_record["argv"]
    assert res["recordings"]["carrying"] == first["recordings"]["carrying"] == kept_record["result"]
    assert kept_record["result"]["episodes_recorded"] == first["demos"]["carrying"]
    assert all(c["train_wall_s"] < 1.0 for c in res["cells"]), res["cells"]
    assert len(res["cells"]) == 4
    # every evaluation is kept beside its checkpoint; the same command again takes it back unevaluated
    saved = ckpt.parents[3] / "eval_nominal.json"
    kept_mtime = saved.stat().st_mtime_ns
    again = _run(["table1", "--tasks", "carrying", "--locomotion", "ideal", "--reuse-data", "--reuse-policies",
                  "--samples", "2"], out, timeout=1400)
    assert saved.stat().st_mtime_ns == kept_mtime
    assert [c["trial_details"] for c in again["cells"]] == [c["trial_details"] for c in res["cells"]]


@pytest.mark.timeout(1500)
def test_table1_bw_only_on_the_same_data(table1_quick, tmp_path):
    """--frames BW --privileged: one state-only BW policy trained on the image recording (it keeps the
    environment state) with the recipe's weight averaging (every step), W cells absent."""
    import shutil

    _, out = table1_quick
    shutil.copytree(out / "data", tmp_path / "data")
    res = _run(["table1", "--tasks", "carrying", "--locomotion", "ideal", "--reuse-data", "--frames", "BW",
                "--privileged"], tmp_path, timeout=1400)
    assert {(c["frame"], c["orientation"]) for c in res["cells"]} == {("BW", "nominal"), ("BW", "arbitrary")}
    assert "| carrying | — | — |" in res["table_markdown"]
    assert all(set(c["failure_modes"]) == {"missed_grasp", "prop_knocked_before_grasp", "slipped", "stalled"} for c in res["cells"])
    from hclm_lerobot.policies.hclm_diffusion.modeling_hclm_diffusion import HCLMDiffusionPolicy

    policy = HCLMDiffusionPolicy.from_pretrained(tmp_path / "policies" / "carrying_BW_s0" / "checkpoints" / "last" / "pretrained_model")
    assert policy.config.use_ema and int(policy.ema_updates) == 2  # --quick trains 2 steps
    assert tuple(policy.config.down_dims) == (128, 256) and policy.config.n_obs_steps == 2  # carrying's recipe
    assert not policy.config.use_images and policy.config.use_env_state


@pytest.mark.timeout(1500)
def test_table1_default_trains_the_image_policy(table1_quick):
    """Without --privileged the policies observe both wrist cameras and the EE poses, no environment
    state, trained on the recording's videos."""
    from hclm_lerobot.datasets.schema import OBS_ENV_STATE
    from hclm_lerobot.policies.hclm_diffusion.modeling_hclm_diffusion import HCLMDiffusionPolicy

    res, out = table1_quick
    assert res["privileged"] is False
    for frame in ("W", "BW"):
        policy = HCLMDiffusionPolicy.from_pretrained(out / "policies" / f"carrying_{frame}_s0" / "checkpoints" / "last" / "pretrained_model")
        assert policy.config.use_images and not policy.config.use_env_state
        assert OBS_ENV_STATE not in policy.config.input_features
        assert len(policy.config.image_features) == 2, policy.config.input_features


@pytest.mark.timeout(1500)
def test_umi_quick(table1_quick, tmp_path):
    """Export without bases, import, mix, train and evaluate: the imported T_ref's offset is measured
    per episode, the mix takes imported 0 and the recording's other episode, and the recorded
    baseline's cells come from table1.json (same trial seeds) rather than a second training."""
    import shutil

    from lerobot.datasets import LeRobotDataset

    _, src = table1_quick
    shutil.copytree(src / "data", tmp_path / "data")
    shutil.copy(src / "table1.json", tmp_path / "table1.json")
    res = _run(["umi", "--task", "carrying", "--locomotion", "ideal", "--reuse-data"], tmp_path, timeout=1400)
    assert {(c["source"], c["orientation"]) for c in res["cells"]} == {
        (s, o) for s in ("recorded", "imported", "mixed") for o in ("nominal", "arbitrary")}
    assert all(c["from"].endswith("table1.json") for c in res["cells"] if c["source"] == "recorded")
    assert all("from" not in c and c["trials"] == 1 for c in res["cells"] if c["source"] != "recorded")
    offset = res["reference_offset"]
    assert offset["episodes"] == 2 and offset["distance_mm"]["max"] < 10.0  # ideal bases: the stance is nominal
    assert res["mix"] == {"imported": 1, "episodes": [0, 3]}
    mixed = LeRobotDataset("local/mixed", root=tmp_path / "umi" / "carrying" / "mixed", video_backend="pyav")
    assert mixed.num_episodes == 4 and mixed.meta.robot_type == "hclm_dual_sim"
    assert not (tmp_path / "umi" / "carrying" / "carrying.zarr.zip").exists()
    assert "| imported | 0 |" in res["table_markdown"] and (tmp_path / "umi" / "carrying" / "umi.md").is_file()


def test_pose_offset_matches_scipys_relative_rotation_and_translation():
    """``pose_offset``: ``T_a^-1 T_b``'s translation in ``a`` and its rotation angle, against scipy."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from hclm_lerobot.experiments.umi import pose_offset

    rng = np.random.default_rng(3)
    for _ in range(20):
        Ra, Rb = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
        pa, pb = rng.normal(size=3), rng.normal(size=3)
        Ta, Tb = np.eye(4), np.eye(4)
        Ta[:3, :3], Ta[:3, 3], Tb[:3, :3], Tb[:3, 3] = Ra.as_matrix(), pa, Rb.as_matrix(), pb
        translation_mm, angle_deg = pose_offset(Ta, Tb)
        np.testing.assert_allclose(translation_mm, 1e3 * Ra.inv().apply(pb - pa), atol=1e-9)
        assert abs(angle_deg - np.degrees((Ra.inv() * Rb).magnitude())) < 1e-7


def test_table1_rejects_unknown_frames(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "hclm_lerobot.scripts.experiment", "table1", "--frames", "BW,world", "--quick",
         "--output-dir", str(tmp_path)], capture_output=True, text=True, timeout=300,
    )
    assert out.returncode != 0 and "--frames" in out.stderr


@pytest.mark.timeout(1500)
def test_latency_quick(table1_quick, tmp_path):
    """The latency sweep evaluates a checkpoint at the first and last latency and draws the curve."""
    _, out = table1_quick
    ckpt = out / "policies" / "carrying_BW_s0" / "checkpoints" / "last" / "pretrained_model"
    res = _run(["latency", "--policy", str(ckpt), "--latencies", "0,150,400", "--locomotion", "ideal"], tmp_path)
    assert [r["latency_ms"] for r in res["rows"]] == [0.0, 400.0]
    assert [r["latency_steps"] for r in res["rows"]] == [0, 8]
    assert all(r["trials"] == 1 for r in res["rows"])
    assert (tmp_path / "latency.png").stat().st_size > 1000


@pytest.mark.timeout(1500)
def test_openloop_quick(table1_quick, tmp_path):
    """The open-loop check predicts from dataset frames and writes its figures."""
    _, out = table1_quick
    ckpt = out / "policies" / "carrying_W_s0" / "checkpoints" / "last" / "pretrained_model"
    res = _run(["openloop", "--policy", str(ckpt), "--dataset-root", str(out / "data" / "carrying")], tmp_path)
    assert res["frames"] == 8 and res["frame"] == "W" and 0 < res["actions_compared"] <= 8 * 8 * 2
    assert 0.0 <= res["position_error_median_m"] <= res["position_error_p90_m"] <= res["position_error_max_m"]
    assert 0.0 <= res["gripper_mismatch_rate"] <= 1.0
    assert 0.0 <= res["sampling_spread_median_m"] <= res["sampling_spread_p90_m"] and res["sampling_spread_mean_m"] > 0.0
    assert res["num_action_samples"] == 8  # the policy's default
    assert (tmp_path / "openloop.json").is_file()


@pytest.mark.timeout(1500)
def test_openloop_compares_every_unpadded_action_once(table1_quick):
    """Over all frames, the number of compared actions is what the episode lengths say: frame t of an
    episode of length L has min(T_a, L - t) real actions ahead (two robots each)."""
    from lerobot.datasets import LeRobotDatasetMetadata

    from hclm_lerobot.experiments.openloop import open_loop_errors

    _, out = table1_quick
    root = out / "data" / "carrying"
    ckpt = out / "policies" / "carrying_BW_s0" / "checkpoints" / "last" / "pretrained_model"
    meta = LeRobotDatasetMetadata("local/x", root=root)
    lengths = [int(t - f) for f, t in zip(meta.episodes["dataset_from_index"], meta.episodes["dataset_to_index"], strict=True)]
    t_a = json.loads((ckpt / "config.json").read_text())["n_action_steps"]
    expected = 2 * sum(min(t_a, n - t) for n in lengths for t in range(n))
    res = open_loop_errors(ckpt, root, frames=sum(lengths), seed=0, batch_size=256, samples=1)  # counting: one draw
    assert res["frames"] == sum(lengths)
    assert res["actions_compared"] == expected
    res8 = open_loop_errors(ckpt, root, frames=64, seed=0, samples=8)
    res1 = open_loop_errors(ckpt, root, frames=64, seed=0, samples=1)
    assert res8["num_action_samples"] == 8
    # Averaging 8 independent draws: the spread of the consensus shrinks (~1/sqrt(8) for independent samples).
    assert res8["sampling_spread_mean_m"] < 0.6 * res1["sampling_spread_mean_m"], (res8, res1)


def test_max_tolerated_latency_counts_a_drop_of_exactly_the_tolerance_as_tolerated():
    from hclm_lerobot.experiments.latency import max_tolerated_latency

    rows = [{"latency_ms": ms, "success_rate": r} for ms, r in ((0.0, 0.4), (100.0, 0.3), (200.0, 0.0), (300.0, 0.4))]
    assert max_tolerated_latency(rows, 0.1) == 100.0  # 0.3 is 0.1 below 0.4: tolerated; 0.0 is not
    assert max_tolerated_latency(rows, 0.05) == 0.0
    assert max_tolerated_latency(rows, 0.5) == 300.0
    assert max_tolerated_latency([], 0.1) is None


@pytest.mark.parametrize("latencies, message", [("0,abc", "comma-separated numbers"), ("0,-5", "finite and >= 0"), ("nan", "finite and >= 0")])
def test_latency_rejects_bad_latencies(latencies, message, tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "hclm_lerobot.scripts.experiment", "latency", "--policy", str(tmp_path),
         "--latencies", latencies, "--output-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )
    assert out.returncode != 0 and message in out.stderr


def _table1_commands(monkeypatch, tmp_path, *options):
    """The hclm-record / hclm-train / hclm-eval command lines ``hclm-experiment table1 OPTIONS`` runs
    (the commands themselves replaced by a recorder returning what the CLI's JSON would hold)."""
    from hclm_lerobot.experiments import common, table1
    from hclm_lerobot.scripts import experiment as cli

    calls = []

    def fake(module, argv, **kw):
        calls.append((module.rsplit(".", 1)[-1], argv))
        return {"episodes_recorded": 50, "successes": 0, "trials": 1}

    monkeypatch.setattr(table1, "run_command", fake)
    monkeypatch.setattr(common, "run_command", fake)  # the evaluations run through common.kept_command
    cfg, run = cli.study(cli.build_parser().parse_args(["table1", "--output-dir", str(tmp_path), *options]))
    run(cfg)
    return calls


def _flag(argv, name):
    """The value of ``--name=value`` or ``--name value`` in ``argv``."""
    for i, a in enumerate(argv):
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
        if a == name:
            return argv[i + 1]
    raise AssertionError(f"{name} not in {argv}")


def _by_task(trains):
    by_task = {}
    for argv in trains:
        by_task.setdefault(_flag(argv, "--dataset.repo_id").removeprefix("local/hclm_"), []).append(argv)
    return by_task


def test_table1_runs_each_scenarios_image_recipe_by_default(monkeypatch, tmp_path):
    """Without tuning options every scenario records with both wrist cameras and trains the image
    policy (no environment state): BW with training seeds 0 and 1, 20 trials per cell; W once,
    10 trials per cell (experiments/recipes.py, docs/RESULTS.md §2.1)."""
    calls = _table1_commands(monkeypatch, tmp_path)
    trains = [argv for cmd, argv in calls if cmd == "train"]
    by_task = _by_task(trains)
    assert set(by_task) == {"carrying", "packing", "handover_kitchen", "handover_warehouse"}
    for task, argvs in by_task.items():
        assert sorted((_flag(a, "--frame"), _flag(a, "--seed")) for a in argvs) == [("BW", "0"), ("BW", "1"), ("W", "0")], task
        for argv in argvs:
            assert _flag(argv, "--policy.use_images") == "true" and _flag(argv, "--policy.use_env_state") == "false"
            assert _flag(argv, "--steps") == "8000" and _flag(argv, "--policy.n_obs_steps") == "2"
            assert not any(a.startswith("--policy.image_obs_steps") for a in argv)  # images at every step
            assert not any(a.startswith("--policy.crop") for a in argv)  # the policy's own random crop
            assert _flag(argv, "--policy.down_dims") == "[128,256]" and _flag(argv, "--batch_size") == "64"
            assert "--in-memory" in argv
    records = [argv for cmd, argv in calls if cmd == "record"]
    assert len(records) == 4 and not any("--no-images" in a or "--no-video" in a for a in records)
    sceneries = {_flag(a, "--task"): _flag(a, "--scenery") for a in records}
    assert sceneries == {"carrying": "fixed", "packing": "random", "handover_kitchen": "fixed", "handover_warehouse": "fixed"}
    evals = [argv for cmd, argv in calls if cmd == "eval"]
    assert len(evals) == 2 * len(trains)
    assert not any("--scenery" in a for a in evals)  # every evaluation in the arena's own scenery
    assert not any("--target-mark" in a for cmd, a in calls)  # the targets unmarked by default
    assert {(_flag(a, "--frame"), _flag(a, "--trials")) for a in evals} == {("BW", "20"), ("W", "10")}
    assert {_flag(a, "--seed") for a in evals} == {"1000"}
    calls = _table1_commands(monkeypatch, tmp_path, "--trials", "3")  # --trials sets every cell
    assert {_flag(a, "--trials") for cmd, a in calls if cmd == "eval"} == {"3"}


def test_table1_privileged_runs_each_scenarios_state_recipe(monkeypatch, tmp_path):
    """--privileged: every scenario records and trains with its state-only ablation recipe
    (experiments/recipes.py PRIVILEGED_RECIPES); packing trains with both of its training seeds."""
    from hclm_lerobot.experiments.recipes import PRIVILEGED_RECIPES

    calls = _table1_commands(monkeypatch, tmp_path, "--frames", "BW", "--privileged")
    trains = [argv for cmd, argv in calls if cmd == "train"]
    by_task = _by_task(trains)
    assert set(by_task) == {"carrying", "packing", "handover_kitchen", "handover_warehouse"}
    expected = {  # task: (steps, n_obs_steps, training seeds), as docs/RESULTS.md §2.2
        "carrying": (8000, 2, ["0"]), "packing": (8000, 2, ["0", "1"]),
        "handover_kitchen": (14000, 8, ["0"]), "handover_warehouse": (14000, 8, ["0"]),
    }
    for task, (steps, n_obs, seeds) in expected.items():
        assert sorted(_flag(a, "--seed") for a in by_task[task]) == seeds, task  # they train side by side, in any order
        for argv in by_task[task]:
            assert _flag(argv, "--steps") == str(steps) and _flag(argv, "--policy.n_obs_steps") == str(n_obs)
            assert _flag(argv, "--policy.down_dims") == "[128,256]" and _flag(argv, "--policy.diffusion_step_embed_dim") == "64"
            assert _flag(argv, "--policy.use_images") == "false" and _flag(argv, "--policy.use_env_state") == "true"
            assert _flag(argv, "--policy.use_ema") == "true" and _flag(argv, "--policy.prediction_type") == "sample"
            assert _flag(argv, "--policy.scheduler_warmup_steps") == "500" and _flag(argv, "--batch_size") == "64"
            assert _flag(argv, "--frame") == "BW" and PRIVILEGED_RECIPES[task].train_steps == steps
    records = {_flag(argv, "--task"): argv for cmd, argv in calls if cmd == "record"}
    for argv in records.values():  # 50 kept DART demonstrations of at most 63 seeds, state only
        assert _flag(argv, "--until-kept") == "50" and _flag(argv, "--episodes") == "63"
        assert _flag(argv, "--demo-noise-m") == "0.015" and "--no-images" in argv
    evals = [argv for cmd, argv in calls if cmd == "eval"]
    assert len(evals) == 2 * len(trains) and {_flag(a, "--trials") for a in evals} == {"20"}
    assert {_flag(a, "--seed") for a in evals} == {"1000"}


def test_table1_options_override_the_recipe(monkeypatch, tmp_path):
    calls = _table1_commands(monkeypatch, tmp_path, "--tasks", "packing", "--frames", "W", "--down-dims", "64,128",
                             "--step-embed-dim", "32", "--n-obs-steps", "4", "--image-obs-steps", "3", "--crop-ratio", "0.75", "--no-random-crop", "--train-steps", "100", "--train-seeds", "3",
                             "--demos", "4", "--trials", "2", "--qp-fallback", "relax", "--locomotion", "ideal",
                             "--scenery", "fixed", "--target-mark")
    (train,) = [argv for cmd, argv in calls if cmd == "train"]
    assert _flag(train, "--policy.down_dims") == "[64,128]" and _flag(train, "--policy.diffusion_step_embed_dim") == "32"
    assert _flag(train, "--policy.n_obs_steps") == "4" and _flag(train, "--steps") == "100" and _flag(train, "--seed") == "3"
    assert _flag(train, "--policy.image_obs_steps") == "3" and _flag(train, "--policy.crop_ratio") == "0.75"
    assert _flag(train, "--policy.crop_is_random") == "false"
    assert _flag(train, "--policy.scheduler_warmup_steps") == "10"  # min(500, steps // 10)
    (record,) = [argv for cmd, argv in calls if cmd == "record"]
    assert _flag(record, "--until-kept") == "4" and _flag(record, "--episodes") == "5"
    assert _flag(record, "--scenery") == "fixed"  # packing's recipe records in random scenery; the evaluations keep the arena's
    assert not any("--scenery" in argv for cmd, argv in calls if cmd == "eval")
    for cmd, argv in calls:
        if cmd != "train":  # the controller options and the marked target reach the recording and the evaluations
            assert _flag(argv, "--qp-fallback") == "relax" and _flag(argv, "--locomotion") == "ideal"
            assert "--target-mark" in argv
    assert {_flag(a, "--trials") for cmd, a in calls if cmd == "eval"} == {"2"}
    from hclm_lerobot.scripts import experiment as cli

    assert cli.build_parser().parse_args(["table1", "--train-seeds", "0,1"]).train_seeds == (0, 1)  # seed 0 is the recipe's
    for bad in (["--down-dims", "128,x"], ["--down-dims", "128,0"], ["--step-embed-dim", "0"], ["--n-obs-steps", "0"],
                ["--train-seeds", "-1"], ["--train-seeds", "x"]):
        with pytest.raises(SystemExit):
            cli.build_parser().parse_args(["table1", *bad])
    for bad in (["--lr", "-1"], ["--n-obs-steps", "2", "--image-obs-steps", "3"], ["--crop-ratio", "0"], ["--crop-ratio", "1.5"]):
        with pytest.raises(SystemExit):  # a recipe value the recipe rejects: before anything runs
            cli.main(["table1", "--output-dir", str(tmp_path), *bad])
    with pytest.raises(SystemExit):
        cli.main(["table1", "--output-dir", str(tmp_path), "--tasks", "juggling"])


def test_demo_attempts_round_up_a_quarter_more():
    from hclm_lerobot.experiments.recipes import demo_attempts

    assert [demo_attempts(n) for n in (1, 2, 4, 50)] == [2, 3, 5, 63]


def test_table_markdown_shows_every_training_of_a_scenario():
    from hclm_lerobot.experiments.table1 import table_markdown

    cells = [{"task": "packing", "frame": "BW", "orientation": o, "train_seed": s, "successes": n, "trials": 20}
             for s, (a, b) in ((0, (14, 12)), (1, (20, 20))) for o, n in (("nominal", a), ("arbitrary", b))]
    table = table_markdown(cells, ("packing",))
    assert "| packing (training seed 0) | — | — | 14/20 | 12/20 |" in table
    assert "| packing (training seed 1) | — | — | 20/20 | 20/20 |" in table


def test_kept_command_keeps_each_result_and_reruns_only_a_changed_command(monkeypatch, tmp_path):
    """common.kept_command writes the command's JSON beside its argv as it ends and takes it back for
    the same argv; another argv runs again and replaces it."""
    from hclm_lerobot.experiments import common

    runs = []

    def fake(module, argv, threads=None, parse_json=True):
        runs.append(list(argv))
        return {"successes": len(runs)}

    monkeypatch.setattr(common, "run_command", fake)
    saved = tmp_path / "p" / "eval_nominal.json"
    assert common.kept_command(saved, "m", ["--trials", "2"]) == {"successes": 1}
    assert json.loads(saved.read_text()) == {"argv": ["--trials", "2"], "result": {"successes": 1}}
    assert common.kept_command(saved, "m", ["--trials", "2"]) == {"successes": 1} and len(runs) == 1
    assert common.kept_command(saved, "m", ["--trials", "3"]) == {"successes": 2} and len(runs) == 2
    assert json.loads(saved.read_text())["argv"] == ["--trials", "3"]
