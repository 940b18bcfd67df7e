"""Durable episode commits of a LeRobotDataset root, and the repair of a root left by a killed run.

LeRobot 0.6.1 writes an episode's frames through a ``pyarrow.ParquetWriter`` whose footer, and the
episode rows of ``meta/episodes``, reach the disk only at ``finalize()``. ``hclm-record`` therefore
finalises the dataset after every saved episode and reopens it with ``LeRobotDataset.resume`` for
the next one (exactly what ``lerobot-record --resume`` does: each reopening starts new data, video
and episode-metadata files and never rewrites a finished one). After each finalise it
:func:`commit` s the root:

1. ``fsync`` every file of the dataset, then the folders (a power cut keeps what was committed);
2. write the journal ``meta/hclm_record.json`` atomically (temporary file, ``fsync``,
   ``os.replace``, ``fsync`` of the folder): the recording's config, every attempted episode (seed,
   outcome, kept), the dataset files with their sizes, and the contents of the three files LeRobot
   rewrites per episode (``info.json``, ``stats.json``, the task list of ``tasks.parquet``).

Between commits nothing under the root changes while an episode is simulated (the recorder buffers
an episode in memory), so a run killed there leaves a root that loads as-is. A run killed while an
episode is being written (the only window, well under a second) can leave a partial file or a
half-written ``info.json``; :func:`repair` restores the last commit: it deletes the dataset files
the journal does not list and any staging images, rewrites the three small files from the journal,
and refuses (``DatasetError``) when a committed file is missing or has another size.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hclm_lerobot.errors import DatasetError

__all__ = ["JOURNAL_RELPATH", "RepairReport", "commit", "fsync_tree", "load_journal", "repair"]

JOURNAL_RELPATH = "meta/hclm_record.json"
JOURNAL_VERSION = 1
# Folders whose files LeRobot writes once and never rewrites (one new file per reopened writer).
_IMMUTABLE_DIRS = ("data", "videos", "meta/episodes")
_INFO, _STATS, _TASKS = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
_STAGING_DIR = "images"  # LeRobot's per-frame staging images (encoded into videos / parquet at save)


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(root: Path) -> None:
    """``fsync`` every file under ``root``, then every folder (deepest first), then ``root``'s parent."""
    root = Path(root)
    dirs = []
    for dirpath, _dirnames, filenames in os.walk(root):
        dirs.append(Path(dirpath))
        for name in filenames:
            _fsync_path(Path(dirpath) / name)
    for d in sorted(dirs, key=lambda p: len(p.parts), reverse=True):
        _fsync_path(d)
    _fsync_path(root.absolute().parent)


def _dataset_files(root: Path) -> dict[str, int]:
    """Relative path -> size [bytes] of every file in the immutable dataset folders."""
    files = {}
    for sub in _IMMUTABLE_DIRS:
        base = root / sub
        if base.is_dir():
            for path in sorted(p for p in base.rglob("*") if p.is_file()):
                files[path.relative_to(root).as_posix()] = path.stat().st_size
    return files


def _write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a crash leaves either the old or the new file, durably."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_path(path.parent)


def _task_list(root: Path) -> list[str]:
    path = root / _TASKS
    if not path.exists():
        return []
    import pandas as pd

    tasks = pd.read_parquet(path)
    return [str(t) for t in tasks.sort_values("task_index").index]


