"""Speed-up of ``--executor process`` and ``dask`` over ``local`` for a CPU-bound estimator.

``CpuBound`` does a fixed amount of pure-Python arithmetic per pair (it holds the GIL, so
only processes run it in parallel), on tiny frames so that producing pairs costs nothing
next to it. Each benchmark times a whole ``runner.run`` (planning, tasks, scoring, run
files) on an executor already started, and a local run before each timed round (so both
see the same load); ``extra_info`` has ``speedup_over_local`` (best local run / best run
on this executor), the worker count, the load average and the executor's start-up time,
which a real run pays once. With 2 workers on the 2-core
reference machine the ideal is 2x; other engineers' jobs share those cores, so no speed-up
is asserted, and ``bare_process_speedup`` says what the cores allowed at that moment: the
same arithmetic in 2 bare processes against this one. With ``--benchmark-disable`` each runs once on a few pairs, as a check that
the executors agree.
"""

from __future__ import annotations

import os
import time
import types

import numpy as np
import pytest

import hmbench
from hmbench import plugins
from hmbench.engine import executors, runner
from hmbench.protocol import Protocol
from tests.fakes import TinyDataset

PAIRS, QUICK_PAIRS = 384, 32
LOOP = 60_000  # about 3 ms of arithmetic per pair on the reference machine
BATCH = 16
WORKERS = 2
ROUNDS = 5


class CpuBound(hmbench.Estimator):
    """Pure-Python arithmetic per pair: CPU-bound and GIL-bound."""

    name = "cpu-bound"

    def estimate(self, pair):
        total = 0
        for i in range(LOOP):
            total += i * i % 7
        return float(total % 5)


@pytest.fixture(autouse=True)
def plugin():
    module = types.ModuleType("bench_executor_plugin")
    module.register_estimators = hmbench.hookimpl(lambda register: register(CpuBound))
    module.register_datasets = hmbench.hookimpl(lambda register: register(TinyDataset))
    plugins.register_plugin(module, "bench_executor_plugin", "bench-executor-dist")
    yield
    plugins.unregister_plugin("bench_executor_plugin")


def _plan(out_dir, pairs):
    return runner.RunPlan(estimators=plugins.estimator_registry().select("cpu-bound"),
                          datasets=[(plugins.dataset_registry().get("tiny"), str(pairs))],
                          protocol=Protocol(width=16, height=16), out_dir=out_dir, batch_size=BATCH)


def _start(name):
    if name == "local":
        return executors.LocalExecutor()
    if name == "process":
        return executors.ProcessExecutor(workers=WORKERS)
    return executors.DaskExecutor("local", workers=WORKERS)


def _spin(_=None):
    return CpuBound().estimate(None)


def _bare_parallel_speedup(pairs):
    """The same work in this process and in WORKERS bare processes: what the shared cores allow now."""
    import concurrent.futures
    import multiprocessing

    t0 = time.perf_counter()
    for _ in range(pairs):
        _spin()
    serial_s = time.perf_counter() - t0
    with concurrent.futures.ProcessPoolExecutor(WORKERS, mp_context=multiprocessing.get_context("spawn")) as pool:
        list(pool.map(_spin, range(WORKERS)))  # started and warm
        t0 = time.perf_counter()
        list(pool.map(_spin, range(pairs), chunksize=pairs // (4 * WORKERS)))
        return serial_s / (time.perf_counter() - t0)


@pytest.mark.parametrize("name", ["local", "process", "dask"])
def test_bench_executor_speedup(benchmark, tmp_path, name):
    pairs = PAIRS if benchmark.enabled else QUICK_PAIRS
    plan = _plan(tmp_path / name, pairs)
    baseline = _plan(tmp_path / "local-baseline", pairs)
    local_s: list[float] = []

    def time_local():  # before every timed round, so both see the same load on the shared cores
        t0 = time.perf_counter()
        runner.run(baseline, executor=executors.LocalExecutor())
        local_s.append(time.perf_counter() - t0)

    t0 = time.perf_counter()
    with _start(name) as executor:
        startup_s = time.perf_counter() - t0
        if benchmark.enabled and name != "local":  # warm the workers (imports, first task)
            runner.run(plan, executor=executor)
        status, results = benchmark.pedantic(
            runner.run, args=(plan,), kwargs={"executor": executor}, iterations=1,
            rounds=ROUNDS if benchmark.enabled else 1, setup=time_local if benchmark.enabled else None)
    assert status == "complete" and results[0].metrics["n"] == pairs
    if not benchmark.enabled:
        return
    best_s = benchmark.stats.stats.min
    benchmark.extra_info.update(
        executor=name, workers=executor.workers, pairs=pairs, tasks=results[0].tasks["count"],
        startup_s=round(startup_s, 2), local_s=round(min(local_s), 3), run_s=round(best_s, 3),
        speedup_over_local=round(min(local_s) / best_s, 2), pairs_per_s=round(pairs / best_s, 1),
        load_average_1min=round(os.getloadavg()[0], 2),
        bare_process_speedup=round(_bare_parallel_speedup(pairs), 2))
    expected = np.full(pairs, float(sum(i * i % 7 for i in range(LOOP)) % 5))
    assert np.array_equal(
        np.loadtxt(tmp_path / name / "predictions.csv", delimiter=",", skiprows=1, usecols=6), expected)
