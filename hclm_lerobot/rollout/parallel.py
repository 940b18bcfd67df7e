"""Episodes fanned out over worker processes (``--jobs N``) or over a Ray cluster (``--ray-address``).

:func:`ordered_map` runs ``task(state, item)`` for every item and yields the results **in item
order**, whatever order the workers finish in. Each worker builds its own ``state`` once, with
``setup()`` (a scene, a whole-body controller, a policy: nothing is shared between workers), and
closes it (``state.close()``, if it has one) when the run ends. Because a seeded episode does not
depend on what ran before it in the same process (every reset rebuilds the episode's state from
its seed), the results are seed for seed the ones of one process, and whoever consumes them (a
dataset writer, a table) does so in one process, in seed order.

* ``jobs = 1``: everything runs in this process, one item after the other;
* ``jobs = N > 1``: N processes started with ``spawn`` (a fresh interpreter each: MuJoCo, EGL and
  torch state are never forked), each limited to ``max(1, cores // N)`` BLAS/torch threads;
* ``ray_address`` (``"auto"``: join a running cluster, ``"local"``: start a local Ray runtime):
  ``jobs`` Ray actors, each holding one ``state``; needs the optional ``ray`` extra.

``setup`` and ``task`` must be picklable: module-level functions, or :func:`functools.partial`
of them over picklable arguments (dataclass configs).
"""

from __future__ import annotations

import gc
import itertools
import multiprocessing
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any, TypeVar

from hclm_lerobot.errors import ConfigError

__all__ = ["RAY_LOCAL", "default_jobs", "ordered_map", "worker_count"]

T = TypeVar("T")
R = TypeVar("R")
RAY_LOCAL = "local"  # --ray-address local: start a Ray runtime on this machine
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")

_STATE: Any = None  # the worker process's state (set by _init_worker)


def default_jobs() -> int:
    """The cores this process may run on (the default of ``--jobs``)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def worker_count(jobs: int | None, items: int) -> int:
    """Workers for ``items`` items: ``jobs`` (None: :func:`default_jobs`), at most one per item.

    Raises:
        ConfigError: ``jobs < 1``.
    """
    jobs = default_jobs() if jobs is None else jobs
    if jobs < 1:
        raise ConfigError(f"jobs={jobs} must be >= 1.")
    return max(1, min(jobs, items))


def _close(state: Any) -> None:
    close = getattr(state, "close", None)
    if callable(close):
        close()


def _exit_with_parent(poll_s: float = 1.0) -> None:
    """End this worker once its parent is gone (a SIGKILLed run would leave it blocked forever)."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _init_worker(setup: Callable[[], Any], threads: int) -> None:
    global _STATE
    _exit_with_parent()
    _STATE = setup()
    if "torch" in sys.modules:  # a policy's worker (an expert's never imports torch); OMP_NUM_THREADS is set too
        sys.modules["torch"].set_num_threads(threads)
    multiprocessing.util.Finalize(None, _close_worker_state, exitpriority=10)


def _close_worker_state() -> None:
    """Close the worker's state and free it before the interpreter tears its extension modules down
    (a state still referenced then makes nanobind-bound solvers report leaked instances)."""
    global _STATE
    state, _STATE = _STATE, None
    _close(state)
    del state
    gc.collect()


def _run_in_worker(task: Callable[[Any, T], R], item: T) -> R:
    return task(_STATE, item)


def _no_setup() -> None:
    return None


def ordered_map(task: Callable[[Any, T], R], items: Iterable[T], jobs: int | None = 1,
                setup: Callable[[], Any] = _no_setup, ray_address: str | None = None) -> Iterator[R]:
    """``task(state, item)`` for every item, yielded in item order (see the module docstring).

    At most ``2 × workers`` items are in flight. A consumer that stops early (``until_kept``, Ctrl+C,
    SIGTERM, an error) drops them: the items not started are cancelled and the worker processes
    are terminated at once, not waited for (their results would be discarded).
    """
    items = list(items)
    if not items:
        return
    n = worker_count(jobs, len(items))
    if ray_address is not None:
        yield from _ray_map(task, items, n, setup, ray_address)
        return
    if n == 1:
        state = setup()
        try:
            for item in items:
                yield task(state, item)
        finally:
            _close(state)
        return
    threads = max(1, default_jobs() // n)
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update({k: str(threads) for k in THREAD_ENV})  # inherited by the spawned workers
    pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker, initargs=(setup, threads))
    pending: deque[Future] = deque()
    feed = iter(items)
    finished = False
    try:
        for item in itertools.islice(feed, 2 * n):
            pending.append(pool.submit(_run_in_worker, task, item))
        while pending:
            result = pending.popleft().result()
            for item in itertools.islice(feed, 1):
                pending.append(pool.submit(_run_in_worker, task, item))
            yield result
        finished = True
    finally:
        if finished:
            pool.shutdown(wait=True)
        else:
            _terminate(pool)
        for k, v in saved.items():  # the workers are spawned on demand: restored once they are gone
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _terminate(pool: ProcessPoolExecutor, join_s: float = 5.0) -> None:
    """Cancel what has not started and end the workers now (SIGTERM, then SIGKILL after ``join_s``).

    A worker killed while it sends a result leaves a cut message in the result pipe, and the
    executor's manager thread would wait for the rest of it forever (the interpreter joins that
    thread at exit, so the run would never exit). Once the workers are gone this process holds the
    pipe's last write end: closing it turns the wait into end-of-file, which the manager thread
    handles as a broken pool and ends on.
    """
    # CPython's executor keeps its processes, result queue and manager thread in these attributes.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    result_queue = getattr(pool, "_result_queue", None)
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        if proc.is_alive():
            proc.terminate()
    deadline = time.monotonic() + join_s
    for proc in processes:
        proc.join(max(0.0, deadline - time.monotonic()))
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)
    if result_queue is not None:
        result_queue._writer.close()
    if manager is not None:
        manager.join(join_s)


def _ray_map(task, items: list, n: int, setup, address: str) -> Iterator:
    try:
        import ray
        from ray.util import ActorPool
    except ImportError:
        raise ConfigError("--ray-address needs Ray: pip install 'hclm_lerobot[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(address=None if address == RAY_LOCAL else address, num_cpus=n if address == RAY_LOCAL else None,
                 log_to_driver=False, include_dashboard=False)

    @ray.remote(num_cpus=1)
    class _Worker:
        def __init__(self, setup_fn) -> None:
            self.state = setup_fn()

        def run(self, fn, item):
            return fn(self.state, item)

        def close(self) -> None:
            _close(self.state)

    actors = [_Worker.remote(setup) for _ in range(n)]
    try:
        yield from ActorPool(actors).map(lambda actor, item: actor.run.remote(task, item), items)
    finally:
        ray.get([a.close.remote() for a in actors])
        for a in actors:
            ray.kill(a)
        if started:
            ray.shutdown()
