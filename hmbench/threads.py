"""One thread budget for the whole process: torch, OpenCV and hmbench's own thread pool.

Left alone, torch (OpenMP), OpenCV and the flow thread pool each size themselves to the
machine, and on two cores they fight: OpenCV's workers spin on the cores the pool's
threads need, and torch's OpenMP team waits on both. ``configure(n)`` (``--threads N``)
gives all three the same budget of ``n`` threads; ``budget()`` is what the batch helpers
of ``hmbench.flow`` spread work over.
"""

from __future__ import annotations

import os
import sys

#: Read by torch's OpenMP and BLAS back-ends when torch is imported.
_OPENMP_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: hmbench's own thread pool never uses more threads than this, whatever the budget: the
#: per-pair OpenCV work it spreads gains nothing beyond it at the protocol's frame sizes.
MAX_POOL_THREADS = 4

_budget: int | None = None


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
