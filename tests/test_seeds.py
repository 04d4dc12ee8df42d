"""Several training seeds (--seeds): a job per seed, their mean and spread on the board, seed ensembles, resume."""

from __future__ import annotations

import dataclasses
import io
import json
import statistics

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from rich.console import Console

from hmbench import cache, plugins, results
from hmbench.cli import main
from hmbench.engine import costs, fitting, preflight, runner, seeds
from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench.results import board, exports, leaderboard, terminal
from tests import fakes

PROTOCOL = Protocol(width=16, height=16)
FAKES = (fakes.SeededMean, fakes.CountingMean, fakes.FailsSeedOnce, fakes.MeetsOtherSeeds)
DATASET = "tiny:60"


@pytest.fixture(autouse=True)
def fake_plugin():
    with fakes.registered("seed_fakes", FAKES):
        fakes.SeededMean.fits = fakes.CountingMean.fits = 0
        yield


def _plan(tmp_path, estimators="seeded-mean,zero", name="run", seed_list=(0, 1, 2), ensemble=True, **kw):
    registry, datasets = plugins.estimator_registry(), plugins.dataset_registry()
    options = kw.pop("estimator_options", {})
    return runner.RunPlan(estimators=registry.select(estimators),
                          datasets=[(datasets.get(n), a) for n, a in runner.parse_dataset_specs(DATASET)],
                          protocol=PROTOCOL, out_dir=tmp_path / name, batch_size=20, seed=seed_list[0],
                          seeds=tuple(seed_list), ensemble=ensemble,
                          estimator_options={"*": {"seed": seed_list[0]}, **options}, **kw)


def _jobs(meta):
    return {results.JobResult.from_json(j).label: j for j in meta["results"]}


# -- the jobs and what run.json records --------------------------------------------------------

def test_each_seed_of_a_learned_estimator_is_its_own_job_and_training_and_the_others_run_once(tmp_path):
    status, done = runner.run(_plan(tmp_path))
    assert status == "complete"
    meta = results.read_meta(tmp_path / "run")
    assert meta["seeds"] == [0, 1, 2] and meta["ensemble"] is True and meta["seed"] == 0
    assert meta["schema_version"] == results.SCHEMA_VERSION == 2  # an hmbench that reads 1 refuses, not misreads
    jobs = _jobs(meta)
    assert list(jobs) == ["seeded-mean (seed 0)", "seeded-mean (seed 1)", "seeded-mean (seed 2)",
                          "seeded-mean (median of 3 seeds)", "zero"]
    assert [jobs[f"seeded-mean (seed {s})"]["seed"] for s in range(3)] == [0, 1, 2]
    assert "seed" not in jobs["zero"] and "ensemble" not in jobs["zero"]  # it does not train: once
    assert fakes.SeededMean.fits == 3
    keys = {jobs[f"seeded-mean (seed {s})"]["timing"]["fit_key"] for s in range(3)}
    assert len(keys) == 3 and all(cache.fitted_dir("seeded-mean", k).is_dir() for k in keys)
    predictions = pd.read_csv(tmp_path / "run" / "predictions.csv")
    assert predictions.groupby("estimator").size().to_dict() == {label: 60 for label in jobs}
    speeds = {tuple(rows["prediction_deg_s"]) for name, rows in predictions.groupby("estimator") if "seed " in name}
    assert len(speeds) == 3  # three models, not one scored thrice

    runner.run(_plan(tmp_path, name="again"))  # the same seeds: every training from the cache
    assert fakes.SeededMean.fits == 3
    again = _jobs(results.read_meta(tmp_path / "again"))
    assert [again[f"seeded-mean (seed {s})"]["timing"]["fit_cache"] for s in range(3)] == ["hit"] * 3


def test_a_seed_group_scores_the_mean_over_its_seeds(tmp_path):
    runner.run(_plan(tmp_path))
    meta = results.read_meta(tmp_path / "run")
    jobs = _jobs(meta)
    (group,) = meta["seed_groups"]
    assert group["name"] == "seeded-mean (mean of 3 seeds)" and group["seeds"] == [0, 1, 2]
    assert group["jobs"] == [f"seeded-mean (seed {s})" for s in range(3)]
    seed_metrics = [jobs[label]["metrics"] for label in group["jobs"]]
    for key in ("wme_deg", "mae_deg"):
        assert group["metrics"][key] == pytest.approx(np.mean([m[key] for m in seed_metrics]), rel=1e-12)
    for i, b in enumerate(group["metrics"]["per_bin"]):
        if b["count"]:
            assert b["mae_deg"] == pytest.approx(np.mean([m["per_bin"][i]["mae_deg"] for m in seed_metrics]))
    lo, hi = group["metrics"]["wme_ci95_deg"]
    assert lo < group["metrics"]["wme_deg"] < hi


