"""``hclm-train``: ``lerobot-train`` with the HCLM diffusion policy plugin loaded.

Every argument except ``--frame``, ``--in-memory``, ``--num-processes`` and ``--json`` goes to ``lerobot-train`` unchanged (run as
``python -m lerobot.scripts.lerobot_train`` with this interpreter; its output goes to stderr).
These defaults are added unless the command line sets them already:

    --policy.type=hclm_diffusion             (not with --policy.path or --config_path)
    --policy.discover_packages_path=hclm_lerobot
    --policy.push_to_hub=false
    --wandb.enable=false
    --dataset.video_backend=pyav             (torchcodec needs a system FFmpeg)

``--frame BW|W`` sets ``--policy.frame`` (BW: canonical, the default of the policy; W: world).
``--in-memory`` serves the dataset from memory: every column read once and every camera frame the
policy reads decoded once, at the policy's ``resize_shape`` (none for ``--policy.use_images=false``).
The same training, with data loading about 70-80x faster on CPU (docs/RESULTS.md §2.1)
(:mod:`hclm_lerobot.datasets.in_memory`).
``--num-processes N`` (N > 1) runs the training data-parallel through LeRobot's own route,
``accelerate launch --multi_gpu --num_processes N`` (torchrun; on ``--policy.device=cpu`` the
ranks join over gloo, on a free port): each rank trains on ``--batch_size`` samples, so one step
sees N times as many; ``--in-memory`` works the same (each rank holds its own copy). A rank ends
its process once training has ended (:mod:`hclm_lerobot.scripts._lerobot_train_rank`: gloo's
process-group teardown can deadlock on the GIL).

Example:
    hclm-train --dataset.repo_id=local/handover --dataset.root=data/handover \\
        --output_dir=outputs/train/handover --steps=20000 --frame BW --json
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time
from pathlib import Path

from hclm_lerobot.scripts._cli import emit, positive_int

LEROBOT_TRAIN_MODULE = "lerobot.scripts.lerobot_train"
IN_MEMORY_TRAIN_MODULE = "hclm_lerobot.scripts._lerobot_train_in_memory"
RANK_TRAIN_MODULE = "hclm_lerobot.scripts._lerobot_train_rank"  # lerobot-train as one data-parallel rank
DEFAULTS: tuple[tuple[str, str], ...] = (
    ("--policy.type", "hclm_diffusion"),
    ("--policy.discover_packages_path", "hclm_lerobot"),
    ("--policy.push_to_hub", "false"),
    ("--wandb.enable", "false"),
    ("--dataset.video_backend", "pyav"),
)
# With one of these the policy config comes from a checkpoint: no --policy.type may be added.
_POLICY_FROM_CHECKPOINT = ("--policy.path", "--config_path")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hclm-train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
        epilog="All other arguments are lerobot-train's (see lerobot-train --help).",
    )
    p.add_argument("--frame", type=str.upper, choices=("BW", "W"), default=None, help="policy frame (sets --policy.frame)")
    p.add_argument("--in-memory", action="store_true", help="serve the dataset from memory, camera frames decoded once (fast CPU training)")
    p.add_argument("--num-processes", type=positive_int, default=1, metavar="N",
                   help="data-parallel ranks through accelerate launch (1: one process); one step sees N x --batch_size samples")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last stdout line")
    return p


def launch_prefix(num_processes: int) -> list[str]:
    """The interpreter arguments before ``-m MODULE``: none for one process, else ``accelerate
    launch`` with ``num_processes`` data-parallel ranks on this machine (no mixed precision; the
    rendezvous on a free port, so that two trainings side by side do not meet on one)."""
    if num_processes == 1:
        return []
    return ["-m", "accelerate.commands.launch", "--multi_gpu", "--num_processes", str(num_processes),
            "--num_machines", "1", "--main_process_port", "0", "--mixed_precision", "no", "--dynamo_backend", "no"]


def _given(flag: str, args: list[str]) -> str | None:
    """The value of ``--flag=value`` / ``--flag value`` in ``args``, "" for a bare flag, None if absent."""
    for i, a in enumerate(args):
        if a.startswith(flag + "="):
            return a.split("=", 1)[1]
        if a == flag:
            return args[i + 1] if i + 1 < len(args) and not args[i + 1].startswith("--") else ""
    return None


def lerobot_train_args(forwarded: list[str], frame: str | None) -> list[str]:
    """``forwarded`` plus the defaults it does not set (see the module docstring)."""
    args = list(forwarded)
    if frame is not None:
        if _given("--policy.frame", args) is not None:
            raise ValueError("give the frame once: --frame or --policy.frame")
        args.append(f"--policy.frame={frame}")
    from_checkpoint = any(_given(flag, args) is not None for flag in _POLICY_FROM_CHECKPOINT)
    for flag, value in DEFAULTS:
        if flag == "--policy.type" and from_checkpoint:
            continue
        if _given(flag, args) is None:
            args.append(f"{flag}={value}")
    return args


def _written_since(checkpoint: Path | None, t0: float) -> bool:
    """The checkpoint's weights exist and were written by this run (modified at or after ``t0``)."""
    weights = None if checkpoint is None else checkpoint / "model.safetensors"
    return weights is not None and weights.is_file() and weights.stat().st_mtime >= t0 - 1.0


