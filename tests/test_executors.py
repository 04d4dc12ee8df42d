"""Executors: the same predictions on local, process and Dask; retries, lost workers, progress, errors."""

from __future__ import annotations

import json
import multiprocessing
import sys
import types

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import hmbench
from hmbench import plugins
from hmbench.cli import main
from hmbench.engine import executors, runner
from hmbench.engine.evaluation import Evaluation, RaisedPairs
from hmbench.engine.shards import Shard, ShardStore, auto_shard_size, plan_shards
from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from tests import fakes

SYNTHETIC = "lab:train_pairs=96:test_pairs=96"
FAKES = (fakes.Flaky, fakes.FailsOnPair, fakes.DiesOnce, fakes.CountingMean, fakes.Interrupts)


@pytest.fixture(autouse=True)
def fake_plugin():
    module = types.ModuleType("executor_fakes")
    module.register_estimators = hmbench.hookimpl(lambda register: [register(cls) for cls in FAKES])
    module.register_datasets = hmbench.hookimpl(lambda register: register(fakes.TinyDataset))
    plugins.register_plugin(module, "executor_fakes", "executor-fakes-dist")
    yield
    plugins.unregister_plugin("executor_fakes")


@pytest.fixture(autouse=True)
def no_leaked_processes():
    yield
    assert multiprocessing.active_children() == []


def _plan(tmp_path, name, estimators, datasets="tiny:100", protocol=None, **kw):
    registry, dataset_registry = plugins.estimator_registry(), plugins.dataset_registry()
    kw.setdefault("batch_size", 20)
    return runner.RunPlan(
        estimators=registry.select(estimators),
        datasets=[(dataset_registry.get(n), a) for n, a in runner.parse_dataset_specs(datasets)],
        protocol=protocol or Protocol(width=16, height=16), out_dir=tmp_path / name, **kw)


def _predictions(tmp_path, name):
    return pd.read_csv(tmp_path / name / "predictions.csv", dtype={"pair_id": str})


# -- the same benchmark on every executor -----------------------------------------------------

def test_local_process_and_a_dask_local_cluster_give_identical_predictions(tmp_path):
    def plan(name, **kw):
        return _plan(tmp_path, name, "zero,linreg,homography", datasets=f"synthetic:{SYNTHETIC}",
                     protocol=Protocol(), limit=96, batch_size=32, **kw)

    status, local = runner.run(plan("local"))  # one whole-split task per job, fits linreg
    assert status == "complete" and local[1].timing["fit_cache"] == "miss"
    with executors.ProcessExecutor(workers=2) as pool:
        _, process = runner.run(plan("process", shard_size=32), executor=pool)
    with executors.DaskExecutor("local", workers=2) as cluster:
        _, dask = runner.run(plan("dask", shard_size=32), executor=cluster)

    expected = _predictions(tmp_path, "local")
    assert len(expected) == 3 * 96
    for name, results in (("process", process), ("dask", dask)):
        pd.testing.assert_frame_equal(_predictions(tmp_path, name), expected, check_exact=True)
        assert [r.metrics for r in results] == [r.metrics for r in local]
        assert all(r.tasks["count"] == 3 for r in results)
        assert results[1].timing["fit_cache"] == "hit"  # fitted once; the state travelled
        assert not (tmp_path / name / "shards").exists()  # finished jobs leave only predictions.csv
    meta = json.loads((tmp_path / "dask" / "run.json").read_text())
    assert meta["executor"]["name"] == "dask" and meta["executor"]["workers"] == 2
    assert meta["datasets"]["synthetic:" + SYNTHETIC]["seekable"] is True


def test_local_shards_match_the_whole_split_and_report_tasks_done(tmp_path):
    class Recorder(runner.Reporter):
        def __init__(self):
            self.advanced, self.tasks = 0, []

        def advance(self, n):
            self.advanced += n

        def tasks_done(self, done, total):
            self.tasks.append((done, total))

    runner.run(_plan(tmp_path, "whole", "counting-mean,zero"))
    reporter = Recorder()
    _, results = runner.run(_plan(tmp_path, "sharded", "counting-mean,zero", shard_size=40), reporter)
    pd.testing.assert_frame_equal(_predictions(tmp_path, "sharded"), _predictions(tmp_path, "whole"), check_exact=True)
    assert reporter.tasks == [(1, 3), (2, 3), (3, 3)] * 2
    assert reporter.advanced == 2 * 100
    assert results[0].tasks == {**results[0].tasks, "count": 3, "shard_size": 40, "retried": 0}


