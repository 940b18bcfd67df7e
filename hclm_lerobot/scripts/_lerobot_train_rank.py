"""``lerobot-train`` as one rank of a data-parallel training (``hclm-train --num-processes N``).

The rank ends its process as soon as ``Accelerator.end_training`` has run (the checkpoints are
written, the ranks have met at the final barrier, the process group is destroyed), with
``os._exit`` after flushing the logs, instead of returning through ``lerobot_train.train``.

Why: returning frees the DDP-wrapped policy, whose ``Reducer`` drops the last reference to the
gloo process group while holding the GIL; ``~ProcessGroupGloo`` joins its worker threads, and a
worker that is still releasing a finished collective's tensors waits for the GIL to drop their
Python objects. The rank then hangs for good after "End of training" (seen here in about one
run in ten; pytorch/pytorch#56297 describes the blocking destructor). Nothing remains to be
done by then, so leaving the process skips only that teardown.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from collections.abc import Iterator

import lerobot.scripts.lerobot_train as lerobot_train
from accelerate import Accelerator

__all__ = ["exit_at_end_of_distributed_training"]


@contextlib.contextmanager
def exit_at_end_of_distributed_training() -> Iterator[None]:
    """Within the block, ``Accelerator.end_training`` of a run with more than one process ends
    the process (exit status 0) once it returns; a one-process run is left as it is."""
    original = Accelerator.end_training

    def end_training(self: Accelerator) -> None:
        distributed = self.num_processes > 1
        original(self)
        if distributed:
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(0)

    Accelerator.end_training = end_training
    try:
        yield
    finally:
        Accelerator.end_training = original


if __name__ == "__main__":
    with exit_at_end_of_distributed_training():
        lerobot_train.main()
