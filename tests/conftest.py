"""Shared test set-up: offscreen CPU rendering, no downloads, and the test tiers.

Tiers. ``make test`` runs everything; ``make test-fast`` (``pytest -m "not slow"``) leaves out the
tests marked ``slow``: whole simulated episodes, trainings, and the CLIs run as subprocesses. They
are marked here, centrally, by node-id prefix (a whole file, a test, or one parametrisation), from
measured durations: a test is slow when it takes more than about a second on two idle cores.
A test file may also mark its own tests with ``@pytest.mark.slow``.
"""

import os
import warnings

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

SLOW: tuple[str, ...] = (
    # whole files: each test (or its module fixture) runs episodes, trainings or CLI subprocesses
    "tests/test_bench_cli.py",
    "tests/test_examples.py",
    "tests/test_experiments.py",
    "tests/test_grasp_creep.py",
    "tests/test_parallel.py",
    "tests/test_record_eval_cli.py",
    "tests/test_reproducibility.py",
    "tests/test_scenery.py",
    "tests/test_success_gate.py",
    # single tests
    "tests/test_closed_chain_servos.py::test_servos_soften_only_while_both_grippers_hold_the_shared_object",
    "tests/test_contact_physics.py::test_libccd_keeps_a_toppled_bottle_on_the_table",
    "tests/test_contact_physics.py::test_native_ccd_keeps_a_toppled_bottle_on_the_table",
    "tests/test_crash_safe_recording.py::test_repair_refuses_when_committed_data_is_gone",
    "tests/test_crash_safe_recording.py::test_repair_restores_the_last_commit_after_a_torn_write",
    "tests/test_crash_safe_recording.py::test_signals_at_random_moments_lose_no_finished_episode",
    "tests/test_demo_noise.py::test_expert_episode_executes_noise_but_returns_the_clean_target",
    "tests/test_bad_input.py::test_a_dataset_load_prints_no_torchcodec_traceback",
    "tests/test_in_memory.py::test_hclm_train_runs_data_parallel_through_accelerate",
    "tests/test_in_memory.py::test_lerobot_train_trains_two_steps_on_the_in_memory_datasets",
    "tests/test_in_memory.py::test_recorded_video_dataset_frames_equal_lerobot_dataset",
    "tests/test_lerobot_integration.py::test_lerobot_record_cli_records_one_seeded_episode_per_dataset_episode",
    "tests/test_lerobot_integration.py::test_plugins_register_through_discover_packages_path_without_loading_the_sim",
    "tests/test_policy.py::test_lerobot_train_cli_writes_a_loadable_checkpoint",
    "tests/test_qp_fallback.py::test_band_release_obeys_the_barrier_where_the_band_would_hold",
    "tests/test_qp_fallback.py::test_relaxed_fallback_moves_out_where_the_hold_stays",
    "tests/test_servo_compensation.py::test_a_100n_push_moves_the_base_several_cm_and_the_ee_under_2cm",
    "tests/test_servo_compensation.py::test_servo_lead_removes_most_of_the_standing_ee_sway",
    "tests/test_servo_compensation.py::test_the_compliant_chain_carries_less_internal_force_than_unit_servo_scales",
    "tests/test_sim.py::test_legged_tracking_with_the_arm_moving",
    "tests/test_sim.py::test_standing_10s_with_arm_swinging_keeps_height",
    "tests/test_sim.py::test_walking_forward_tracks_velocity",
    "tests/test_tasks.py::test_drop_is_reported",
    "tests/test_tasks.py::test_expert_episode_succeeds",
    "tests/test_tasks.py::test_packing_handle_grasp_sits_between_the_pads",
    "tests/test_umi_import.py::test_a_policy_trains_on_an_imported_dataset",
)


@pytest.fixture(scope="module")
def one_torch_thread():
    """Torch on one thread for a module (``pytestmark = pytest.mark.usefixtures("one_torch_thread")``):
    tiny models gain nothing from threads, and on shared cores threads fight. Restored afterwards."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    matched: set[str] = set()
    for item in items:
        hits = [p for p in SLOW if item.nodeid == p or item.nodeid.startswith((p + "::", p + "["))]
        if hits:
            item.add_marker(pytest.mark.slow)
            matched.update(hits)
    # A renamed test would leave its entry matching nothing (and the test in the fast tier): warn,
    # for every entry whose file was collected whole (no test named on the command line).
    files = {item.nodeid.split("::")[0] for item in items}
    if all("::" not in str(arg) for arg in config.args):
        for p in SLOW:
            if p not in matched and p.split("::")[0] in files:
                warnings.warn(f"tests/conftest.py SLOW entry {p!r} matches no collected test", pytest.PytestWarning, stacklevel=1)
