"""One thread budget for the whole process: torch, OpenCV and hmbench's own thread pool.

Left alone, torch (OpenMP), OpenCV and the flow thread pool each size themselves to the
machine, and on two cores they fight: OpenCV's workers spin on the cores the pool's
threads need, and torch's OpenMP team waits on both. ``configure(n)`` (``--threads N``)
gives all three the same budget of ``n`` threads, and ``thread_map`` spreads per-pair
work over hmbench's own pool of ``pool_threads()`` threads.

The pool: OpenCV's own parallelism does not speed DIS up at the protocol's frame sizes (it
keeps both cores busy for the same wall time), so batch helpers instead spread pairs over
a small thread pool (OpenCV releases the GIL). While the pool works, OpenCV's own threads
are turned off (``cv2.setNumThreads(1)``, restored afterwards): its workers would spin on
the cores the pool threads need. On two cores, 400 DIS flows at 128x128 ran at 780
flows/s in one thread, 1,010 in two threads with OpenCV's threads on, and 1,540 with them
off.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import numpy as np

#: Read by torch's OpenMP and BLAS back-ends when torch is imported.
_OPENMP_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: hmbench's own thread pool never uses more threads than this, whatever the budget: the
#: per-pair OpenCV work it spreads gains nothing beyond it at the protocol's frame sizes.
MAX_POOL_THREADS = 4

_budget: int | None = None

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
_POOL_PREFIX = "hmbench-cv"

T = TypeVar("T")
R = TypeVar("R")


def usable_cores() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def budget() -> int:
    """The thread budget: what ``configure`` set, else the usable cores."""
    return _budget if _budget is not None else usable_cores()


def pool_threads() -> int:
    """Threads hmbench's own pool spreads pairs over: the budget, at most ``MAX_POOL_THREADS``."""
    return max(1, min(MAX_POOL_THREADS, budget()))


def configure(threads: int | None) -> int:
    """Give torch, OpenCV and hmbench's pool ``threads`` threads (None: the usable cores).

    Returns:
        The budget now in force.

    Raises:
        ValueError: ``threads`` is below 1.
    """
    global _budget
    n = usable_cores() if threads is None else int(threads)
    if n < 1:
        raise ValueError(f"a thread budget must be at least 1, got {threads}")
    import cv2

    cv2.setNumThreads(n)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)
    else:  # torch reads these when it is imported; importing it here would cost a second or two
        os.environ.update({name: str(n) for name in _OPENMP_ENV})
    _budget = n
    return n


def counts() -> dict[str, int | None]:
    """What run.json records: the budget ``configure`` set (None if never) and what torch
    and OpenCV report now."""
    import cv2

    try:
        import torch

        torch_threads: int | None = torch.get_num_threads()
    except ImportError:
        torch_threads = None
    return {"threads": _budget, "torch_threads": torch_threads, "opencv_threads": cv2.getNumThreads()}


def thread_map(fn: Callable[[T], R], items: Sequence[T], workers: int | None = None) -> list[R]:
    """``[fn(x) for x in items]``, in order, spread over up to ``workers`` threads
    (default ``pool_threads()``, never more than ``MAX_POOL_THREADS``).

    For OpenCV calls, which release the GIL. Each thread takes one contiguous chunk.
    Runs in the calling thread when there is one worker or one item, or when called from
    inside the pool itself (no deadlock).
    """
    n = pool_threads() if workers is None else max(1, int(workers))
    n = min(n, len(items), MAX_POOL_THREADS)
    if n <= 1 or threading.current_thread().name.startswith(_POOL_PREFIX):
        return [fn(x) for x in items]
    bounds = np.linspace(0, len(items), n + 1).astype(int)
    chunks = [items[lo:hi] for lo, hi in zip(bounds[:-1], bounds[1:])]
    with _opencv_single_threaded():
        futures = [_executor().submit(lambda c: [fn(x) for x in c], c) for c in chunks]
        return [r for f in futures for r in f.result()]


_opencv_lock = threading.Lock()
_opencv_users = 0
_opencv_threads_before = 1


@contextlib.contextmanager
def _opencv_single_threaded() -> Iterator[None]:
    """OpenCV's own threads off while a pool works; the setting is process-wide, so the
    first caller in saves it and the last one out restores it."""
    global _opencv_users, _opencv_threads_before
    import cv2

    with _opencv_lock:
        if _opencv_users == 0:
            _opencv_threads_before = cv2.getNumThreads()
            cv2.setNumThreads(1)
        _opencv_users += 1
    try:
        yield
    finally:
        with _opencv_lock:
            _opencv_users -= 1
            if _opencv_users == 0:
                cv2.setNumThreads(_opencv_threads_before)


def _executor() -> ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=MAX_POOL_THREADS, thread_name_prefix=_POOL_PREFIX)
        return _pool