def test_the_ensemble_predicts_the_median_of_its_seeds_pair_by_pair_and_trains_nothing(tmp_path):
    runner.run(_plan(tmp_path))
    table = pd.read_csv(tmp_path / "run" / "predictions.csv")
    by_job = {name: rows.reset_index(drop=True) for name, rows in table.groupby("estimator")}
    ensemble = by_job["seeded-mean (median of 3 seeds)"]
    seeds_rows = [by_job[f"seeded-mean (seed {s})"] for s in range(3)]
    for column in ("prediction_deg_s", "pred_wx_rad_s", "pred_wy_rad_s", "pred_wz_rad_s"):
        expected = np.median(np.stack([rows[column].to_numpy() for rows in seeds_rows]), axis=0)
        np.testing.assert_array_equal(ensemble[column].to_numpy(), expected)  # a median of three is one of them
    assert (ensemble["pair_id"] == seeds_rows[0]["pair_id"]).all()
    job = _jobs(results.read_meta(tmp_path / "run"))["seeded-mean (median of 3 seeds)"]
    assert job["ensemble"]["seeds"] == [0, 1, 2] and "median" in job["ensemble"]["speed"]
    assert job["timing"]["fit_s"] == 0.0 and "fit_key" not in job["timing"]
    assert job["metrics"]["axis"]["direction_pairs"] > 0  # its angular velocity is scored as any job's
    assert fakes.SeededMean.fits == 3


def test_a_one_seed_run_records_what_it_always_did_and_its_paired_comparisons(tmp_path):
    plan = dataclasses.replace(_plan(tmp_path, seed_list=(0,), ensemble=False), seeds=())
    runner.run(plan)
    meta = results.read_meta(tmp_path / "run")
    assert "seeds" not in meta and "seed_groups" not in meta and "ensemble" not in meta
    assert meta["schema_version"] == 1
    assert list(_jobs(meta)) == ["seeded-mean", "zero"]
    assert not any("seed" in j or "ensemble" in j for j in meta["results"])
    (comparison,) = meta["comparisons"]
    assert {comparison["a"], comparison["b"]} == {"seeded-mean", "zero"}


# -- the leaderboard ------------------------------------------------------------------------------

def _board(tmp_path, **kw):
    return board.build([(None, results.read_meta(tmp_path / "run"))], DATASET, **kw)


def test_the_board_shows_one_row_per_estimator_with_the_seeds_spread_and_each_seed_below(tmp_path):
    runner.run(_plan(tmp_path))
    meta = results.read_meta(tmp_path / "run")
    jobs = _jobs(meta)
    built = _board(tmp_path)
    names = [r.name for r in built.rows]
    assert sorted(names) == ["seeded-mean (mean of 3 seeds)", "seeded-mean (median of 3 seeds)", "zero"]
    (group,) = [r for r in built.rows if r.members]
    wmes = [jobs[f"seeded-mean (seed {s})"]["wme_deg"] for s in range(3)]
    assert group.spread("wme") == pytest.approx((statistics.stdev(wmes), min(wmes), max(wmes)))

    text = leaderboard.markdown_report(meta)
    header = next(line for line in text.splitlines() if line.startswith("| Estimator | 0-"))
    assert "| vs next |" in header and "| WME spread | MAE spread |" in header
    row = next(line for line in text.splitlines() if line.startswith("| seeded-mean (mean of 3 seeds) |"))
    assert f"± {statistics.stdev(wmes):.1f} ({min(wmes):.1f}–{max(wmes):.1f})" in row
    per_seed = text.split("Per seed:")[1].splitlines()
    assert sum(line.startswith("| seeded-mean (seed ") for line in per_seed) == 3
    assert "Run once, as they do not train from a seed (`--seeds` does not reach them): `zero`." in text
    assert "`NAME (median of K seeds)`: a seed ensemble" in text and "Seeds: 0, 1, 2" in text

    plain = terminal.plain(built)
    assert "per seed, WME (MAE): seeded-mean (mean of 3 seeds): 0: " in plain
    console = Console(width=100, record=True, file=io.StringIO())
    console.print(terminal.fitted(built, 100))
    fitted = console.export_text()
    assert "seeded-mean (mean of 3 seeds)" in fitted and "spread" in fitted and "per seed" in fitted
    assert max(len(line) for line in fitted.splitlines()) <= 100


