"""Harness overhead: the runner's evaluate() against a bare loop over the same batches.

Target on the 2-core reference machine: overhead <= 5% of a 1 ms/pair estimator.
"""

import time

import numpy as np

import hmbench
from hmbench.engine import runner
from hmbench.protocol import Protocol
from tests.fakes import TinyDataset

MS_PER_PAIR = 1.0
BATCH = 64


class BusyOneMillisecond(hmbench.Estimator):
    """Spins for 1 ms per pair: a stand-in for a real estimator's cost."""

    name = "busy-1ms"

    def estimate(self, pair):
        end = time.perf_counter() + MS_PER_PAIR / 1e3
        while time.perf_counter() < end:
            pass
        return 1.0


def _pairs():
    return list(TinyDataset("256").pairs("test", Protocol()))


def _bare_loop(estimator, pairs):
    for i in range(0, len(pairs), BATCH):
        estimator.estimate_batch(pairs[i:i + BATCH])


def _best_of(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def test_harness_overhead(benchmark):
    pairs = _pairs()
    estimator = BusyOneMillisecond()
    ev = benchmark(runner.evaluate, estimator, pairs, BATCH)
    assert ev.n == len(pairs) and np.all(ev.prediction_deg_s == 1.0)
    if benchmark.enabled:
        bare_s = _best_of(lambda: _bare_loop(estimator, pairs))
        harness_s = _best_of(lambda: runner.evaluate(estimator, pairs, BATCH))
        overhead = harness_s / bare_s - 1.0
        benchmark.extra_info["overhead_fraction"] = overhead
        assert overhead <= 0.05, f"harness overhead {overhead:.1%} of a 1 ms estimator"
