"""The runner: blind pairs, failure isolation, interruption, caching, needs."""

import contextlib
import json
import types

import numpy as np
import pandas as pd
import pytest

import hmbench
from hmbench import plugins
from hmbench.engine import runner
from hmbench.protocol import Protocol
from tests import fakes

FAKE_ESTIMATORS = (fakes.Oracle, fakes.Broken, fakes.Garbage, fakes.Abstains, fakes.Interrupts,
                   fakes.CountingMean, fakes.NeedsDepth, fakes.RaisesOnSome)


@pytest.fixture(autouse=True)
def fake_plugin():
    module = types.ModuleType("fake_plugin")

    def register_estimators(register):
        for cls in FAKE_ESTIMATORS:
            register(cls)

    def register_datasets(register):
        register(fakes.TinyDataset)

    module.register_estimators = hmbench.hookimpl(register_estimators)
    module.register_datasets = hmbench.hookimpl(register_datasets)
    plugins.register_plugin(module, "fake_plugin", "fake-dist")
    yield
    plugins.unregister_plugin("fake_plugin")


def _plan(tmp_path, estimators, datasets="tiny", **kw):
    registry = plugins.estimator_registry()
    dataset_registry = plugins.dataset_registry()
    return runner.RunPlan(
        estimators=registry.select(estimators),
        datasets=[(dataset_registry.get(n), a) for n, a in runner.parse_dataset_specs(datasets)],
        protocol=Protocol(width=16, height=16), out_dir=tmp_path / "run", **kw)


@contextlib.contextmanager
def _dataset_plugin(dataset_cls):
    """A throw-away plugin registering one dataset class, for the duration of a block."""
    module = types.ModuleType(f"{dataset_cls.name}_plugin")
    module.register_datasets = hmbench.hookimpl(lambda register: register(dataset_cls))
    plugins.register_plugin(module, module.__name__)
    try:
        yield
    finally:
        plugins.unregister_plugin(module.__name__)


def _run_json(tmp_path):
    return json.loads((tmp_path / "run" / "run.json").read_text())


def test_estimators_never_see_ground_truth(tmp_path):
    status, results = runner.run(_plan(tmp_path, "oracle"))
    assert status == "complete"
    assert results[0].status == "ok", results[0]


def test_one_broken_estimator_does_not_stop_the_others(tmp_path):
    status, results = runner.run(_plan(tmp_path, "broken,garbage,oracle"))
    by_name = {r.estimator: r for r in results}
    assert status == "failed"
    assert by_name["broken"].status == "failed" and "deliberately broken" in by_name["broken"].error
    assert by_name["garbage"].status == "failed" and "41 speeds for a batch of 40" in by_name["garbage"].error
    assert by_name["oracle"].status == "ok"
    saved = _run_json(tmp_path)
    assert saved["status"] == "failed"
    assert [r["status"] for r in saved["results"]] == ["failed", "failed", "ok"]


@pytest.mark.parametrize("executor", ["local", "process"])
def test_pairs_that_raise_become_nan_and_are_counted_without_failing_the_job(tmp_path, executor):
    """A batch that raises is estimated pair by pair: only the pairs that raise alone are lost."""
    plan = _plan(tmp_path, "raises-on-some", "tiny:100", executor=executor, batch_size=20,
                 **({} if executor == "local" else {"workers": 2, "shard_size": 40}))
    status, (result,) = runner.run(plan)
    assert status == "complete" and result.status == "ok"
    assert result.raised_pairs == {"count": 10, "first_error": "FloatingPointError: singular system",
                                      "first_pair_id": "test/0003"}
    predictions = pd.read_csv(tmp_path / "run" / "predictions.csv", dtype={"pair_id": str})
    raised = predictions.pair_id.str.endswith("3")
    assert predictions[raised].prediction_deg_s.isna().all()
    assert (predictions[~raised].prediction_deg_s == 1.0).all()  # the rest of each batch kept its answers
    assert result.metrics["coverage"] == pytest.approx(0.9)
    assert _run_json(tmp_path)["results"][0]["raised_pairs"]["count"] == 10
    from hmbench.results import leaderboard

    board = leaderboard.markdown_report(_run_json(tmp_path))
    assert "raises-on-some ‡" in board and "10 pair(s) raised" in board and "test/0003" in board


def test_a_job_fails_when_every_pair_raises(tmp_path):
    status, (result,) = runner.run(_plan(tmp_path, "raises-on-some", "tiny:100", estimator_options={
        "raises-on-some": {"digit": ""}}))  # every id ends in ""
    assert status == "failed" and result.status == "failed"
    assert result.error == "FloatingPointError: singular system" and "Traceback" in result.traceback
    assert result.raised_pairs["count"] == 100


def test_nan_is_scored_as_zero_and_counted_in_coverage(tmp_path):
    _, results = runner.run(_plan(tmp_path, "abstains,zero"))
    abstains, zero = results
    assert abstains.metrics["coverage"] == 0.0
    assert zero.metrics["coverage"] == 1.0
    assert abstains.wme_deg == pytest.approx(zero.wme_deg)
    predictions = pd.read_csv(tmp_path / "run" / "predictions.csv")
    assert len(predictions[predictions.estimator == "abstains"]) == 40  # never dropped