def commit(root: Path, config: dict[str, Any], episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Make the finalised dataset at ``root`` durable and record it as the last good state.

    ``config`` is the recording's config (JSON-able), ``episodes`` every attempted episode so far
    (JSON-able dicts, kept or not). Returns the journal written.
    """
    root = Path(root)
    fsync_tree(root)
    stats_path = root / _STATS
    journal = {
        "version": JOURNAL_VERSION,
        "config": config,
        "episodes": episodes,
        "files": _dataset_files(root),
        "info": json.loads((root / _INFO).read_text()),
        "stats": json.loads(stats_path.read_text()) if stats_path.exists() else None,
        "tasks": _task_list(root),
    }
    _write_atomic(root / JOURNAL_RELPATH, json.dumps(journal, indent=1))
    return journal


def load_journal(root: Path) -> dict[str, Any]:
    """The last commit of ``root``.

    Raises:
        DatasetError: ``root`` is not a folder, or holds no readable journal (not an ``hclm-record``
            root, or killed before its first commit).
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"--root {root} is not a folder; --resume continues a dataset folder written by hclm-record")
    path = root / JOURNAL_RELPATH
    try:
        journal = json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(f"--root {root} has no {JOURNAL_RELPATH}: not an hclm-record dataset (or killed before its "
                           "first commit); record into a new --root") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path} is unreadable ({exc}); record into a new --root") from None
    if journal.get("version") != JOURNAL_VERSION:
        raise DatasetError(f"{path} has journal version {journal.get('version')!r}, expected {JOURNAL_VERSION}")
    return journal


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair` did: files deleted and files restored from the journal."""

    deleted: tuple[str, ...]
    restored: tuple[str, ...]

    @property
    def changed(self) -> bool:
        return bool(self.deleted or self.restored)


def repair(root: Path) -> RepairReport:
    """Bring ``root`` back to its last commit (module docstring); a no-op on an intact root.

    Raises:
        DatasetError: no journal, or a committed file is missing or has another size (the data a
            commit made durable is gone; nothing can restore it).
    """
    import pandas as pd

    root = Path(root)
    journal = load_journal(root)
    committed: dict[str, int] = journal["files"]
    on_disk = _dataset_files(root)
    lost = [f"{p} ({'missing' if p not in on_disk else f'{on_disk[p]} B, committed {n} B'})"
            for p, n in committed.items() if on_disk.get(p) != n]
    if lost:
        raise DatasetError(f"{root}: committed files are damaged: {', '.join(lost)}; the dataset cannot be repaired")
    deleted = []
    for rel in sorted(set(on_disk) - set(committed)):
        (root / rel).unlink()
        deleted.append(rel)
    staging = root / _STAGING_DIR
    if staging.exists():
        shutil.rmtree(staging)
        deleted.append(_STAGING_DIR + "/")
    for sub in _IMMUTABLE_DIRS:  # empty chunk folders left by a partial write
        base = root / sub
        if base.is_dir():
            for d in sorted((p for p in base.rglob("*") if p.is_dir()), key=lambda p: len(p.parts), reverse=True):
                if not any(d.iterdir()):
                    d.rmdir()
    restored = []
    info_text = json.dumps(journal["info"], indent=4)
    if _read_or_none(root / _INFO) != info_text:
        _write_atomic(root / _INFO, info_text)
        restored.append(_INFO)
    if journal["stats"] is not None:
        stats_text = json.dumps(journal["stats"], indent=4)
        if _read_or_none(root / _STATS) != stats_text:
            _write_atomic(root / _STATS, stats_text)
            restored.append(_STATS)
    if journal["tasks"] and _task_list_or_none(root) != journal["tasks"]:
        tasks = pd.DataFrame({"task_index": range(len(journal["tasks"]))}, index=pd.Index(journal["tasks"], name="task"))
        tasks.to_parquet(root / _TASKS)
        _fsync_path(root / _TASKS)
        restored.append(_TASKS)
    for tmp in (root / "meta").glob(".*.tmp"):
        tmp.unlink()
        deleted.append(tmp.relative_to(root).as_posix())
    if deleted or restored:
        fsync_tree(root)
    return RepairReport(tuple(deleted), tuple(restored))


def _read_or_none(path: Path) -> str | None:
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError):
        return None


def _task_list_or_none(root: Path) -> list[str] | None:
    try:
        return _task_list(root)
    except Exception:  # a half-written tasks.parquet: any pyarrow/pandas read error means "rewrite it"
        return None