def preflight(args: list[str]) -> str | None:
    """One line naming what would make lerobot-train fail on its inputs, or None.

    The dataset (``--dataset.root``, or ``$HF_LEROBOT_HOME/REPO_ID`` when that folder exists) is
    checked file by file (:func:`hclm_lerobot.rollout.integrity.check_dataset`); a non-empty
    ``--output_dir`` without ``--resume=true`` is refused (lerobot-train would refuse it after its
    start-up, and a previous run's checkpoint must not pass for this one's).
    """
    from hclm_lerobot.errors import DatasetError
    from hclm_lerobot.rollout.integrity import check_dataset

    root = _given("--dataset.root", args)
    repo_id = _given("--dataset.repo_id", args)
    if not root and repo_id:
        from lerobot.utils.constants import HF_LEROBOT_HOME

        local = Path(HF_LEROBOT_HOME) / repo_id
        root = str(local) if local.exists() else None
    if root:
        try:
            check_dataset(root)
        except DatasetError as exc:
            return str(exc)
    output_dir = _given("--output_dir", args)
    resume = (_given("--resume", args) or "false").lower() in ("", "true", "1")
    if output_dir and Path(output_dir).exists() and any(Path(output_dir).iterdir()) and not resume:
        return (f"--output_dir {output_dir} exists and is not empty; pick a new --output_dir, or pass --resume=true "
                "to continue its training")
    return None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ours, forwarded = parser.parse_known_args(sys.argv[1:] if argv is None else argv)
    if "-h" in forwarded or "--help" in forwarded:
        parser.print_help(sys.stderr)
    try:
        args = lerobot_train_args(forwarded, ours.frame)
    except ValueError as exc:
        parser.error(str(exc))
    problem = preflight(args)
    if problem is not None:
        parser.error(problem)
    module = IN_MEMORY_TRAIN_MODULE if ours.in_memory else RANK_TRAIN_MODULE if ours.num_processes > 1 else LEROBOT_TRAIN_MODULE
    cmd = [sys.executable, *launch_prefix(ours.num_processes), "-m", module, *args]
    print(f"hclm-train: {shlex.join(cmd)}", file=sys.stderr, flush=True)
    start = time.perf_counter()
    started_at = time.time()
    # lerobot-train's own stdout goes to our stderr: with --json our stdout holds just the result.
    proc = subprocess.run(cmd, stdout=sys.stderr, check=False)
    output_dir = _given("--output_dir", args)
    checkpoint = Path(output_dir) / "checkpoints" / "last" / "pretrained_model" if output_dir else None
    result = {
        "returncode": proc.returncode,
        "output_dir": output_dir,
        "checkpoint": str(checkpoint) if _written_since(checkpoint, started_at) and proc.returncode == 0 else None,
        "frame": _given("--policy.frame", args) or ("BW" if _given("--policy.type", args) == "hclm_diffusion" else None),
        "wall_s": round(time.perf_counter() - start, 3),
        "lerobot_train_args": args,
        "num_processes": ours.num_processes,
    }
    emit(result, ours.json)
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main())