def test_an_interrupt_keeps_what_finished(tmp_path):
    status, results = runner.run(_plan(tmp_path, "oracle,interrupts,zero"))
    assert status == "interrupted"
    saved = _run_json(tmp_path)
    assert saved["status"] == "interrupted"
    assert [r["status"] for r in saved["results"]] == ["ok", "interrupted"]
    predictions = pd.read_csv(tmp_path / "run" / "predictions.csv")
    assert set(predictions.estimator) == {"oracle"}


def test_fitted_state_is_cached_by_dataset_fingerprint(tmp_path):
    fakes.CountingMean.fits = 0
    runner.run(_plan(tmp_path, "counting-mean"))
    _, results = runner.run(_plan(tmp_path, "counting-mean"))
    assert fakes.CountingMean.fits == 1
    assert results[0].timing["fit_cache"] == "hit"
    runner.run(_plan(tmp_path, "counting-mean", datasets="tiny:30"))
    assert fakes.CountingMean.fits == 2


def test_an_estimator_whose_needs_are_unmet_is_skipped_with_the_reason(tmp_path):
    status, results = runner.run(_plan(tmp_path, "needs-depth"))
    assert status == "complete"
    assert results[0].status == "skipped" and "depth" in results[0].error


def test_results_record_truth_predictions_and_timing(tmp_path):
    _, results = runner.run(_plan(tmp_path, "zero", seed=3))
    saved = _run_json(tmp_path)
    assert saved["seed"] == 3
    assert saved["datasets"]["tiny"]["fingerprint"] == fakes.TinyDataset().fingerprint()
    job = saved["results"][0]
    assert {"wme_deg", "per_bin", "timing", "metrics"} <= set(job)
    assert len(job["per_bin"]) == 10
    assert job["timing"]["pairs_per_s"] > 0
    predictions = pd.read_csv(tmp_path / "run" / "predictions.csv")
    expected = {"estimator", "dataset", "split", "pair_id", "dt_s", "truth_deg_s", "prediction_deg_s"}
    assert expected <= set(predictions.columns)
    assert np.all(predictions.prediction_deg_s == 0.0)
    assert predictions.pair_id.is_unique


def test_a_dataset_that_fails_to_open_is_refused_before_anything_is_written(tmp_path):
    class Unopenable(hmbench.Dataset):
        name = "unopenable"

        def __init__(self, arg=None):
            raise hmbench.HmbenchError("no such recording", hint="give a recording directory")

    with _dataset_plugin(Unopenable), pytest.raises(hmbench.HmbenchError) as info:
        runner.run(_plan(tmp_path, "zero", datasets="tiny,unopenable"))
    assert str(info.value) == "--datasets unopenable: no such recording"
    assert info.value.hint == "give a recording directory"
    assert not (tmp_path / "run").exists()


def test_a_dataset_whose_check_fails_is_refused_and_one_that_passes_is_opened_once(tmp_path):
    opened = []

    class Checked(fakes.TinyDataset):
        name = "checked"

        def __init__(self, arg=None):
            super().__init__(arg)
            opened.append(arg)

        def check(self, protocol):
            if self.arg == "bad":
                raise hmbench.HmbenchError("frame 0 of clip.mp4 cannot be decoded", hint="re-encode it")

    with _dataset_plugin(Checked):
        with pytest.raises(hmbench.HmbenchError, match="--datasets checked:bad: frame 0 of clip.mp4"):
            runner.run(_plan(tmp_path, "zero", datasets="checked:30,checked:bad"))
        assert not (tmp_path / "run").exists()
        opened.clear()
        status, _ = runner.run(_plan(tmp_path, "zero,oracle", datasets="checked:30"))
    assert status == "complete" and opened == ["30"]  # the preflight's dataset is the run's


def test_a_dataset_that_fails_while_running_fails_its_jobs_only(tmp_path):
    class BreaksHalfway(fakes.TinyDataset):
        name = "breaks-halfway"

        def pairs(self, split, protocol, limit=None):
            for i, pair in enumerate(super().pairs(split, protocol, limit)):
                if i == 10:
                    raise hmbench.HmbenchError("frame 10 is damaged")
                yield pair

    with _dataset_plugin(BreaksHalfway):
        status, results = runner.run(_plan(tmp_path, "zero", datasets="breaks-halfway,tiny"))
    assert status == "failed"
    assert [r.status for r in results] == ["failed", "ok"]
    assert "frame 10 is damaged" in results[0].error
    assert results[0].retryable is False  # the data is bad: running it again would fail the same way


def test_dataset_specs_parse_name_and_argument():
    assert runner.parse_dataset_specs("synthetic,recording:/data/a:b") == [
        ("synthetic", None), ("recording", "/data/a:b")]


