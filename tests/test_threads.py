"""hmbench's thread pool: order, nesting, and OpenCV's own threads while it works."""

import threading

import cv2
import pytest

from hmbench import threads


def test_thread_map_keeps_order_and_runs_nested_calls_inline():
    items = list(range(37))
    assert threads.thread_map(lambda x: x * x, items, workers=3) == [x * x for x in items]
    assert threads.thread_map(lambda x: x, [], workers=2) == []
    names = threads.thread_map(lambda _: threads.thread_map(lambda __: threading.current_thread().name, [0, 1]),
                               [0, 1], workers=2)
    assert all(n[0] == n[1] for n in names)  # the inner call did not fan out again
    assert 1 <= threads.pool_threads() <= threads.MAX_POOL_THREADS


def test_thread_map_turns_opencv_threads_off_while_the_pool_works_and_restores_them():
    before = cv2.getNumThreads()
    try:
        cv2.setNumThreads(3)
        inside = threads.thread_map(lambda _: cv2.getNumThreads(), list(range(4)), workers=2)
        assert inside == [1, 1, 1, 1]  # OpenCV's workers would spin on the pool's cores
        assert cv2.getNumThreads() == 3
        with pytest.raises(ZeroDivisionError):
            threads.thread_map(lambda x: 1 // x, [1, 0], workers=2)
        assert cv2.getNumThreads() == 3  # restored after a failure too
    finally:
        cv2.setNumThreads(before)
