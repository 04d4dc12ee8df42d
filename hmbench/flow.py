"""Dense optical flow: the one place estimators get flow from.

OpenCV's DIS (dense inverse search) is the default. The paper used Sun et al.'s
"Classic+NL" (a variational method, Matlab), which OpenCV does not have; Farneback is
offered as a second classical option.

Measured on 128x128 textured pairs under known camera rotations (``tests/helpers_images``,
70 degree field of view, one core of the 2-core reference machine), median endpoint error
in pixels for rotations of 0-5 / 5-10 / 10-15 / 15-20 degrees per pair, and ms per pair:

=============  ==========================  =========
method         median EPE (px) by bin      ms / pair
=============  ==========================  =========
dis            0.14 / 0.41 / 2.9 / 17      1.5
dis-fast       0.40 / 0.90 / 9.4 / 29      0.4
dis-ultrafast  (worse than dis-fast)       0.2
farneback      0.31 / 0.85 / 7.0 / 29      2.7
=============  ==========================  =========

All methods fail beyond about 25 px of motion (a quarter of the frame), where DIS's
coarsest pyramid level stops.

Threads: the batch functions spread pairs over hmbench's thread pool
(``hmbench.threads.thread_map``, which also says why OpenCV's own threads are off meanwhile).

Shared flows: several estimators of a run compute the same flow between a test pair's two
frames (``linreg``, the VGG flow networks, ``kornia-rotation``). They ask ``pair_flow``
for it; while a run's estimate step has a ``SharedFlows`` active (``sharing``), each such
flow is computed once and read by the others. An estimator that reads a flow is still
charged what it cost (``charged``, which ``hmbench.evaluation`` adds to its timing), so its
ms/pair does not depend on which estimators ran before it.
"""

from __future__ import annotations

import contextlib
import hashlib
import threading
import time
from collections.abc import Callable, Iterator, Sequence

import cv2
import numpy as np

from hmbench.threads import pool_threads, thread_map

_DIS_PRESETS = {
    "dis": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
    "dis-fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "dis-ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
}
METHODS = (*_DIS_PRESETS, "farneback")

_local = threading.local()  # per-thread DIS objects: they are not safe to share


