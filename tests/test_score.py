"""``hmbench score PREDICTIONS.csv``: predictions made elsewhere scored exactly as ``hmbench run`` scores its own."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner, Result

import hmbench
from hmbench import results
from hmbench.cli import main
from hmbench.engine.scoring import BOOTSTRAP_RESAMPLES
from hmbench.results.metrics import score as metrics_score
from tests import fakes

SYNTHETIC = "synthetic:lab:test_pairs=60:train_pairs=10"
RENAMES = {"prediction_deg_s": "speed_deg_s", "pred_wx_rad_s": "wx_rad_s", "pred_wy_rad_s": "wy_rad_s",
           "pred_wz_rad_s": "wz_rad_s"}


class Spinner(hmbench.Estimator):
    """Gives a direction: a made-up angular velocity per pair (from its id), NaN for some."""

    name = "spinner"

    def estimate_angular_velocity_batch(self, pairs):
        out = []
        for pair in pairs:
            h = int(hashlib.sha256(pair.pair_id.encode()).hexdigest()[:8], 16)
            omega = np.array([(h % 97) / 30.0 - 1.5, (h % 89) / 40.0 - 1.0, (h % 83) / 90.0 - 0.4])
            out.append(np.full(3, np.nan) if h % 7 == 0 else omega)
        return np.array(out)


@pytest.fixture(autouse=True)
def fake_plugin():
    with fakes.registered("score_fakes", (Spinner, fakes.Oracle, fakes.Abstains)):
        yield


def _run(out: Path, dataset: str) -> Path:
    done = CliRunner().invoke(main, ["run", "-e", "oracle,spinner,abstains", "-d", dataset, "--resolution", "16x16",
                                     "--out", str(out)])
    assert done.exit_code == 0, done.output
    return out


def _as_submission(run_dir: Path, path: Path, keep=("estimator", "pair_id", "speed_deg_s", "wx_rad_s", "wy_rad_s",
                                                    "wz_rad_s")) -> pd.DataFrame:
    """run's predictions.csv in the file format of docs/score.md (renamed columns, the rest dropped)."""
    table = pd.read_csv(run_dir / "predictions.csv", dtype={"pair_id": str}).rename(columns=RENAMES)
    table = table[list(keep)]
    table.to_csv(path, index=False)
    return table


def _score(path: Path, *args: str) -> Result:
    return CliRunner().invoke(main, ["score", str(path), "--resolution", "16x16", *args])


def _text(result: Result) -> str:
    return " ".join(result.output.split())


@pytest.mark.parametrize("dataset", ["tiny:40", SYNTHETIC], ids=["pairs-default", "synthetic-from-motion"])
def test_score_reproduces_runs_scores_exactly_from_its_own_predictions(tmp_path: Path, dataset: str) -> None:
    run_dir = _run(tmp_path / "run", dataset)
    _as_submission(run_dir, tmp_path / "mine.csv")
    scored = _score(tmp_path / "mine.csv", "-d", dataset, "--out", str(tmp_path / "scored"))
    assert scored.exit_code == 0, scored.output
    ran, again = results.load(run_dir), results.load(tmp_path / "scored")
    assert [j["estimator"] for j in again.meta["results"]] == ["oracle", "spinner", "abstains"]
    for before, after in zip(ran.meta["results"], again.meta["results"]):
        assert after["metrics"] == before["metrics"]  # WME, its CI, per-bin values, MAE, coverage, axis errors
        assert after["per_bin"] == before["per_bin"] and after["wme_deg"] == before["wme_deg"]
    assert "axis" in again.meta["results"][1]["metrics"] and "axis" not in again.meta["results"][0]["metrics"]
    pd.testing.assert_frame_equal(again.predictions, ran.predictions)  # truth, Δt and omegas too
    timing = ["setup_s", "fit_s", "ms_per_pair", "ms_per_pair_cpu", "pairs_per_s"]  # a score has none
    pd.testing.assert_frame_equal(again.results.drop(columns=timing), ran.results.drop(columns=timing))
    assert again.meta["datasets"][dataset]["fingerprint"] == ran.meta["datasets"][dataset]["fingerprint"]


