"""``lerobot-train`` with its training dataset served from memory (``hclm-train --in-memory``).

The same ``lerobot.scripts.lerobot_train`` entry point, arguments and checkpoints; only the
dataset factory's result is wrapped in :class:`~hclm_lerobot.datasets.in_memory.InMemoryDataset`
(low-dimensional datasets only), which answers the same samples about 80× faster on CPU.
"""

from __future__ import annotations

import lerobot.scripts.lerobot_train as lerobot_train

from hclm_lerobot.datasets.in_memory import InMemoryDataset

_make_datasets = lerobot_train.make_train_eval_datasets


def _in_memory_datasets(cfg):
    dataset, eval_dataset = _make_datasets(cfg)
    return InMemoryDataset(dataset), (InMemoryDataset(eval_dataset) if eval_dataset is not None else None)


if __name__ == "__main__":
    lerobot_train.make_train_eval_datasets = _in_memory_datasets
    lerobot_train.main()
