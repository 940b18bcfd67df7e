"""Episodes over worker processes (``--jobs``) and Ray (``--ray-address``) give the results of one process."""

import json
import os
from functools import partial

import numpy as np
import pandas as pd
import pytest

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.rollout.parallel import default_jobs, ordered_map, worker_count
from hclm_lerobot.scripts import eval as eval_cli
from hclm_lerobot.scripts import record as record_cli


class _Counter:
    """A worker state: counts the items this worker ran, and knows its process."""

    def __init__(self, offset: int) -> None:
        self.offset, self.n = offset, 0

    def close(self) -> None:
        pass


def _square(state: _Counter, x: int) -> tuple[int, int, int]:
    state.n += 1
    return x * x + state.offset, os.getpid(), state.n


def test_ordered_map_yields_in_item_order_from_several_processes():
    items = list(range(9))
    out = list(ordered_map(_square, items, jobs=2, setup=partial(_Counter, 100)))
    assert [r[0] for r in out] == [x * x + 100 for x in items]
    pids = {r[1] for r in out}
    assert 1 <= len(pids) <= 2 and os.getpid() not in pids  # spawned workers (the second may find nothing left)
    for pid in pids:  # each worker built its own state once and counted its own items
        assert sorted(r[2] for r in out if r[1] == pid) == list(range(1, 1 + sum(r[1] == pid for r in out)))
    in_process = list(ordered_map(_square, items, jobs=1, setup=partial(_Counter, 100)))
    assert [r[0] for r in in_process] == [r[0] for r in out] and {r[1] for r in in_process} == {os.getpid()}


def test_ordered_map_stops_early_and_checks_jobs():
    gen = ordered_map(_square, range(50), jobs=2, setup=partial(_Counter, 0))
    assert [next(gen)[0] for _ in range(3)] == [0, 1, 4]
    gen.close()  # cancels what has not started; the workers exit
    assert worker_count(None, 100) == default_jobs() and worker_count(8, 3) == 3
    with pytest.raises(ConfigError, match="jobs"):
        worker_count(0, 3)


def _slow(state, x: int) -> int:
    import time

    time.sleep(0.0 if x == 0 else 60.0)
    return x


def test_ordered_map_stopped_early_does_not_wait_for_items_in_flight():
    """A consumer that stops (until_kept, Ctrl+C, SIGTERM) does not wait for the episodes in flight:
    the workers are terminated, here in well under the 60 s their items would take."""
    import time

    gen = ordered_map(_slow, range(6), jobs=2)
    assert next(gen) == 0
    t0 = time.monotonic()
    gen.close()
    assert time.monotonic() - t0 < 30.0


def _cut_result(state, item: tuple[int, str]) -> int:
    """Item 0 returns. The others wait until the consumer has item 0 (``marker`` exists), then write
    part of a result (a length header and 100 of the 1 MiB it announces) and hang: the pipe as a
    worker killed while it sends an episode leaves it."""
    import struct
    import sys
    import time
    from pathlib import Path

    x, marker = item
    if x == 0:
        return 0
    while not Path(marker).exists():
        time.sleep(0.05)
    frame = sys._getframe()
    while "result_queue" not in frame.f_locals:  # CPython's worker loop, which sends the results
        frame = frame.f_back
    os.write(frame.f_locals["result_queue"]._writer.fileno(), struct.pack("!i", 1 << 20) + b"x" * 100)
    time.sleep(600.0)
    return x


_STOP_DURING_A_CUT_RESULT = """
import sys, time
from pathlib import Path
from test_parallel import _cut_result
from hclm_lerobot.rollout.parallel import ordered_map

marker = sys.argv[1]
gen = ordered_map(_cut_result, [(x, marker) for x in range(4)], jobs=2)
assert next(gen) == 0
Path(marker).touch()
time.sleep(3.0)  # a cut result is in the pipe: the executor's reader waits for the rest of it
gen.close()
print("stopped")
"""