def test_the_exports_carry_each_seed_and_the_aggregate(tmp_path):
    runner.run(_plan(tmp_path))
    meta = results.read_meta(tmp_path / "run")
    (record,) = json.loads(exports.to_json([(None, meta)]))
    group = next(r for r in record["rows"] if r["kind"] == "seed group")
    assert group["seeds"] == [0, 1, 2] and [s["seed"] for s in group["per_seed"]] == [0, 1, 2]
    assert group["wme_sd_deg"] == pytest.approx(statistics.stdev(s["wme_deg"] for s in group["per_seed"]))
    assert {r["kind"] for r in record["rows"]} == {"seed group", "ensemble", "run once"}
    assert all("differs_from_next" in r for r in record["rows"])
    csv = pd.read_csv(io.StringIO(exports.to_csv([(None, meta)])))
    kinds = list(csv["kind"])
    assert len(kinds) == len(record["rows"]) + 3  # each seed a row of its own, after its group
    at = kinds.index("seed group")
    assert kinds[at + 1:at + 4] == ["seed"] * 3 and list(csv["seed"][at + 1:at + 4]) == [0, 1, 2]
    assert csv["rank"][at + 1:at + 4].isna().all()


def test_the_paired_marks_say_which_neighbours_differ(tmp_path):
    runner.run(_plan(tmp_path))
    built = _board(tmp_path)
    assert built.paired and built.rows[-1].next_diff is None
    for row, below in zip(built.rows, built.rows[1:]):
        diff = row.next_diff
        assert diff is not None and (diff.a, diff.b) == (row.key, below.key)
        assert diff.diff_deg == pytest.approx(below.scores.wme_deg - row.scores.wme_deg)
        lo, hi = diff.ci95_deg
        assert lo <= diff.diff_deg <= hi and diff.differs == (lo > 0 or hi < 0)
    meta = results.read_meta(tmp_path / "run")
    assert len(meta["comparisons"]) == 3  # every two of the board's three rows
    assert not _board(tmp_path, paired=False).paired


# -- resume, failures ---------------------------------------------------------------------------

def test_a_failed_seed_fails_its_ensemble_and_resume_trains_only_that_seed(tmp_path):
    options = {"fails-seed-once": {"marker_dir": str(tmp_path)}}
    plan = _plan(tmp_path, estimators="fails-seed-once,zero", estimator_options=options)
    status, _ = runner.run(plan)
    assert status == "failed"
    jobs = _jobs(results.read_meta(tmp_path / "run"))
    assert jobs["fails-seed-once (seed 1)"]["status"] == "failed"
    ensemble = jobs["fails-seed-once (median of 3 seeds)"]
    assert ensemble["status"] == "failed" and "fails-seed-once (seed 1) failed" in ensemble["error"]
    assert [j["status"] for j in jobs.values()].count("ok") == 3  # seeds 0 and 2, and zero

    status, _ = runner.run(dataclasses.replace(plan, resume=True))
    assert status == "complete"
    meta = results.read_meta(tmp_path / "run")
    resumed = _jobs(meta)
    assert all(j["status"] == "ok" for j in resumed.values()) and len(resumed) == 5
    assert resumed["fails-seed-once (seed 1)"]["timing"]["fit_cache"] == "miss"
    assert resumed["fails-seed-once (seed 0)"] == jobs["fails-seed-once (seed 0)"]  # kept as it was
    assert [g["seeds"] for g in meta["seed_groups"]] == [[0, 1, 2]]
    results.load(tmp_path / "run")  # predictions.csv whole


def test_a_resumed_run_of_several_seeds_refuses_a_changed_estimator(tmp_path):
    plan = _plan(tmp_path)
    runner.run(plan)
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    meta["results"][1]["status"] = "failed"  # seed 1 to run again
    (tmp_path / "run" / "run.json").write_text(json.dumps(meta))
    changed = dataclasses.replace(plan, resume=True, estimator_options={"*": {"seed": 0},
                                                                        "seeded-mean": {"extra": 1}})
    with pytest.raises(HmbenchError, match="seeded-mean's config"):
        runner.run(changed)


# -- bad input, before anything trains -------------------------------------------------------------

@pytest.mark.parametrize("text, message", [
    ("0,0", "seed 0 is given twice"), ("a", "'a' is not a whole number"), ("", "names no seed"),
    ("1,,2", "an empty entry"), ("-1", "'-1' is not a whole number"), (str(2**32), "is larger than"),
])
def test_malformed_or_repeated_seeds_are_refused(text, message):
    with pytest.raises(HmbenchError, match=message):
        seeds.parse_seeds(text)


