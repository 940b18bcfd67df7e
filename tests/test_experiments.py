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
    assert res["success"] and res["mpc_failures"] == 0
    assert res["min_barrier_value_m2"] >= 0.0 and res["min_base_obstacle_distance_m"] >= 0.60
    assert res["trials"] == res["successes"] == 1 and res["min_barrier_value_m2_all"] == res["min_barrier_value_m2"]
    assert [t["seed"] for t in res["per_trial"]] == [0]
    assert (tmp_path / "obstacle_trajectory.png").is_file()


def test_compliance_quick(tmp_path):
    """Drift while carrying: internal force is measured with and without admittance, for both
    closed-chain presets; the admittance lowers it in each, and the compliant chain carries less
    than the stiff one (legged, seed 0: about 9 N against 30 N, docs/RESULTS.md §6)."""
    res = _run(["compliance"], tmp_path)
    runs = {(r["closed_chain"], r["admittance"]): r["peak_internal_force_n"] for r in res["runs"]}
    assert set(runs) == {(c, a) for c in ("compliant", "stiff") for a in (True, False)}
    for chain in ("compliant", "stiff"):
        assert runs[(chain, False)] > runs[(chain, True)]
    assert runs[("compliant", True)] < runs[("stiff", True)]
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


@pytest.mark.timeout(1500)
def test_table1_rerun_reuses_data_and_policies(table1_quick):
    """--reuse-data --reuse-policies evaluates the same checkpoints again without recording or training."""
    first, out = table1_quick
    ckpt = out / "policies" / "carrying_BW" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"
    mtime = ckpt.stat().st_mtime_ns
    res = _run(["table1", "--tasks", "carrying", "--locomotion", "ideal", "--reuse-data", "--reuse-policies",
                "--samples", "2"], out, timeout=1400)
    assert ckpt.stat().st_mtime_ns == mtime
    assert all(c["num_action_samples"] == 2 for c in res["cells"]) and all(c["num_action_samples"] == 8 for c in first["cells"])  # the default
    assert res["demos"] == first["demos"]
    assert all(c["train_wall_s"] < 1.0 for c in res["cells"]), res["cells"]
    assert len(res["cells"]) == 4


@pytest.mark.timeout(1500)
def test_table1_bw_only_with_ema_on_the_same_data(table1_quick, tmp_path):
    """--frames BW --ema: one BW policy, trained with weight averaging (every step), W cells absent."""
    import shutil

    _, out = table1_quick
    shutil.copytree(out / "data", tmp_path / "data")
    res = _run(["table1", "--tasks", "carrying", "--locomotion", "ideal", "--reuse-data", "--frames", "BW", "--ema"],
               tmp_path, timeout=1400)
    assert {(c["frame"], c["orientation"]) for c in res["cells"]} == {("BW", "nominal"), ("BW", "arbitrary")}
    assert "| carrying | — | — |" in res["table_markdown"]
    assert all(set(c["failure_modes"]) == {"missed_grasp", "prop_knocked_before_grasp", "slipped", "stalled"} for c in res["cells"])
    from hclm_lerobot.policies.hclm_diffusion.modeling_hclm_diffusion import HCLMDiffusionPolicy

    policy = HCLMDiffusionPolicy.from_pretrained(tmp_path / "policies" / "carrying_BW" / "checkpoints" / "last" / "pretrained_model")
    assert policy.config.use_ema and int(policy.ema_updates) == 2  # --quick trains 2 steps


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
    ckpt = out / "policies" / "carrying_BW" / "checkpoints" / "last" / "pretrained_model"
    res = _run(["latency", "--policy", str(ckpt), "--latencies", "0,150,400", "--locomotion", "ideal"], tmp_path)
    assert [r["latency_ms"] for r in res["rows"]] == [0.0, 400.0]
    assert [r["latency_steps"] for r in res["rows"]] == [0, 8]
    assert all(r["trials"] == 1 for r in res["rows"])
    assert (tmp_path / "latency.png").stat().st_size > 1000


