"""Pre-flight checks of the files a run reads: a LeRobotDataset root and a policy checkpoint.

Run before anything heavy starts, they turn a deleted, truncated or malformed file into one
``DatasetError`` / ``CheckpointError`` line that names the file and what to do, instead of a
traceback from deep inside ``datasets``, ``pyarrow`` or ``safetensors`` (or, offline, a Hub error
that hides the missing file).

* :func:`check_dataset`: ``meta/info.json`` parses; every ``meta/episodes`` file and every data
  file it references exists and has a Parquet footer (``pyarrow.parquet.read_metadata``); every
  referenced video file exists.
* :func:`check_checkpoint`: ``config.json`` and the processor JSONs parse; ``model.safetensors``
  and each processor ``state_file`` (the normalisers' statistics) exist and are complete
  safetensors files: ``8 + n + max(data_offsets end) == file size``, where the first 8 bytes hold
  the header length ``n`` (little-endian u64) and the header is the JSON of every tensor's offsets.
* :func:`resolve_checkpoint`: the ``pretrained_model`` folder a path names (``ConfigError`` if none).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

from hclm_lerobot.errors import CheckpointError, ConfigError, DatasetError

__all__ = ["check_checkpoint", "check_dataset", "check_safetensors", "resolve_checkpoint"]

PROCESSOR_FILES = ("policy_preprocessor.json", "policy_postprocessor.json")


def _json(path: Path, error, what: str, fix: str):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{what} {path} is missing; {fix}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{what} {path} is not valid JSON ({exc}); {fix}") from None


def check_dataset(root: str | Path) -> None:
    """Check the files of the LeRobotDataset at ``root`` (module docstring).

    Raises:
        DatasetError: naming the first missing, truncated or malformed file.
    """
    import pyarrow.parquet as pq

    root = Path(root)
    fix = f"re-record the dataset or restore the file (root {root})"
    if not root.is_dir():
        raise DatasetError(f"--dataset.root {root} is not a folder; point it at a LeRobotDataset (meta/, data/)")
    info = _json(root / "meta" / "info.json", DatasetError, "dataset metadata", fix)
    episode_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if info.get("total_episodes", 0) > 0 and not episode_files:
        raise DatasetError(f"{root / 'meta' / 'episodes'} holds no episode metadata although info.json lists "
                           f"{info['total_episodes']} episodes; {fix}")
    data_path = info.get("data_path", "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet")
    video_path = info.get("video_path")
    video_keys = [k for k, ft in info.get("features", {}).items() if ft.get("dtype") == "video"]
    needed: set[Path] = set()
    videos: set[Path] = set()
    for path in episode_files:
        try:
            table = pq.read_table(path)
        except Exception as exc:  # pyarrow raises ArrowInvalid / OSError for a torn file
            raise DatasetError(f"episode metadata {path} is truncated or corrupt ({exc}); {fix}") from None
        cols = table.column_names
        rows = table.select([c for c in cols if c.startswith(("data/", "videos/"))]).to_pylist()
        for row in rows:
            needed.add(root / data_path.format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"]))
            for key in video_keys:
                if video_path and f"videos/{key}/chunk_index" in row:
                    videos.add(root / video_path.format(video_key=key, chunk_index=row[f"videos/{key}/chunk_index"],
                                                        file_index=row[f"videos/{key}/file_index"]))
    for path in sorted(needed):
        if not path.is_file():
            raise DatasetError(f"data file {path} is missing (listed in meta/episodes); {fix}")
        try:
            pq.read_metadata(path)
        except Exception as exc:
            raise DatasetError(f"data file {path} is truncated or corrupt ({exc}); {fix}") from None
    for path in sorted(videos):
        if not path.is_file():
            raise DatasetError(f"video file {path} is missing (listed in meta/episodes); {fix}")


def check_safetensors(path: Path, what: str, fix: str) -> None:
    """``path`` is a complete safetensors file (module docstring), else CheckpointError naming it."""
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(8)
            if len(head) < 8:
                raise ValueError(f"{size} bytes, shorter than the 8-byte header length")
            (n,) = struct.unpack("<Q", head)
            if 8 + n > size:
                raise ValueError(f"header of {n} bytes does not fit in {size} bytes")
            header = json.loads(f.read(n))
    except FileNotFoundError:
        raise CheckpointError(f"{what} {path} is missing; {fix}") from None
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{what} {path} is not a valid safetensors file ({exc}); {fix}") from None
    end = max((int(v["data_offsets"][1]) for k, v in header.items() if k != "__metadata__"), default=0)
    if 8 + n + end != size:
        raise CheckpointError(f"{what} {path} is truncated: {size} bytes, its header needs {8 + n + end}; {fix}")


def check_checkpoint(path: str | Path) -> None:
    """Check the files of the policy checkpoint folder ``path`` (module docstring).

    Raises:
        CheckpointError: naming the first missing, truncated or malformed file.
    """
    path = Path(path)
    fix = "copy the checkpoint again or point --policy at another one (e.g. .../checkpoints/last/pretrained_model)"
    _json(path / "config.json", CheckpointError, "policy config", fix)
    check_safetensors(path / "model.safetensors", "policy weights", fix)
    for name in PROCESSOR_FILES:
        processor = _json(path / name, CheckpointError, "processor config", fix)
        for step in processor.get("steps", []):
            if step.get("state_file"):
                check_safetensors(path / step["state_file"], f"{step.get('registry_name', 'processor')} statistics", fix)


def resolve_checkpoint(path: str | Path) -> Path:
    """A ``pretrained_model`` folder from itself, a checkpoint folder or a training output folder."""
    p = Path(path)
    for candidate in (p, p / "pretrained_model", p / "checkpoints" / "last" / "pretrained_model"):
        if (candidate / "config.json").is_file() and (candidate / "model.safetensors").is_file():
            return candidate
    raise ConfigError(
        f"{str(path)!r} is not a policy checkpoint: expected a folder with config.json and model.safetensors "
        "(e.g. OUTPUT_DIR/checkpoints/last/pretrained_model), or 'expert'."
    )