@pytest.mark.parametrize("args, message", [
    (["--seeds", "0,0"], "seed 0 is given twice"),
    (["--seeds", "a"], "'a' is not a whole number"),
    (["--seeds", "0,1", "--seed", "1"], "give --seed or --seeds, not both"),
    (["--seeds", "3", "--ensemble"], "--ensemble makes one model of several seeds' models, and this run has one seed"),
    (["--ensemble"], "and this run has no --seeds"),
])
def test_the_commands_refuse_bad_seeds_before_anything_trains_or_is_written(tmp_path, args, message):
    cli = CliRunner()
    for command in (["run", "-e", "seeded-mean", "--out", str(tmp_path / "out")], ["train", "seeded-mean"]):
        if command[0] == "train" and "--ensemble" in args:
            continue  # an option of run's
        result = cli.invoke(main, [*command, "-d", DATASET, "--resolution", "16x16", *args])
        assert result.exit_code == 2, result.output
        assert message in " ".join(result.stderr.split())
    assert not (tmp_path / "out").exists() and fakes.SeededMean.fits == 0


def test_seeds_for_estimators_that_do_not_train_are_a_notice_and_they_run_once(tmp_path):
    cli = CliRunner()
    result = cli.invoke(main, ["run", "-e", "zero,counting-mean", "-d", DATASET, "--resolution", "16x16",
                               "--seeds", "0,1", "--ensemble", "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    stderr = " ".join(result.stderr.split())
    assert "notice: --seeds 0,1: none of the selected estimators trains from a seed, so each runs once" in stderr
    assert "--ensemble makes no ensemble" in stderr
    meta = results.read_meta(tmp_path / "out")
    assert list(_jobs(meta)) == ["zero", "counting-mean"] and fakes.CountingMean.fits == 1
    text = (tmp_path / "out" / "leaderboard.md").read_text()
    assert "Run once, as they do not train from a seed (`--seeds` does not reach them): `zero`, `counting-mean`." \
        in text

    mixed = cli.invoke(main, ["run", "-e", "seeded-mean,zero", "-d", DATASET, "--resolution", "16x16",
                              "--seeds", "0,1", "--out", str(tmp_path / "mixed")])
    assert mixed.exit_code == 0, mixed.output
    assert "notice: --seeds 0,1: zero does not train from a seed: it runs once" in " ".join(mixed.stderr.split())


# -- the forecast and hmbench train --------------------------------------------------------------

def test_the_forecast_counts_every_seeds_training_and_nothing_for_an_ensemble(tmp_path):
    plan = _plan(tmp_path, estimators="seeded-mean,counting-mean,zero")
    forecast = costs.forecast(plan, preflight.check(plan))
    assert [(j.name, j.action) for j in forecast.jobs] == [
        ("seeded-mean (seed 0)", "train"), ("seeded-mean (seed 1)", "train"), ("seeded-mean (seed 2)", "train"),
        ("seeded-mean (median of 3 seeds)", "ensemble"), ("counting-mean", "train"), ("zero", "run")]
    cli = CliRunner()
    result = cli.invoke(main, ["run", "-e", "seeded-mean,zero", "-d", DATASET, "--resolution", "16x16",
                               "--seeds", "0,1,2", "--ensemble", "--dry-run"])
    assert result.exit_code == 0, result.output
    line = " ".join(result.stderr.split())
    assert "plan: 5 job(s), 3 trainings, " in line and "(1 estimator(s) × seeds 0, 1, 2: seeded-mean)" in line
    assert "1 seed ensemble(s), no training" in line and fakes.SeededMean.fits == 0


def test_train_trains_each_seed_and_run_then_finds_them_cached(tmp_path):
    cli = CliRunner()
    result = cli.invoke(main, ["train", "seeded-mean,zero", "-d", DATASET, "--resolution", "16x16",
                               "--seeds", "0,1"])
    assert result.exit_code == 0, result.output
    assert fakes.SeededMean.fits == 2 and "zero does not train from a seed" in " ".join(result.stderr.split())
    rows = fitting.train(_plan(tmp_path, estimators="seeded-mean", seed_list=(0, 1), ensemble=False))
    assert [(r.seed, r.fit_cache) for r in rows] == [(0, "hit"), (1, "hit")]
    runner.run(_plan(tmp_path, seed_list=(0, 1)))
    assert fakes.SeededMean.fits == 2  # run scored the states train cached


# -- trainings as tasks on an executor -------------------------------------------------------------

def test_a_process_pool_of_two_trains_two_seeds_at_once_into_the_cache_and_then_scores_them(tmp_path):
    import multiprocessing

    from hmbench.engine import executors

    markers = tmp_path / "markers"
    markers.mkdir()
    options = {"meets-other-seeds": {"marker_dir": str(markers), "together": 2}}
    plan = _plan(tmp_path, estimators="meets-other-seeds,zero", seed_list=(0, 1), estimator_options=options)
    with executors.ProcessExecutor(workers=2) as pool:
        status, done = runner.run(plan, executor=pool)
    assert multiprocessing.active_children() == []
    assert status == "complete", [j.error for j in done]
    assert sorted(p.name for p in markers.iterdir()) == ["started-0", "started-1"]  # no "alone-": at once
    jobs = _jobs(results.read_meta(tmp_path / "run"))
    trained = [jobs[f"meets-other-seeds (seed {s})"]["timing"] for s in (0, 1)]
    assert [t["fit_cache"] for t in trained] == ["miss", "miss"]
    assert len({t["fit_worker"] for t in trained}) == 2  # two workers, one seed each
    assert all(cache.fitted_dir("meets-other-seeds", t["fit_key"]).is_dir() for t in trained)
    assert all(t["fit_s"] > 0 for t in trained)

    # The same run in this process trains nothing (the states are cached) and predicts the same.
    status, _ = runner.run(dataclasses.replace(plan, out_dir=tmp_path / "local"))
    local = pd.read_csv(tmp_path / "local" / "predictions.csv")
    pd.testing.assert_frame_equal(local, pd.read_csv(tmp_path / "run" / "predictions.csv"), check_exact=True)
    assert all(j["timing"].get("fit_cache") == "hit" for j in _jobs(results.read_meta(tmp_path / "local")).values()
               if j.get("seed") is not None)


def test_a_training_task_that_fails_fails_its_job_only(tmp_path):
    from hmbench.engine import executors

    options = {"fails-seed-once": {"marker_dir": str(tmp_path)}}
    plan = _plan(tmp_path, estimators="fails-seed-once,zero", seed_list=(0, 1), estimator_options=options,
                 ensemble=False, retries=0)
    with executors.ProcessExecutor(workers=2) as pool:
        status, done = runner.run(plan, executor=pool)
    assert status == "failed"
    by_label = {j.label: j for j in done}
    failed = by_label["fails-seed-once (seed 1)"]
    assert failed.status == "failed" and failed.error.startswith("training task: RuntimeError: seed 1 fails")
    assert by_label["fails-seed-once (seed 0)"].status == "ok" and by_label["zero"].status == "ok"


# -- the paper's networks ----------------------------------------------------------------------------

@pytest.mark.usefixtures("one_torch_thread")
def test_a_vgg_network_at_the_tiny_profile_trains_once_per_seed_with_its_ensemble(tmp_path):
    out = tmp_path / "cnn"
    result = CliRunner().invoke(main, ["run", "-e", "vgg-flow,zero", "-d", "synthetic:lab:train_pairs=64:test_pairs=32",
                                       "--profile", "tiny", "--seeds", "0,1", "--ensemble", "--out", str(out),
                                       "--threads", "1", "--format", "json"])
    assert result.exit_code == 0, result.output
    jobs = _jobs(results.read_meta(out))
    seeds_ = [jobs[f"vgg-flow (seed {s})"] for s in (0, 1)]
    assert [j["estimator_info"]["config"]["seed"] for j in seeds_] == [0, 1]
    assert [j["timing"]["fit_cache"] for j in seeds_] == ["miss", "miss"]
    assert seeds_[0]["timing"]["fit_key"] != seeds_[1]["timing"]["fit_key"]
    assert jobs["vgg-flow (median of 2 seeds)"]["status"] == "ok" and "seed" not in jobs["zero"]
    (record,) = json.loads(result.stdout)
    assert {r["kind"] for r in record["rows"]} == {"seed group", "ensemble", "run once"}


def test_hmbench_run_takes_seeds_as_a_list(tmp_path):
    import hmbench

    run = hmbench.run("seeded-mean,zero", DATASET, seeds=[0, 1], ensemble=True, resolution="16x16",
                      out=str(tmp_path / "api"), quiet=True)
    assert run is not None and run.meta["seeds"] == [0, 1]
    assert set(run.results["estimator"]) == {"seeded-mean (seed 0)", "seeded-mean (seed 1)",
                                             "seeded-mean (median of 2 seeds)", "zero"}
    assert run.results.set_index("estimator")["seed"].to_dict()["seeded-mean (seed 1)"] == 1
    with pytest.raises(HmbenchError, match="give --seed or --seeds, not both"):
        hmbench.run("seeded-mean", DATASET, seeds=[0, 1], seed=2, out=str(tmp_path / "both"), quiet=True)