@pytest.mark.timeout(1500)
def test_openloop_quick(table1_quick, tmp_path):
    """The open-loop check predicts from dataset frames and writes its figures."""
    _, out = table1_quick
    ckpt = out / "policies" / "carrying_W" / "checkpoints" / "last" / "pretrained_model"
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

    from hclm_lerobot.scripts.experiment import open_loop_errors

    _, out = table1_quick
    root = out / "data" / "carrying"
    ckpt = out / "policies" / "carrying_BW" / "checkpoints" / "last" / "pretrained_model"
    meta = LeRobotDatasetMetadata("local/x", root=root)
    lengths = [int(t - f) for f, t in zip(meta.episodes["dataset_from_index"], meta.episodes["dataset_to_index"], strict=True)]
    t_a = json.loads((ckpt / "config.json").read_text())["n_action_steps"]
    expected = 2 * sum(min(t_a, n - t) for n in lengths for t in range(n))
    res = open_loop_errors(ckpt, root, frames=sum(lengths), seed=0, batch_size=256)
    assert res["frames"] == sum(lengths)
    assert res["actions_compared"] == expected
    res8 = open_loop_errors(ckpt, root, frames=64, seed=0, samples=8)
    res1 = open_loop_errors(ckpt, root, frames=64, seed=0, samples=1)
    assert res8["num_action_samples"] == 8
    # Averaging 8 independent draws: the spread of the consensus shrinks (~1/sqrt(8) for independent samples).
    assert res8["sampling_spread_mean_m"] < 0.6 * res1["sampling_spread_mean_m"], (res8, res1)


def test_max_tolerated_latency_counts_a_drop_of_exactly_the_tolerance_as_tolerated():
    from hclm_lerobot.scripts.experiment import max_tolerated_latency

    rows = [{"latency_ms": ms, "success_rate": r} for ms, r in ((0.0, 0.4), (100.0, 0.3), (200.0, 0.0), (300.0, 0.4))]
    assert max_tolerated_latency(rows, 0.1) == 100.0  # 0.3 is 0.1 below 0.4: tolerated; 0.0 is not
    assert max_tolerated_latency(rows, 0.05) == 0.0
    assert max_tolerated_latency(rows, 0.5) == 300.0
    assert max_tolerated_latency([], 0.1) is None


@pytest.mark.parametrize("latencies, message", [("0,abc", "comma-separated numbers"), ("0,-5", "finite and >= 0")])
def test_latency_rejects_bad_latencies(latencies, message, tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "hclm_lerobot.scripts.experiment", "latency", "--policy", str(tmp_path),
         "--latencies", latencies, "--output-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )
    assert out.returncode != 0 and message in out.stderr


def test_table1_passes_the_unet_widths_to_training(monkeypatch, tmp_path):
    import hclm_lerobot.scripts.experiment as ex

    calls = []
    monkeypatch.setattr(ex, "_run_module", lambda module, argv, **kw: calls.append(argv))
    args = ex.build_parser().parse_args(["table1", "--down-dims", "128,256", "--step-embed-dim", "64", "--n-obs-steps", "8"])
    ex._train_table1_policy(args, "carrying", "BW", tmp_path / "data", tmp_path / "run")
    assert "--policy.down_dims=[128,256]" in calls[0] and "--policy.diffusion_step_embed_dim=64" in calls[0]
    assert "--policy.n_obs_steps=8" in calls[0]
    ex._train_table1_policy(ex.build_parser().parse_args(["table1"]), "carrying", "BW", tmp_path, tmp_path)
    assert not any(a.startswith(("--policy.down_dims", "--policy.diffusion_step", "--policy.n_obs_steps")) for a in calls[1])
    with pytest.raises(SystemExit):
        ex.build_parser().parse_args(["table1", "--down-dims", "128,x"])
    for bad in (["--down-dims", "128,0"], ["--step-embed-dim", "0"], ["--step-embed-dim", "x"], ["--n-obs-steps", "0"]):
        with pytest.raises(SystemExit):
            ex.build_parser().parse_args(["table1", *bad])


def test_table1_records_until_the_demos_th_success(monkeypatch, tmp_path):
    """table1 asks hclm-record for --demos kept episodes out of at most ceil(1.25 * demos) seeds."""
    import hclm_lerobot.scripts.experiment as ex

    class Recorded(Exception):
        pass

    calls = []

    def fake_run(module, argv, **kw):
        calls.append((module, argv))
        raise Recorded

    monkeypatch.setattr(ex, "_run_module", fake_run)
    args = ex.build_parser().parse_args(["table1", "--tasks", "packing", "--output-dir", str(tmp_path)])
    with pytest.raises(Recorded):
        ex.run_table1(args)
    module, argv = calls[0]
    assert module == "hclm_lerobot.scripts.record"
    assert argv[argv.index("--until-kept") + 1] == "50" and argv[argv.index("--episodes") + 1] == "63"
    assert [ex.demo_attempts(n) for n in (1, 2, 4, 50)] == [2, 3, 5, 63]
