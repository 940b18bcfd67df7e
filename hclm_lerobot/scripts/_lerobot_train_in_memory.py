"""``lerobot-train`` with its datasets served from memory (``hclm-train --in-memory``).

The same ``lerobot.scripts.lerobot_train`` entry point, arguments and checkpoints; only the
datasets it trains (and evaluates) on are wrapped in
:class:`~hclm_lerobot.datasets.in_memory.InMemoryDataset`, which answers the same samples from
tensors: about 80x faster for the states on CPU, and every wrist frame decoded once.

The seam is the narrowest LeRobot 0.6.1 offers: ``lerobot_train.train`` builds both datasets with
one call, ``make_train_eval_datasets(cfg) -> (dataset, eval_dataset | None)``, a name it imports
from ``lerobot.datasets.factory`` into its own namespace. :func:`in_memory_training` replaces that
name for the duration of a ``with`` block (checking first that it exists with that signature) and
restores it afterwards; nothing else of LeRobot is touched. ``tests/test_in_memory.py`` trains
through it, so a LeRobot that no longer builds its datasets there fails the test.

The frames are held at the policy's input size when the policy resizes its images itself
(``policy.resize_shape``), and not at all for a policy that reads no camera (``use_images=False``).
"""

from __future__ import annotations

import contextlib
import inspect
from collections.abc import Callable, Iterator
from typing import Any

import lerobot.scripts.lerobot_train as lerobot_train

from hclm_lerobot.datasets.in_memory import InMemoryDataset
from hclm_lerobot.errors import ConfigError

SEAM = "make_train_eval_datasets"  # the name lerobot_train.train calls to build its datasets


def lerobot_dataset_factory() -> Callable[[Any], tuple[Any, Any]]:
    """``lerobot_train.make_train_eval_datasets``, checked to be the one-argument factory it replaces.

    Raises:
        ConfigError: LeRobot's training script has no such function, or another signature.
    """
    make = getattr(lerobot_train, SEAM, None)
    if make is None or list(inspect.signature(make).parameters) != ["cfg"]:
        raise ConfigError(
            f"lerobot.scripts.lerobot_train.{SEAM}(cfg) is not there (LeRobot changed how train() builds its "
            "datasets): hclm-train --in-memory cannot serve them; train without --in-memory."
        )
    return make


def in_memory_datasets(cfg: Any, make: Callable[[Any], tuple[Any, Any]]) -> tuple[InMemoryDataset, InMemoryDataset | None]:
    """``make(cfg)``'s datasets wrapped in :class:`InMemoryDataset`, holding only the cameras the
    policy reads, at its ``resize_shape`` if it has one."""
    dataset, eval_dataset = make(cfg)
    policy = cfg.policy
    cameras = list(dataset.meta.camera_keys) if getattr(policy, "use_images", True) else []
    image_hw = getattr(policy, "resize_shape", None) if cameras else None

    def wrap(ds: Any) -> InMemoryDataset:
        return InMemoryDataset(ds, image_hw=image_hw, camera_keys=cameras)

    return wrap(dataset), (wrap(eval_dataset) if eval_dataset is not None else None)


@contextlib.contextmanager
def in_memory_training() -> Iterator[list[InMemoryDataset]]:
    """Within the block, ``lerobot_train.train`` trains on in-memory datasets; yields the list of
    the datasets it built (training, then evaluation), filled as ``train`` runs."""
    make = lerobot_dataset_factory()
    built: list[InMemoryDataset] = []

    def make_in_memory(cfg: Any) -> tuple[InMemoryDataset, InMemoryDataset | None]:
        dataset, eval_dataset = in_memory_datasets(cfg, make)
        built.extend(d for d in (dataset, eval_dataset) if d is not None)
        return dataset, eval_dataset

    setattr(lerobot_train, SEAM, make_in_memory)
    try:
        yield built
    finally:
        setattr(lerobot_train, SEAM, make)


def train(cfg: Any) -> None:
    """``lerobot_train.train(cfg)`` (a ``TrainPipelineConfig``) on in-memory datasets."""
    with in_memory_training():
        lerobot_train.train(cfg)


if __name__ == "__main__":
    from hclm_lerobot.scripts._lerobot_train_rank import exit_at_end_of_distributed_training

    with in_memory_training(), exit_at_end_of_distributed_training():
        lerobot_train.main()
