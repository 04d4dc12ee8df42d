"""``hmbench run --resume``: an interrupted or partly failed run finishes where it stopped,
keeping what had finished, and refuses when what made those numbers has changed."""

import json

import pandas as pd
import pytest
from click.testing import CliRunner

import hmbench
from hmbench import results
from hmbench.cli import main
from tests import fakes


@pytest.fixture(autouse=True)
def fake_plugin():
    with fakes.registered("resume_fakes", (fakes.CountingMean, fakes.InterruptsOnce, fakes.Oracle)):
        yield


def _run(tmp_path, out, *extra):
    args = ["run", "-e", "counting-mean,interrupts-once,oracle", "-d", "tiny:40", "--resolution", "16x16",
            "--option", f"interrupts-once.marker_dir={tmp_path}", "--out", str(out), *extra]
    return CliRunner().invoke(main, args)


def _meta(out):
    return json.loads((out / "run.json").read_text())


def _rows(out, estimator):
    table = results.load(out).predictions
    return table[table.estimator == estimator].reset_index(drop=True)


def test_an_interrupted_run_resumes_where_it_stopped_and_keeps_what_finished(tmp_path):
    out = tmp_path / "run"
    first = _run(tmp_path, out)
    assert first.exit_code == 1 and "hmbench run --resume" in first.output
    before = _meta(out)
    assert before["status"] == "interrupted"
    assert [(r["estimator"], r["status"]) for r in before["results"]] == [("counting-mean", "ok"),
                                                                       ("interrupts-once", "interrupted")]
    kept_rows = _rows(out, "counting-mean")

    resumed = CliRunner().invoke(main, ["run", "--resume", str(out)])
    assert resumed.exit_code == 0, resumed.output
    after = _meta(out)
    assert after["status"] == "complete" and len(after["resumed"]) == 1
    assert [(r["estimator"], r["status"]) for r in after["results"]] == [
        ("counting-mean", "ok"), ("interrupts-once", "ok"), ("oracle", "ok")]
    assert after["results"][0] == before["results"][0]  # kept as recorded, timing included
    pd.testing.assert_frame_equal(_rows(out, "counting-mean"), kept_rows)
    assert after["command"] == before["command"] and after["created"] == before["created"]

    # The same predictions as one uninterrupted run (interrupts-once has seen its batch now).
    fresh = tmp_path / "fresh"
    assert _run(tmp_path, fresh).exit_code == 0
    for name in ("counting-mean", "interrupts-once", "oracle"):
        pd.testing.assert_frame_equal(_rows(out, name), _rows(fresh, name))
    assert len(results.load(out).predictions) == 3 * 40


def test_resuming_a_finished_run_runs_nothing(tmp_path):
    out = tmp_path / "run"
    assert _run(tmp_path, out).exit_code == 1
    assert CliRunner().invoke(main, ["run", "--resume", str(out)]).exit_code == 0
    done = _meta(out)
    again = CliRunner().invoke(main, ["run", "--resume", str(out)])
    assert again.exit_code == 0
    assert _meta(out)["results"] == done["results"]


def test_a_half_appended_job_is_ignored_on_load_and_cut_on_resume(tmp_path):
    out = tmp_path / "run"
    assert _run(tmp_path, out).exit_code == 1
    owned = _meta(out)["predictions_bytes"]
    with open(out / "predictions.csv", "a") as f:  # a run killed while appending a job's rows
        f.write("interrupts-once,tiny:40,test,test/00")
    assert len(results.load(out).predictions) == 40
    assert CliRunner().invoke(main, ["run", "--resume", str(out)]).exit_code == 0
    table = results.load(out).predictions
    assert len(table) == 3 * 40 and not table.pair_id.isna().any()
    assert (out / "predictions.csv").stat().st_size == _meta(out)["predictions_bytes"] > owned


@pytest.mark.parametrize("change,field", [
    ("estimator", "'estimator_info.version'"),
    ("dataset", "'datasets.tiny:40.fingerprint'"),
    ("hmbench", "'hmbench_version'"),
])
def test_resume_refuses_when_what_made_the_finished_numbers_changed(tmp_path, monkeypatch, change, field):
    out = tmp_path / "run"
    assert _run(tmp_path, out).exit_code == 1
    before = (out / "run.json").read_text()
    if change == "estimator":
        monkeypatch.setattr(fakes.CountingMean, "version", "2")
    elif change == "dataset":
        monkeypatch.setattr(fakes.TinyDataset, "version", "99")
    else:
        monkeypatch.setattr(hmbench, "__version__", "9.9.9")
    refused = CliRunner().invoke(main, ["run", "--resume", str(out)])
    assert refused.exit_code == 2
    assert field in refused.output and "run.json" in refused.output and "--out NEW_DIR" in refused.output
    assert "Traceback" not in refused.output
    assert (out / "run.json").read_text() == before  # nothing was touched


def test_resume_takes_no_other_option_and_needs_a_run_directory(tmp_path):
    out = tmp_path / "run"
    assert _run(tmp_path, out).exit_code == 1
    mixed = CliRunner().invoke(main, ["run", "--resume", str(out), "--seed", "3"])
    assert mixed.exit_code == 2 and "--seed" in mixed.output
    missing = CliRunner().invoke(main, ["run", "--resume", str(tmp_path / "nowhere")])
    assert missing.exit_code == 2 and "nowhere" in missing.output


def test_threads_set_torch_and_opencv_together_and_are_recorded(tmp_path):
    import cv2
    import torch

    before = torch.get_num_threads(), cv2.getNumThreads()
    try:
        out = tmp_path / "run"
        result = CliRunner().invoke(main, ["run", "-e", "oracle", "-d", "tiny:8", "--resolution", "16x16",
                                           "--threads", "1", "--out", str(out)])
        assert result.exit_code == 0, result.output
        meta = _meta(out)
        assert meta["threads"] == 1
        assert meta["results"][0]["timing"]["torch_threads"] == 1
        assert meta["results"][0]["timing"]["opencv_threads"] == 1
    finally:
        torch.set_num_threads(before[0])
        cv2.setNumThreads(before[1])