def test_a_scored_folder_is_a_run_folder(tmp_path: Path) -> None:
    run_dir = _run(tmp_path / "run", "tiny:40")
    _as_submission(run_dir, tmp_path / "mine.csv")
    out = tmp_path / "scored"
    assert _score(tmp_path / "mine.csv", "-d", "tiny:40", "--out", str(out)).exit_code == 0
    assert {"run.json", "predictions.csv", "leaderboard.md"} <= {p.name for p in out.iterdir()}
    meta = json.loads((out / "run.json").read_text())
    source = meta["scored_from"]
    data = (tmp_path / "mine.csv").read_bytes()
    assert source["file"] == str((tmp_path / "mine.csv").resolve()) and source["rows"] == 3 * 40
    assert source["sha256"] == hashlib.sha256(data).hexdigest()
    assert meta["command"][:3] == ["hmbench", "score", str(tmp_path / "mine.csv")] and meta["status"] == "complete"
    report = CliRunner().invoke(main, ["report", str(out)])
    assert report.exit_code == 0 and "| spinner |" in report.output.replace("**", "")
    assert CliRunner().invoke(main, ["compare", str(run_dir), str(out)]).exit_code == 0
    resume = CliRunner().invoke(main, ["run", "--resume", str(out)])
    assert resume.exit_code == 2 and "not an `hmbench run` command" in _text(resume)


def test_missing_extra_and_duplicated_ids_are_reported_and_missing_ones_count_as_no_answer(tmp_path: Path) -> None:
    run_dir = _run(tmp_path / "run", "tiny:40")
    table = _as_submission(run_dir, tmp_path / "all.csv")
    oracle = table[table.estimator == "oracle"].reset_index(drop=True)
    dropped = ["test/0003", "test/0010", "test/0011"]
    mine = pd.concat([oracle[~oracle.pair_id.isin(dropped)], oracle.iloc[[0, 1]],  # two given twice, the same
                      pd.DataFrame({"estimator": "oracle", "pair_id": ["elsewhere/1", "test/9999"],
                                    "speed_deg_s": [1.0, 2.0]})])
    mine.to_csv(tmp_path / "mine.csv", index=False)
    scored = _score(tmp_path / "mine.csv", "-d", "tiny:40", "--out", str(tmp_path / "scored"))
    assert scored.exit_code == 0, scored.output
    text = _text(scored)
    assert "37 of 40 scored pairs answered" in text
    assert "3 missing, scored as no answer (as NaN): test/0003, test/0010, test/0011" in text
    assert "2 extra ignored" in text and "elsewhere/1, test/9999" in text
    assert "2 given more than once with the same values, kept once: test/0000, test/0001" in text
    job = json.loads((tmp_path / "scored" / "run.json").read_text())["scored_from"]["jobs"][0]
    assert job["missing"] == {"count": 3, "first": dropped} and job["extra"]["count"] == 2
    assert job["duplicated"] == {"count": 2, "first": ["test/0000", "test/0001"]}
    # The same scores as the run's own with those three predictions NaN: no answer.
    ran = results.load(run_dir).predictions
    ran = ran[ran.estimator == "oracle"]
    pred = np.where(ran.pair_id.isin(dropped), np.nan, ran.prediction_deg_s) * ran.dt_s
    expected = metrics_score(ran.truth_deg_s * ran.dt_s, pred, hmbench.Protocol().bin_edges_deg, seed=0,
                             n_boot=BOOTSTRAP_RESAMPLES).to_dict()
    got = results.load(tmp_path / "scored").meta["results"][0]["metrics"]
    assert got == expected and got["coverage"] == pytest.approx(37 / 40)


