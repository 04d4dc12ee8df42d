"""``--train-on``: learned estimators trained on one dataset and scored on others, from the command line."""

import json

import pytest
from click.testing import CliRunner

from hmbench import results
from hmbench.cli import main
from tests import fakes


@pytest.fixture(autouse=True)
def fake_plugin():
    with fakes.registered("train_on_fakes", (fakes.CountingMean,)):
        yield


def test_run_train_on_trains_once_and_train_then_run_share_the_cache(tmp_path):
    fakes.CountingMean.fits = 0
    trained = CliRunner().invoke(main, ["train", "counting-mean", "--train-on", "tiny:40", "--resolution", "16x16"])
    assert trained.exit_code == 0, trained.output
    out = tmp_path / "run"
    ran = CliRunner().invoke(main, ["run", "-e", "counting-mean,zero", "-d", "tiny:12,tiny:20", "--train-on", "tiny:40",
                                    "--resolution", "16x16", "--out", str(out)])
    assert ran.exit_code == 0, ran.output
    assert fakes.CountingMean.fits == 1  # `hmbench train --train-on` filled the cache `run --train-on` reads
    jobs = results.load(out).meta["results"]
    learned = [j for j in jobs if j["estimator"] == "counting-mean"]
    assert [j["trained_on"] for j in learned] == ["tiny:40", "tiny:40"]
    assert {j["timing"]["fit_cache"] for j in learned} == {"hit"}
    assert "--train-on" in json.loads((out / "run.json").read_text())["command"]
    assert "Trained on tiny:40's train split" in (out / "leaderboard.md").read_text()


def test_train_takes_train_on_or_datasets_not_both_and_run_one_train_dataset(tmp_path):
    both = CliRunner().invoke(main, ["train", "counting-mean", "--train-on", "tiny:40", "-d", "tiny:20"])
    assert both.exit_code == 2 and "not both" in both.output
    two = CliRunner().invoke(main, ["run", "-e", "counting-mean", "--train-on", "tiny:40,tiny:20",
                                    "--out", str(tmp_path / "r")])
    assert two.exit_code == 2 and "names 2 datasets" in two.output