def grey(img: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey frame: an (H, W, 3) uint8 RGB frame converted (OpenCV's luma
    weights), an (H, W) frame returned as it is (not copied)."""
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img


def _dis(preset: int, shape: tuple[int, ...]) -> cv2.DISOpticalFlow:
    # One object per preset and frame size: a DIS object keeps internal buffers sized by
    # the last call, and reusing it across sizes changes the flow it returns.
    cache = getattr(_local, "dis", None)
    if cache is None:
        cache = _local.dis = {}
    key = (preset, shape)
    if key not in cache:
        cache[key] = cv2.DISOpticalFlow_create(preset)  # type: ignore[attr-defined]  # not in OpenCV's stubs
    dis: cv2.DISOpticalFlow = cache[key]
    return dis


def check_method(method: str) -> None:
    """Raise ValueError unless ``method`` is one of ``METHODS``."""
    if method not in METHODS:
        raise ValueError(f"unknown flow method {method!r}; choose one of {', '.join(METHODS)}")


def dense_flow(first: np.ndarray, second: np.ndarray, method: str = "dis") -> np.ndarray:
    """Optical flow from ``first`` to ``second``.

    Args:
        first, second: (H, W, 3) uint8 RGB (or (H, W) uint8 grey).
        method: one of ``METHODS``: ``dis`` (DIS, medium preset, ~1.5 ms at 128x128),
            ``dis-fast`` / ``dis-ultrafast`` (~0.4 / ~0.2 ms, less accurate), ``farneback``.

    Returns:
        (H, W, 2) float32 pixel displacements (x, y) such that
        ``first[v, u] ~ second[v + flow[v, u, 1], u + flow[v, u, 0]]``.
    """
    check_method(method)
    a, b = grey(first), grey(second)
    if method == "farneback":
        return cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 4, 15, 3, 5, 1.1, 0)
    flow: np.ndarray = _dis(_DIS_PRESETS[method], a.shape).calc(a, b, None)  # type: ignore[call-overload]
    return flow  # (OpenCV's stubs do not take None for the initial flow, which calc accepts)


def dense_flow_batch(firsts: Sequence[np.ndarray], seconds: Sequence[np.ndarray], method: str = "dis",
                     workers: int | None = None) -> np.ndarray:
    """(B, H, W, 2) float32 flow for B frame pairs of one size (see ``dense_flow``).

    ``workers``: threads to spread the pairs over (default ``hmbench.threads.pool_threads()``).
    """
    return _flow_batch(dense_flow, firsts, seconds, method, workers)


def _flow_batch(flow_of_pair: Callable[[np.ndarray, np.ndarray, str], np.ndarray], firsts: Sequence[np.ndarray],
                seconds: Sequence[np.ndarray], method: str,
                workers: int | None) -> np.ndarray:
    """(B, H, W, 2) ``flow_of_pair(first, second, method)`` of B pairs, over the thread pool."""
    check_method(method)
    if len(firsts) != len(seconds):
        raise ValueError(f"got {len(firsts)} first frames but {len(seconds)} second frames")
    if len(firsts) == 0:
        raise ValueError("a flow batch needs at least one pair (the output shape is unknown otherwise)")
    return np.stack(thread_map(lambda ab: flow_of_pair(ab[0], ab[1], method), list(zip(firsts, seconds)), workers))


def flow_magnitude_mode(flow: np.ndarray) -> int:
    """Most frequent flow magnitude, rounded to whole pixels (the paper's footnote 1).

    Args:
        flow: (H, W, 2) float pixels.

    Returns:
        The mode in pixels; ties go to the smaller magnitude. Rounding is to nearest,
        halves to even (``numpy.rint``).
    """
    return int(flow_magnitude_modes(flow[None])[0])


def flow_magnitude_modes(flows: np.ndarray) -> np.ndarray:
    """(B,) int64 ``flow_magnitude_mode`` of each of B flows ((B, H, W, 2) float pixels)."""
    flows = np.asarray(flows)
    if flows.ndim != 4 or flows.shape[-1] != 2:
        raise ValueError(f"expected flows of shape (B, H, W, 2), got {flows.shape}")
    b = flows.shape[0]
    mag = np.rint(np.hypot(flows[..., 0], flows[..., 1])).reshape(b, -1)
    mag = np.nan_to_num(mag, nan=0.0, posinf=0.0)  # a non-finite vector votes for 0, it cannot crash bincount
    mag = mag.astype(np.int64)
    n_bins = int(mag.max(initial=0)) + 1
    counts = np.bincount((mag + n_bins * np.arange(b)[:, None]).ravel(), minlength=b * n_bins)
    return counts.reshape(b, n_bins).argmax(axis=1)


# ------------------------------------------------------------ flows shared within a run


class SharedFlows:
    """Flows between test pairs' own frames, computed once for all the estimators of a run.

    Entries are keyed by the grey frames' bytes and the method, so a pair that is rendered
    or decoded again finds its flow. They are kept until ``budget_bytes`` is reached and no
    more are added after that: estimators read a split in the same order, so keeping the
    first ones serves them, where evicting the oldest would drop each flow before its next
    use. Each entry records its cost (thread CPU and wall seconds); a read adds that cost to
    ``charged_cpu_s`` and ``charged_thread_s``. Thread-safe.
    """

    def __init__(self, budget_bytes: int):
        self.budget_bytes = int(budget_bytes)
        self.nbytes = 0
        self.hits = self.misses = 0
        self.charged_cpu_s = self.charged_thread_s = 0.0
        self._entries: dict[bytes, tuple[np.ndarray, float, float]] = {}
        self._lock = threading.Lock()

    def flow(self, a: np.ndarray, b: np.ndarray, method: str) -> np.ndarray:
        """(H, W, 2) float32 read-only flow between the grey frames ``a`` and ``b``."""
        key = _frames_key(a, b, method)
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None:
                self.hits += 1
                self.charged_cpu_s += entry[1]
                self.charged_thread_s += entry[2]
                return entry[0]
        wall0, cpu0 = time.perf_counter(), time.thread_time()
        flow = _read_only(dense_flow(a, b, method))
        cost = (time.thread_time() - cpu0, time.perf_counter() - wall0)
        with self._lock:
            self.misses += 1
            if key not in self._entries and self.nbytes + flow.nbytes <= self.budget_bytes:
                self._entries[key] = (flow, *cost)
                self.nbytes += flow.nbytes
        return flow


_shared: SharedFlows | None = None


@contextlib.contextmanager
def sharing(shared: SharedFlows | None) -> Iterator[None]:
    """``pair_flow`` reads and fills ``shared`` inside the block (None: each call computes)."""
    global _shared
    before, _shared = _shared, shared
    try:
        yield
    finally:
        _shared = before


def charged() -> tuple[float, float]:
    """(CPU s, wall s) of the shared flows read so far in this process's active ``sharing``
    block, as they cost when computed; the wall time is their thread time spread over the
    flow threads (``hmbench.threads.pool_threads``), as a batch computes them. (0, 0) outside."""
    shared = _shared
    if shared is None:
        return 0.0, 0.0
    return shared.charged_cpu_s, shared.charged_thread_s / pool_threads()


def pair_flow(first: np.ndarray, second: np.ndarray, method: str = "dis") -> np.ndarray:
    """``dense_flow`` between a pair's own two frames, read-only, shared within a run.

    For the frames as the dataset gives them, not for frames an estimator warped itself
    (those are nobody else's). The result never depends on whether it was shared.
    """
    check_method(method)
    a, b = grey(first), grey(second)
    shared = _shared
    return _read_only(dense_flow(a, b, method)) if shared is None else shared.flow(a, b, method)


def pair_flow_batch(firsts: Sequence[np.ndarray], seconds: Sequence[np.ndarray], method: str = "dis",
                    workers: int | None = None) -> np.ndarray:
    """(B, H, W, 2) float32 ``pair_flow`` for B pairs of one size, spread as ``dense_flow_batch``."""
    return _flow_batch(pair_flow, firsts, seconds, method, workers)


def _frames_key(a: np.ndarray, b: np.ndarray, method: str) -> bytes:
    h = hashlib.sha256()  # the fastest of hashlib's here (CPUs hash SHA-256 in hardware): ~25 µs a pair
    h.update(f"{method}:{a.shape}:{b.shape}".encode())
    h.update(np.ascontiguousarray(a).data)
    h.update(np.ascontiguousarray(b).data)
    return h.digest()


def _read_only(flow: np.ndarray) -> np.ndarray:
    flow.flags.writeable = False
    return flow