def test_a_pair_given_twice_with_different_values_is_an_error_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "mine.csv"
    path.write_text("pair_id,speed_deg_s\ntest/0000,1.0\ntest/0001,2.0\ntest/0000,3.5\n")
    result = _score(path, "-d", "tiny:40", "--out", str(tmp_path / "scored"))
    assert result.exit_code == 2
    assert "'test/0000'" in _text(result) and "lines 2 and 4" in _text(result) and str(path) in _text(result)
    assert not (tmp_path / "scored").exists()


def test_several_estimators_in_one_file_and_the_name_of_one_without_the_column(tmp_path: Path) -> None:
    path = tmp_path / "my-method.csv"
    path.write_text("pair_id,speed_deg_s\n" + "".join(f"test/{i:04d},{i}\n" for i in range(40)))
    assert _score(path, "-d", "tiny:40", "--out", str(tmp_path / "a")).exit_code == 0
    assert [j["estimator"] for j in results.load(tmp_path / "a").meta["results"]] == ["my-method"]
    assert _score(path, "-d", "tiny:40", "--name", "v2", "--out", str(tmp_path / "b")).exit_code == 0
    assert [j["estimator"] for j in results.load(tmp_path / "b").meta["results"]] == ["v2"]


def test_a_synthetic_score_renders_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from hmbench_datasets.synthetic.sequence import FrameRenderer

    path = tmp_path / "mine.csv"
    path.write_text("pair_id,speed_deg_s\ntest/s0/000000,1.0\n")

    def no_render(*args, **kwargs):
        raise AssertionError("score rendered a frame")

    monkeypatch.setattr(FrameRenderer, "render_frames", no_render)
    result = _score(path, "-d", SYNTHETIC, "--out", str(tmp_path / "scored"))
    assert result.exit_code == 0, result.output
    assert "1 of 60 scored pairs answered" in _text(result)


ROWS = "".join(f"test/{i:04d},{i}\n" for i in range(40))
BAD = {
    "empty-file": ("", [], ["is empty"], "pair_id,speed_deg_s"),
    "more-fields-than-the-header": ("pair_id,speed_deg_s\ntest/0000,1.5,3\n", [], ["not a readable CSV"],
                                    "one header line"),
    "header-only": ("pair_id,speed_deg_s\n", [], ["no rows"], "one row per pair"),
    "no-pair-id": ("id,speed_deg_s\n" + ROWS, [], ["no 'pair_id' column", "id, speed_deg_s"], "pair_id,speed_deg_s"),
    "run-csv-columns": ("pair_id,prediction_deg_s\n" + ROWS, [], ["no 'speed_deg_s' column"],
                        "rename 'prediction_deg_s' to 'speed_deg_s'"),
    "non-numeric-speed": ("pair_id,speed_deg_s\ntest/0000,1.5\ntest/0001,fast\n", [],
                          ["line 3", "speed_deg_s is 'fast', not a number"], "leave it empty (or NaN)"),
    "negative-speed": ("pair_id,speed_deg_s\ntest/0000,-2\n", [], ["line 2", "speed_deg_s is negative"],
                       "0 or more"),
    "infinite-speed": ("pair_id,speed_deg_s\ntest/0000,inf\n", [], ["line 2", "speed_deg_s is infinite"],
                       "cannot answer"),
    "empty-pair-id": ("pair_id,speed_deg_s\ntest/0000,1\n,2\n", [], ["line 3", "'pair_id' is empty"],
                      "every row needs its pair_id"),
    "two-of-three-axes": ("pair_id,speed_deg_s,wx_rad_s,wy_rad_s\ntest/0000,1,0,0\n", [],
                          ["wx_rad_s, wy_rad_s but not wz_rad_s"], "all three"),
    "name-and-column": ("estimator,pair_id,speed_deg_s\na,test/0000,1\n", ["--name", "b"],
                        ["'estimator' column", "--name b"], "leave out --name"),
    "unknown-dataset": ("dataset,pair_id,speed_deg_s\ntiny:99,test/0000,1\n", [],
                        ["line 2", "dataset 'tiny:99' is not among the datasets given (tiny:40)"], "-d tiny:99"),
    "two-datasets-no-column": ("pair_id,speed_deg_s\n" + ROWS, ["-d", "tiny:20"],
                               ["no 'dataset' column", "2 datasets"], "add a dataset column"),
    "no-id-matches": ("pair_id,speed_deg_s\nclip:000000-000005,1\n", [],
                      ["none of the 1 pair ids", "'clip:000000-000005'", "'test/0000'"], "--frame-step"),
    "another-resolution": ("pair_id,speed_deg_s,width_px,height_px\ntest/0000,1,256,256\n", [],
                           ["made at 256x256", "the protocol is 16x16"], "--resolution 256x256"),
    "another-frame-step": ("pair_id,speed_deg_s,dt_s\ntest/0000,1,0.3333333\n", [],
                           ["dt_s 0.333333 s", "0.166667 s", "another frame step"], "--frame-step"),
}