# -- failures --------------------------------------------------------------------------------

def test_a_failing_task_is_retried_then_succeeds(tmp_path):
    options = {"flaky": {"marker_dir": str(tmp_path)}}
    with executors.ProcessExecutor(workers=2) as pool:
        status, results = runner.run(_plan(tmp_path, "run", "flaky", shard_size=20, estimator_options=options),
                                     executor=pool)
    assert status == "complete"
    assert results[0].tasks["retried"] == 5  # every shard (one batch each) failed once
    assert np.all(_predictions(tmp_path, "run").prediction_deg_s == 2.0)


def test_a_task_failing_every_try_fails_its_job_only_and_keeps_finished_shards(tmp_path):
    status, results = runner.run(_plan(tmp_path, "run", "fails-on-pair,zero", shard_size=20, retries=1))
    assert status == "failed"
    failed, ok = results
    assert failed.status == "failed" and failed.error == "InvalidPredictions: fails-on-pair returned 21 speeds " \
                                                              "for a batch of 20 pairs"
    assert failed.tasks["failed_shard"] == [40, 60] and failed.tasks["attempts"] == 2
    kept = sorted(p.name for p in (tmp_path / "run" / "shards").rglob("*.npz"))
    assert kept == ["000000000-000000020.npz", "000000020-000000040.npz",  # the retry ran after the others
                    "000000060-000000080.npz", "000000080-000000100.npz"]
    assert ok.status == "ok" and ok.metrics["n"] == 100
    saved = json.loads((tmp_path / "run" / "run.json").read_text())
    assert [r["status"] for r in saved["results"]] == ["failed", "ok"]
    assert saved["executor"]["retries"] == 1


def test_local_retries_nothing_by_default_as_before(tmp_path):
    _, results = runner.run(_plan(tmp_path, "run", "flaky", estimator_options={"flaky": {"marker_dir": str(tmp_path)}}))
    assert results[0].status == "failed" and results[0].tasks["attempts"] == 1


def test_a_lost_process_worker_loses_nothing_and_its_shard_is_retried(tmp_path):
    options = {"dies-once": {"marker_dir": str(tmp_path)}}
    with executors.ProcessExecutor(workers=2) as pool:
        status, results = runner.run(_plan(tmp_path, "run", "dies-once", shard_size=20, estimator_options=options),
                                     executor=pool)
    assert status == "complete", results[0].error
    assert results[0].tasks["retried"] >= 1
    predictions = _predictions(tmp_path, "run")
    assert len(predictions) == 100 and np.all(predictions.prediction_deg_s == 4.0)


def test_a_lost_dask_worker_is_replaced_and_the_run_completes(tmp_path):
    options = {"dies-once": {"marker_dir": str(tmp_path)}}
    with executors.DaskExecutor("local", workers=2) as cluster:
        status, results = runner.run(_plan(tmp_path, "run", "dies-once", shard_size=20, estimator_options=options),
                                     executor=cluster)
    assert status == "complete", results[0].error
    assert len(_predictions(tmp_path, "run")) == 100


def test_an_interrupt_on_a_worker_stops_the_run_and_keeps_what_finished(tmp_path):
    with executors.ProcessExecutor(workers=2) as pool:
        status, results = runner.run(_plan(tmp_path, "run", "zero,interrupts,counting-mean", shard_size=20),
                                     executor=pool)
    assert status == "interrupted"
    assert [r.status for r in results] == ["ok", "interrupted"]
    assert set(_predictions(tmp_path, "run").estimator) == {"zero"}


def test_run_tasks_retries_a_bounded_number_of_times_and_cancels_the_rest():
    calls = []

    def boom(i):
        calls.append(i)
        raise ValueError(f"no {i}")

    outcomes = list(executors.run_tasks(executors.LocalExecutor(), [(i, boom, (i,)) for i in range(2)], retries=2))
    assert [(o.key, o.ok, o.error, o.attempts) for o in outcomes] == [(0, False, "ValueError: no 0", 3),
                                                                       (1, False, "ValueError: no 1", 3)]
    assert sorted(calls) == [0, 0, 0, 1, 1, 1]
    calls.clear()
    stream = executors.run_tasks(executors.LocalExecutor(), [(i, calls.append, (i,)) for i in range(5)], retries=0)
    next(stream)
    stream.close()  # the consumer stopped: nothing else runs
    assert calls == [0]