def test_a_run_stopped_while_a_result_is_cut_off_exits(tmp_path):
    """The run exits (it is not left waiting for the rest of a result whose worker was killed)."""
    import subprocess
    import sys
    from pathlib import Path

    proc = subprocess.run([sys.executable, "-c", _STOP_DURING_A_CUT_RESULT, str(tmp_path / "item0_received")],
                          cwd=Path(__file__).parent, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0 and proc.stdout.strip() == "stopped", proc.stderr[-2000:]


def _last_json(text: str) -> dict:
    return json.loads(text.strip().splitlines()[-1])


def _eval(capsys, *extra) -> dict:
    assert eval_cli.main(["--task", "carrying", "--policy", "expert", "--trials", "2", "--seed", "11",
                          "--locomotion", "legged", "--max-steps", "30", "--json", *extra]) == 0  # fmt: skip
    return _last_json(capsys.readouterr().out)


def _same_trials(a: dict, b: dict) -> None:
    for key in ("seeds", "steps", "successes", "failures", "trial_details", "qp_failures", "failure_modes"):
        assert a[key] == b[key], key


def test_eval_with_two_jobs_equals_one_job_seed_for_seed(capsys):
    """The legged robots are bit-reproducible per seed, so two workers reproduce one process exactly."""
    one, two = _eval(capsys, "--jobs", "1"), _eval(capsys, "--jobs", "2")
    assert (one["jobs"], two["jobs"]) == (1, 2)
    _same_trials(one, two)
    assert [d["seed"] for d in two["trial_details"]] == [11, 12]


def test_eval_rerun_runs_in_one_process(capsys, tmp_path):
    with pytest.raises(SystemExit):
        eval_cli.main(["--task", "carrying", "--jobs", "2", "--rerun", str(tmp_path / "x.rrd")])
    assert "--rerun" in capsys.readouterr().err


def _record(root, jobs: str, capsys) -> dict:
    assert record_cli.main(["--task", "carrying", "--episodes", "3", "--root", str(root), "--repo-id", "local/par",
                            "--no-images", "--no-video", "--locomotion", "ideal", "--max-steps", "12",
                            "--jobs", jobs, "--json"]) == 0  # fmt: skip
    return _last_json(capsys.readouterr().out)


def _frames(root) -> pd.DataFrame:
    files = sorted((root / "data").rglob("*.parquet"))
    return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)


def test_record_with_two_jobs_writes_the_dataset_of_one_job(tmp_path, capsys):
    """Same seeds, same episodes, same frames in the same order: the dataset is written by one process."""
    one, two = _record(tmp_path / "one", "1", capsys), _record(tmp_path / "two", "2", capsys)
    assert (one["jobs"], two["jobs"]) == (1, 2)
    for key in ("episodes_recorded", "episodes_attempted", "frames"):
        assert one[key] == two[key], key
    a, b = _frames(tmp_path / "one"), _frames(tmp_path / "two")
    assert list(a.columns) == list(b.columns) and len(a) == len(b) == one["frames"]
    for col in a.columns:
        np.testing.assert_array_equal(np.stack(a[col].to_numpy()), np.stack(b[col].to_numpy()), err_msg=col)


def test_ray_runs_the_same_episodes_as_local_jobs(capsys):
    """--ray-address local: a local Ray runtime runs the episodes as actors; the same trials."""
    pytest.importorskip("ray", reason="the optional 'ray' extra (pip install -e '.[ray]')")
    local, ray_run = _eval(capsys, "--jobs", "2"), _eval(capsys, "--jobs", "2", "--ray-address", "local")
    assert ray_run["ray_address"] == "local"
    _same_trials(local, ray_run)


_PROBE = """
import sys
from functools import partial

from hclm_lerobot.rollout.evaluation import EvalSpec, eval_trial, make_eval_worker
from hclm_lerobot.rollout.parallel import ordered_map
from hclm_lerobot.tasks.session import SessionConfig


def trial_and_modules(worker, seed):
    run = eval_trial(worker, seed)
    return run.result.steps, sorted(m for m in ("torch", "lerobot") if m in sys.modules)


if __name__ == "__main__":
    setup = partial(make_eval_worker, EvalSpec(SessionConfig(task="carrying"), max_steps=2))
    print(list(ordered_map(trial_and_modules, [0, 1], jobs=2, setup=setup)))
"""


def test_an_expert_evaluation_worker_imports_neither_torch_nor_lerobot(tmp_path):
    """A ``--jobs`` worker of an expert evaluation builds its session without the policy stack, so its
    start-up is the simulator's and controller's alone (torch and LeRobot load for a checkpoint only),
    and it exits without nanobind reporting leaked solver instances."""
    import subprocess
    import sys

    probe = tmp_path / "probe_worker.py"
    probe.write_text(_PROBE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, str(probe)], capture_output=True, text=True, timeout=300, check=True,
                         env=env, cwd=tmp_path)
    assert out.stdout.strip().splitlines()[-1] == "[(2, []), (2, [])]", out.stdout + out.stderr[-2000:]
    assert "leaked" not in out.stderr, out.stderr[-2000:]