@pytest.mark.parametrize("case", BAD)
def test_a_bad_file_is_one_clear_error_naming_file_and_column_and_nothing_is_written(tmp_path: Path,
                                                                                    case: str) -> None:
    text, args, words, fix = BAD[case]
    path = tmp_path / "mine.csv"
    path.write_text(text)
    out = tmp_path / "scored"
    result = _score(path, "-d", "tiny:40", *args, "--out", str(out))
    said = _text(result)
    assert result.exit_code == 2, result.output
    assert str(path) in said and "hint:" in said and "Traceback" not in said
    for word in words:
        assert word in said
    assert fix in said
    assert not out.exists()


def test_out_must_be_new_or_empty(tmp_path: Path) -> None:
    path = tmp_path / "mine.csv"
    path.write_text("pair_id,speed_deg_s\n" + ROWS)
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "frame.png").write_bytes(b"")
    result = _score(path, "-d", "tiny:40", "--out", str(taken))
    assert result.exit_code == 2 and "holds other files (frame.png), not a run" in _text(result)
    assert [p.name for p in taken.iterdir()] == ["frame.png"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _score(path, "-d", "tiny:40", "--out", str(empty)).exit_code == 0
    assert (empty / "run.json").is_file()
    again = _score(path, "-d", "tiny:40", "--out", str(empty))  # a run there: refused, no --resume for scores
    assert again.exit_code == 2 and "already holds a run" in _text(again) and "--resume" not in _text(again)
    assert _score(path, "-d", "tiny:40", "--out", str(empty), "--overwrite").exit_code == 0


def test_hmbench_predicts_csv_of_a_recording_scores_as_it_is(tmp_path: Path) -> None:
    """The workflow of docs/score.md: export, predict (standing in for a method run elsewhere), score."""
    rec = tmp_path / "rec"
    runner = CliRunner()
    assert runner.invoke(main, ["export", SYNTHETIC, "--limit", "12", "--resolution", "32x32", "--out",
                                str(rec)]).exit_code == 0
    predicted = runner.invoke(main, ["predict", str(rec), "-e", "oracle", "--resolution", "32x32", "--out",
                                     str(tmp_path / "pred.csv")])
    assert predicted.exit_code == 0, predicted.output
    scored = runner.invoke(main, ["score", str(tmp_path / "pred.csv"), "-d", f"recording:{rec}", "--resolution",
                                  "32x32", "--out", str(tmp_path / "scored")])
    assert scored.exit_code == 0, scored.output
    assert "oracle on recording:" in _text(scored) and "12 of 12 scored pairs answered" in _text(scored)
    run = results.load(tmp_path / "scored")
    assert run.results.coverage.tolist() == [1.0] and (run.predictions.prediction_deg_s == 1.0).all()