# -- shards ----------------------------------------------------------------------------------

def test_shards_are_whole_batches_and_cover_the_split():
    assert plan_shards(100, 40) == [Shard(0, 40), Shard(40, 80), Shard(80, 100)]
    assert plan_shards(None, 40) == [Shard(0, None)] and plan_shards(30, None) == [Shard(0, 30)]
    assert auto_shard_size(8797, 64, 2) == 1152 and auto_shard_size(10, 64, 8) == 64


def test_a_shard_file_reads_back_exactly(tmp_path):
    ev = Evaluation(pair_ids=["a/1", "a/2"], dt_s=np.array([0.1, 0.1]), truth_deg_s=np.array([1 / 3, 2.0]),
                    prediction_deg_s=np.array([np.nan, 1e-300]), truth_omega_rad_s=np.eye(3)[:2],
                    prediction_omega_rad_s=None, batch_wall_s=[0.5], batch_cpu_s=[0.25], batch_sizes=[2])
    ev.raised = RaisedPairs(1, "FloatingPointError: singular", "a/1", "Traceback ...")
    store = ShardStore(tmp_path)
    job_dir = store.job_dir("x", "synthetic:lab")
    identity = {"estimator": {"name": "x", "version": "1", "config": {}}, "dataset": "f00d", "shard_size": 2}
    back = store.read(store.write(job_dir, Shard(0, 2), ev, identity))
    assert back.pair_ids == ev.pair_ids and back.batch_sizes == [2] and back.prediction_omega_rad_s is None
    assert back.raised == ev.raised
    for name in ("dt_s", "truth_deg_s", "prediction_deg_s", "truth_omega_rad_s"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ev, name))
    # What a resumed job keeps: its own finished shards, and none of another version's.
    assert list(store.finished(job_dir, [Shard(0, 2), Shard(2, 4)], identity)) == [Shard(0, 2)]
    changed = {**identity, "estimator": {**identity["estimator"], "version": "2"}}
    assert store.finished(job_dir, [Shard(0, 2)], changed) == {}


# -- errors a user can make ------------------------------------------------------------------

@pytest.mark.parametrize("args,needle", [
    (("nope",), "--executor 'nope' is not one of local, process, dask"),
    (("process", 0), "--workers 0"),
    (("local", 2), "--workers is for --executor process or dask"),
    (("process", None, "local"), "--scheduler is for --executor dask"),
    (("dask",), "--executor dask needs --scheduler"),
])
def test_bad_executor_options_name_the_option(args, needle):
    with pytest.raises(HmbenchError, match="^" + needle.replace("(", r"\(")) as info:
        executors.create(*args)
    assert info.value.hint


def test_dask_not_installed_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(HmbenchError, match="needs dask.distributed") as info:
        executors.create("dask", scheduler="local")
    assert "pip install 'hmbench[dask]'" in info.value.hint


def test_an_unreachable_scheduler_is_one_clear_error(monkeypatch):
    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(HmbenchError, match="--scheduler tcp://127.0.0.1:9: cannot reach a Dask scheduler") as info:
        executors.create("dask", scheduler="tcp://127.0.0.1:9")
    assert "--scheduler local" in info.value.hint


def test_a_shard_size_must_be_whole_batches(tmp_path):
    with pytest.raises(HmbenchError, match="--shard-size 50 is not a multiple of --batch-size 20") as info:
        runner.run(_plan(tmp_path, "run", "zero", shard_size=50))
    assert "--shard-size 60" in info.value.hint
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("args,needle", [
    (["--executor", "threads"], "Invalid value for '--executor'"),
    (["--executor", "process", "--workers", "0"], "Invalid value for '--workers'"),
    (["--executor", "dask"], "--executor dask needs --scheduler"),
])
def test_the_command_line_refuses_bad_executor_options_with_exit_code_2(tmp_path, args, needle):
    result = CliRunner().invoke(main, ["run", "-e", "zero", "--limit", "5", "--out", str(tmp_path / "r"), *args])
    assert result.exit_code == 2, result.output
    assert needle in result.output and "Traceback" not in result.output