def test_an_unreadable_cache_entry_is_refitted(tmp_path):
    fakes.CountingMean.fits = 0
    _, first = runner.run(_plan(tmp_path, "counting-mean"))
    from hmbench import cache

    (cache.fitted_dir("counting-mean", first[0].timing["fit_key"]) / "state.json").write_text("{broken")
    _, second = runner.run(_plan(tmp_path, "counting-mean"))
    assert fakes.CountingMean.fits == 2
    assert second[0].status == "ok" and second[0].timing["fit_cache"] == "miss"


class _TestOnly(fakes.TinyDataset):
    name = "test-only"
    splits = ("test",)


def test_a_trainable_estimator_is_skipped_on_a_dataset_without_a_train_split(tmp_path):
    with _dataset_plugin(_TestOnly):
        status, results = runner.run(_plan(tmp_path, "counting-mean,zero", datasets="test-only"))
    assert status == "complete"
    assert results[0].status == "skipped" and "no train split" in results[0].error
    assert results[1].status == "ok"


class _CountingTiny(fakes.TinyDataset):
    name = "counting-tiny"
    test_passes = 0

    def pairs(self, split, protocol, limit=None):
        if split == "test":
            type(self).test_passes += 1
        return super().pairs(split, protocol, limit)


def test_the_test_split_is_streamed_once_when_it_fits_the_pair_cache(tmp_path):
    _CountingTiny.test_passes = 0
    with _dataset_plugin(_CountingTiny):
        _, cached = runner.run(_plan(tmp_path, "zero,oracle,abstains", datasets="counting-tiny"))
        assert _CountingTiny.test_passes == 1
        _, streamed = runner.run(_plan(tmp_path, "zero,oracle,abstains", datasets="counting-tiny", pair_cache_mb=0))
        assert _CountingTiny.test_passes == 4
    assert [r.wme_deg for r in cached] == [r.wme_deg for r in streamed]


def test_a_pass_that_failed_halfway_is_not_replayed(tmp_path):
    _CountingTiny.test_passes = 0
    with _dataset_plugin(_CountingTiny):
        # 200 pairs: garbage fails its job in the first batch of 64, before the stream has ended.
        _, results = runner.run(_plan(tmp_path, "garbage,zero,oracle", datasets="counting-tiny:200"))
    assert _CountingTiny.test_passes == 2  # garbage stopped the first pass; zero's pass is replayed to oracle
    assert [r.status for r in results] == ["failed", "ok", "ok"]
    assert results[1].metrics["n"] == results[2].metrics["n"] == 200


def test_a_job_records_its_plugins_version_and_every_option_with_defaults_applied(tmp_path):
    _, (builtin, fake) = runner.run(_plan(tmp_path, "zero,raises-on-some", estimator_options={
        "raises-on-some": {"digit": "7"}}))
    assert builtin.plugin == "hmbench" and builtin.plugin_version == hmbench.__version__
    assert fake.plugin == "fake-dist" and fake.plugin_version is None  # registered by hand, not installed
    info = _run_json(tmp_path)["results"][1]["estimator_info"]
    assert info["config"] == {"digit": "7"} and info["resolved_config"] == {"digit": "7"}
    from hmbench_estimators.kornia_rotation import DEFAULTS, KorniaRotationEstimator

    resolved = KorniaRotationEstimator(grid_step_px=8).resolved_config()
    assert set(resolved) == set(DEFAULTS) and resolved["grid_step_px"] == 8


def test_train_on_fits_learned_estimators_once_on_another_dataset_and_scores_them_everywhere(tmp_path):
    fakes.CountingMean.fits = 0
    tiny = plugins.dataset_registry().get("tiny")
    with _dataset_plugin(_TestOnly):
        plan = _plan(tmp_path, "counting-mean,zero", datasets="test-only,tiny:30", train_on=(tiny, "40"))
        status, (on_test_only, zero, on_tiny, _) = runner.run(plan)
    assert status == "complete" and fakes.CountingMean.fits == 1  # one training, reused for both datasets
    assert on_test_only.status == "ok" and on_test_only.trained_on == "tiny:40" and zero.trained_on is None
    assert on_tiny.timing["fit_cache"] == "hit" and on_tiny.timing["fit_key"] == on_test_only.timing["fit_key"]
    saved = _run_json(tmp_path)
    assert saved["train_on"] == {"label": "tiny:40", "fingerprint": fakes.TinyDataset("40").fingerprint()}
    from hmbench.results import leaderboard

    assert "Trained on tiny:40's train split (`--train-on`), not on test-only's: `counting-mean`." in \
        leaderboard.markdown_report(saved)


def test_train_on_a_dataset_without_a_train_split_is_refused_before_anything_runs(tmp_path):
    with _dataset_plugin(_TestOnly):
        plan = _plan(tmp_path, "counting-mean", train_on=(plugins.dataset_registry().get("test-only"), None))
        with pytest.raises(hmbench.HmbenchError, match="--train-on test-only has no train split"):
            runner.run(plan)
    assert not (tmp_path / "run").exists()
